"""Memory: peak RSS while streaming 2,000 frames through the pipeline stays flat.

Frames are generated lazily (cycling a few rendered frames; each Frame is a fresh object), so
any growth is the pipeline's. RSS and peak RSS (VmHWM) are sampled from /proc every 100 frames;
the report gives the samples and the growth after warm-up.

    python benchmarks/memory.py [--frames 2000] [--mode temporal] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parent))
from frames import MODES, cycle, render_mode  # noqa: E402


def rss_mb() -> tuple[float, float]:
    """(current RSS, peak RSS) of this process, MB, from /proc/self/status."""
    vals = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        key, _, rest = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            vals[key] = int(rest.split()[0]) / 1024.0
    return vals["VmRSS"], vals["VmHWM"]


def stream(mode: str, count: int, every: int = 100) -> dict:
    data = render_mode(mode, 8)
    pipe = data.pipeline()
    samples = []
    for n, f in enumerate(cycle(data.frames, count), start=1):
        pipe.process(f)
        if n % every == 0:
            rss, peak = rss_mb()
            samples.append({"frame": n, "rss_mb": round(rss, 1), "peak_mb": round(peak, 1)})
    warm = samples[min(2, len(samples) - 1)]  # after 300 frames
    return {"mode": mode, "frames": count, "samples": samples, "peak_after_warmup_mb": warm["peak_mb"],
            "peak_final_mb": samples[-1]["peak_mb"], "growth_mb": round(samples[-1]["peak_mb"] - warm["peak_mb"], 1)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=2000)
    p.add_argument("--modes", default=",".join(MODES))
    p.add_argument("--json", metavar="FILE")
    p.add_argument("--max-growth-mb", type=float, default=5.0, help="exit status 1 if peak RSS grows more after warm-up")
    args = p.parse_args(argv)
    cv2.setNumThreads(1)
    rows = [stream(m.strip(), args.frames) for m in args.modes.split(",") if m.strip()]
    print("| mode | frames | peak RSS after 300 frames (MB) | peak RSS at end (MB) | growth (MB) |\n| --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['mode']} | {r['frames']} | {r['peak_after_warmup_mb']:.1f} | {r['peak_final_mb']:.1f} | {r['growth_mb']:+.1f} |")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0 if all(r["growth_mb"] <= args.max_growth_mb for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
