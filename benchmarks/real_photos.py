"""Recall, false positives and time per photo on a folder of real photos with truth, side by side.

Detectors, all in one run on the same grey images (decoded and converted before timing), single
thread (``cv2.setNumThreads(1)``):

- ``imarker``: the printed-mode pipeline (:class:`imarker.pipeline.Pipeline`, ``mode=printed``,
  default configuration, no pose), i.e. what ``imarker detect --mode printed`` runs per photo;
- ``opencv``: ``cv2.aruco.ArucoDetector`` with default ``DetectorParameters`` (built once);
- ``opencv-aruco3``: the same with ``useAruco3Detection`` (optional, ``--aruco3``);
- ``apriltag3``: pupil-apriltags at full resolution (``quad_decimate=1``, one thread) when it is
  installed and the dictionary is an AprilTag family.

Truth file: one line per image, the file name then the ids visible in it (swat-mapping's
``groundtruth.txt`` format). ``--ids 3,7`` instead states the ids every photo shows (pupil-rotation).
A detection is a true positive when its id is in the image's truth (once per id); every other
detection (unlisted id, second report of an id) is a false positive.

Times are per-photo CPU time of this process (``time.process_time``: robust to other load on a
shared machine), the median over ``--repeat`` passes per photo, then the median over the photos;
the detectors take turns on each photo, so they see the same load. Only ratios against OpenCV in
the same run mean anything.

    python benchmarks/real_photos.py ../shared/real-printed/swat-mapping --truth ../shared/real-printed/swat-mapping/groundtruth.txt
    python benchmarks/real_photos.py ../shared/real-printed/pupil-rotation --ids 76 --repeat 3
    python benchmarks/real_photos.py FOLDER --truth FILE --set recognition.min_side_px=8 --misses
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Callable
from pathlib import Path

import apriltag_peer
import cv2
import numpy as np
from overrides import parse_sets

from imarker.config import MarkerParams, PipelineConfig, with_overrides
from imarker.dictionaries import get_dictionary, resolve_dictionary_name
from imarker.pipeline import Pipeline
from imarker.types import Frame

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff"}


def read_truth(path: Path) -> dict[str, set[int]]:
    truth: dict[str, set[int]] = {}
    for line in path.read_text().splitlines():
        parts = line.split()
        if parts and not parts[0].startswith("#"):
            truth[parts[0]] = {int(p) for p in parts[1:]}
    return truth


def _detectors(dictionary: str, aruco3: bool, overrides: dict | None = None) -> dict[str, Callable[[np.ndarray], list[int]]]:
    out: dict[str, Callable[[np.ndarray], list[int]]] = {}
    cfg = PipelineConfig(mode="printed", marker=MarkerParams(dictionary=dictionary))
    if overrides:
        cfg = with_overrides(cfg, overrides)
    pipe = Pipeline(cfg)
    out["imarker"] = lambda g: [d.id for d in pipe.process(Frame(g)).detections]
    d = get_dictionary(dictionary)
    cv = cv2.aruco.ArucoDetector(d, cv2.aruco.DetectorParameters())

    def _ids(det: cv2.aruco.ArucoDetector, g: np.ndarray) -> list[int]:
        _, ids, _ = det.detectMarkers(g)
        return [] if ids is None else [int(i) for i in ids.ravel()]

    out["opencv"] = lambda g: _ids(cv, g)
    if aruco3:
        p3 = cv2.aruco.DetectorParameters()
        p3.useAruco3Detection = True
        cv3 = cv2.aruco.ArucoDetector(d, p3)
        out["opencv-aruco3"] = lambda g: _ids(cv3, g)
    family = {"DICT_APRILTAG_36H11": "tag36h11", "DICT_APRILTAG_25H9": "tag25h9", "DICT_APRILTAG_16H5": "tag16h5"}.get(dictionary)
    if family is not None:
        try:
            at = apriltag_peer.detector(family)
        except ImportError:
            print("pupil-apriltags not installed: no AprilTag 3 column", file=sys.stderr)
        else:
            out["apriltag3"] = lambda g: [int(r.tag_id) for r in at.detect(g)]
    return out


def score(found: list[int], truth: set[int]) -> tuple[int, int]:
    """(true positives, false positives) of one photo's reported ids."""
    seen: set[int] = set()
    tp = fp = 0
    for i in found:
        if i in truth and i not in seen:
            tp += 1
            seen.add(i)
        else:
            fp += 1
    return tp, fp


