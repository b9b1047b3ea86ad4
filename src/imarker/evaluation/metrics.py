"""Accuracy and detection metrics: pose and corner errors, detection matching, Wilson intervals.

All functions are pure and work on numpy arrays and :class:`imarker.types.Detection` objects.
Ground truth is a :class:`TruthMarker` (what the simulator writes in ``Frame.meta["truth"]``,
or what :mod:`imarker.evaluation.recorded` builds from motion-capture poses).

Definitions (the paper's, section 4.2):

- a frame **detects** a marker when a detection carries the marker's id at the marker's place;
- a **false positive** is a detection of a wrong id, or of the right id at a wrong place
  (e.g. decoded from a grid or net in the background);
- "at the place" means the detection's centre lies within ``max_center_px`` of the true centre
  (default: half the true marker's side in pixels).

Example
-------
>>> wilson_interval(16, 18)          # doctest: +ELLIPSIS
(0.67..., 0.96...)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from ..geometry import rvec_to_matrix
from ..types import Detection, ImarkerError

__all__ = [
    "TruthMarker",
    "truth_from_meta",
    "rotation_error_deg",
    "translation_error",
    "corner_rmse",
    "detection_errors",
    "FrameMatch",
    "match_detections",
    "RateEstimate",
    "wilson_interval",
    "rate_estimate",
    "summarize",
    "relative_increase",
]


@dataclass(frozen=True)
class TruthMarker:
    """A marker's true image corners and pose (camera frame).

    corners : (4, 2) float64, px, the marker's own corner order (see :mod:`imarker.types`).
    rvec, tvec : (3,) float64, marker frame -> camera frame (metres), or None when unknown.
    """

    id: int
    corners: np.ndarray
    rvec: np.ndarray | None = None
    tvec: np.ndarray | None = None
    size: float = 0.0

    def __post_init__(self) -> None:
        c = np.asarray(self.corners, dtype=np.float64)
        if c.shape != (4, 2):
            raise ImarkerError(f"truth corners must have shape (4, 2), got {c.shape}")
        object.__setattr__(self, "corners", c)
        for name in ("rvec", "tvec"):
            v = getattr(self, name)
            if v is not None:
                v = np.asarray(v, dtype=np.float64).reshape(-1)
                if v.shape != (3,):
                    raise ImarkerError(f"truth {name} must have 3 values, got {v.shape[0]}")
                object.__setattr__(self, name, v)

    @property
    def center(self) -> np.ndarray:
        return self.corners.mean(axis=0)

    @property
    def side_px(self) -> float:
        return float(np.mean(np.linalg.norm(self.corners - np.roll(self.corners, -1, axis=0), axis=1)))


def _get(obj: Any, key: str, default: Any = None) -> Any:
    if isinstance(obj, Mapping):
        return obj.get(key, default)
    return getattr(obj, key, default)


def truth_from_meta(meta: Mapping[str, Any]) -> list[TruthMarker]:
    """The :class:`TruthMarker` list of a simulated frame (``frame.meta["truth"]``).

    Accepts a list of markers (mappings or objects with ``id``, ``corners`` and ``rvec``/``tvec``
    or a ``pose`` holding them), or a mapping with a ``markers`` list. A frame without truth gives
    an empty list. Raises ImarkerError on an entry without ``id`` or ``corners``.
    """
    truth = meta.get("truth") if isinstance(meta, Mapping) else None
    if truth is None:
        return []
    if isinstance(truth, Mapping):
        truth = truth.get("markers", [])
    out: list[TruthMarker] = []
    for i, m in enumerate(truth):
        mid, corners = _get(m, "id"), _get(m, "corners")
        if mid is None or corners is None:
            raise ImarkerError(f"truth entry {i} needs 'id' and 'corners', got {m!r}")
        pose = _get(m, "pose")
        rvec = _get(m, "rvec", None if pose is None else _get(pose, "rvec"))
        tvec = _get(m, "tvec", None if pose is None else _get(pose, "tvec"))
        out.append(TruthMarker(int(mid), corners, rvec, tvec, float(_get(m, "size", 0.0) or 0.0)))
    return out


def _rotation(r: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(r, dtype=np.float64)
    if a.shape == (3, 3):
        return a
    if a.size == 3:
        return rvec_to_matrix(a)
    raise ImarkerError(f"{name} must be a Rodrigues vector (3,) or a rotation matrix (3, 3), got shape {a.shape}")


def rotation_error_deg(estimate: np.ndarray, truth: np.ndarray) -> float:
    """Angle of the rotation between two orientations, degrees (0-180).

    Each argument is a Rodrigues vector ``(3,)`` or a rotation matrix ``(3, 3)``.
    """
    ra, rb = _rotation(estimate, "estimate"), _rotation(truth, "truth")
    c = (np.trace(ra.T @ rb) - 1.0) / 2.0
    return float(math.degrees(math.acos(max(-1.0, min(1.0, c)))))


def translation_error(estimate: np.ndarray, truth: np.ndarray) -> float:
    """Euclidean distance between two positions (same unit as the input, metres here)."""
    a = np.asarray(estimate, dtype=np.float64).reshape(-1)
    b = np.asarray(truth, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or b.shape != (3,):
        raise ImarkerError(f"estimate and truth must be 3-vectors, got shapes {a.shape} and {b.shape}")
    return float(np.linalg.norm(a - b))


def corner_rmse(found: np.ndarray, truth: np.ndarray) -> float:
    """Root mean square distance between corresponding corners, px.

    ``found`` and ``truth`` are ``(4, 2)`` (or any matching ``(N, 2)``) arrays in the same order.
    """
    a = np.asarray(found, dtype=np.float64)
    b = np.asarray(truth, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or a.shape != b.shape:
        raise ImarkerError(f"found and truth corners must both be (N, 2) arrays, got {a.shape} and {b.shape}")
    if a.shape[0] == 0:
        raise ImarkerError("corner_rmse needs at least one corner")
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def detection_errors(det: Detection, truth: "TruthMarker") -> dict[str, float]:
    """Corner RMSE (px) and, with a pose, translation (mm) and rotation (deg) errors of a match."""
    out = {"corner_rmse_px": corner_rmse(det.corners, truth.corners)}
    if det.pose is not None:
        out["translation_error_mm"] = 1000.0 * translation_error(det.pose.tvec, truth.tvec)
        out["rotation_error_deg"] = rotation_error_deg(det.pose.rvec, truth.rvec)
    return out


@dataclass
class FrameMatch:
    """Detections of one frame matched against its ground truth."""

    matched: list[tuple[Detection, TruthMarker]] = field(default_factory=list)
    false_positives: list[Detection] = field(default_factory=list)
    missed: list[TruthMarker] = field(default_factory=list)

    def detected(self, marker_id: int | None = None) -> bool:
        """True when a (given) true marker was found at its place with its id."""
        return any(marker_id is None or t.id == marker_id for _, t in self.matched)


def match_detections(
    detections: Sequence[Detection], truth: Sequence[TruthMarker], max_center_px: float | None = None
) -> FrameMatch:
    """Match a frame's detections to its true markers (the paper's detection / false-positive rule).

    A detection matches a true marker with the same id whose centre is within ``max_center_px``
    (default: half that marker's side in pixels); each true marker is matched once, to the
    closest candidate. Every other detection is a false positive. Empty inputs give empty lists.
    """
    if max_center_px is not None and not max_center_px > 0:
        raise ImarkerError(f"max_center_px must be > 0 px, got {max_center_px}")
    out = FrameMatch()
    free = list(truth)
    for det in sorted(detections, key=lambda d: d.id):
        best, best_d = None, math.inf
        for t in free:
            if t.id != det.id:
                continue
            tol = max_center_px if max_center_px is not None else 0.5 * t.side_px
            d = float(np.linalg.norm(det.center - t.center))
            if d <= tol and d < best_d:
                best, best_d = t, d
        if best is None:
            out.false_positives.append(det)
        else:
            free.remove(best)
            out.matched.append((det, best))
    out.missed = free
    return out


@dataclass(frozen=True)
class RateEstimate:
    """A proportion ``k / n`` with its Wilson score interval (``low``, ``high``)."""

    k: int
    n: int
    rate: float
    low: float
    high: float

    def to_dict(self) -> dict[str, float | int]:
        return {"k": self.k, "n": self.n, "rate": self.rate, "low": self.low, "high": self.high}


def wilson_interval(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (``z=1.96``: 95 %).

    ``n == 0`` (no trials) gives the uninformative ``(0.0, 1.0)``.
    Raises ImarkerError unless ``0 <= k <= n`` and ``z > 0``.
    """
    if int(k) != k or int(n) != n or not 0 <= k <= n:
        raise ImarkerError(f"wilson_interval needs integers 0 <= k <= n, got k={k}, n={n}")
    if not z > 0:
        raise ImarkerError(f"z must be > 0, got {z}")
    if n == 0:
        return 0.0, 1.0
    p = k / n
    z2 = z * z
    den = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / den
    # rounding can put the bound a hair past p when k is 0 or n
    return max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half))


def rate_estimate(k: int, n: int) -> RateEstimate:
    """``k / n`` with its 95 % Wilson interval (rate 0 when ``n == 0``)."""
    lo, hi = wilson_interval(k, n)
    return RateEstimate(int(k), int(n), (k / n) if n else 0.0, lo, hi)


def summarize(values: Iterable[float]) -> dict[str, float]:
    """``n``, ``mean``, ``median``, ``p95``, ``max`` of finite values (NaN stats when empty)."""
    a = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=np.float64)
    if a.size == 0:
        nan = float("nan")
        return {"n": 0, "mean": nan, "median": nan, "p95": nan, "max": nan}
    return {
        "n": int(a.size),
        "mean": float(a.mean()),
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
    }


def relative_increase(value: float, reference: float) -> float:
    """``(value - reference) / reference`` (NaN when the reference is 0 or not finite)."""
    if not np.isfinite(reference) or reference == 0 or not np.isfinite(value):
        return float("nan")
    return float((value - reference) / reference)
