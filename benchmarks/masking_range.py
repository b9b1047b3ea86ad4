"""The masking range test against OpenCV's ``cvtColor`` + ``inRange`` at 1024x768, one thread.

Median thread CPU ms per call, all variants interleaved in one run (ratios are what counts on a
shared machine): OpenCV's conversion and range test, imarker's compiled pass
(:func:`imarker.reveal.masking.outside_range`, bit-identical mask, V as well), and the floor
(``np.max`` over the frame's bytes, one read). On the simulator's masking frames and on the real
captures (../shared/real/*.png, resized to 1024x768).

    python benchmarks/masking_range.py [--repeat 60]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from frames import render_mode  # noqa: E402

from imarker.config import COLOR_PRESETS  # noqa: E402
from imarker.reveal.masking import hsv_in_range, outside_range  # noqa: E402

REAL_DIR = Path(__file__).resolve().parents[2] / "shared" / "real"


def _inputs() -> dict[str, list[np.ndarray]]:
    sets = {"simulated masking frames": [np.ascontiguousarray(f.image) for f in render_mode("masking", 4).frames]}
    real = [cv2.resize(cv2.imread(str(p)), (1024, 768), interpolation=cv2.INTER_AREA) for p in sorted(REAL_DIR.glob("*.png"))]
    if real:
        sets["real captures (resized)"] = real
    return sets


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=60)
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    print("| input | range | cvtColor + inRange ms | imarker ms | ratio | np.max floor ms |")
    print("|---|---|---|---|---|---|")
    for name, images in _inputs().items():
        for preset in ("green", "red"):
            lo, hi = COLOR_PRESETS[preset]
            fns = {
                "opencv": lambda im: hsv_in_range(cv2.cvtColor(im, cv2.COLOR_BGR2HSV), lo, hi),
                "imarker": lambda im: outside_range(im, lo, hi),
                "floor": lambda im: im.max(),
            }
            for im in images:  # compile / warm up; and the masks agree
                assert np.array_equal(cv2.bitwise_not(fns["opencv"](im)), fns["imarker"](im)[0])
            ts: dict[str, list[float]] = {k: [] for k in fns}
            for _ in range(args.repeat):
                for im in images:
                    for k, fn in fns.items():
                        t0 = time.thread_time()
                        fn(im)
                        ts[k].append((time.thread_time() - t0) * 1000.0)
            med = {k: float(np.median(v)) for k, v in ts.items()}
            print(f"| {name} | {preset} | {med['opencv']:.2f} | {med['imarker']:.2f} | {med['imarker'] / med['opencv']:.2f}x "
                  f"| {med['floor']:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
