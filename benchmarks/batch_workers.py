"""``imarker batch`` throughput on the machine's cores: frames/s with 1 and 2 workers, with and
without the reader thread (``stream.prefetch``), on folders of PNG frames.

Simulated 1024x768 frames of one mode are written to ``--recordings`` temporary folders (PNG, so
reading costs a real decode); the same batch then runs in each configuration and the wall time
gives frames/s. Same run, same files: only the ratios mean anything on a shared machine. The
configurations run interleaved ``--repeat`` times (load drifts hit all alike) and the median wall
time counts; the 1-minute load average before each run is printed beside the numbers (a second
worker can only help when a core is free).

    python benchmarks/batch_workers.py [--mode printed] [--frames 40] [--recordings 4] [--repeat 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parent))
from frames import render_mode  # noqa: E402

from imarker.config import PipelineConfig, with_overrides  # noqa: E402
from imarker.evaluation.batch import run_batch  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mode", default="printed", help="mode of the frames (a single-view mode)")
    p.add_argument("--frames", type=int, default=40, help="frames per recording")
    p.add_argument("--recordings", type=int, default=4, help="recordings (folders) in the batch")
    p.add_argument("--tracking", action="store_true", help="also turn stream.tracking on")
    p.add_argument("--repeat", type=int, default=3, help="interleaved runs of every configuration (median counts)")
    p.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    args = p.parse_args(argv)
    data = render_mode(args.mode, min(args.frames, 24))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        inputs = []
        for r in range(args.recordings):
            folder = Path(tmp) / f"rec{r}"
            folder.mkdir()
            for k in range(args.frames):
                cv2.imwrite(str(folder / f"{k:05d}.png"), data.frames[(k + r) % len(data.frames)].image)
            inputs.append(str(folder))
        total = args.frames * args.recordings
        base = PipelineConfig(mode=args.mode)
        if args.tracking:
            base = with_overrides(base, {"stream.tracking": True})
        configs = [(w, pf) for w in (1, 2) for pf in (0, 2)]
        walls: dict = {c: [] for c in configs}
        loads: dict = {c: [] for c in configs}
        dets: dict = {}
        for rep in range(max(1, args.repeat)):
            for workers, prefetch in configs:
                cfg = with_overrides(base, {"stream.prefetch": prefetch})
                loads[(workers, prefetch)].append(os.getloadavg()[0])
                t0 = time.perf_counter()
                summaries = run_batch(inputs, cfg, Path(tmp) / f"out-{workers}-{prefetch}-{rep}", workers=workers)
                walls[(workers, prefetch)].append(time.perf_counter() - t0)
                dets[(workers, prefetch)] = sum(s.detections for s in summaries)
        for workers, prefetch in configs:
            wall = statistics.median(walls[(workers, prefetch)])
            rows.append({
                "workers": workers, "prefetch": prefetch, "frames": total, "wall_s": wall, "frames_per_s": total / wall,
                "detections": dets[(workers, prefetch)], "load_avg_1min": loads[(workers, prefetch)],
            })
    one = next(r["frames_per_s"] for r in rows if r["workers"] == 1 and r["prefetch"] == 0)
    print(f"cores: {os.cpu_count()}")
    print("| workers | prefetch | frames/s | vs 1 worker, no prefetch | detections | load avg before runs |\n" + "|---" * 6 + "|")
    for r in rows:
        la = ", ".join(f"{v:.1f}" for v in r["load_avg_1min"])
        print(f"| {r['workers']} | {r['prefetch']} | {r['frames_per_s']:.1f} | {r['frames_per_s'] / one:.2f}x | {r['detections']} | {la} |")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
