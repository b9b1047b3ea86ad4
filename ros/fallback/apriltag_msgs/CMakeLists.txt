cmake_minimum_required(VERSION 3.16)
project(apriltag_msgs)

# Fallback copy of apriltag_msgs for the ros-* pip wheels, which have none (see package.xml); a ROS 2
# install has the upstream package and never builds this one (ros/fallback holds COLCON_IGNORE).
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/AprilTagDetection.msg"
  "msg/AprilTagDetectionArray.msg"
  DEPENDENCIES std_msgs
)

# The pip wheels' exported Python include folders name their build container's paths: this
# Python's instead (a no-op on a regular ROS 2 install, hence OPTIONAL for a copied package).
include("${CMAKE_CURRENT_LIST_DIR}/../../cmake/wheel_python_includes.cmake" OPTIONAL)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
