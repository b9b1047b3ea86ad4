cmake_minimum_required(VERSION 3.16)
project(imarker_msgs)

# Builds against a sourced ROS 2 install (colcon) or the ros-* PyPI wheels
# (scripts/build_imarker_msgs.sh sets CMAKE_PREFIX_PATH to the venv).
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/MarkerPose.msg"
  "msg/MarkerDetection.msg"
  "msg/BundleDetection.msg"
  "msg/MarkerDetectionArray.msg"
  "srv/DetectMarkers.srv"
  DEPENDENCIES std_msgs geometry_msgs sensor_msgs
)

# The pip wheels' exported Python include folders name their build container's paths: this
# Python's instead (a no-op on a regular ROS 2 install, hence OPTIONAL for a copied package).
include("${CMAKE_CURRENT_LIST_DIR}/../cmake/wheel_python_includes.cmake" OPTIONAL)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
