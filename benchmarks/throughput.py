"""Throughput per mode at 1024x768, single thread, reveal through pose, input already in memory.

Times are per-frame CPU time of this (single-threaded) process, ``time.process_time``: on an idle
machine it equals wall time, and on a shared one it is not inflated by other processes (wall
medians are in the JSON output as well).

Ours (:class:`imarker.pipeline.Pipeline`) and the naive baseline (``naive.py``) run on the same
frames in the same process; the report gives median ms/frame, frames/s, the detection rate and
our speed-up. ``--profile MODE`` prints a cProfile summary of our pipeline on that mode.

    python benchmarks/throughput.py [--frames 240] [--modes masking,temporal] [--json out.json]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from frames import MODES, cycle, render_mode, render_moving  # noqa: E402

from imarker.types import Frame  # noqa: E402
from naive import NaiveDetector  # noqa: E402
from overrides import parse_sets  # noqa: E402

from imarker.sim.scene import BACKGROUNDS  # noqa: E402

#: the issue's targets, median ms/frame on this 2-core machine
TARGETS_MS = {"masking": 2.5, "thresholding": 2.5, "temporal": 3.0, "spatial": 4.0}
WARMUP = 10


def _time(process, frames, count: int, ids: set[int]) -> tuple[list[float], list[float], float]:
    """Per-frame CPU ms (this single-threaded process's own time, robust to other load on a
    shared machine), wall ms, and the fraction of frames where a true id was found."""
    cpu, wall, hits, scored = [], [], 0, 0
    for n, f in enumerate(cycle(frames, count + WARMUP)):
        c0, t0 = time.process_time(), time.perf_counter()
        found = process(f)
        c1, t1 = time.process_time(), time.perf_counter()
        if n >= WARMUP:
            cpu.append((c1 - c0) * 1000.0)
            wall.append((t1 - t0) * 1000.0)
            scored += 1
            hits += any(i in ids for i in found)
    return cpu, wall, hits / max(1, scored)


def measure(mode: str, count: int, render_n: int) -> dict:
    data = render_mode(mode, render_n)
    pipe = data.pipeline()
    ours, ours_wall, our_rate = _time(lambda f: [d.id for d in pipe.process(f).detections], data.frames, count, data.truth_ids)
    naive = NaiveDetector(mode, data.intrinsics)
    base, base_wall, base_rate = _time(lambda f: [i for i, _ in naive.process(f)], data.frames, count, data.truth_ids)
    m, b = float(np.median(ours)), float(np.median(base))
    return {
        "mode": mode, "frames": count, "ours_median_ms": m, "ours_p95_ms": float(np.percentile(ours, 95)),
        "ours_wall_median_ms": float(np.median(ours_wall)), "naive_wall_median_ms": float(np.median(base_wall)),
        "ours_fps": 1000.0 / m, "ours_detection_rate": our_rate, "naive_median_ms": b, "naive_fps": 1000.0 / b,
        "naive_detection_rate": base_rate, "speedup": b / m, "target_ms": TARGETS_MS.get(mode),
        "meets_target": (m <= TARGETS_MS[mode]) if mode in TARGETS_MS else None,
    }


def profile(mode: str, count: int, render_n: int, top: int = 18) -> str:
    data = render_mode(mode, render_n)
    pipe = data.pipeline()
    for f in cycle(data.frames, WARMUP):
        pipe.process(f)
    prof = cProfile.Profile()
    prof.enable()
    for f in cycle(data.frames, count):
        pipe.process(f)
    prof.disable()
    s = io.StringIO()
    pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(top)
    return s.getvalue()


#: the steps of a tracked frame timed by --breakdown: (owner, attribute, label)
_STEPS = (
    ("search", "_stream_reveal", "stateful reveal (temporal, spatial)"),
    ("search", "reidentify", "re-identification of the tracked markers"),
    ("search", "_track_grey", "- their grey windows"),
    ("module", "reidentify_quads", "- their edge fit and cell read (one compiled pass)"),
    ("pipeline", "poses", "pose (every marker)"),
    ("tracker", "plan", "tracker plan"),
    ("tracker", "update", "tracker update"),
    ("search", "full_search", "full searches"),
)


def breakdown(mode: str, frames: int = 90, speed: float = 3.0) -> str:
    """Where a tracked moving-camera frame's time goes: per step, the mean ms over all frames and
    the median over the windowed frames (no full search; the compare's medians are such frames),
    wall time of timers around the pipeline's own steps (the border strips and window detections
    are the ``TrackedSearch.search`` calls, split by kind)."""
    import imarker.pipeline as P
    import imarker.stream.search as S
    from imarker.stream import RoiTracker, TrackedSearch

    data = render_moving(mode, frames, (speed, speed / 3.0))
    pipe = data.pipeline(**{"stream.tracking": "on"})
    spent: dict[str, float] = {}
    saved = []

    def timed(owner, name, label):
        f = getattr(owner, name)

        def run(*a, **k):
            t0 = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                key = label if name != "search" else ("border strips" if k.get("scout") else "detection in windows")
                spent[key] = spent.get(key, 0.0) + time.perf_counter() - t0

        saved.append((owner, name, f))
        setattr(owner, name, run)

    owners = {"pipeline": P.Pipeline, "search": TrackedSearch, "module": S, "tracker": RoiTracker}
    for owner, name, label in _STEPS:
        timed(owners[owner], name, label)
    timed(TrackedSearch, "search", "")
    rows: list[dict[str, float]] = []
    windowed: list[dict[str, float]] = []
    try:
        for rep in range(2):  # the first pass warms up; the second is timed
            rows.clear()
            windowed.clear()
            pipe.reset()
            for k, f in enumerate(data.frames):
                spent.clear()
                c0 = time.perf_counter()
                r = pipe.process(Frame(f.image, index=rep * frames + k, timestamp=f.timestamp, second=f.second,
                                       polarization=f.polarization))
                spent["total"] = time.perf_counter() - c0
                rows.append(dict(spent))
                if r.info.get("stream", {}).get("search") == "windows":
                    windowed.append(dict(spent))
    finally:
        for owner, name, f in saved:
            setattr(owner, name, f)
    order = ["total"] + [label for _, _, label in _STEPS] + ["border strips", "detection in windows"]

    def mean(key: str) -> float:
        return sum(r.get(key, 0.0) for r in rows) / len(rows) * 1000

    def median(key: str) -> float:
        return float(np.median([r.get(key, 0.0) for r in windowed])) * 1000 if windowed else 0.0

    lines = [f"{mode}: tracked, {frames}-frame pan at {speed:g} px/frame, {len(windowed)} windowed frames",
             "| step | mean ms per frame | median ms, windowed frames |", "|---|---|---|"]
    lines += [f"| {k} | {mean(k):.3f} | {median(k):.3f} |" for k in order if any(k in r for r in rows)]
    return "\n".join(lines)


def markdown(rows: list[dict]) -> str:
    head = ("| mode | ours median CPU ms | ours p95 ms | ours fps | target ms | met | naive median ms | naive fps | speed-up | "
            "detected (ours / naive) |\n|" + " --- |" * 10)
    lines = [head]
    for r in rows:
        met = "" if r["meets_target"] is None else ("yes" if r["meets_target"] else "no")
        tgt = "" if r["target_ms"] is None else f"{r['target_ms']:g}"
        lines.append(
            f"| {r['mode']} | {r['ours_median_ms']:.2f} | {r['ours_p95_ms']:.2f} | {r['ours_fps']:.0f} | {tgt} | {met} | "
            f"{r['naive_median_ms']:.2f} | {r['naive_fps']:.0f} | {r['speedup']:.1f}x | "
            f"{r['ours_detection_rate']:.2f} / {r['naive_detection_rate']:.2f} |"
        )
    return "\n".join(lines)


# --------------------------------------------------------------------------- side by side with OpenCV
def _grey(f) -> np.ndarray:
    return f.image if f.image.ndim == 2 else cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY)


def _opencv(dictionary: str, aruco3: bool):
    from imarker.dictionaries import get_dictionary

    p = cv2.aruco.DetectorParameters()
    p.useAruco3Detection = aruco3
    det = cv2.aruco.ArucoDetector(get_dictionary(dictionary), p)

    def run(grey: np.ndarray) -> list[tuple[int, np.ndarray]]:
        corners, ids, _ = det.detectMarkers(grey)
        return [] if ids is None else [(int(i), c.reshape(4, 2)) for i, c in zip(ids.ravel(), corners)]

    return run


def _one_pass(f) -> None:
    f.image.max()
    if f.second is not None:
        f.second.max()


#: the physical floor of a frame: one read of its bytes, and OpenCV's grey conversion of it
_FLOORS = {"floor_pass": _one_pass, "floor_grey": lambda f: _grey(f).copy() if f.image.ndim == 2 else _grey(f)}


def side_by_side(mode: str, data, repeat: int = 1, overrides: dict | None = None) -> dict:
    """Every contender on every frame in turn (interleaved: machine load hits all alike).

    Contenders: our pipeline with a full search per frame (``full``), with the streaming shortcuts
    (``tracked``, ``stream.tracking``), OpenCV's ``ArucoDetector`` with default parameters and with
    ``useAruco3Detection`` on the frame's grey image (the grey conversion is not timed), and the
    naive baseline. Per contender: median and mean CPU ms/frame, the detection rate (true markers
    wholly inside the frame found with their id, on frames ours did not skip), the mean corner
    error of those (px) and false positives (ids not in the frame).
    """
    overrides = overrides or {}
    pipes = {"full": data.pipeline(**overrides), "tracked": data.pipeline(**{**overrides, "stream.tracking": True})}
    cv_def, cv_a3 = _opencv("DICT_ARUCO_ORIGINAL", False), _opencv("DICT_ARUCO_ORIGINAL", True)
    naive = NaiveDetector(mode, data.intrinsics)
    greys = [_grey(f) for f in data.frames]
    names = ["full", "tracked", "opencv", "opencv_aruco3", "naive"]
    t = {k: [] for k in names + list(_FLOORS)}
    stats = {k: {"hit": 0, "total": 0, "err": [], "fp": 0} for k in names}
    searches = {"full": 0, "windows": 0}
    for rep in range(repeat):
        for p in pipes.values():
            p.reset()
        naive.previous = None
        for n, (f, g) in enumerate(zip(data.frames, greys)):
            truth = data.truth[n] if data.truth else {}
            skipped = False
            for k, floor in _FLOORS.items():
                c0 = time.process_time()
                floor(f)
                t[k].append((time.process_time() - c0) * 1000.0)
            for k in names:
                c0 = time.process_time()
                if k in pipes:
                    r = pipes[k].process(Frame(f.image, index=rep * len(data.frames) + n, timestamp=f.timestamp,
                                               second=f.second, polarization=f.polarization))
                    got = [(d.id, d.corners) for d in r.detections]
                    if k == "full":
                        skipped = bool(r.skipped)
                    if k == "tracked" and "stream" in r.info:
                        searches[r.info["stream"]["search"]] += 1
                elif k == "naive":
                    got = [(i, None) for i, _ in naive.process(f)]
                else:
                    got = (cv_def if k == "opencv" else cv_a3)(g)
                t[k].append((time.process_time() - c0) * 1000.0)
                if skipped:
                    continue
                st = stats[k]
                ids = {i: c for i, c in got}
                for i, c in truth.items():
                    st["total"] += 1
                    if i in ids:
                        st["hit"] += 1
                        if ids[i] is not None:
                            st["err"].append(float(np.linalg.norm(np.asarray(ids[i]) - c, axis=1).mean()))
                st["fp"] += sum(1 for i in ids if i not in truth and i not in data.truth_ids)
    row: dict = {"mode": mode, "frames": len(data.frames) * repeat, "tracked_full_searches": searches["full"]}
    for k in names:
        st = stats[k]
        row[k] = {
            "median_ms": float(np.median(t[k])), "mean_ms": float(np.mean(t[k])),
            "detection_rate": st["hit"] / max(1, st["total"]),
            "corner_error_px": float(np.mean(st["err"])) if st["err"] else None, "false_positives": st["fp"],
        }
    for k in _FLOORS:
        row[k] = {"median_ms": float(np.median(t[k]))}
    row["full_over_opencv"] = row["full"]["median_ms"] / row["opencv"]["median_ms"]
    row["full_over_pass"] = row["full"]["median_ms"] / row["floor_pass"]["median_ms"]
    row["opencv_over_tracked"] = row["opencv"]["median_ms"] / row["tracked"]["median_ms"]
    row["full_over_tracked"] = row["full"]["median_ms"] / row["tracked"]["median_ms"]
    row["naive_over_full"] = row["naive"]["median_ms"] / row["full"]["median_ms"]
    return row


def comparison_markdown(rows: list[dict], title: str) -> str:
    cols = ["full", "tracked", "opencv", "opencv_aruco3", "naive"]
    head = (f"{title}\n\n| mode | " + " | ".join(f"{c} ms (rate, err px)" for c in cols)
            + " | floor: one pass / grey ms | full / OpenCV | full / one pass | OpenCV / tracked | full / tracked | naive / full |\n|"
            + " --- |" * (len(cols) + 7))
    lines = [head]
    for r in rows:
        cells = []
        for c in cols:
            v = r[c]
            err = "-" if v["corner_error_px"] is None else f"{v['corner_error_px']:.2f}"
            fp = f", {v['false_positives']} FP" if v["false_positives"] else ""
            cells.append(f"{v['median_ms']:.1f} ({v['detection_rate']:.2f}, {err}{fp})")
        floor = f"{r['floor_pass']['median_ms']:.2f} / {r['floor_grey']['median_ms']:.2f}"
        lines.append(f"| {r['mode']} | " + " | ".join(cells)
                     + f" | {floor} | {r['full_over_opencv']:.2f}x | {r['full_over_pass']:.0f}x"
                     + f" | {r['opencv_over_tracked']:.2f}x | {r['full_over_tracked']:.2f}x | {r['naive_over_full']:.2f}x |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=240, help="timed frames per mode (after 10 warm-up frames)")
    p.add_argument("--render", type=int, default=24, help="distinct rendered frames, cycled")
    p.add_argument("--modes", default=",".join(MODES), help="comma-separated modes")
    p.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    p.add_argument("--profile", metavar="MODE", help="print a cProfile summary of our pipeline on MODE instead")
    p.add_argument("--breakdown", metavar="MODE",
                   help="print where a tracked moving-camera frame's time goes on MODE (timers around each step) instead")
    p.add_argument("--compare", action="store_true",
                   help="side by side with OpenCV (default and useAruco3Detection) and the naive baseline, "
                        "on still frames and on moving-camera sequences, with detection rate and corner error")
    p.add_argument("--moving", type=int, default=120, metavar="N", help="frames per moving-camera sequence (--compare)")
    p.add_argument("--speed", type=float, default=3.0, help="image motion of the moving sequences, px/frame (--compare)")
    p.add_argument("--background", default="clutter", choices=BACKGROUNDS, help="the still frames' simulated background (--compare)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="configuration override of our pipelines (repeatable; --compare), e.g. recognition.mask_candidates=opencv")
    args = p.parse_args(argv)
    overrides = parse_sets(p, args.set)
    cv2.setNumThreads(1)
    if args.profile:
        print(profile(args.profile, args.frames, args.render))
        return 0
    if args.breakdown:
        print(breakdown(args.breakdown, args.moving, args.speed))
        return 0
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    if args.compare:
        still = [side_by_side(m, render_mode(m, args.render, background=args.background), repeat=max(1, args.frames // args.render),
                              overrides=overrides) for m in modes]
        print(comparison_markdown(still, f"Still frames (static camera, {args.render} frames cycled, {args.background} background; "
                                         "tracking on a still scene)"))
        moving = [side_by_side(m, render_moving(m, args.moving, (args.speed, args.speed / 3.0)), overrides=overrides) for m in modes]
        print()
        print(comparison_markdown(moving, f"Moving camera ({args.moving} frames, {args.speed:g} px/frame, markers entering and leaving)"))
        if args.json:
            Path(args.json).write_text(json.dumps({"still": still, "moving": moving}, indent=2) + "\n")
        return 0
    rows = [measure(m, args.frames, args.render) for m in modes]
    print(markdown(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
