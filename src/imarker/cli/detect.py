"""``imarker detect``: run the pipeline on a source and print or save the results."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import cv2

from ..drawing import DEBUG_VIEWS, debug_views
from ..pipeline import Pipeline
from ..types import ImarkerError
from .common import add_pipeline_options, config_from_args, default_sim_uri, open_sources

log = logging.getLogger("imarker")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "detect",
        help="detect iMarkers in images, videos, bags, cameras or the simulator",
        description=(
            "Detect iMarkers. SOURCE is an image, a folder, a video, a ROS bag, or a URI (sim:, uvc:0, "
            "realsense:, ids:SERIAL, pair:A,B). spatial mode: SOURCE is the first (transmitted) view and "
            "SOURCE2 the second (reflected) view. Without SOURCE a built-in simulated scene is used."
        ),
    )
    p.add_argument("sources", nargs="*", metavar="SOURCE", help="input(s); several image files form a sequence")
    add_pipeline_options(p)
    p.add_argument("--json", action="store_true", help="print JSON Lines, one object per processed frame")
    p.add_argument("--save-dir", metavar="DIR", help="write the raw (and raw2), revealed, detector_input and detections images per frame")
    p.add_argument("--max-frames", type=int, metavar="N", help="stop after N frames")
    p.add_argument("--topic", metavar="TOPIC", help="image topic to read from a ROS bag")
    p.add_argument("--write-bag", metavar="FILE", help="write the results as ROS 2 messages to an MCAP bag")
    p.set_defaults(func=run)


class _Progress:
    """A one-line progress bar on stderr, only when stderr is a terminal."""

    def __init__(self, total: int | None) -> None:
        self.total = total
        self.on = bool(total and total > 5 and sys.stderr.isatty())

    def update(self, n: int) -> None:
        if self.on:
            done = int(30 * n / self.total)
            sys.stderr.write(f"\r[{'#' * done}{' ' * (30 - done)}] {n}/{self.total}")
            sys.stderr.flush()

    def close(self) -> None:
        if self.on:
            sys.stderr.write("\n")


def _summary(result, intrinsics_known: bool) -> str:
    t = result.timings
    times = f"pipeline {t.total - t.acquisition:.1f} ms, acquisition {t.acquisition:.1f} ms"
    if result.skipped:
        return f"frame {result.index}: skipped ({result.skipped})"
    if not result.detections:
        return f"frame {result.index}: no markers ({times})"
    parts = []
    for d in result.detections:
        s = f"id {d.id}"
        if d.pose is not None:
            s += f" at {d.pose.distance:.3f} m (reproj {d.pose.reprojection_error_px:.2f} px)"
        elif not intrinsics_known:
            s += f" at ({d.center[0]:.0f}, {d.center[1]:.0f}) px"
        parts.append(s)
    return f"frame {result.index}: {len(result.detections)} marker(s): " + ", ".join(parts) + f" ({times})"


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    if args.max_frames is not None and args.max_frames < 1:
        raise ImarkerError(f"--max-frames must be >= 1, got {args.max_frames}")
    if not args.sources:
        print(f"note: no SOURCE given; using the built-in simulated scene {default_sim_uri(cfg.mode)}", file=sys.stderr)
    options: dict = {"topic": args.topic} if args.topic else {}
    if cfg.reveal.spatial.resize_second:
        options["resize_second"] = True
    save_dir = Path(args.save_dir) if args.save_dir else None
    if save_dir is not None:
        save_dir.mkdir(parents=True, exist_ok=True)
    with open_sources(args.sources, cfg.mode, **options) as source:
        pipe = Pipeline(cfg, keep_images=save_dir is not None)
        writer = None
        if args.write_bag:
            from ..bagio import BagResultWriter

            writer = BagResultWriter(args.write_bag)
        total = source.length
        if args.max_frames is not None and total is not None:
            total = min(total, args.max_frames)
        progress = _Progress(None if args.json else total)
        n = 0
        try:
            for frame in source:
                if args.max_frames is not None and n >= args.max_frames:
                    break
                pipe.adopt_intrinsics(source)
                result = pipe.process(frame)
                n += 1
                if args.json:
                    sys.stdout.write(json.dumps(result.to_dict()) + "\n")
                    sys.stdout.flush()
                elif not progress.on:
                    print(_summary(result, pipe.intrinsics is not None))
                progress.update(n)
                if save_dir is not None:
                    _save(save_dir, frame, result, pipe)
                if writer is not None:
                    writer.write(frame, result, cfg)
        finally:
            progress.close()
            if writer is not None:
                writer.close()
    if n == 0:
        print("note: the source produced no frames", file=sys.stderr)
    return 0


def _save(save_dir: Path, frame, result, pipe: Pipeline) -> None:
    stem = f"{result.index:06d}"
    marker = pipe.config.marker
    views = debug_views(frame, result, DEBUG_VIEWS, pipe.intrinsics, sizes=marker.sizes, default_size=marker.size)
    if frame.second is not None:
        views["raw2"] = frame.second
    for name, image in views.items():
        cv2.imwrite(str(save_dir / f"{stem}_{name}.png"), image)
