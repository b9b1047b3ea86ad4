"""Marker-free real frames: what the detector's default costs where nothing decodes, by configuration part.

On a grey frame where OpenCV's search decodes nothing, ``recognition.candidates: auto`` runs imarker's
own quad search for faint codes, reads its quads (direct read, aligned read, crop searches) and, with
``marker.allow_mirrored``, reads them as mirror images too (the flipped image's OpenCV search beside
it). This is the price of the faint-code search on every frame without a marker.

Frames: the textured real frames of ``../shared/real`` (``--frames``; defaults: a window view with sky,
trees and roofs, a cluttered lab, a hand against a window; 1024x683 each), read grey. Detector:
:class:`imarker.recognition.MarkerDetector`, ``DICT_APRILTAG_36H11`` (``--dictionary``), grey input
(printed mode), ``allow_mirrored`` unless the row says otherwise. Rows (each one part off):

- ``default``: the default configuration;
- ``no mirrored``: ``allow_mirrored`` off;
- ``no coarse``: ``own.coarse_decimate = 0`` (no half-resolution own search);
- ``no aligned``: ``own.align_grow = own.align_shift = 0`` (no aligned read);
- ``no open sides``: ``own.open_sides`` off;
- ``opencv only``: ``candidates: opencv`` (no own search);
- ``OpenCV``: ``cv2.aruco.ArucoDetector`` with default ``DetectorParameters``, the reference.

Time: per-frame **thread CPU time** (``time.thread_time``, ``cv2.setNumThreads(1)``), the detectors
taking turns on every frame (so load on a shared machine hits all alike), the median over
``--repeat`` passes of all frames after one warm-up pass; only the ratios against OpenCV in the same
run mean anything. Any detection is a false positive (every frame is free of 36h11 codes) and is counted.

    python benchmarks/marker_free.py                 # every row, 5 passes
    python benchmarks/marker_free.py --repeat 15 --json out.json
    python benchmarks/marker_free.py --set recognition.own.max_quads=20 --rows default,OpenCV
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from overrides import parse_sets

from imarker.config import MarkerParams, PipelineConfig, RecognitionParams, with_overrides
from imarker.recognition import MarkerDetector
from imarker.warmup import prepare

REAL_DIR = Path(__file__).resolve().parents[2] / "shared" / "real"
FRAMES = ("uv-marker-on-glass.png", "marker-detected-4.png", "ir-marker-in-hand.jpg")


def _configs(base: RecognitionParams) -> dict[str, tuple[RecognitionParams, bool]]:
    """Row name -> (recognition parameters, allow_mirrored)."""

    def own(**kw) -> RecognitionParams:
        return base.model_copy(update={"own": base.own.model_copy(update=kw)})

    return {
        "default": (base, True),
        "no mirrored": (base, False),
        "no coarse": (own(coarse_decimate=0.0), True),
        "no aligned": (own(align_grow=0.0, align_shift=0.0), True),
        "no open sides": (own(open_sides=False), True),
        "opencv only": (base.model_copy(update={"candidates": "opencv"}), True),
    }


def _recognition(overrides: dict) -> RecognitionParams:
    """The default recognition parameters with dotted-key ``overrides`` (``recognition.own.max_quads``)."""
    return with_overrides(PipelineConfig(mode="printed"), overrides).recognition if overrides else RecognitionParams()


def run(frames: list[np.ndarray], dictionary: str, repeat: int, base: RecognitionParams, rows: list[str] | None = None) -> dict:
    """Median thread CPU ms per frame and detections per row (``rows``: a subset of the names)."""
    cfgs = _configs(base)
    dets = {k: MarkerDetector(MarkerParams(dictionary=dictionary, allow_mirrored=m), c, binary_input=False) for k, (c, m) in cfgs.items()
            if rows is None or k in rows}
    ref = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)))
    detect = {k: d.detect for k, d in dets.items()}
    detect["OpenCV"] = lambda g: list(ref.detectMarkers(g)[0])
    times: dict[str, list[float]] = {k: [] for k in detect}
    found = {k: 0 for k in detect}
    for g in frames:  # warm-up (compiled loops, OpenCV's buffers)
        for f in detect.values():
            f(g)
    clock = time.thread_time
    for _ in range(repeat):
        for g in frames:
            for k, f in detect.items():
                t0 = clock()
                got = f(g)
                times[k].append(clock() - t0)
                found[k] += len(got)
    ref_ms = 1000.0 * float(np.median(times["OpenCV"]))
    return {k: {"median_ms": 1000.0 * float(np.median(v)), "vs_opencv": 1000.0 * float(np.median(v)) / ref_ms,
                "detections": found[k]} for k, v in times.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", default=",".join(FRAMES), help=f"comma-separated file names in {REAL_DIR}")
    ap.add_argument("--dictionary", default="DICT_APRILTAG_36H11")
    ap.add_argument("--repeat", type=int, default=5, help="timed passes over all frames (median taken)")
    ap.add_argument("--rows", help="comma-separated row names (default: all)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override, e.g. recognition.own.max_quads=20")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    cv2.setNumThreads(1)
    frames = []
    for name in a.frames.split(","):
        g = cv2.imread(str(REAL_DIR / name), cv2.IMREAD_GRAYSCALE)
        if g is None:
            print(f"cannot read {REAL_DIR / name}", file=sys.stderr)
            return 2
        frames.append(g)
    prepare()
    rows = None if a.rows is None else [r.strip() for r in a.rows.split(",")]
    out = run(frames, a.dictionary, max(1, a.repeat), _recognition(parse_sets(ap, a.set)), rows)
    print(f"{len(frames)} marker-free frames, {a.dictionary}, {a.repeat} passes")
    print(f"{'configuration':<15} {'median ms':>10} {'vs OpenCV':>10} {'detections':>11}")
    for k, r in out.items():
        print(f"{k:<15} {r['median_ms']:>10.1f} {r['vs_opencv']:>9.2f}x {r['detections']:>11}")
    if a.json:
        a.json.write_text(json.dumps({"frames": a.frames.split(","), "dictionary": a.dictionary, "rows": out}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
