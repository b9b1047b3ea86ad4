"""``imarker detect``: run the pipeline on a source and print or save the results."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from tqdm import tqdm

from ..drawing import DEBUG_VIEWS, debug_views
from ..fileio import check_output_dir, check_output_file, write_image
from ..pipeline import Pipeline
from ..types import FrameResult, ImarkerError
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


#: stages of the summary line, in pipeline order (StageTimings fields)
_STAGES = ("acquisition", "preprocessing", "processing", "postprocessing", "recognition")


def _progress(total: int | None) -> tqdm:
    """A tqdm bar on stderr (count, rate, elapsed and, with a known total, ETA) when stderr is a
    terminal, whatever stdout is (``--json > out.jsonl`` still shows it); a one- to five-frame
    run gets none."""
    on = sys.stderr.isatty() and (total is None or total > 5)
    return tqdm(total=total, file=sys.stderr, unit="frame", disable=not on, dynamic_ncols=True, leave=True)


class RunSummary:
    """Totals over a run for the one-line summary: frames, skipped, markers, ms/frame per stage."""

    def __init__(self) -> None:
        self.frames = 0
        self.skipped = 0
        self.with_markers = 0
        self.markers = 0
        self.ids: set[int] = set()
        self.ms = dict.fromkeys(_STAGES, 0.0)

    def add(self, result: FrameResult) -> None:
        self.frames += 1
        self.skipped += bool(result.skipped)
        self.with_markers += bool(result.detections)
        self.markers += len(result.detections)
        self.ids.update(d.id for d in result.detections)
        for stage in _STAGES:
            self.ms[stage] += getattr(result.timings, stage)

    def line(self) -> str:
        """``summary: 200 frames (3 skipped), 412 markers in 187 frames (ids 10, 11); ms/frame: ...``."""
        n = max(self.frames, 1)
        skipped = f" ({self.skipped} skipped)" if self.skipped else ""
        ids = f" (ids {', '.join(str(i) for i in sorted(self.ids))})" if self.ids else ""
        stages = ", ".join(f"{s} {self.ms[s] / n:.1f}" for s in _STAGES)
        pipeline = sum(self.ms[s] for s in _STAGES[1:]) / n
        return (f"summary: {self.frames} frames{skipped}, {self.markers} markers in {self.with_markers} frames{ids}; "
                f"ms/frame: {stages}, pipeline {pipeline:.1f}")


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
    # output paths are checked before any frame is read, not after the work is done
    save_dir = check_output_dir(args.save_dir, "--save-dir") if args.save_dir else None
    if args.write_bag:
        check_output_file(args.write_bag, "--write-bag", overwrite=False)
    with open_sources(args.sources, cfg.mode, **options) as source:
        pipe = Pipeline(cfg, keep_images=save_dir is not None)
        writer = None
        if args.write_bag:
            from ..bagio import BagResultWriter

            writer = BagResultWriter(args.write_bag)
        total = source.length
        if args.max_frames is not None and total is not None:
            total = min(total, args.max_frames)
        progress = _progress(total)
        summary = RunSummary()
        try:
            for frame in source:
                if args.max_frames is not None and summary.frames >= args.max_frames:
                    break
                pipe.adopt_intrinsics(source)
                result = pipe.process(frame)
                summary.add(result)
                if args.json:
                    sys.stdout.write(json.dumps(result.to_dict()) + "\n")
                    sys.stdout.flush()
                elif progress.disable:
                    print(_summary(result, pipe.intrinsics is not None))
                progress.update(1)
                if save_dir is not None:
                    _save(save_dir, frame, result, pipe)
                if writer is not None:
                    writer.write(frame, result, cfg)
        finally:
            progress.close()
            if writer is not None:
                writer.close()
    if summary.frames == 0 and not source.lost:
        print("note: the source produced no frames", file=sys.stderr)
    elif summary.frames > 1:
        print(summary.line(), file=sys.stderr)
    if source.lost:
        raise ImarkerError(f"{len(source.lost)} input(s) could not be read completely (warnings above); "
                           f"the {summary.frames} good frames were processed")
    return 0


def _save(save_dir: Path, frame, result, pipe: Pipeline) -> None:
    stem = f"{result.index:06d}"
    marker = pipe.config.marker
    views = debug_views(frame, result, DEBUG_VIEWS, pipe.intrinsics, sizes=marker.sizes, default_size=marker.size)
    if frame.second is not None:
        views["raw2"] = frame.second
    for name, image in views.items():
        write_image(save_dir / f"{stem}_{name}.png", image)
