"""``imarker ros``: run the ROS 2 node (same pipeline flags as ``imarker detect``).

Everything after ``--ros-args`` goes to rclpy untouched (remaps, ``-p name:=value``,
``--params-file``), so ``ros2 launch`` and ``ros2 run``-style command lines work as usual.
"""

from __future__ import annotations

import argparse

from ..types import ImarkerError
from .common import add_pipeline_options, config_from_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ros",
        help="run the ROS 2 node (pip install 'imarker[ros]')",
        description=(
            "Run the imarker ROS 2 node: subscribes to image_raw + camera_info (left/... and right/... in "
            "spatial mode) and publishes ~/poses, ~/markers, ~/marker_<id>/pose, ~/debug/*, /diagnostics and /tf. "
            "Flags set the start configuration; ROS parameters (--ros-args -p, --params-file) override them and "
            "can be changed at run time with ros2 param set."
        ),
    )
    add_pipeline_options(p)
    p.add_argument("--params-file", metavar="FILE",
                   help="the CLI's YAML config or a ROS params file (imarker: ros__parameters: ...)")
    p.add_argument("--node-name", default="imarker", metavar="NAME", help="node name (default: imarker)")
    p.add_argument("--ros-args", dest="ros_args", nargs=argparse.REMAINDER, default=None,
                   help="everything after this goes to rclpy untouched (remaps, -p name:=value, --params-file)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..ros.params import NodeOptions, load_params_file

    ros_args = ["--ros-args", *args.ros_args] if args.ros_args is not None else []
    options = NodeOptions()
    if args.params_file:
        if args.config:
            raise ImarkerError("pass either --config or --params-file, not both")
        # validates the file with readable errors; a ROS params file is then applied by rcl itself
        _, options = load_params_file(args.params_file, args.node_name)
        if _is_ros_params(args.params_file):
            # before the user's --ros-args, so their -p overrides win (rcl applies them in order)
            ros_args = ["--ros-args", "--params-file", str(args.params_file), *ros_args[1:]]
        else:
            args.config = args.params_file
    cfg = config_from_args(args)
    from ..ros.node import run_node

    return run_node(cfg, options, ros_args, node_name=args.node_name)


def _is_ros_params(path: str) -> bool:
    import yaml

    with open(path, encoding="utf-8") as fh:
        data = yaml.safe_load(fh) or {}
    return isinstance(data, dict) and any(isinstance(v, dict) and "ros__parameters" in v for v in data.values())
