"""Faint codes: recall and false positives on the printed tags of real photos made iMarker-like, per level.

The photos of ``../shared/real-printed`` (swat-mapping: ids per image in ``groundtruth.txt``;
pupil-rotation: tag 76 in every image; both ``DICT_APRILTAG_36H11``) are read grey and shrunk to at
most ``--max-side`` px (1600; INTER_AREA; these sets are 816x612 and 1056x792, so untouched). Where each
truth tag is comes from the *original* photo: AprilTag 3 (pupil-apriltags, full resolution), then
OpenCV's default ``ArucoDetector`` for ids AprilTag 3 missed; truth ids found by neither stay crisp in the
photo and are neither counted nor, when reported, false.

Each located tag becomes a faint patch (``faint_patches.fade_tags``: the tag and one cell of margin,
squeezed to ``--levels`` grey levels over a mid-grey base of 128). Variants per level:

- ``contrast``: the contrast squeeze alone;
- ``polarity``, ``glitter``, ``glow``, ``mirror``, ``blur``: contrast plus that one degradation
  (``--ablation``), so each one's cost is visible;
- ``all``: every degradation: random polarity per tag (p = 0.5), glitter specks on 1.5 % of the
  patch, a glowing cut edge 0.75 cell outside the outline (+25 grey levels over the code's white),
  the whole photo mirrored with p = 0.5, Gaussian blur sigma 0.8 px, sensor noise sigma 2 grey levels
  (``mirror`` alone mirrors every photo; ``blur`` is the blur with the noise).

Detectors (each a callable grey -> list of (id, (4, 2) corners)), on the same images, taking turns:

- ``imarker``: ``Pipeline`` in printed mode, ``both_polarities`` (default), ``allow_mirrored``;
- ``opencv``: ``cv2.aruco.ArucoDetector``, default ``DetectorParameters`` (``detectInvertedMarker`` off);
- ``opencv-best``: OpenCV's defaults over {plain, negative} x {as is, mirrored} x {as is, 5x5 median}
  (8 runs): a tag counts when any run finds it, false positives are summed over the runs;
- ``apriltag3``: pupil-apriltags, ``quad_decimate=1``, one thread;
- ``napa-vision``: ``napa_vision.NapaDetector()`` defaults (tag36h11), "not installed" when absent.

A tag is found when a detection with its id has its centre inside the tag's outline. A false positive
is any detection whose id is not a truth id of the photo, or whose centre is not inside a truth tag of
that id (a second correct report of a found tag is not false). Time: median CPU ms per photo
(``time.process_time``, ``cv2.setNumThreads(1)``), over the photos of the row.

    python benchmarks/faint_codes.py                        # levels 12,20,30,40; variants contrast + all
    python benchmarks/faint_codes.py --quick --ablation     # a third of the photos, every variant
    python benchmarks/faint_codes.py --levels 15,25 --seed 3 --json out.json

To judge a new detector from Python (``benchmarks`` on ``sys.path``)::

    from faint_codes import evaluate
    rows = evaluate(lambda grey: [(id, corners), ...], levels=(12, 20, 30, 40), seed=0, quick=True)
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import apriltag_peer
import cv2
import numpy as np

from faint_patches import FadeParams, fade_tags
from real_photos import read_truth

DetectFn = Callable[[np.ndarray], list[tuple[int, np.ndarray]]]

DICTIONARY = "DICT_APRILTAG_36H11"
CELLS = 8  # 36h11: 6 data cells + 2 border cells across the outline
PUPIL_ID = 76  # the one tag of every pupil-rotation photo (benchmarks/README.md)
SHARED = Path(__file__).resolve().parents[2] / "shared" / "real-printed"
LEVELS = (12, 20, 30, 40)

ALL = dict(invert=0.5, glitter=0.015, glow=25.0, mirror=0.5, blur_sigma=0.8, noise_sigma=2.0)
VARIANTS: dict[str, dict] = {
    "contrast": {},
    "polarity": {"invert": ALL["invert"]},
    "glitter": {"glitter": ALL["glitter"]},
    "glow": {"glow": ALL["glow"]},
    "mirror": {"mirror": 1.0},
    "blur": {"blur_sigma": ALL["blur_sigma"], "noise_sigma": ALL["noise_sigma"]},
    "all": ALL,
}
DEFAULT_VARIANTS = ("contrast", "all")


@dataclass
class Photo:
    name: str
    grey: np.ndarray
    tags: list[tuple[int, np.ndarray]]  #: located truth tags: id, (4, 2) outline corners
    unlocated: set[int] = field(default_factory=set)  #: truth ids neither locator found


# --- photos and where their tags are ----------------------------------------------------------

def _truth_sets(shared: Path, quick: bool) -> list[tuple[Path, set[int]]]:
    swat, pupil = shared / "swat-mapping", shared / "pupil-rotation"
    if not swat.is_dir() or not pupil.is_dir():
        raise SystemExit(f"error: real printed photos not found under {shared} (give --shared)")
    items = [(swat / n, ids) for n, ids in sorted(read_truth(swat / "groundtruth.txt").items())]
    items += [(p, {PUPIL_ID}) for p in sorted(pupil.glob("*.png"))]
    return items[::3] if quick else items


def _locators() -> list[DetectFn]:
    cv = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36H11), cv2.aruco.DetectorParameters())
    out: list[DetectFn] = []
    try:
        at = apriltag_peer.detector("tag36h11")
    except ImportError:
        print("pupil-apriltags not installed: tags located by OpenCV alone", file=sys.stderr)
    else:
        out.append(lambda g: [(int(r.tag_id), np.asarray(r.corners, np.float32)) for r in at.detect(g)])
    out.append(lambda g: _cv_detect(cv, g))
    return out


def load_photos(shared: Path = SHARED, quick: bool = False, max_side: int = 1600) -> list[Photo]:
    """The photos, shrunk to ``max_side``, with their truth tags located on the originals."""
    locate = _locators()
    photos = []
    for path, ids in _truth_sets(shared, quick):
        g = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if g is None:
            raise SystemExit(f"error: cannot read {path}")
        s = max_side / max(g.shape)
        if s < 1:
            g = cv2.resize(g, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        tags: dict[int, np.ndarray] = {}
        for fn in locate:
            for i, c in fn(g):
                if i in ids and i not in tags:
                    tags[i] = c.reshape(4, 2)
        photos.append(Photo(path.name, g, sorted(tags.items()), ids - set(tags)))
    return photos


# --- detectors ----------------------------------------------------------------------------------
def _cv_detect(det: cv2.aruco.ArucoDetector, g: np.ndarray) -> list[tuple[int, np.ndarray]]:
    corners, ids, _ = det.detectMarkers(g)
    return [] if ids is None else [(int(i), c.reshape(4, 2)) for i, c in zip(ids.ravel(), corners)]


def opencv_best(det: cv2.aruco.ArucoDetector) -> DetectFn:
    """OpenCV over {plain, negative} x {as is, mirrored} x {as is, median 5}: every run's detections, in photo coordinates."""

    def fn(g: np.ndarray) -> list[tuple[int, np.ndarray]]:
        out = []
        w = g.shape[1]
        for img in (g, cv2.medianBlur(g, 5)):
            for im in (img, 255 - img):
                out += _cv_detect(det, im)
                for i, c in _cv_detect(det, np.ascontiguousarray(im[:, ::-1])):
                    c = c.copy()
                    c[:, 0] = (w - 1) - c[:, 0]
                    out.append((i, c))
        return out

    return fn


