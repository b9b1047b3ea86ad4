"""``imarker batch`` throughput on the machine's cores: frames/s with 1 and 2 workers, with and
without the reader thread (``stream.prefetch``), on folders of PNG frames.

Simulated 1024x768 frames of one mode are written to ``--recordings`` temporary folders (PNG, so
reading costs a real decode); the same batch then runs in each configuration and the wall time
gives frames/s. Same run, same files: only the ratios mean anything on a shared machine.

    python benchmarks/batch_workers.py [--mode printed] [--frames 40] [--recordings 4] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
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
        for workers in (1, 2):
            for prefetch in (0, 2):
                cfg = with_overrides(base, {"stream.prefetch": prefetch})
                t0 = time.perf_counter()
                summaries = run_batch(inputs, cfg, Path(tmp) / f"out-{workers}-{prefetch}", workers=workers)
                wall = time.perf_counter() - t0
                rows.append({
                    "workers": workers, "prefetch": prefetch, "frames": total, "wall_s": wall,
                    "frames_per_s": total / wall, "detections": sum(s.detections for s in summaries),
                })
    one = next(r["frames_per_s"] for r in rows if r["workers"] == 1 and r["prefetch"] == 0)
    print("| workers | prefetch | frames/s | vs 1 worker, no prefetch | detections |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['workers']} | {r['prefetch']} | {r['frames_per_s']:.1f} | {r['frames_per_s'] / one:.2f}x | {r['detections']} |")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
