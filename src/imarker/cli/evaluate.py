"""``imarker evaluate``: the paper's experiments on simulated scenes, and recorded data with ground truth."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .common import add_pipeline_options, config_from_args, open_sources

#: experiment name -> one-line help (the functions live in imarker.evaluation.experiments)
EXPERIMENTS = {
    "pose-vs-angle": "pose error vs viewing angle, printed vs iMarkers (static, dynamic, dual)",
    "range-vs-angle": "largest distance with >= 90 % detection vs viewing angle",
    "low-light": "detection and false-positive rates at 15/10/5/2 lux, printed RGB vs IR iMarker",
    "profile": "median and p95 of the five stage timings per sensor variant, from disk",
    "all": "every experiment, one report",
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="run the paper's evaluation on simulated scenes, or score recorded data against ground truth",
        description="Run an experiment of the paper's section 4 on simulated scenes (Markdown report, CSV, PNG), "
        "or evaluate recorded frames against motion-capture poses (TUM format).",
    )
    exp = p.add_subparsers(dest="experiment", metavar="EXPERIMENT")
    for name, text in EXPERIMENTS.items():
        e = exp.add_parser(name, help=text.replace("%", "%%"), description=text)
        e.add_argument("--out", default="report", metavar="DIR", help="output folder (default: report)")
        e.add_argument("--frames", type=int, metavar="N", help="frames (or noise seeds) per condition; default per experiment")
        e.add_argument("--seed", type=int, default=0, metavar="S", help="base random seed (default 0)")
        e.add_argument("--quick", action="store_true", help="small sizes (fewer angles, levels and frames) for CI")
        e.set_defaults(func=run_experiment, experiment_name=name)
    r = exp.add_parser(
        "recorded",
        help="score recorded frames against motion-capture ground truth (TUM format)",
        description="Run the pipeline on recorded frames and compare each detection of --marker-id with the "
        "ground-truth pose associated by time stamp. --truth holds the marker body's poses (t tx ty tz qx qy qz qw) "
        "in the camera frame, or in a world frame together with --camera-truth.",
    )
    r.add_argument("--frames", dest="frames_source", action="append", metavar="SOURCE",
                   help="recorded frames: folder, video, bag, ... (twice for the two views of spatial mode)")
    r.add_argument("--results", metavar="FILE", help="instead of --frames: JSON Lines that imarker detect --json wrote "
                   "(scored without re-running the pipeline; needs --camera)")
    r.add_argument("--truth", required=True, metavar="FILE", help="TUM file of the marker body's poses")
    r.add_argument("--camera-truth", metavar="FILE", help="TUM file of the camera body's poses (same world frame)")
    r.add_argument("--marker-to-body", metavar="TX,TY,TZ,QX,QY,QZ,QW", help="fixed marker -> marker-body transform")
    r.add_argument("--camera-to-body", metavar="TX,TY,TZ,QX,QY,QZ,QW", help="fixed camera -> camera-body transform")
    r.add_argument("--marker-id", type=int, required=True, metavar="ID", help="id of the tracked marker")
    r.add_argument("--max-dt", type=float, default=0.01, metavar="S", help="largest frame-to-truth time gap (default 0.01 s)")
    r.add_argument("--time-offset", type=float, default=0.0, metavar="S", help="added to frame time stamps")
    r.add_argument("--topic", metavar="TOPIC", help="image topic to read from a ROS bag")
    r.add_argument("--out", metavar="DIR", help="write report.md, frames.csv and summary.json here")
    add_pipeline_options(r)
    r.set_defaults(func=run_recorded)
    p.set_defaults(func=_no_experiment)


def _no_experiment(args: argparse.Namespace) -> int:
    from ..types import ImarkerError

    raise ImarkerError(f"evaluate needs an EXPERIMENT: one of {', '.join(EXPERIMENTS)}, recorded (see imarker evaluate --help)")


def run_experiment(args: argparse.Namespace) -> int:
    from ..evaluation.experiments import run_named
    from ..evaluation.report import write_report
    from ..fileio import check_output_dir
    from ..types import ImarkerError

    if not 0 <= args.seed < 2**32:
        raise ImarkerError(f"--seed must be in 0-{2**32 - 1}, got {args.seed}")
    if args.frames is not None and not 1 <= args.frames <= 100000:
        raise ImarkerError(f"--frames must be in 1-100000, got {args.frames}")
    check_output_dir(args.out, "--out")
    results = run_named(args.experiment_name, frames=args.frames, seed=args.seed, quick=args.quick)
    path = write_report(results, Path(args.out))
    print(f"wrote {path}")
    return 0


def run_recorded(args: argparse.Namespace) -> int:
    from ..evaluation.recorded import evaluate_recorded, parse_transform, read_tum
    from ..evaluation.report import write_recorded_report
    from ..pipeline import Pipeline
    from ..types import ImarkerError

    cfg = config_from_args(args)
    if args.out:  # before the frames are processed, not after
        from ..fileio import check_output_dir

        check_output_dir(args.out, "--out")
    truth = read_tum(args.truth)
    camera_truth = read_tum(args.camera_truth) if args.camera_truth else None
    t_mb = parse_transform(args.marker_to_body, "--marker-to-body")
    t_cb = parse_transform(args.camera_to_body, "--camera-to-body")
    options = {"topic": args.topic} if args.topic else {}
    if bool(args.results) == bool(args.frames_source):
        raise ImarkerError("evaluate recorded needs either --frames SOURCE or --results FILE (imarker detect --json output)")
    if args.results:
        from ..camera import load_intrinsics
        from ..results_io import read_results

        if not cfg.camera:
            raise ImarkerError("--results needs the camera intrinsics: pass --camera FILE")
        ev = evaluate_recorded(
            read_results(args.results), truth, intrinsics=load_intrinsics(cfg.camera), marker_id=args.marker_id,
            marker_size=cfg.marker.size_of(args.marker_id), marker_to_body=t_mb, camera_truth=camera_truth, camera_to_body=t_cb,
            max_dt=args.max_dt, time_offset=args.time_offset,
        )
        if args.out:
            write_recorded_report(ev, Path(args.out), title=f"Recorded evaluation: {args.results} vs {args.truth}")
        print(json.dumps(ev.summary, indent=2, default=float))
        return 0
    with open_sources(args.frames_source, cfg.mode, **options) as src:
        pipe = Pipeline(cfg)
        pipe.adopt_intrinsics(src)
        intrinsics = pipe.intrinsics
        if intrinsics is None:
            raise ImarkerError("recorded evaluation needs the camera intrinsics: pass --camera FILE")
        ev = evaluate_recorded(
            pipe.run(src), truth, intrinsics=intrinsics, marker_id=args.marker_id, marker_size=cfg.marker.size_of(args.marker_id),
            marker_to_body=t_mb, camera_truth=camera_truth, camera_to_body=t_cb, max_dt=args.max_dt, time_offset=args.time_offset,
        )
    if args.out:
        write_recorded_report(ev, Path(args.out), title=f"Recorded evaluation: {', '.join(args.frames_source)} vs {args.truth}")
    print(json.dumps(ev.summary, indent=2, default=float))
    return 0