def make_detectors(
    names: Iterable[str] | None = None, overrides: Mapping[str, str] | None = None
) -> tuple[dict[str, DetectFn], dict[str, str]]:
    """The benchmark's detectors by name, and the ones missing with why (``overrides``: dotted
    imarker configuration keys, e.g. ``{"recognition.candidates": "both"}``)."""
    from imarker.config import MarkerParams, PipelineConfig, with_overrides
    from imarker.pipeline import Pipeline
    from imarker.types import Frame

    wanted = set(names) if names is not None else {"imarker", "opencv", "opencv-best", "apriltag3", "napa-vision"}
    dets: dict[str, DetectFn] = {}
    missing: dict[str, str] = {}
    if "imarker" in wanted:
        cfg = PipelineConfig(mode="printed", marker=MarkerParams(dictionary=DICTIONARY, allow_mirrored=True))
        pipe = Pipeline(with_overrides(cfg, dict(overrides or {})))
        dets["imarker"] = lambda g: [(d.id, np.asarray(d.corners)) for d in pipe.process(Frame(g)).detections]
    cv = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36H11), cv2.aruco.DetectorParameters())
    if "opencv" in wanted:
        dets["opencv"] = lambda g: _cv_detect(cv, g)
    if "opencv-best" in wanted:
        dets["opencv-best"] = opencv_best(cv)
    if "apriltag3" in wanted:
        try:
            at = apriltag_peer.detector("tag36h11")
        except ImportError:
            missing["apriltag3"] = "not installed"
        else:
            dets["apriltag3"] = lambda g: [(int(r.tag_id), np.asarray(r.corners)) for r in at.detect(g)]
    if "napa-vision" in wanted:
        try:
            from napa_vision import NapaDetector
        except ImportError:
            missing["napa-vision"] = "not installed"
        else:
            with warnings.catch_warnings():  # numpy's PEP 3118 note on napa's ctypes result buffer
                warnings.simplefilter("ignore", RuntimeWarning)
                napa = NapaDetector()
            dets["napa-vision"] = lambda g: [(int(o.tag_id), np.asarray(o.corners)) for o in napa.detect(g)]
    return dets, missing


