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
from frames import MODES, cycle, render_mode  # noqa: E402
from naive import NaiveDetector  # noqa: E402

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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=240, help="timed frames per mode (after 10 warm-up frames)")
    p.add_argument("--render", type=int, default=24, help="distinct rendered frames, cycled")
    p.add_argument("--modes", default=",".join(MODES), help="comma-separated modes")
    p.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    p.add_argument("--profile", metavar="MODE", help="print a cProfile summary of our pipeline on MODE instead")
    args = p.parse_args(argv)
    cv2.setNumThreads(1)
    if args.profile:
        print(profile(args.profile, args.frames, args.render))
        return 0
    rows = [measure(m.strip(), args.frames, args.render) for m in args.modes.split(",") if m.strip()]
    print(markdown(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
