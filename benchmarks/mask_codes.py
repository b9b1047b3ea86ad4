"""Real tags as revealed binary masks: recall, false positives and time of the mask candidate sources.

Every iMarker mode hands the detector a binary mask (the masking revealer's HSV range, the UV/IR
threshold, the thresholded temporal or spatial difference). Real masks of real codes are rare, so
this makes them from the real photos of printed tags in ``../shared/real-printed`` (the tags located
as in ``faint_codes.py``): each photo is thresholded the ways the reveal stages do (Otsu; an adaptive
mean threshold of a 1/16-side window), and each mask is also speckled: ``speckle`` of its pixels,
at random, flipped (CSR glitter and sensor noise that survive the threshold). For each mask the
detector runs with ``recognition.mask_candidates`` ``contours`` and ``opencv`` in turn (the same
machine load), with the photo's grey image as the refine image, as the pipeline does.

    python benchmarks/mask_codes.py [--quick] [--speckle 0,0.01,0.03] [--set key=value ...]

Reports per mask kind: tags, found and false positives per source, and the median ms of the
detector's call (single thread).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from faint_codes import DICTIONARY, load_photos, score  # noqa: E402
from overrides import parse_sets  # noqa: E402

from imarker.config import MarkerParams, PipelineConfig, with_overrides  # noqa: E402
from imarker.recognition import MarkerDetector  # noqa: E402

SOURCES = ("contours", "opencv")


def masks_of(grey: np.ndarray) -> dict[str, np.ndarray]:
    """The photo thresholded as the reveal stages threshold: Otsu, and an adaptive mean threshold."""
    window = max(3, (min(grey.shape) // 16) | 1)
    return {
        "otsu": cv2.threshold(grey, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)[1],
        "adaptive": cv2.adaptiveThreshold(grey, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, window, 5),
    }


def speckled(mask: np.ndarray, rate: float, rng: np.random.Generator) -> np.ndarray:
    """``mask`` with ``rate`` of its pixels, at random, flipped."""
    if rate <= 0:
        return mask
    out = mask.copy()
    flip = rng.random(mask.shape) < rate
    out[flip] = 255 - out[flip]
    return out


def run(speckles: list[float], quick: bool, overrides: dict) -> list[dict]:
    photos = load_photos(quick=quick)
    marker = MarkerParams(dictionary=DICTIONARY)
    dets = {}
    for s in SOURCES:
        cfg = with_overrides(PipelineConfig(), {**overrides, "recognition.mask_candidates": s})
        dets[s] = MarkerDetector(marker, cfg.recognition, binary_input=True)
    rows: dict[tuple[str, float], dict] = {}
    for k, ph in enumerate(photos):
        for kind, mask in masks_of(ph.grey).items():
            for rate in speckles:
                m = speckled(mask, rate, np.random.default_rng([k, int(rate * 1e4)]))
                row = rows.setdefault((kind, rate), {"mask": kind, "speckle": rate, "tags": 0,
                                                     **{s: {"found": 0, "fp": 0, "ms": []} for s in SOURCES}})
                row["tags"] += len(ph.tags)
                for s, det in dets.items():
                    t0 = time.process_time()
                    got = det.detect(m, ph.grey)
                    row[s]["ms"].append((time.process_time() - t0) * 1000.0)
                    found, fp = score([(d.id, d.corners) for d in got], ph.tags, ph.unlocated)
                    row[s]["found"] += found
                    row[s]["fp"] += fp
    return list(rows.values())


def markdown(rows: list[dict]) -> str:
    head = "| mask | speckle | tags | " + " | ".join(f"{s}: found, FP, ms" for s in SOURCES) + " | time contours / opencv |"
    lines = [head, "|" + "---|" * (4 + len(SOURCES))]
    for r in rows:
        ms = {s: float(np.median(r[s]["ms"])) for s in SOURCES}
        cells = " | ".join(f"{r[s]['found']} ({100.0 * r[s]['found'] / max(1, r['tags']):.1f} %), {r[s]['fp']}, {ms[s]:.2f}"
                           for s in SOURCES)
        lines.append(f"| {r['mask']} | {100 * r['speckle']:g} % | {r['tags']} | {cells} | {ms['contours'] / ms['opencv']:.2f}x |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="every third photo")
    ap.add_argument("--speckle", default="0,0.01,0.03", help="flipped share of the mask's pixels, comma-separated")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="recognition override (repeatable), e.g. min_side_px=10")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    overrides = parse_sets(ap, args.set, "recognition.")
    print(markdown(run([float(x) for x in args.speckle.split(",")], args.quick, overrides)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
