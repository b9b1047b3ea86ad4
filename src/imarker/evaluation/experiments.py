"""The paper's four experiments (section 4) on simulated scenes that follow its protocol.

- ``pose-vs-angle``: 7 cm markers at 0.6 m, viewing angles 0-75 degrees; printed vs iMarkers
  (static = colour masking, dynamic = temporal subtraction, dual = spatial subtraction with the
  rig's known homography); translation, rotation and corner errors per angle.
- ``range-vs-angle``: per angle and marker, the largest distance at which >= 90 % of N noise
  seeds detect the marker (bisection in log-distance); printed 6 and 7 cm vs 7 cm iMarkers.
- ``low-light``: 6 cm markers at 1 m, 15/10/5/2 lux, grid and net backgrounds; printed marker
  seen by the RGB camera vs IR iMarker under an 850 nm torch; detection and false-positive
  rates (the paper's definitions, :mod:`imarker.evaluation.metrics`) with Wilson intervals.
- ``profile``: the five stage timings per sensor variant at 1024x768, single thread, frames
  read back from PNG files on disk (so acquisition is a real file read and decode).

Every experiment is a function returning an :class:`~imarker.evaluation.report.ExperimentResult`.
Rendering dominates the cost, so conditions are rendered and scored in a process pool
(``workers``); the profile's timings are taken afterwards in this process, alone.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ..fileio import write_image
from ..types import STAGES, ImarkerError
from .metrics import detection_errors, match_detections, rate_estimate, relative_increase, summarize
from .report import ExperimentResult

__all__ = [
    "MARKERS",
    "Condition",
    "score_condition",
    "corner_radial_bias",
    "pose_vs_angle",
    "range_vs_angle",
    "low_light",
    "profile",
    "run_named",
    "EXPERIMENT_FUNCTIONS",
]

#: marker label -> (make_scene setup, variant, pipeline mode)
MARKERS: dict[str, tuple[str, str, str]] = {
    "printed": ("printed", "visible", "printed"),
    "imarker-static": ("static", "visible", "masking"),
    "imarker-dynamic": ("dynamic", "visible", "temporal"),
    "imarker-dual": ("dual", "visible", "spatial"),
    "imarker-uv-static": ("static", "uv", "thresholding"),
    "imarker-ir": ("static", "ir", "thresholding"),
}

_FULL = {"width": 1024, "height": 768}
_QUICK = {"width": 512, "height": 384}


@dataclass(frozen=True)
class Condition:
    """One scene condition to render ``frames`` frames of and score (picklable job)."""

    marker: str  #: a key of MARKERS
    scene: dict[str, Any]  #: make_scene keyword arguments (setup/variant come from MARKERS)
    frames: int
    seed: int
    labels: dict[str, Any] = field(default_factory=dict)
    stop_after_failures: int | None = None  #: stop early once this many frames missed


def _make(cond: Condition):
    from ..config import PipelineConfig
    from ..pipeline import Pipeline
    from ..rig import RigCalibration
    from ..sim import make_scene, pair_homography

    setup, variant, mode = MARKERS[cond.marker]
    kw = dict(cond.scene)
    exposure = kw.pop("exposure_ms", None)
    scene = make_scene(setup, variant, **kw)
    if exposure is not None:
        # a locked exposure (what an IR landing camera with its own torch uses), gain 1
        scene = scene.replace(camera=dataclasses.replace(scene.camera, exposure_ms=float(exposure), gain=1.0))
    size = float(cond.scene.get("size", 0.07))
    cfg = PipelineConfig(mode=mode, marker={"size": size})
    rig = None
    if mode == "spatial":
        w, h = scene.camera.width, scene.camera.height
        rig = RigCalibration(pair_homography(scene.setup, w), (w, h), (w, h), mirrored=True)
    return scene, Pipeline(cfg, intrinsics=scene.camera.intrinsics(), rig=rig)


def _frame_row(res, truth, cond: Condition, k: int) -> dict[str, Any]:
    from .metrics import TruthMarker

    tm = [TruthMarker(m.id, m.corners, m.rvec, m.tvec, m.size) for m in truth.markers]
    m = match_detections(res.detections, tm)
    row: dict[str, Any] = {**cond.labels, "frame": k, "skipped": bool(res.skipped), "detected": m.detected(),
                           "false_positive": bool(m.false_positives)}
    if m.matched:
        det, tru = m.matched[0]
        row.update(detection_errors(det, tru))
        row["corner_bias_px"] = corner_radial_bias(det.corners, tru.corners)
        if det.pose is not None and tru.tvec is not None:
            # signed error of the distance to the marker (positive: estimated too far)
            row["depth_error_mm"] = 1000.0 * float(np.linalg.norm(det.pose.tvec) - np.linalg.norm(tru.tvec))
    return row


def corner_radial_bias(corners: np.ndarray, truth: np.ndarray) -> float:
    """Mean signed offset (px) of detected corners along the outward diagonal from the true
    centre: negative when the marker is found smaller than it is (which a pose solver turns into
    a depth error of about ``distance * 2 * bias / side``)."""
    c = np.asarray(corners, float).reshape(4, 2)
    t = np.asarray(truth, float).reshape(4, 2)
    out = t - t.mean(axis=0)
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    return float(np.mean(np.sum((c - t) * out, axis=1)))


def score_condition(cond: Condition) -> list[dict[str, Any]]:
    """Render and score one condition; one row per scored frame.

    A temporal (dynamic) condition renders one extra leading frame, the reference of the first
    difference, which is not scored. Runs single-threaded (module-level: a pool job).
    """
    import cv2

    from ..sim import render_sequence
    from ..types import Frame

    cv2.setNumThreads(1)
    scene, pipe = _make(cond)
    lead = 1 if MARKERS[cond.marker][2] == "temporal" else 0
    rows: list[dict[str, Any]] = []
    misses = 0
    for k, r in enumerate(render_sequence(scene, cond.frames + lead, rng=cond.seed)):
        tr = r.truth
        res = pipe.process(Frame(r.image, index=k, timestamp=tr.timestamp, second=r.second, polarization=tr.polarization))
        if k < lead:
            continue
        row = _frame_row(res, tr, cond, k - lead)
        rows.append(row)
        misses += not row["detected"]
        if cond.stop_after_failures is not None and misses >= cond.stop_after_failures:
            break
    return rows


def _pool_map(fn: Callable, jobs: Sequence[Any], workers: int) -> list[Any]:
    if workers <= 1 or len(jobs) <= 1:
        return [fn(j) for j in jobs]
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        return list(pool.map(fn, jobs))


def _workers(workers: int | None) -> int:
    if workers is not None and workers < 1:
        raise ImarkerError(f"workers must be >= 1, got {workers}")
    return workers or multiprocessing.cpu_count()


def _mean(rows: list[dict], key: str) -> float:
    return summarize(r.get(key) for r in rows)["mean"]


# ------------------------------------------------------------------------------ pose vs angle

PAPER_POSE = [
    {"angle_deg": a, "printed_m": p, "ssv_m": s, "ssv_increase": si, "dsv_m": d, "dsv_increase": di}
    for a, p, s, si, d, di in [
        (0, 0.155, 0.160, "+3.2%", 0.161, "+3.9%"),
        (15, 0.191, 0.196, "+2.6%", 0.194, "+1.6%"),
        (30, 0.208, 0.211, "+1.4%", 0.214, "+2.9%"),
        (45, 0.214, 0.218, "+1.9%", 0.220, "+2.8%"),
        (60, 0.228, 0.231, "+1.3%", 0.234, "+2.6%"),
        (75, 0.235, 0.238, "+1.3%", 0.241, "+2.6%"),
    ]
]


def pose_vs_angle(frames: int | None = None, seed: int = 0, quick: bool = False, workers: int | None = None,
                  angles: Sequence[float] | None = None) -> ExperimentResult:
    """Pose error vs viewing angle for 7 cm markers at 0.6 m: printed vs static/dynamic/dual iMarkers
    (``angles`` in degrees overrides the protocol's 0-75 in 15 degree steps)."""
    t0 = time.perf_counter()
    n = frames or (3 if quick else 20)
    if n < 1:
        raise ImarkerError(f"frames must be >= 1, got {n}")
    angles = list(angles) if angles is not None else ([0, 40, 75] if quick else list(range(0, 76, 15)))
    markers = ["printed", "imarker-static", "imarker-dynamic"]
    if not quick:
        markers.append("imarker-dual")
    size = dict(_QUICK if quick else _FULL)
    jobs = [
        Condition(m, {**size, "distance": 0.6, "angle": float(a), "size": 0.07}, n, seed + 1000 * i + j, {"marker": m, "angle_deg": a})
        for i, a in enumerate(angles)
        for j, m in enumerate(markers)
    ]
    per_frame = [row for rows in _pool_map(score_condition, jobs, _workers(workers)) for row in rows]
    table = []
    for a in angles:
        ref: dict[str, float] = {}
        for m in markers:
            rs = [r for r in per_frame if r["marker"] == m and r["angle_deg"] == a]
            det = rate_estimate(sum(r["detected"] for r in rs), len(rs))
            row = {
                "angle_deg": a, "marker": m, "frames": len(rs), "detection_rate": det.rate,
                "translation_error_mm": _mean(rs, "translation_error_mm"),
                "translation_median_mm": summarize(r.get("translation_error_mm") for r in rs)["median"],
                "rotation_error_deg": _mean(rs, "rotation_error_deg"),
                "corner_rmse_px": _mean(rs, "corner_rmse_px"),
                "corner_bias_px": _mean(rs, "corner_bias_px"),
                "depth_error_mm": _mean(rs, "depth_error_mm"),
            }
            if m == "printed":
                ref = row
            row["translation_increase_pct"] = 100 * relative_increase(row["translation_error_mm"], ref["translation_error_mm"])
            row["rotation_increase_pct"] = 100 * relative_increase(row["rotation_error_deg"], ref["rotation_error_deg"])
            table.append(row)
    cols = [("angle_deg", "angle (deg)", "d"), ("marker", "marker", ""), ("detection_rate", "detected", ".2f"),
            ("translation_error_mm", "transl. err (mm, mean)", ".2f"), ("translation_median_mm", "median", ".2f"),
            ("rotation_error_deg", "rot. err (deg)", ".2f"), ("corner_rmse_px", "corner RMSE (px)", ".3f"),
            ("corner_bias_px", "corner bias (px)", "+.3f"), ("depth_error_mm", "depth err (mm)", "+.2f"),
            ("translation_increase_pct", "transl. vs printed (%)", "+.1f"), ("rotation_increase_pct", "rot. vs printed (%)", "+.1f")]
    return ExperimentResult(
        name="pose-vs-angle",
        title="Pose error vs viewing angle",
        description=f"7 cm markers, 0.6 m from a {size['width']}x{size['height']} RealSense-like camera (69 deg HFOV), "
        f"{n} frames per angle and marker; errors are means over frames where the marker was detected at its place. "
        "Dual uses the rig's known homography.",
        tables={"pose": table},
        columns={"pose": cols},
        paper=PAPER_POSE,
        paper_note="The paper's values are 'mean pose estimation error (in meters)' of 7 cm markers with OptiTrack "
        "ground truth (Table tbl_pose); SSV = static single-vision, DSV = dynamic single-vision; brackets: relative "
        "increase over printed. Their absolute numbers include the mocap-to-camera calibration; compare trends and "
        "relative increases, not magnitudes.",
        params={"frames": n, "seed": seed, "angles": angles, **size},
        seconds=time.perf_counter() - t0,
    )


# ------------------------------------------------------------------------------ range vs angle


@dataclass(frozen=True)
class RangeJob:
    marker: str
    size: float
    angle: float
    seeds: int
    seed: int
    resolution: float
    image: dict[str, int]


def _rate_at(job: RangeJob, distance: float) -> tuple[int, int]:
    """Detected seeds out of seeds tried at ``distance``; stops once 90 % is out of reach."""
    allowed = job.seeds - math.ceil(0.9 * job.seeds)
    ok = tried = 0
    for s in range(job.seeds):
        cond = Condition(job.marker, {**job.image, "distance": distance, "angle": job.angle, "size": job.size}, 1,
                         job.seed + 7919 * s)
        rows = score_condition(cond)
        tried += 1
        ok += bool(rows and rows[0]["detected"])
        if tried - ok > allowed:
            break
    return ok, tried


def range_search(job: RangeJob) -> dict[str, Any]:
    """Bisection in log-distance for the largest distance with >= 90 % of seeds detected.

    The bracket starts from a pixel-size guess (side ~12 px) and widens until its low end passes
    and its high end fails; it is then halved until hi/lo < 1 + resolution. Returns the passing
    distance (``max_range_m``) and the bracket (``range_low_m``, ``range_high_m``).
    """
    from ..sim import CameraSpec

    cam = CameraSpec(width=job.image["width"], height=job.image["height"])
    fx = cam.intrinsics().fx
    guess = fx * job.size * math.sqrt(max(0.2, math.cos(math.radians(job.angle)))) / 12.0

    def passes(d: float) -> bool:
        return _rate_at(job, d)[0] >= math.ceil(0.9 * job.seeds)

    lo, hi = guess / 2.0, guess * 1.5
    probes = 0
    while not passes(lo):
        probes += 1
        hi, lo = lo, lo / 2.0
        if lo < 0.1:
            return {"marker": job.marker, "size_m": job.size, "angle_deg": job.angle, "max_range_m": 0.0,
                    "range_low_m": 0.0, "range_high_m": hi, "probes": probes}
    while passes(hi):
        probes += 1
        lo, hi = hi, hi * 2.0
    while hi / lo > 1.0 + job.resolution:
        probes += 1
        mid = math.sqrt(lo * hi)
        if passes(mid):
            lo = mid
        else:
            hi = mid
    return {"marker": job.marker, "size_m": job.size, "angle_deg": job.angle, "max_range_m": lo,
            "range_low_m": lo, "range_high_m": hi, "probes": probes}


def range_vs_angle(frames: int | None = None, seed: int = 0, quick: bool = False, workers: int | None = None,
                   angles: Sequence[float] | None = None, resolution: float | None = None) -> ExperimentResult:
    """Largest distance with >= 90 % detection over N noise seeds, per angle and marker (``angles``,
    degrees, and the bisection's relative ``resolution`` override the protocol's)."""
    t0 = time.perf_counter()
    n = frames or (4 if quick else 10)
    if n < 1:
        raise ImarkerError(f"frames must be >= 1, got {n}")
    angles = list(angles) if angles is not None else ([0, 60] if quick else list(range(0, 76, 15)))
    kinds = [("printed-6cm", "printed", 0.06), ("printed-7cm", "printed", 0.07), ("imarker-static-7cm", "imarker-static", 0.07)]
    if not quick:
        kinds.append(("imarker-dynamic-7cm", "imarker-dynamic", 0.07))
    image = dict(_QUICK if quick else _FULL)
    res = resolution if resolution is not None else (0.08 if quick else 0.03)
    if not 0 < res < 1:
        raise ImarkerError(f"resolution must be in (0, 1), got {res}")
    jobs = [RangeJob(m, s, float(a), n, seed + 31 * i, res, image) for i, a in enumerate(angles) for _, m, s in kinds]
    found = _pool_map(range_search, jobs, _workers(workers))
    label = {(m, s): name for name, m, s in kinds}
    table = [{"marker": label[(r["marker"], r["size_m"])], **{k: v for k, v in r.items() if k != "marker"}} for r in found]
    notes = []
    by = {(r["marker"], r["angle_deg"]): r["max_range_m"] for r in table}
    def mean_diff(a: str, b: str) -> float:
        return float(np.mean([abs(by[(a, x)] - by[(b, x)]) for x in angles if (a, x) in by and (b, x) in by])) * 100
    if not quick:
        diff = mean_diff("imarker-static-7cm", "imarker-dynamic-7cm")
        notes.append(f"ours: |static - dynamic| iMarker range differs by {diff:.1f} cm on average "
                     "(paper: 3-7 cm, average 4.82 cm)")
    notes.append(f"ours: |iMarker 7 cm - printed 6 cm| averages {mean_diff('imarker-static-7cm', 'printed-6cm'):.1f} cm "
                 "(paper: 4.12-6.39 cm, average 4.24 cm)")
    cols = [("angle_deg", "angle (deg)", "g"), ("marker", "marker", ""), ("max_range_m", "max range (m)", ".2f"),
            ("range_low_m", "bracket low", ".2f"), ("range_high_m", "bracket high", ".2f"), ("probes", "probes", "d")]
    return ExperimentResult(
        name="range-vs-angle",
        title="Maximum detection range vs viewing angle",
        description=f"{image['width']}x{image['height']} camera; a distance passes when >= 90 % of {n} independently seeded "
        "renders (noise, background) detect the marker at its place. The band is the final bisection bracket "
        f"(relative resolution {res:.0%}).",
        tables={"range": sorted(table, key=lambda r: (r["angle_deg"], r["marker"]))},
        columns={"range": cols},
        paper=[{"claim": "range falls with viewing angle", "paper": "all scenarios"},
               {"claim": "static vs dynamic iMarker (7 cm)", "paper": "3-7 cm apart, mean 4.82 cm"},
               {"claim": "iMarker 7 cm vs printed 6 cm", "paper": "4.12-6.39 cm apart, mean 4.24 cm"},
               {"claim": "printed 7 cm vs iMarker 7 cm", "paper": "printed always farther"}],
        paper_note="The paper gives its ranges as a figure without a table; these are its stated differences.",
        notes=notes,
        params={"seeds": n, "seed": seed, "angles": angles, **image},
        seconds=time.perf_counter() - t0,
    )


# ------------------------------------------------------------------------------ low light

PAPER_LOW_LIGHT = [
    {"lux": "15", "printed_detection": "0.72 (13/18)", "ir_detection": "0.89 (16/18)", "printed_fp": "0.17 (3/18)", "ir_fp": "0.06 (1/18)"},
    {"lux": "10", "printed_detection": "0.50 (9/18)", "ir_detection": "0.83 (15/18)", "printed_fp": "0.33 (6/18)", "ir_fp": "0.11 (2/18)"},
    {"lux": "5", "printed_detection": "0.11 (2/18)", "ir_detection": "0.83 (15/18)", "printed_fp": "0.33 (6/18)", "ir_fp": "0.17 (3/18)"},
    {"lux": "<=5 (ours: 2)", "printed_detection": "0.06 (1/18)", "ir_detection": "0.78 (14/18)",
     "printed_fp": "0.44 (8/18)", "ir_fp": "0.17 (3/18)"},
]


#: locked IR exposure: auto-exposure on the dark far background saturates the torch-lit marker at 1 m
_IR_EXPOSURE_MS = 8.0


#: the extra (not the paper's) low-light row: camera motion, px per frame at 1024 px wide (UAV hover jitter)
_LOW_LIGHT_MOTION_PX = 6.0

#: illuminance levels: the paper's 15/10/5 and "<= 5" (2), then 1 and 0.5 lux, where the still
#: simulated RGB camera finally loses the printed marker
_LOW_LIGHT_LEVELS = [15.0, 10.0, 5.0, 2.0, 1.0, 0.5]


def low_light(frames: int | None = None, seed: int = 0, quick: bool = False, workers: int | None = None,
              levels: Sequence[float] | None = None) -> ExperimentResult:
    """Detection and false-positive rates of printed (RGB) vs IR iMarkers per lux level.

    The paper's protocol: still camera (``protocol="still"``); an extra row per level repeats
    it with the camera moving ``_LOW_LIGHT_MOTION_PX`` px per frame (``protocol="moving"``).
    """
    t0 = time.perf_counter()
    n = frames or (4 if quick else 50)
    if n < 1:
        raise ImarkerError(f"frames must be >= 1, got {n}")
    levels = [float(v) for v in levels] if levels is not None else ([15.0, 0.5] if quick else list(_LOW_LIGHT_LEVELS))
    protocols = ["still"] if quick else ["still", "moving"]
    image = dict(_FULL)  # the protocol fixes the marker at ~42 px: keep full size even when quick
    chunk = 10
    jobs = []
    for pi, proto in enumerate(protocols):
        for li, lux in enumerate(levels):
            for mi, m in enumerate(["printed", "imarker-ir"]):
                done = 0
                c = 0
                while done < n:
                    k = min(chunk, n - done)
                    bg = ("grid", "net")[c % 2]
                    # small pose changes between chunks (the marker re-placed in front of the tripod)
                    angle = float((c * 7) % 25)
                    kw = {**image, "distance": 1.0, "angle": angle, "size": 0.06, "lux": lux, "background": bg}
                    if proto == "moving":
                        kw["motion"] = _LOW_LIGHT_MOTION_PX * image["width"] / 1024.0  # same angular motion at any size
                    if m == "imarker-ir":
                        kw["exposure_ms"] = _IR_EXPOSURE_MS
                    jobs.append(Condition(m, kw, k, seed + 1000000 * pi + 100000 * li + 1000 * mi + c,
                                          {"marker": m, "lux": lux, "background": bg, "protocol": proto}))
                    done += k
                    c += 1
    per_frame = [row for rows in _pool_map(score_condition, jobs, _workers(workers)) for row in rows]
    table = []
    for proto in protocols:
        for lux in levels:
            for m in ["printed", "imarker-ir"]:
                rs = [r for r in per_frame if r["marker"] == m and r["lux"] == lux and r["protocol"] == proto]
                det = rate_estimate(sum(r["detected"] for r in rs), len(rs))
                fp = rate_estimate(sum(r["false_positive"] for r in rs), len(rs))
                table.append({"protocol": proto, "lux": lux, "marker": m, "frames": len(rs), "detection_rate": det.rate,
                              "detection_low": det.low, "detection_high": det.high, "detected": det.k,
                              "false_positive_rate": fp.rate, "false_positive_low": fp.low, "false_positive_high": fp.high,
                              "false_positives": fp.k})
    cols = [("protocol", "camera", ""), ("lux", "lux", "g"), ("marker", "marker", ""), ("frames", "frames", "d"),
            ("detection_rate", "detection rate", ".2f"), ("detection_low", "95 % low", ".2f"),
            ("detection_high", "95 % high", ".2f"), ("false_positive_rate", "false-positive rate", ".2f"),
            ("false_positive_low", "95 % low", ".2f"), ("false_positive_high", "95 % high", ".2f")]
    return ExperimentResult(
        name="low-light",
        title="Detection under low light",
        description=f"6 cm markers at 1 m (viewing angle 0-21 deg), {n} frames per level and marker, half in front of a grid "
        "and half in front of a net background, the camera still (the paper's protocol). Extra rows (camera = moving, not "
        f"the paper's protocol): the camera moves {_LOW_LIGHT_MOTION_PX:g} px per frame, so the RGB exposure, which "
        "grows as the light falls, smears the printed marker. Printed: RGB camera, plain ArUco. IR iMarker: IR camera, "
        f"850 nm torch, thresholding, exposure locked at {_IR_EXPOSURE_MS:g} ms (auto-exposure on the dark background "
        "saturates the torch-lit marker). Levels below the paper's (1 and 0.5 lux) show where the still simulated camera "
        "loses the printed marker. A frame detects when the right id is found at the right place; a frame has a false "
        "positive when any detection has a wrong id or a wrong place. Intervals: 95 % Wilson.",
        tables={"low_light": table},
        columns={"low_light": cols},
        paper=PAPER_LOW_LIGHT,
        paper_note="The paper: 18 frames per level, 6 cm markers at 1 m, RealSense RGB vs IR camera with an Ultrafire "
        "A100-IR torch (Table tab_low_light_benchmark).",
        params={"frames": n, "seed": seed, "levels": levels, "protocols": protocols, **image},
        seconds=time.perf_counter() - t0,
    )


# ------------------------------------------------------------------------------ profile

PAPER_PROFILE = [
    {"variant": "UV SV static", "acquisition": 11, "preprocessing": 2, "processing": 3, "postprocessing": 3, "recognition": 2, "sum": 21},
    {"variant": "visible SV static", "acquisition": 15,
     "preprocessing": 7, "processing": 23, "postprocessing": 9, "recognition": 2, "sum": 56},
    {"variant": "visible SV dynamic", "acquisition": 13,
     "preprocessing": 9, "processing": 29, "postprocessing": 8, "recognition": 3, "sum": 62},
    {"variant": "DV (cube BS)", "acquisition": 32, "preprocessing": 14, "processing": 39, "postprocessing": 4, "recognition": 2, "sum": 91},
    {"variant": "DV (plate BS)", "acquisition": 36,
     "preprocessing": 19, "processing": 42, "postprocessing": 5, "recognition": 3, "sum": 105},
]

#: profile variant -> marker key of MARKERS
PROFILE_VARIANTS = {"UV static": "imarker-uv-static", "visible static": "imarker-static", "visible dynamic": "imarker-dynamic",
                    "dual": "imarker-dual"}


def _render_to_disk(args: tuple[str, dict, int, int, str]) -> str:
    """Render a sequence as PNG files (``first/`` and, for pairs, ``second/``) under ``folder``."""
    import cv2

    from ..sim import make_scene, render_sequence

    cv2.setNumThreads(1)
    marker, scene_kw, n, seed, folder = args
    setup, variant, _ = MARKERS[marker]
    scene = make_scene(setup, variant, **scene_kw)
    root = Path(folder)
    (root / "first").mkdir(parents=True, exist_ok=True)
    for k, r in enumerate(render_sequence(scene, n, rng=seed)):
        write_image(root / "first" / f"{k:05d}.png", r.image)
        if r.second is not None:
            (root / "second").mkdir(exist_ok=True)
            write_image(root / "second" / f"{k:05d}.png", r.second)
    return folder


def profile_variant(marker: str, folder: Path, scene_kw: dict, warmup: int = 2) -> list[dict[str, float]]:
    """Stage timings (ms) of every processed frame read from ``folder`` (single thread)."""
    import cv2

    from ..sources import open_source

    _, pipe = _make(Condition(marker, scene_kw, 0, 0))
    second = folder / "second"
    spec: Any = [str(folder / "first"), str(second)] if second.is_dir() else str(folder / "first")
    previous = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with open_source(spec, pair=second.is_dir()) as src:
            out = [r.timings.to_dict() for r in pipe.run(src) if not r.skipped]
    finally:
        cv2.setNumThreads(previous)
    return out[warmup:]


def profile(frames: int | None = None, seed: int = 0, quick: bool = False, workers: int | None = None) -> ExperimentResult:
    """Median and p95 of the five stage timings per sensor variant (1024x768, single thread, from disk)."""
    t0 = time.perf_counter()
    n = frames or (6 if quick else 60)
    if n < 1:
        raise ImarkerError(f"frames must be >= 1, got {n}")
    scene_kw = {**_FULL, "distance": 0.5, "angle": 0.0, "size": 0.07}
    table = []
    with tempfile.TemporaryDirectory(prefix="imarker-profile-") as tmp:
        jobs = [(m, scene_kw, n + 3, seed + i, str(Path(tmp) / m)) for i, m in enumerate(PROFILE_VARIANTS.values())]
        _pool_map(_render_to_disk, jobs, _workers(workers))
        for name, m in PROFILE_VARIANTS.items():
            timings = profile_variant(m, Path(tmp) / m, scene_kw)
            row: dict[str, Any] = {"variant": name, "mode": MARKERS[m][2], "frames": len(timings)}
            for stage in (*STAGES, "total"):
                vals = [sum(t.values()) if stage == "total" else t[stage] for t in timings]
                s = summarize(vals)
                row[f"{stage}_median_ms"] = s["median"]
                row[f"{stage}_p95_ms"] = s["p95"]
            table.append(row)
    cols = [("variant", "variant", ""), ("frames", "frames", "d")] + [
        (f"{s}_{q}_ms", f"{s} {q}", ".2f") for s in (*STAGES, "total") for q in ("median", "p95")
    ]
    return ExperimentResult(
        name="profile",
        title="Per-stage timing per sensor variant",
        description=f"7 cm iMarker facing the camera at 0.5 m, 1024x768, {n} frames per variant rendered to PNG and read "
        "back from disk (acquisition = file read + PNG decode; a pair reads two files), cv2.setNumThreads(1), the first "
        "two processed frames dropped as warm-up. Dual uses the rig's known homography. Milliseconds.",
        tables={"profile": table},
        columns={"profile": cols},
        paper=PAPER_PROFILE,
        paper_note="The paper's Table tbl_profiling: averages over 40 frames, ms, on their CPU with live cameras "
        "(acquisition includes the camera driver).",
        params={"frames": n, "seed": seed},
        seconds=time.perf_counter() - t0,
    )


#: experiment name -> function(frames, seed, quick, workers) -> ExperimentResult
EXPERIMENT_FUNCTIONS: dict[str, Callable[..., ExperimentResult]] = {
    "pose-vs-angle": pose_vs_angle,
    "range-vs-angle": range_vs_angle,
    "low-light": low_light,
    "profile": profile,
}


def run_named(
    name: str, frames: int | None = None, seed: int = 0, quick: bool = False, workers: int | None = None
) -> list[ExperimentResult]:
    """Run one experiment by name, or ``"all"`` (every experiment, in the paper's order)."""
    if name == "all":
        return [fn(frames=frames, seed=seed, quick=quick, workers=workers) for fn in EXPERIMENT_FUNCTIONS.values()]
    if name not in EXPERIMENT_FUNCTIONS:
        raise ImarkerError(f"unknown experiment {name!r}; valid: {', '.join(EXPERIMENT_FUNCTIONS)}, all")
    return [EXPERIMENT_FUNCTIONS[name](frames=frames, seed=seed, quick=quick, workers=workers)]