# --- scoring ------------------------------------------------------------------------------------
def score(found: Sequence[tuple[int, np.ndarray]], tags: Sequence[tuple[int, np.ndarray]], unlocated: set[int]) -> tuple[int, int]:
    """(truth tags found, false positives) of one photo's detections (see the module docstring)."""
    hit = [False] * len(tags)
    fp = 0
    polys = [np.asarray(q, np.float32).reshape(-1, 1, 2) for _, q in tags]
    for i, c in found:
        cx, cy = np.asarray(c, np.float64).reshape(4, 2).mean(axis=0)
        inside = [cv2.pointPolygonTest(p, (float(cx), float(cy)), False) >= 0 for p in polys]
        match = [k for k, (tid, _) in enumerate(tags) if tid == i and inside[k]]
        if match:
            hit[match[0]] = True
        elif not (i in unlocated and not any(inside)):
            fp += 1
    return sum(hit), fp


def fade_params(variant: str, level: int) -> FadeParams:
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {', '.join(VARIANTS)}, got {variant!r}")
    return replace(FadeParams(levels=level), **VARIANTS[variant])


def _row(detectors: Mapping[str, DetectFn], photos: list[Photo], variant: str, level: int, seed: int) -> dict:
    p = fade_params(variant, level)
    acc = {n: {"found": 0, "fp": 0, "ms": []} for n in detectors}
    tags = 0
    for k, ph in enumerate(photos):
        # seeded by photo and level, not by variant: every variant draws the same polarities and mirrors
        faded = fade_tags(ph.grey, [q for _, q in ph.tags], p, rng=np.random.default_rng([seed, k, level]), cells=CELLS)
        truth = [(i, q) for (i, _), q in zip(ph.tags, faded.quads)]
        tags += len(truth)
        for name, fn in detectors.items():  # taking turns on each photo: the same machine load
            c0 = time.process_time()
            found = fn(faded.image)
            acc[name]["ms"].append((time.process_time() - c0) * 1000.0)
            a, b = score(found, truth, ph.unlocated)
            acc[name]["found"] += a
            acc[name]["fp"] += b
    dets = {
        n: {"found": r["found"], "recall": r["found"] / max(1, tags), "false_positives": r["fp"], "median_ms": float(np.median(r["ms"]))}
        for n, r in acc.items()
    }
    return {"variant": variant, "level": level, "tags": tags, "detectors": dets}


