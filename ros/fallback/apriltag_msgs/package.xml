<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>apriltag_msgs</name>
  <version>0.0.0</version>
  <description>apriltag_msgs with the same definitions as christianrauch/apriltag_msgs (wire-compatible): built by scripts/build_imarker_msgs.sh where no apriltag_msgs is installed, for the apriltag_ros compatibility preset.</description>
  <maintainer email="imarker@example.org">imarker developers</maintainer>
  <license>MIT</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>std_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
