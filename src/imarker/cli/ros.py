"""``imarker ros`` and the ``imarker-ros`` console script: run the ROS 2 node.

The same pipeline flags as ``imarker detect``. Everything after ``--ros-args`` goes to rclpy
(remaps, ``-p name:=value``, ``-r __node:=NAME``), except ``--params-file FILE``: those files (ROS
params files, ``<node>: ros__parameters: ...``, or the CLI's YAML) are read and validated here,
so ``ros2 launch ... params_file:=`` and a file exported by the GUI load with readable errors;
their values start the node and ``-p`` overrides still win. Precedence, lowest first: defaults,
params files (in order), the flags, ``--ros-args -p``.
"""

from __future__ import annotations

import argparse
import sys

from ..config import PipelineConfig
from ..types import ImarkerError
from .common import add_pipeline_options, config_from_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ros",
        help="run the ROS 2 node (pip install 'imarker[ros]', then build imarker_msgs)",
        description=(
            "Run the imarker ROS 2 node: subscribes to image_raw + camera_info (left/... and right/... in "
            "spatial mode) and publishes ~/detections (imarker_msgs), ~/poses, ~/markers, ~/marker_<id>/pose, "
            "~/debug/*, /diagnostics and /tf, and serves ~/detect. Flags set the start configuration; params files "
            "and ROS parameters (--ros-args -p) override them and can be changed at run time with ros2 param set."
        ),
    )
    add_pipeline_options(p)
    p.add_argument("--params-file", metavar="FILE", action="append", default=[],
                   help="a ROS params file (imarker: ros__parameters: ...) or the CLI's YAML config (repeatable)")
    p.add_argument("--node-name", default="imarker", metavar="NAME", help="node name (default: imarker)")
    p.add_argument("--ros-args", dest="ros_args", nargs=argparse.REMAINDER, default=None,
                   help="everything after this goes to rclpy (remaps, -p name:=value); --params-file is read here")
    p.set_defaults(func=run)


def split_ros_args(ros_args: list[str]) -> tuple[list[str], list[str], str, str]:
    """``--ros-args`` contents -> (args for rcl, params files, node name, namespace).

    ``--params-file FILE`` pairs are taken out (they are read by :func:`run`); ``-r __node:=`` and
    ``-r __ns:=`` are reported so the files' sections can be matched, and stay in the rcl args.
    """
    rcl: list[str] = []
    files: list[str] = []
    node_name = namespace = ""
    it = iter(ros_args)
    for arg in it:
        if arg == "--params-file":
            path = next(it, None)
            if path is None:
                raise ImarkerError("--ros-args --params-file needs a FILE")
            files.append(path)
            continue
        if arg in ("-r", "--remap"):
            rule = next(it, "")
            rcl += [arg, rule]
            key, _, value = rule.partition(":=")
            if key in ("__node", "__name"):
                node_name = value
            elif key == "__ns":
                namespace = value
            continue
        rcl.append(arg)
    return rcl, files, node_name, namespace


def run(args: argparse.Namespace) -> int:
    from ..rosmsg.params import NodeOptions, load_params_file

    rcl_args, ros_files, remapped, namespace = split_ros_args(list(args.ros_args or []))
    files = list(args.params_file) + ros_files
    if files and args.config:
        raise ImarkerError("pass either --config or --params-file, not both")
    node_name = remapped or args.node_name
    # -p preset:=apriltag_ros reads apriltag_ros' own params files (family, size, tag.*) as well
    preset = "apriltag_ros" if any(a == "preset:=apriltag_ros" for a in rcl_args) else "imarker"
    base = (PipelineConfig(), NodeOptions(preset=preset))
    for path in files:
        base = load_params_file(path, node_name, namespace, base=base)
    cfg = config_from_args(args, base=base[0])
    from ..ros.node import run_node

    return run_node(cfg, base[1], ["--ros-args", *rcl_args] if rcl_args else [], node_name=args.node_name)


def main(argv: list[str] | None = None) -> int:
    """Console script ``imarker-ros``: the same flags as ``imarker ros``."""
    from .main import main as cli_main

    return cli_main(["ros", *(sys.argv[1:] if argv is None else argv)])
