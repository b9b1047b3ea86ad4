"""The streaming shortcuts on real photos: each real-printed set played as a sequence.

``swat-mapping`` (36 phone photos of a corridor walk, every second image: the camera moves a lot
between frames, tags enter and leave) and ``pupil-rotation`` (15 photos of one tag rotating
10 degrees per frame). Per set: true ids found (swat: from groundtruth.txt; pupil: the one tag),
false ids, the largest corner difference from the full search on markers both found, and the
median CPU ms per frame, with ``stream.tracking`` off and on, and OpenCV's default
``detectMarkers`` on the same frames, in the same run.

    python benchmarks/streaming_real.py [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from imarker.config import PipelineConfig, with_overrides
from imarker.dictionaries import get_dictionary
from imarker.pipeline import Pipeline
from imarker.types import Frame

REAL = Path(__file__).resolve().parents[2] / "shared" / "real-printed"


def _score(found: list[set[int]], truth: list[set[int] | None]) -> tuple[int, int]:
    """(markers found, false ids) of each frame's ids against its truth (None: any one id counts
    once, nothing is false)."""
    hits = fps = 0
    for ids, t in zip(found, truth):
        if t is None:
            hits += min(1, len(ids))
        else:
            hits += len(ids & t)
            fps += len(ids - t)
    return hits, fps


def _sets() -> dict[str, tuple[list[Path], list[set[int]]]]:
    out = {}
    swat = REAL / "swat-mapping"
    lines = [ln.split() for ln in (swat / "groundtruth.txt").read_text().splitlines() if ln.strip()]
    out["swat-mapping"] = ([swat / ln[0] for ln in lines], [{int(x) for x in ln[1:]} for ln in lines])
    pupil = sorted((REAL / "pupil-rotation").glob("test_image_rotation_*.png"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    out["pupil-rotation"] = (pupil, [None] * len(pupil))  # one tag, id not listed: any single id
    return out


def measure(name: str, files: list[Path], truth: list) -> dict:
    frames = [Frame(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), index=i, source=name) for i, p in enumerate(files)]
    cfg = PipelineConfig(mode="printed", marker={"dictionary": "DICT_APRILTAG_36H11"})
    pipes = {"full": Pipeline(cfg), "tracked": Pipeline(with_overrides(cfg, {"stream.tracking": True}))}
    res = {k: [] for k in pipes}
    ms = {k: [] for k in (*pipes, "opencv")}
    # OpenCV's default detectMarkers on the same frames, taking turns with the pipelines
    cv = cv2.aruco.ArucoDetector(get_dictionary("DICT_APRILTAG_36H11"), cv2.aruco.DetectorParameters())
    cv_found = []
    for f in frames:
        for k, p in pipes.items():
            c0 = time.process_time()
            res[k].append(p.process(f))
            ms[k].append((time.process_time() - c0) * 1000.0)
        c0 = time.process_time()
        ids = cv.detectMarkers(f.image)[1]
        ms["opencv"].append((time.process_time() - c0) * 1000.0)
        cv_found.append(set() if ids is None else {int(i) for i in ids.ravel()})
    row = {"set": name, "frames": len(frames)}
    for k in pipes:
        hits, fps = _score([{d.id for d in r.detections} for r in res[k]], truth)
        row[k] = {"found": hits, "false": fps, "median_ms": float(np.median(ms[k]))}
    hits, fps = _score(cv_found, truth)
    row["opencv"] = {"found": hits, "false": fps, "median_ms": float(np.median(ms["opencv"]))}
    diffs = []
    for a, b in zip(res["full"], res["tracked"]):
        for d in a.detections:
            twin = next((x for x in b.detections if x.id == d.id), None)
            if twin is not None:
                diffs.append(float(np.abs(twin.corners - d.corners).max()))
    row["max_corner_diff_px"] = max(diffs) if diffs else None
    row["windowed_frames"] = sum(r.info["stream"]["search"] == "windows" for r in res["tracked"])
    return row


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", metavar="FILE")
    args = p.parse_args(argv)
    if not REAL.is_dir():
        print(f"error: {REAL} is absent", file=sys.stderr)
        return 2
    cv2.setNumThreads(1)
    rows = [measure(n, f, t) for n, (f, t) in _sets().items()]
    print("| set | frames | full: found / false / ms | tracked: found / false / ms | OpenCV: found / false / ms | OpenCV / tracked "
          "| windowed frames | max corner diff px |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        f, t, o = r["full"], r["tracked"], r["opencv"]
        diff = "-" if r["max_corner_diff_px"] is None else f"{r['max_corner_diff_px']:.2f}"
        print(f"| {r['set']} | {r['frames']} | {f['found']} / {f['false']} / {f['median_ms']:.1f} | "
              f"{t['found']} / {t['false']} / {t['median_ms']:.1f} | {o['found']} / {o['false']} / {o['median_ms']:.1f} | "
              f"{o['median_ms'] / t['median_ms']:.2f}x | {r['windowed_frames']} | {diff} |")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
