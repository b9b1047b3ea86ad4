"""Launch the imarker node: ros2 launch launch/imarker.launch.py camera:=/camera params_file:=config/ros_params.yaml

Remaps image_raw/camera_info to the camera's namespace (left/right in spatial mode); the compressed
topic follows the image remap (<camera>/image_raw/compressed). The node is the `imarker-ros` console
script of `pip install 'imarker[ros]'` (with imarker_msgs built, see docs/ros.md), found on PATH.
params_file may be a ROS params file (e.g. the GUI's NAME.ros.yaml export) or the CLI's YAML.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    camera = LaunchConfiguration("camera")
    return LaunchDescription([
        DeclareLaunchArgument("camera", default_value="/camera", description="camera namespace (image_raw, camera_info)"),
        DeclareLaunchArgument("params_file", default_value="config/ros_params.yaml", description="node parameters"),
        DeclareLaunchArgument("image_transport", default_value="raw", description="raw | compressed"),
        Node(
            executable="imarker-ros",
            name="imarker",
            output="screen",
            parameters=[LaunchConfiguration("params_file"), {"image_transport": LaunchConfiguration("image_transport")}],
            remappings=[
                ("image_raw", PathJoinSubstitution([camera, "image_raw"])),
                ("camera_info", PathJoinSubstitution([camera, "camera_info"])),
                ("left/image_raw", PathJoinSubstitution([camera, "left", "image_raw"])),
                ("left/camera_info", PathJoinSubstitution([camera, "left", "camera_info"])),
                ("right/image_raw", PathJoinSubstitution([camera, "right", "image_raw"])),
                ("right/camera_info", PathJoinSubstitution([camera, "right", "camera_info"])),
            ],
        ),
    ])