def run(
    folder: Path, truth: dict[str, set[int]], dictionary: str, repeat: int, aruco3: bool, overrides: dict | None = None
) -> dict:
    names = sorted(n for n in truth if (folder / n).is_file())
    if not names:
        raise SystemExit(f"error: no image of the truth file found in {folder}")
    greys = []
    for n in names:
        img = cv2.imread(str(folder / n), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise SystemExit(f"error: cannot read {folder / n}")
        greys.append(img)
    total = sum(len(truth[n]) for n in names)
    dets = _detectors(dictionary, aruco3, overrides)
    for fn in dets.values():
        for g in greys[: min(3, len(greys))]:
            fn(g)  # warm-up: detector construction, caches
    times = {name: [[] for _ in names] for name in dets}
    found: dict[str, list[list[int]]] = {name: [[] for _ in names] for name in dets}
    # interleaved (each photo through every detector in turn, every pass): the detectors see the
    # same machine load, so their ratio holds even where absolute times drift
    for r in range(repeat):
        for k, g in enumerate(greys):
            for name, fn in dets.items():
                c0 = time.process_time()
                ids = fn(g)
                times[name][k].append((time.process_time() - c0) * 1000.0)
                if r == 0:
                    found[name][k] = ids
    results = {}
    for name in dets:
        tp = fp = 0
        misses: dict[str, list[int]] = {}
        false: dict[str, list[int]] = {}
        for n, ids in zip(names, found[name]):
            a, b = score(ids, truth[n])
            tp, fp = tp + a, fp + b
            if a < len(truth[n]):
                misses[n] = sorted(truth[n] - set(ids))
            if b:
                false[n] = ids
        ms = [float(np.median(v)) for v in times[name]]
        results[name] = {
            "recall": tp / max(1, total),
            "found": tp,
            "truth": total,
            "false_positives": fp,
            "median_ms": float(np.median(ms)),
            "total_ms": float(np.sum(ms)),
            "missed": misses,
            "false": false,
        }
    return {"folder": str(folder), "photos": len(names), "dictionary": dictionary, "detectors": results}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folder", type=Path)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--truth", type=Path, help="file name then visible ids, one line per image")
    src.add_argument("--ids", help="comma-separated ids every photo in FOLDER shows")
    ap.add_argument("--dictionary", default="DICT_APRILTAG_36H11")
    ap.add_argument("--repeat", type=int, default=1, help="timed passes per photo (median taken)")
    ap.add_argument("--aruco3", action="store_true", help="add OpenCV with useAruco3Detection")
    ap.add_argument("--misses", action="store_true", help="list missed and false ids per photo")
    ap.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="imarker config override, e.g. recognition.min_side_px=8"
    )
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    cv2.setNumThreads(1)
    logging.getLogger("imarker").setLevel(logging.ERROR)  # "no camera intrinsics": poses are not scored here
    if a.truth is not None:
        truth = read_truth(a.truth)
    else:
        ids = {int(s) for s in a.ids.split(",") if s.strip()}
        truth = {p.name: ids for p in sorted(a.folder.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES}
    overrides = parse_sets(ap, a.set)
    out = run(a.folder, truth, resolve_dictionary_name(a.dictionary), max(1, a.repeat), a.aruco3, overrides)
    dets = out["detectors"]
    cv_ms = dets["opencv"]["median_ms"]
    print(f"{out['folder']}: {out['photos']} photos, {out['dictionary']}")
    print(f"{'detector':<14} {'recall':>14} {'FP':>4} {'median ms':>10} {'vs OpenCV':>10}")
    for name, r in dets.items():
        print(
            f"{name:<14} {r['found']:>4}/{r['truth']:<4} {100 * r['recall']:5.1f}% {r['false_positives']:>4} "
            f"{r['median_ms']:>10.1f} {r['median_ms'] / cv_ms:>9.2f}x"
        )
        if a.misses:
            for n, ids in r["missed"].items():
                print(f"    missed {n}: {ids}")
            for n, ids in r["false"].items():
                print(f"    false  {n}: {ids}")
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    apriltag_peer.exit_now(main())  # (no finalisers: pupil-apriltags' may crash)
