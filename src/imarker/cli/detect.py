"""``imarker detect``: run the pipeline on a source and print or save the results."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from tqdm import tqdm

from ..config import resolve_tracking
from ..dictionaries import dictionary_label
from ..drawing import DEBUG_VIEWS, debug_views
from ..fileio import ResultFile, check_output_dir, check_output_file, write_image
from ..pipeline import Pipeline
from ..results_io import CSV_HEADER, FORMATS, CsvWriter, TumWriter
from ..types import FrameResult, ImarkerError
from ..api import default_size_warning
from ..warmup import prepare
from .common import add_pipeline_options, config_from_args, default_sim_uri, nothing_found_hint, open_sources, size_given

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
    p.add_argument("--json", action="store_true", help="print JSON Lines, one object per processed frame (= --format json)")
    p.add_argument("--format", choices=FORMATS, help="text (default), json (JSON Lines), tum (one trajectory file per marker id "
                   "and per bundle into --out DIR, for evo), csv (one row per marker/bundle per frame; --out FILE or stdout)")
    p.add_argument("--out", metavar="PATH", help="--format tum: folder to write; json/csv: file instead of stdout")
    p.add_argument("--map", metavar="FILE", help="marker map (bundle layout YAML, or apriltag_ros tag_bundles): one pose per bundle")
    p.add_argument("--track", action="store_true", help="track poses over time (flip rejection, constant-velocity filter)")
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

    def __init__(self, tracking: str = "") -> None:
        self.tracking = tracking  #: the note saying which stream tracking is in effect
        self.frames = 0
        self.skipped = 0
        self.with_markers = 0
        self.markers = 0
        self.ids: set[int] = set()
        self.ms = dict.fromkeys(_STAGES, 0.0)
        self.compile_s = 0.0  #: the kernels' first-run compile, timed apart (kernels.prepare)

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
        tracking = f"; {self.tracking}" if self.tracking else ""
        compiled = f"; kernels compiled or loaded in {self.compile_s:.0f} s, apart (not in the ms/frame)" if self.compile_s >= 1.0 else ""
        return (f"summary: {self.frames} frames{skipped}, {self.markers} markers in {self.with_markers} frames{ids}; "
                f"ms/frame: {stages}, pipeline {pipeline:.1f}{compiled}{tracking}")


def _frame_name(result) -> str:
    """``frame 3 (IMG_0003.jpg)``: the index and, for files, the file name."""
    src = str(result.source or "")
    name = Path(src).name if src and ":" not in src.split("/")[0] else ""
    return f"frame {result.index} ({name})" if name else f"frame {result.index}"


def _summary(result, intrinsics_known: bool, labelled: bool = False) -> str:
    t = result.timings
    times = f"pipeline {t.total - t.acquisition:.1f} ms, acquisition {t.acquisition:.1f} ms"
    frame = _frame_name(result)
    if result.skipped:
        return f"{frame}: skipped ({result.skipped})"
    if not result.detections:
        return f"{frame}: no markers ({times})"
    parts = []
    for d in result.detections:
        s = f"{dictionary_label(d.dictionary)} id {d.id}" if labelled else f"id {d.id}"
        if d.pose is not None:
            s += f" at {d.pose.distance:.3f} m (reproj {d.pose.reprojection_error_px:.2f} px)"
        elif not intrinsics_known:
            s += f" at ({d.center[0]:.0f}, {d.center[1]:.0f}) px"
        parts.append(s)
    for b in result.bundles:
        parts.append(f"bundle {b.name} at {b.pose.distance:.3f} m from {len(b.members)} member(s)"
                     + (f", rejected {list(b.rejected)}" if b.rejected else ""))
    return f"{frame}: {len(result.detections)} marker(s): " + ", ".join(parts) + f" ({times})"


def _check_outputs(args: argparse.Namespace, fmt: str) -> Path | None:
    """Output paths are checked before any frame is read, not after the work is done."""
    if args.write_bag:
        check_output_file(args.write_bag, "--write-bag", overwrite=False)
    if args.out and fmt in ("json", "csv"):
        check_output_file(args.out, "--out")
    elif args.out and fmt == "tum":
        check_output_dir(args.out, "--out")
    return check_output_dir(args.save_dir, "--save-dir") if args.save_dir else None


class _Outputs:
    """Where a run's results go: stdout, or a result file / TUM folder that takes its final
    name only when the run ends cleanly (an interrupted or failed run keeps ``*.partial``)."""

    def __init__(self, args: argparse.Namespace, fmt: str, labelled: bool = False) -> None:
        self.fmt = fmt
        #: markers named by dictionary and id (a run over several dictionaries)
        self.labelled = labelled
        header = CSV_HEADER if fmt == "csv" else ""  # a file holding only it is not kept as .partial
        self.file = ResultFile(args.out, header) if args.out and fmt in ("json", "csv") else None
        self.stream = self.file if self.file is not None else sys.stdout
        self.tum = TumWriter(args.out, labelled) if fmt == "tum" else None
        self.table = CsvWriter(self.stream, header=self.file is None, labelled=labelled) if fmt == "csv" else None

    def finish(self, clean: bool) -> None:
        partial: list[Path] = []
        if self.tum is not None:
            if clean:
                self.tum.close()
                print(f"wrote {len(self.tum.paths)} TUM file(s) to {self.tum.directory}", file=sys.stderr)
            else:
                partial += self.tum.abort()
        if self.file is not None:
            if clean:
                self.file.commit()
            else:
                kept = self.file.abort()
                partial += [kept] if kept is not None else []
        if partial:
            shown = ", ".join(str(p) for p in partial[:3]) + (", ..." if len(partial) > 3 else "")
            print(f"warning: the run did not finish: the previous results are untouched and the whole lines written "
                  f"so far are in {shown}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    cfg, fmt = _output_options(args, cfg)
    if args.max_frames is not None and args.max_frames < 1:
        raise ImarkerError(f"--max-frames must be >= 1, got {args.max_frames}")
    if not args.sources:
        print(f"note: no SOURCE given; using the built-in simulated scene {default_sim_uri(cfg.mode)}", file=sys.stderr)
    options = _source_options(args, cfg)
    save_dir = _check_outputs(args, fmt)
    with open_sources(args.sources, cfg.mode, **options) as source:
        cfg, tracking = resolve_tracking(cfg, source.sequence, source.kind)
        log.info("%s", tracking)
        pipe = Pipeline(cfg, keep_images=save_dir is not None)
        if pipe.intrinsics is not None and not size_given(args):
            log.warning(default_size_warning(cfg.marker.size))
        writer = None
        if args.write_bag:
            from ..bagio import BagResultWriter

            writer = BagResultWriter(args.write_bag)
        total = source.length
        if args.max_frames is not None and total is not None:
            total = min(total, args.max_frames)
        summary = RunSummary(tracking)
        # before the first frame (its times stay per-frame times); a first run says why it waits
        summary.compile_s = prepare(announce=lambda notice: print(f"note: {notice}", file=sys.stderr, flush=True))
        progress = _progress(total)
        outputs = _Outputs(args, fmt, len(cfg.marker.dictionaries) > 1)
        clean = False
        try:
            for frame in source:
                if args.max_frames is not None and summary.frames >= args.max_frames:
                    break
                pipe.adopt_intrinsics(source)
                result = source.process_or_lose(pipe.process, frame)
                if result is None:
                    continue
                summary.add(result)
                _emit(result, outputs, per_frame_lines=progress.disable, posed=pipe.intrinsics is not None)
                progress.update(1)
                if save_dir is not None:
                    _save(save_dir, frame, result, pipe)
                if writer is not None:
                    writer.write(frame, result, cfg)
            clean = summary.frames > 0 or not source.lost  # a run that lost every frame keeps the old results
        finally:
            progress.close()
            outputs.finish(clean)
            if writer is not None:
                writer.close()
    if summary.frames == 0 and not source.lost:
        print("note: the source produced no frames", file=sys.stderr)
    elif summary.frames > 1:
        print(summary.line(), file=sys.stderr)
    elif summary.compile_s >= 1.0:
        print(f"note: kernels compiled or loaded in {summary.compile_s:.0f} s (a first run compiles them, later runs load "
              "the cache); not in the frame's times", file=sys.stderr)
    hint = nothing_found_hint(args, cfg, summary.frames, summary.markers)
    if hint:
        print(hint, file=sys.stderr)
    if source.lost:
        raise ImarkerError(f"{len(source.lost)} input(s) could not be read completely (warnings above); "
                           f"the {summary.frames} good frames were processed")
    return 0


def _source_options(args: argparse.Namespace, cfg) -> dict:
    """The options ``open_sources`` takes from the command line (bag topic, pair resizing)."""
    options: dict = {"topic": args.topic} if args.topic else {}
    if cfg.reveal.spatial.resize_second:
        options["resize_second"] = True
    return options


def _emit(result, outputs: _Outputs, per_frame_lines: bool, posed: bool) -> None:
    """One frame's output: a JSON line, TUM rows, a table row, or (without a progress bar) a text line."""
    if outputs.fmt == "json":
        outputs.stream.write(json.dumps(result.to_dict()) + "\n")
        if outputs.file is None:
            sys.stdout.flush()
    elif outputs.tum is not None:
        outputs.tum.write(result)
    elif outputs.table is not None:
        outputs.table.write(result)
    elif per_frame_lines:
        print(_summary(result, posed, outputs.labelled))