def run(
    detectors: Mapping[str, DetectFn],
    levels: Sequence[int] = LEVELS,
    seed: int = 0,
    quick: bool = False,
    variants: Sequence[str] = DEFAULT_VARIANTS,
    photos: list[Photo] | None = None,
) -> list[dict]:
    """One row per (variant, level): ``tags``, and per detector ``found``, ``recall``, ``false_positives``, ``median_ms``."""
    photos = load_photos(quick=quick) if photos is None else photos
    for fn in detectors.values():
        fn(photos[0].grey)  # warm-up: kernel compile, caches
    return [_row(detectors, photos, v, lv, seed) for v in variants for lv in levels]


def evaluate(
    detect_fn: DetectFn, levels: Sequence[int] = LEVELS, seed: int = 0, quick: bool = False, variants: Sequence[str] = DEFAULT_VARIANTS
) -> list[dict]:
    """:func:`run` for one callable grey (H, W) uint8 -> list of (id, (4, 2) corners); its results under ``"candidate"``."""
    return run({"candidate": detect_fn}, levels, seed, quick, variants)


def markdown(rows: list[dict], missing: Mapping[str, str]) -> str:
    names = list(rows[0]["detectors"]) if rows else []
    head = ["variant", "grey levels", "tags", *names, *missing]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [
            f"{100 * d['recall']:.1f} %, {d['false_positives']} FP, {d['median_ms']:.1f} ms" for d in r["detectors"].values()
        ]
        lines.append("| " + " | ".join([r["variant"], str(r["level"]), str(r["tags"]), *cells, *missing.values()]) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--levels", default=",".join(map(str, LEVELS)), help="contrast levels, grey levels, comma-separated")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="every third photo")
    ap.add_argument("--variants", default=",".join(DEFAULT_VARIANTS), help=f"comma-separated of {', '.join(VARIANTS)}")
    ap.add_argument("--ablation", action="store_true", help="every variant (contrast, each degradation alone, all)")
    ap.add_argument("--detectors", help="comma-separated subset of imarker,opencv,opencv-best,apriltag3,napa-vision")
    ap.add_argument("--shared", type=Path, default=SHARED, help="the real-printed folder")
    ap.add_argument("--max-side", type=int, default=1600, help="shrink photos to at most this long side, px")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="imarker configuration override (repeatable)")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    try:
        levels = [int(s) for s in a.levels.split(",") if s.strip()]
        variants = list(VARIANTS) if a.ablation else [s.strip() for s in a.variants.split(",") if s.strip()]
        for v in variants:
            fade_params(v, levels[0] if levels else 20)
        for lv in levels:
            FadeParams(levels=lv)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if not levels:
        print("error: --levels is empty; give e.g. --levels 12,20,30,40", file=sys.stderr)
        return 2
    cv2.setNumThreads(1)
    logging.getLogger("imarker").setLevel(logging.ERROR)  # "no camera intrinsics": poses are not scored
    names = None if a.detectors is None else [s.strip() for s in a.detectors.split(",") if s.strip()]
    bad = [kv for kv in a.set if "=" not in kv]
    if bad:
        print(f"error: --set needs KEY=VALUE, got {bad[0]!r}", file=sys.stderr)
        return 2
    dets, missing = make_detectors(names, dict(kv.split("=", 1) for kv in a.set))
    photos = load_photos(a.shared, a.quick, a.max_side)
    located = sum(len(p.tags) for p in photos)
    print(f"{len(photos)} photos, {located} tags located of {located + sum(len(p.unlocated) for p in photos)} truth tags, seed {a.seed}")
    rows = run(dets, levels, a.seed, a.quick, variants, photos)
    print(markdown(rows, missing))
    if a.json:
        a.json.write_text(json.dumps({"argv": sys.argv[1:], "missing": missing, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    apriltag_peer.exit_now(main())  # (no finalisers: pupil-apriltags' may crash)
