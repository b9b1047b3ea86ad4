"""``imarker calibrate camera|rig``: intrinsics from board views, dual-vision rig alignment."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from ..fileio import check_output_file
from ..types import ImarkerError

_BOARD_HELP = "chessboard:COLSxROWS:SQUARE_M (inner corners) or charuco:SXxSY:SQUARE_M:MARKER_M:DICT"


def _no_kind(args: argparse.Namespace) -> int:
    raise ImarkerError("calibrate needs a KIND: camera or rig (see imarker calibrate --help)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="calibrate a camera (intrinsics), a dual-vision rig (homography) or a marker bundle",
                       description="Calibrate a camera's intrinsics from board views, or a dual-vision rig.")
    kinds = p.add_subparsers(dest="calibrate_kind", metavar="KIND")
    p.set_defaults(func=_no_kind)

    cam = kinds.add_parser(
        "camera", help="intrinsics from images, a video or a live camera showing a board",
        description="Intrinsics from views of a chessboard or ChArUco board. SOURCE: image files, a folder, "
        "a video or a camera URI (uvc:0, realsense:, ids:SERIAL). Writes OpenCV FileStorage YAML (--out) and "
        "ROS camera_info YAML (--ros-out); both load with --camera.",
    )
    cam.add_argument("sources", nargs="+", metavar="SOURCE")
    cam.add_argument("--board", required=True, metavar="SPEC", help=_BOARD_HELP)
    cam.add_argument("--out", required=True, metavar="FILE", help="OpenCV FileStorage YAML to write")
    cam.add_argument("--ros-out", metavar="FILE", help="ROS camera_info YAML (default: OUT stem + _camera_info.yaml)")
    cam.add_argument("--camera-name", default="camera", help="camera_name in the ROS file")
    cam.add_argument("--min-views", type=int, default=8, help="refuse to calibrate with fewer usable views (default 8)")
    cam.add_argument("--max-views", type=int, default=40, help="stop collecting after this many views (default 40)")
    cam.add_argument("--every", type=int, default=1, metavar="N", help="use every N-th frame of a video or camera")
    cam.add_argument("--min-sharpness", type=float, default=3.0,
                     help="contrast-normalised Laplacian variance below which a view is blurred (default 3)")
    cam.add_argument("--duplicate-px", type=float, default=8.0, help="mean corner motion below which a view is a duplicate, px")
    cam.add_argument("--model", choices=["plumb_bob", "rational"], default="plumb_bob", help="distortion model")
    cam.add_argument("--json", action="store_true", help="print the result as one JSON object")
    cam.set_defaults(func=run_camera)

    rig = kinds.add_parser(
        "rig", help="dual-vision alignment (homography, mirror, gain) for --rig",
        description="Register the second (reflected) view onto the first. FIRST and SECOND are two sources "
        "(images, folders, videos, cameras) or one pair: URI. Uses a board seen by both cameras with --board, "
        "else feature matching on a textured scene.",
    )
    rig.add_argument("sources", nargs="+", metavar="SOURCE", help="FIRST SECOND, or one pair source")
    rig.add_argument("--out", required=True, metavar="FILE", help="rig YAML to write (read by --rig)")
    rig.add_argument("--board", metavar="SPEC", help=_BOARD_HELP)
    rig.add_argument("--mirrored", choices=["auto", "yes", "no"], default="auto", help="is the second view mirrored")
    rig.add_argument("--pairs", type=int, default=10, help="pairs to use (default 10)")
    rig.add_argument("--every", type=int, default=1, metavar="N", help="use every N-th pair")
    rig.add_argument("--json", action="store_true", help="print the result as one JSON object")
    rig.set_defaults(func=run_rig)

    from .common import add_pipeline_options

    bun = kinds.add_parser(
        "bundle", help="marker-map layout (for --map) from frames showing several markers together",
        description="Estimate a bundle layout: each member's pose in the frame of a reference member, from frames in "
        "which several members are seen together (apriltag_ros bundle_calibration workflow). Needs --camera. "
        "Writes the marker-map YAML that detect --map reads, and prints the RMS reprojection residual.",
    )
    bun.add_argument("sources", nargs="+", metavar="SOURCE")
    bun.add_argument("--out", required=True, metavar="FILE", help="marker-map YAML to write")
    bun.add_argument("--name", default="bundle", help="bundle name (default: bundle)")
    bun.add_argument("--frame", default="", help="TF frame of the bundle (default: the name)")
    bun.add_argument("--reference", type=int, metavar="ID", help="member defining the bundle frame (default: the most seen)")
    bun.add_argument("--ids", metavar="ID,ID,...", help="members to map (default: every id seen with another)")
    bun.add_argument("--max-frames", type=int, default=500, metavar="N", help="frames to read at most (default 500)")
    bun.add_argument("--json", action="store_true", help="print the result as one JSON object")
    add_pipeline_options(bun)
    bun.set_defaults(func=run_bundle)


def _positive(value: int, name: str) -> None:
    if value < 1:
        raise ImarkerError(f"{name} must be >= 1, got {value}")


def _log(msg: str) -> None:
    print(msg, file=sys.stderr)


def run_camera(args: argparse.Namespace) -> int:
    from ..calibration import ViewCollector, calibrate_camera, parse_board
    from ..camera import load_intrinsics, save_intrinsics
    from ..sources import open_source

    board = parse_board(args.board)
    out = check_output_file(args.out, "--out")
    ros_out = check_output_file(args.ros_out if args.ros_out else out.with_name(out.stem + "_camera_info.yaml"), "--ros-out")
    for name in ("min_views", "max_views", "every"):
        _positive(getattr(args, name), f"--{name.replace('_', '-')}")
    collector = ViewCollector(board, min_sharpness=args.min_sharpness, duplicate_px=args.duplicate_px)
    with open_source(args.sources if len(args.sources) > 1 else args.sources[0]) as source:
        live = bool(getattr(source, "live", False))
        if live:
            _log(f"collecting up to {args.max_views} views from {source.name}: move the board over the whole image, "
                 "tilted and at several distances; Ctrl-C to stop early")
        try:
            for n, frame in enumerate(source):
                if n % args.every:
                    continue
                ok, why = collector.add(frame.image, frame.index)
                if ok or not live:
                    _log(f"view {frame.index}: {why}")
                if ok and live:
                    _log(collector.coverage_text())
                if len(collector.views) >= args.max_views:
                    break
        except KeyboardInterrupt:
            _log("stopped; calibrating with the views so far")
    rej = ", ".join(f"{k} {v}" for k, v in collector.rejected.items() if v)
    _log(f"{len(collector.views)} usable views" + (f" (rejected: {rej})" if rej else ""))
    result = calibrate_camera(collector.views, min_views=args.min_views, model=args.model)
    save_intrinsics(result.intrinsics, out, fmt="opencv", reprojection_error=result.rms_px)
    save_intrinsics(result.intrinsics, ros_out, fmt="ros", camera_name=args.camera_name)
    a, b = load_intrinsics(out), load_intrinsics(ros_out)
    if not (np.allclose(a.matrix, b.matrix) and np.allclose(a.distortion, b.distortion) and (a.width, a.height) == (b.width, b.height)):
        raise ImarkerError(f"{out} and {ros_out} do not load back identically; please report this bug")
    if args.json:
        print(json.dumps({**result.to_dict(), "opencv_file": str(out), "ros_file": str(ros_out)}))
        return 0
    k = result.intrinsics
    for idx, err in zip(result.view_indices, result.per_view_px):
        print(f"view {idx}: reprojection {err:.3f} px")
    print(f"fx {k.fx:.2f}  fy {k.fy:.2f}  cx {k.cx:.2f}  cy {k.cy:.2f}  ({k.width}x{k.height})")
    print("distortion " + " ".join(f"{v:.5f}" for v in k.distortion))
    print(f"overall reprojection error {result.rms_px:.3f} px over {len(result.per_view_px)} views")
    print(f"wrote {out} (OpenCV) and {ros_out} (ROS camera_info); use with --camera {out}")
    return 0


def run_rig(args: argparse.Namespace) -> int:
    from ..calibration import calibrate_rig, parse_board
    from ..rig import save_rig
    from ..sources import open_source

    check_output_file(args.out, "--out")
    _positive(args.pairs, "--pairs")
    _positive(args.every, "--every")
    board = parse_board(args.board) if args.board else None
    if len(args.sources) == 2:
        source = open_source(args.sources, pair=True)
    elif len(args.sources) == 1:
        source = open_source(args.sources[0])
        if not source.is_pair:
            source.close()
            raise ImarkerError("calibrate rig needs FIRST and SECOND sources, or one pair source (pair:A+B, sim:setup=dual)")
    else:
        raise ImarkerError(f"calibrate rig takes FIRST and SECOND, got {len(args.sources)} sources")
    pairs = []
    with source:
        for n, frame in enumerate(source):
            if n % args.every:
                continue
            pairs.append((frame.image, frame.second))
            if len(pairs) >= args.pairs:
                break
    result = calibrate_rig(pairs, board=board, mirrored=args.mirrored)
    save_rig(result.rig, args.out)
    if args.json:
        print(json.dumps({**result.to_dict(), "file": str(args.out)}))
        return 0
    r = result.rig
    print(f"method {result.method}, {result.pairs_used} of {len(pairs)} pair(s) used")
    print(f"mirrored: {'yes' if r.mirrored else 'no'}; gain ratio {r.gain_ratio:.3f}; residual {r.residual_px:.3f} px")
    print("homography (second px -> first px):")
    for row in r.homography:
        print("  " + "  ".join(f"{v: .6g}" for v in row))
    print(f"valid for {r.first_size[0]}x{r.first_size[1]} / {r.second_size[0]}x{r.second_size[1]}; "
          f"wrote {args.out}; use with --rig {args.out}")
    return 0


def run_bundle(args: argparse.Namespace) -> int:
    from ..bundle import calibrate_map, check_bundle_name, save_maps
    from ..pipeline import Pipeline
    from .common import config_from_args, open_sources

    cfg = config_from_args(args)
    _positive(args.max_frames, "--max-frames")
    check_output_file(args.out, "--out")  # before the frames are processed, not after
    check_bundle_name(args.name)
    ids = None
    if args.ids:
        try:
            ids = [int(v) for v in args.ids.split(",") if v.strip()]
        except ValueError:
            raise ImarkerError(f"--ids must be comma-separated integers, got {args.ids!r}") from None
    frames = []
    with open_sources(args.sources, cfg.mode) as source:
        pipe = Pipeline(cfg)
        for n, frame in enumerate(source):
            if n >= args.max_frames:
                break
            pipe.adopt_intrinsics(source)
            frames.append(pipe.process(frame).detections)
        intrinsics = pipe.intrinsics
    if intrinsics is None:
        raise ImarkerError("calibrate bundle needs the camera intrinsics: pass --camera FILE")
    sizes = {-1: cfg.marker.size, **cfg.marker.sizes}
    cal = calibrate_map(frames, intrinsics, sizes, name=args.name, frame=args.frame, reference_id=args.reference, ids=ids)
    save_maps(args.out, [cal.map])
    if args.json:
        print(json.dumps(cal.to_dict()))
    else:
        print(f"wrote {args.out}: bundle {cal.map.name} with members {cal.map.ids}, {cal.frames_used} frames, "
              f"residual {cal.residual_px:.3f} px RMS")
    return 0