def _output_options(args: argparse.Namespace, cfg):
    """The configuration with --map/--track applied, and the output format."""
    from ..config import with_overrides

    fmt = args.format or ("json" if args.json else "text")
    if args.json and args.format not in (None, "json"):
        raise ImarkerError(f"--json and --format {args.format} contradict each other; use one")
    if fmt == "tum" and not args.out:
        raise ImarkerError("--format tum writes one file per marker and bundle: give --out DIR")
    if args.out and fmt == "text":
        raise ImarkerError("--out needs --format json, tum or csv")
    overrides: dict = {}
    if args.map:
        if not Path(args.map).is_file():
            raise ImarkerError(f"--map {args.map}: file not found")
        overrides["map.file"] = args.map
    if args.track:
        overrides["tracking.enabled"] = True
    return (with_overrides(cfg, overrides) if overrides else cfg), fmt


def _save(save_dir: Path, frame, result, pipe: Pipeline) -> None:
    stem = f"{result.index:06d}"
    marker = pipe.config.marker
    views = debug_views(frame, result, DEBUG_VIEWS, pipe.intrinsics, sizes=marker.sizes, default_size=marker.size)
    if frame.second is not None:
        views["raw2"] = frame.second
    for name, image in views.items():
        write_image(save_dir / f"{stem}_{name}.png", image)
