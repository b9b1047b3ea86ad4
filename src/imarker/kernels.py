"""Compiled inner loops of recognition (numba): the edge-line corner fit and the cell sampler.

These run for every marker and candidate of every frame. As numpy they were dozens of array
operations on small arrays each (the edge fit alone 2-3 ms per frame whatever the number of
markers, as much as OpenCV's contour search on a real 816x612 photo); compiled they are loops over
the samples they need. Samples are bilinear with the border replicated, exact (OpenCV ``remap``
rounds positions to 1/32 px).

:func:`edge_lines`: per quad, side and one of ``points`` positions along the side, a profile is
sampled along the side's outward normal every 0.5 px from ``-search_in`` to ``+search_out`` cells.
The step is chosen on the grey levels as they are (polarity, strongest step of that sign, line-fit
weights) and located on levels linearised as ``255 (v / 255) ** gamma`` (bilinear between
linearised pixels) at the centroid of its gradient: the contiguous samples above ``peak_floor`` of
the gradient's maximum within ``min(peak_px, peak_cells * cell)`` of it. A weighted line is fitted
per side (one round of outlier rejection, against the median residual) and adjacent lines are
intersected.

:func:`cell_levels`: the mean and median grey level of each cell of an n x n marker grid (s x s
samples per cell through each quad's homography); :func:`code_read`: what those levels say against
the expected codes (identity errors, hamming, margin); :func:`reidentify`: the edge fit, its shift
check and the code read of tracked markers in one pass. :func:`inner_spread`: the grey-level spread
inside each quad. :func:`quad_sides` and :func:`clockwise`: the quad geometry every step asks for
(numpy spent ~0.1 ms per call on these few numbers).

The loops live in :mod:`imarker._compiled`, imported on the first call (numba's import costs
~0.4 s, which commands that detect nothing do not pay). They are compiled on first use and cached
on disk (``NUMBA_CACHE_DIR`` chooses where): the first call in a fresh install takes 10-20 s, later
processes load the cached machine code (~0.5 s).
"""

from __future__ import annotations

import math
import signal
import threading
import time
from dataclasses import dataclass, field
from functools import lru_cache
from types import ModuleType

import numpy as np

from .types import ImarkerError, check_image

__all__ = [
    "EdgeFit", "borders_bright", "cell_levels", "code_read", "reidentify", "ippe_square", "rotation_vector", "clockwise", "edge_lines",
    "hsv_outside", "hsv_outside_tiled", "hsv_value",
    "inner_spread", "otsu_split", "box_means", "left_jacobian", "pose_covariances", "quad_sides", "prepare",
    "WARP_POSITION_TOLERANCE", "SUBSAMPLE_FROM_PX", "warp_segment", "warp_difference",
]


@dataclass(frozen=True)
class EdgeFit:
    """Every rule of the edge-line fit, one value (``RecognitionParams.edge_*`` holds them with their
    units and the measurements behind the defaults; :func:`imarker.recognition.edge_fit` builds
    it from them). The defaults here are the fit's plain form: ``gamma`` 1 (no linearisation).
    ``search_in`` and ``gamma`` are the defaults of the calls that may give one per quad."""

    points: int = 14  #: points per side
    search_in: float = 0.5  #: the profile reaches this many cells inside the quad ...
    search_out: float = 0.9  #: ... and this many outside
    gamma: float = 1.0  #: steps located on levels linearised as (v / 255) ** gamma
    peak_px: float = 2.5  #: the step's centroid takes gradient samples within this many px of its peak ...
    peak_floor: float = 0.25  #: ... above this fraction of it ...
    peak_cells: float = 0.3  #: ... and within this many cells
    step_px: float = 0.5  #: spacing of the samples along each normal, px
    min_step: float = 2.0  #: a point's step must exceed this many grey levels ...
    weight_fraction: float = 0.3  #: ... and this fraction of its side's strongest step
    min_points: int = 6  #: points a side needs (a refit after outlier rejection: one fewer)
    outlier_medians: float = 3.125  #: a point is an outlier beyond this many median residuals ...
    outlier_floor_px: float = 0.5  #: ... and beyond this many px

    #: the line-fit rules as the kernels read them (built with the value)
    _rules: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        rules = [self.step_px, self.min_step, self.weight_fraction, self.min_points, self.outlier_medians, self.outlier_floor_px]
        object.__setattr__(self, "_rules", np.array(rules, np.float64))

    def rules(self) -> np.ndarray:
        """The line-fit rules (``step_px`` ... ``outlier_floor_px``) as the float64 array the
        kernels read (built once per value; writable, as their one compiled signature expects)."""
        return self._rules


def edge_lines(
    grey: np.ndarray,
    corners: np.ndarray,
    cell_px: np.ndarray,
    clockwise: np.ndarray,
    dark_inside: np.ndarray | None,
    fit: EdgeFit = EdgeFit(),
    search_in: float | np.ndarray | None = None,
    gamma: float | np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edge-line corners of K quads: (corners (K, 4, 2) float32, ok (K,) bool, dark_inside (K,) bool).

    ``grey`` (H, W) uint8; ``corners`` (K, 4, 2) px in outline order (``clockwise`` (K,) says
    which way round, so the normals point out); ``cell_px`` per quad or one value; ``dark_inside``
    (K,) bool or None (measured per quad); ``fit`` the fit's rules, ``search_in`` and ``gamma``
    per quad or one value where they differ from ``fit``'s. ``ok`` is False where an
    edge was not found (that row holds no usable corners). The parameters are validated by the
    callers (:func:`imarker.recognition.refine_corners_batch`); this checks the arrays.
    """
    c = _checked(grey, corners, "corners")
    k_n = len(c)
    search_in = fit.search_in if search_in is None else search_in
    gamma = fit.gamma if gamma is None else gamma
    if grey.flags.c_contiguous:  # sampled in place (no offset to apply)
        return _call(grey, c, cell_px, clockwise, dark_inside, fit, search_in, gamma)
    cells = np.broadcast_to(np.asarray(cell_px, np.float64), (k_n,))
    s_in = np.broadcast_to(np.asarray(search_in, np.float64), (k_n,))
    reach = float(np.max(np.maximum(s_in, fit.search_out) * cells)) if k_n else 0.0
    g, offset = _contiguous(grey, c, reach + 3.0)
    out, ok, dark = _call(g, c - offset, cells, clockwise, dark_inside, fit, s_in, gamma)
    out += offset.astype(np.float32)
    return out, ok, dark


def _checked(grey: np.ndarray, quads: np.ndarray, name: str) -> np.ndarray:
    """(K, 4, 2) finite float64 quads, after checking that ``grey`` is a (H, W) uint8 image."""
    check_image(grey, "grey", color=False)
    q = _as_quads(quads, name)
    if not math.isfinite(float(q.sum())):  # (a NaN or inf anywhere makes the sum so: one call)
        raise ImarkerError(f"{name} must be finite px; drop the quads with NaN or inf corners first")
    return q


def _as_quads(quads: np.ndarray, name: str = "quads") -> np.ndarray:
    """``quads`` as a C-contiguous (K, 4, 2) float64 array, or an error naming ``name``."""
    q = np.ascontiguousarray(quads, dtype=np.float64)
    if q.ndim != 3 or q.shape[1:] != (4, 2):
        raise ImarkerError(f"{name} must be (K, 4, 2) px, got {q.shape}")
    return q


def _contiguous(grey: np.ndarray, pts: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """``grey`` itself when it is C-contiguous, else (a strided view such as the V of HSV) the
    bounding box of ``pts`` plus ``margin`` px copied contiguous; and the box's (x, y) offset."""
    if grey.flags.c_contiguous:
        return grey, np.zeros(2)
    if pts.size == 0:  # nothing to sample
        return np.zeros((1, 1), np.uint8), np.zeros(2)
    p = pts.reshape(-1, 2)
    x0, y0 = (max(0, int(math.floor(v - margin))) for v in p.min(axis=0))
    x1, y1 = (int(math.ceil(v + margin)) + 1 for v in p.max(axis=0))
    x0, y0 = min(x0, grey.shape[1] - 1), min(y0, grey.shape[0] - 1)
    return np.ascontiguousarray(grey[y0 : max(y1, y0 + 1), x0 : max(x1, x0 + 1)]), np.array([x0, y0], np.float64)


def _vec(v, k_n: int, dt=np.float64) -> np.ndarray:
    """``v`` (one value or K values) as a writable contiguous (K,) array of ``dt`` (the kernels'
    one compiled signature): ``v`` itself when it is one already, else a fresh copy."""
    if isinstance(v, np.ndarray) and v.shape == (k_n,) and v.dtype == dt and v.flags.c_contiguous and v.flags.writeable:
        return v  # (a few us per call saved: the kernels read these, they never write them)
    if np.ndim(v) == 0:
        return np.full(k_n, v, dt)
    return np.array(np.broadcast_to(np.asarray(v, dt), (k_n,)), dt)


def _call(g, c, cell_px, clockwise, dark_inside, fit: EdgeFit, search_in, gamma):
    k_n = len(c)
    given = dark_inside is not None
    dark = _vec(dark_inside if given else False, k_n, np.bool_)
    return _jit()._edge_lines(
        g, c, _vec(cell_px, k_n), _vec(clockwise, k_n, np.bool_), given, dark, _vec(search_in, k_n), float(fit.search_out),
        _vec(gamma, k_n), _t(int(fit.points)), float(fit.peak_px), float(fit.peak_floor), float(fit.peak_cells), fit.rules(),
    )


@lru_cache(maxsize=8)
def _t(points: int) -> np.ndarray:
    """Positions along a side, as fractions of its length (0.12 .. 0.88)."""
    return np.linspace(0.12, 0.88, points)


def cell_levels(grey: np.ndarray, quads: np.ndarray, n: int, s: int, span: float) -> tuple[np.ndarray, np.ndarray]:
    """The grey level of every cell of an n x n marker grid in K quads (corners in marker order):
    the mean and the median of s x s samples over ``span`` of the cell about its centre, through
    the quad's homography; two (K, n*n) arrays, cells row by row. ``grey`` (H, W) uint8."""
    q = _checked(grey, quads, "quads")
    if grey.flags.c_contiguous:  # sampled in place
        return _jit()._cell_levels(grey, q, int(n), int(s), float(span))
    g, offset = _contiguous(grey, q, 2.0)
    return _jit()._cell_levels(g, q - offset, int(n), int(s), float(span))


def code_read(cells: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """What K markers' cell levels (K, n, n) say against the codes they should carry (K, n-2,
    n-2) (1 = white, rotation 0): a (K, 4) float64 array of border errors, code errors, hamming and
    margin (the rules: :func:`imarker.recognition.code_errors` and
    :func:`imarker.recognition.decode_confidence`)."""
    c = np.ascontiguousarray(cells, np.float64)
    b = np.ascontiguousarray(codes, np.uint8)
    if c.ndim != 3 or c.shape[1] != c.shape[2] or c.shape[1] < 3 or b.shape != (c.shape[0], c.shape[1] - 2, c.shape[1] - 2):
        raise ImarkerError(f"cells must be (K, n, n) with n >= 3 and codes (K, n-2, n-2), got {c.shape} and {b.shape}")
    if not math.isfinite(float(c.sum())):
        raise ImarkerError("cells must be finite grey levels")
    return _jit()._code_read(c, b)


def reidentify(
    grey: np.ndarray, predicted: np.ndarray, cell_px: np.ndarray, max_shift: np.ndarray, codes: np.ndarray, fit: EdgeFit,
    samples: int, span: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`edge_lines` (with ``fit``) from K ``predicted`` clockwise quads, the fits that moved no corner more
    than ``max_shift`` (K,) px kept, and :func:`code_read` of their cells (``samples`` squared
    per cell over ``span``) against ``codes`` (K, m, m), in one compiled pass. Returns corners
    (K, 4, 2) float32, ok (K,) bool and the reads (K, 4) (-1 where not ok). Its inputs are
    validated by :func:`imarker.recognition.reidentify_quads`; this checks the arrays."""
    q, k_n = _checked(grey, predicted, "predicted"), len(predicted)
    if not grey.flags.c_contiguous:
        raise ImarkerError("grey must be C-contiguous here (np.ascontiguousarray)")
    return _jit()._reidentify(
        grey, q, _vec(cell_px, k_n), _vec(fit.search_in, k_n), float(fit.search_out), _vec(fit.gamma, k_n), _t(int(fit.points)),
        float(fit.peak_px), float(fit.peak_floor), float(fit.peak_cells), fit.rules(), _vec(max_shift, k_n),
        np.ascontiguousarray(codes, np.uint8), int(samples), float(span),
    )


def rotation_vector(r: np.ndarray) -> np.ndarray:
    """(3,) Rodrigues vector of a (3, 3) rotation matrix, compiled (the pose kernel's own
    conversion; as ``cv2.Rodrigues`` at 0, pi and between)."""
    m = np.asarray(r, dtype=np.float64)
    if m.shape != (3, 3):
        raise ImarkerError(f"r must be a (3, 3) rotation matrix, got shape {m.shape}")
    return _jit()._rotvec(np.ascontiguousarray(m))


def ippe_square(normalized: np.ndarray, pixels: np.ndarray, halves: np.ndarray, kmat: np.ndarray, mirrored: np.ndarray):
    """Both IPPE poses of K squares (see :func:`imarker.pose.square_poses`, which validates the
    inputs): ``normalized`` and ``pixels`` (K, 4, 2) corners, ``halves`` (K,) half sides (m),
    ``kmat`` (3, 3), ``mirrored`` (K,) bool. Returns rvecs and tvecs (K, 2, 3), the pinhole RMS
    reprojection errors (K, 2) px, best first, and ok (K,)."""
    return _jit()._ippe_square(
        np.ascontiguousarray(normalized, np.float64), np.ascontiguousarray(pixels, np.float64),
        np.ascontiguousarray(halves, np.float64), np.ascontiguousarray(kmat, np.float64), np.ascontiguousarray(mirrored, np.bool_),
    )


def pose_covariances(rvecs: np.ndarray, tvecs: np.ndarray, ok: np.ndarray, pose_rvecs: np.ndarray, h: float, sigma: float) -> np.ndarray:
    """(K, 6, 6) pose covariances from the IPPE solutions of each marker's quad and its 8 moved
    copies (see :func:`imarker.pose.pose_covariances`, which validates and builds the inputs)."""
    return _jit()._pose_covariances(
        np.ascontiguousarray(rvecs, np.float64).reshape(-1, 2, 3), np.ascontiguousarray(tvecs, np.float64).reshape(-1, 2, 3),
        np.ascontiguousarray(ok, np.bool_), np.ascontiguousarray(pose_rvecs, np.float64).reshape(-1, 3), float(h), float(sigma),
    )


def left_jacobian(rvec: np.ndarray) -> np.ndarray:
    """(3, 3) SO(3)'s left Jacobian at Rodrigues vector ``rvec`` (the one formula, compiled: the
    covariance kernel uses it too)."""
    r = np.asarray(rvec, np.float64).reshape(3)
    return _jit()._left_jacobian(float(r[0]), float(r[1]), float(r[2]))


def box_means(integral: np.ndarray, corners: np.ndarray, area: np.ndarray, out: np.ndarray) -> None:
    """M box means from a flattened float64 ``integral`` image into ``out`` (M,) float64: box j's
    sum from the integral's entries at ``corners[:, j]`` (4, M) int64 (bottom-right, top-right,
    bottom-left, top-left), over ``area`` (M,) float64."""
    if corners.shape[0] != 4 or corners.dtype != np.int64 or area.shape != (corners.shape[1],) or out.shape != area.shape:
        raise ImarkerError(
            f"corners must be (4, M) int64 with area and out (M,), got {corners.shape} {corners.dtype}, {area.shape}, {out.shape}"
        )
    _jit()._box_means(integral, corners, area, out)


def otsu_split(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Otsu's split of each row of ``cells`` (K, N) (N >= 2 levels): (threshold, low mean, high
    mean), three (K,) float64 arrays (the levels sorted by numpy, ~4x numba's sort of 64 levels;
    every split scored in one compiled pass: the first best split, as ``np.argmax``)."""
    c = np.asarray(cells, np.float64)
    if c.ndim != 2 or c.shape[1] < 2:
        raise ImarkerError(f"cells must be (K, N) with N >= 2 levels, got shape {c.shape}")
    return _jit()._otsu_split(np.sort(c, axis=1))


def inner_spread(grey: np.ndarray, quads: np.ndarray, fraction: float, n: int = 8) -> np.ndarray:
    """(K,) standard deviation of the grey levels of n x n samples over each quad's inner part (the
    quad shrunk about its centre to ``fraction``; bilinear in its four corners). A code has
    contrast inside its quad; a grid or net cell, a blob or a window pane is flat inside."""
    q = _checked(grey, quads, "quads")
    g, offset = _contiguous(grey, q, 2.0)
    return _jit()._inner_spread(g, q - offset, float(fraction), int(n))


def quad_sides(quads: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per quad of (K, 4, 2) corners: mean side (px), shortest side (px), and whether it is convex."""
    return _jit()._quad_sides(_as_quads(quads))


def borders_bright(image: np.ndarray, quads: np.ndarray, cells: int) -> np.ndarray:
    """(K,) bool per quad of (K, 4, 2) corners on a (H, W) uint8 ``image``: its border ring
    (``cells`` across the marker) brighter than the quiet zone half a cell outside
    (:func:`imarker.recognition.corners.borders_are_bright`, one compiled pass)."""
    check_image(image, "image", color=False)
    return _jit()._borders_bright(image, _as_quads(quads), int(cells))


def clockwise(quads: np.ndarray) -> np.ndarray:
    """(K, 4, 2) float64: the quads with their corners in image-clockwise order (y down), as OpenCV
    orders markers (a counter-clockwise quad keeps its first corner and runs the other way)."""
    return _jit()._clockwise(_as_quads(quads))


#: the kernel modules :func:`prepare` loads, by name
_PARTS = ("loops", "masking", "dual_vision")


def prepare(parts: tuple[str, ...] = _PARTS) -> float:
    """Compile the kernels (or load them from the cache) now rather than in the first frame;
    returns the seconds it took (0 when they were ready), for front ends to report apart from the
    per-frame times. ``parts``: which of them, of ``loops`` (:mod:`imarker._compiled`), ``masking``
    (the range test) and ``dual_vision`` (the fused difference)."""
    loaders = {"loops": _jit, "masking": _hsv_jit, "dual_vision": _warp_jit}
    unknown = [p for p in parts if p not in loaders]
    if unknown:
        raise ImarkerError(f"parts must be some of {', '.join(_PARTS)}, got {unknown}")
    if all(loaders[p].cache_info().currsize for p in parts):
        return 0.0
    t0 = time.perf_counter()
    for p in parts:
        loaders[p]()
    return time.perf_counter() - t0


@lru_cache(maxsize=1)
def _jit() -> ModuleType:
    """The compiled loops (:mod:`imarker._compiled`), imported and compiled (or loaded from the
    cache) on first use, all at once (:func:`_compile_guarded`)."""

    def load() -> ModuleType:
        from . import _compiled

        _warm_up(_compiled)
        return _compiled

    return _compile_guarded(load)


@lru_cache(maxsize=1)
def _hsv_jit() -> ModuleType:
    """The masking range test (:mod:`imarker._hsv_range`), loaded as :func:`_jit` (apart:
    the other modes do not compile it)."""

    def load() -> ModuleType:
        from . import _hsv_range

        _hsv_range.outside(np.zeros((2, 2, 3), np.uint8), (35, 50, 40), (95, 255, 255))
        _hsv_range.outside_tiled(np.zeros((2, 2, 3), np.uint8), (35, 50, 40), (95, 255, 255), 4)
        _hsv_range.value(np.zeros((2, 2, 3), np.uint8))
        return _hsv_range

    return _compile_guarded(load)


def hsv_outside(image: np.ndarray, lower: tuple[int, int, int], upper: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`imarker._hsv_range.outside` (validated bounds, C-contiguous BGR image): the
    mask outside the HSV range and V, bit-identical to OpenCV's conversion and ``inRange``."""
    return _hsv_jit().outside(image, lower, upper)


def hsv_outside_tiled(image: np.ndarray, lower: tuple[int, int, int], upper: tuple[int, int, int],
                      tile: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`imarker._hsv_range.outside_tiled` (validated bounds, C-contiguous BGR image, ``tile``
    a positive multiple of 4): the mask tested in full only where a pass over every third row sees
    both sides of the range, V of every pixel, and each tile's verdict."""
    return _hsv_jit().outside_tiled(image, lower, upper, tile)


def hsv_value(image: np.ndarray) -> np.ndarray:
    """:func:`imarker._hsv_range.value` (C-contiguous BGR image): V = max(B, G, R), the V of
    OpenCV's HSV conversion, in one pass (~8x faster than ``cv2.split`` and two ``cv2.max``)."""
    return _hsv_jit().value(image)


@lru_cache(maxsize=1)
def _warp_jit() -> ModuleType:
    """The dual-vision difference (:mod:`imarker._spatial_diff`), loaded as :func:`_jit`."""

    def load() -> ModuleType:
        from . import _spatial_diff

        g = np.zeros((4, 4), np.uint8)
        m = np.array([[-1.0, 0.0, 3.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        _spatial_diff._difference(g, g, m, 1.0, g, 16, 4, 0, 0, 0, 0, 4, 4, g.copy(), g.copy(), np.zeros(1024, np.int64), 2)
        return _spatial_diff

    return _compile_guarded(load)


#: images of this many px or more are histogrammed on every second pixel of every second row
#: (:func:`imarker.postprocess.sample_histogram`; the passes that take the histogram on the way
#: subsample alike)
SUBSAMPLE_FROM_PX = 4096

#: the largest error of :func:`warp_difference`'s sample positions, px: OpenCV's fixed-point
#: warps (before 4.11) quantised positions to 1/32 px, up to 1/64 px off
WARP_POSITION_TOLERANCE = 1.0 / 64


def warp_segment(m: np.ndarray, width: int, height: int, tolerance: float = WARP_POSITION_TOLERANCE) -> int:
    """The segment length (px) :func:`warp_difference` needs for the sample positions of
    ``m`` (first-view px -> second-view px, (3, 3)) over a ``width`` x ``height`` first view to
    stay within ``tolerance`` px; 0 when the kernel does not serve ``m``: the horizon crosses the
    view, sample positions step along a source row by less than 0.5 or more than 1.5 px per pixel
    or across rows by 0.5 px or more (a rig turned by 30 degrees or more, or scaled by half or
    twice), or the segment would be shorter than 16 px (strong perspective)."""
    m = np.asarray(m, np.float64)
    xs = np.array([0.0, width - 1.0, 0.0, width - 1.0])
    ys = np.array([0.0, 0.0, height - 1.0, height - 1.0])
    w = m[2, 0] * xs + m[2, 1] * ys + m[2, 2]
    if not (np.all(w > 0) or np.all(w < 0)) or not np.all(np.isfinite(m)):
        return 0
    # along a row y: s(x) = (a + b x) / (c + d x), s' = (b c - a d) / W^2, s'' = -2 d s' / W;
    # W and b c - a d are linear in x and y: their extremes are at the corners
    c = m[2, 1] * ys + m[2, 2]
    d = m[2, 0]
    slopes, bend = [], 0.0
    for r in (0, 1):
        num = m[r, 0] * c - (m[r, 1] * ys + m[r, 2]) * d
        slopes.append(num / w**2)
        bend = max(bend, 2.0 * abs(d) * float(np.max(np.abs(num))) / float(np.min(np.abs(w))) ** 3)
    sx, sy = slopes
    if not (np.all(sx > 0) or np.all(sx < 0)) or np.any(np.abs(np.abs(sx) - 1.0) >= 0.5) or np.any(np.abs(sy) >= 0.5):
        return 0
    # the chord over L px is off by at most L^2 / 8 |s''| (the kernel moves it half way to the
    # middle's exact value, which halves that where s'' is nearly constant: a bound kept loose)
    n = width if bend == 0 else min(int(math.sqrt(8.0 * tolerance / bend)) + 1, width)
    return n if n >= 16 or n == width else 0


def warp_difference(
    first: np.ndarray, second: np.ndarray, m: np.ndarray, gain: float, valid: np.ndarray, seg: int, width: int,
    origin: tuple[int, int] = (0, 0), source_origin: tuple[int, int] = (0, 0), source_size: tuple[int, int] | None = None,
    histogram: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(aligned, difference, histogram) of the first view's region ``first`` at ``origin`` (x, y)
    of a frame ``width`` px wide: ``aligned`` (H, W) uint8, the second view's grey sampled
    bilinearly at ``m`` (first-view px -> second-view px) with the border's 0 and scaled by
    ``gain`` (saturating); ``difference`` (H, W) uint8, ``|first - aligned|`` where ``valid`` (the
    region's coverage mask, 0/255) is set, 0 elsewhere; with ``histogram``, the (256,) float64
    histogram of the difference that :func:`imarker.postprocess.sample_histogram` takes, else None.
    ``second`` is the second view's grey, or its region at ``source_origin`` of a view
    ``source_size`` (w, h) (default: ``second`` is the whole view) holding every pixel the region
    samples; ``seg`` from :func:`warp_segment` of the whole frame (a region's values are the whole
    frame's there). Arrays are made C-contiguous here (a region is copied); shapes are checked by
    the caller (:class:`imarker.reveal.spatial.SpatialRevealer`)."""
    f = np.ascontiguousarray(first)
    src = np.ascontiguousarray(second)
    v = np.ascontiguousarray(valid)
    sw, sh = (src.shape[1], src.shape[0]) if source_size is None else source_size
    aligned = np.empty(f.shape, np.uint8)
    diff = np.empty(f.shape, np.uint8)
    counts = np.zeros(1024, np.int64)
    hstep = (2 if f.size >= SUBSAMPLE_FROM_PX else 1) if histogram else 0  # (as sample_histogram subsamples)
    _warp_jit()._difference(f, src, np.ascontiguousarray(m, np.float64), float(gain), v, int(seg), int(width),
                            int(origin[0]), int(origin[1]), int(source_origin[0]), int(source_origin[1]), int(sw), int(sh),
                            aligned, diff, counts, hstep)
    return aligned, diff, (counts.reshape(4, 256).sum(axis=0).astype(np.float64) if histogram else None)


def _compile_guarded(load):
    """``load()``, which imports and compiles numba code. In the main thread, SIGINT and SIGTERM
    wait meanwhile: a handler that raises (Ctrl-C, the CLI's SIGTERM) while LLVM runs lands in a
    ctypes callback, where Python ignores the exception and the compilation then fails with a
    traceback. A signal that came is raised again, to the handler it was meant for, once the
    kernels are ready."""
    pending: list[int] = []
    saved = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            handler = signal.getsignal(sig)
            if handler is not None:  # None: installed outside Python, cannot be put back
                saved[sig] = handler
                signal.signal(sig, lambda signum, _frame: pending.append(signum))
    try:
        return load()
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)
        if pending:
            signal.raise_signal(pending[0])


def _warm_up(jit: ModuleType) -> None:
    """Call every kernel once with the argument types the wrappers pass (one compiled signature each)."""
    grey = np.zeros((8, 8), np.uint8)
    quads = np.array([[[1.0, 1.0], [6.0, 1.0], [6.0, 6.0], [1.0, 6.0]]])
    one, yes = np.ones(1), np.ones(1, np.bool_)
    # first: the own quad search (imarker.warmup's helper process) calls it too, and must find it
    # cached rather than compile and save it beside this process
    jit._quad_sides(quads)
    jit._edge_lines(grey, quads, one, yes, False, yes.copy(), one * 0.5, 0.9, one.copy(), _t(14), 2.5, 0.25, 0.3,
                    EdgeFit().rules())
    jit._cell_levels(grey, quads, 6, 3, 0.5)
    jit._reidentify(grey, quads, one, one * 0.5, 0.5, one.copy(), _t(14), 2.5, 0.25, 0.3, EdgeFit().rules(),
                    one * 2.0, np.zeros((1, 4, 4), np.uint8), 3, 0.5)
    jit._code_read(np.zeros((1, 6, 6)), np.zeros((1, 4, 4), np.uint8))
    jit._ippe_square(quads * 0.01, quads, np.ones(1), np.eye(3), np.zeros(1, np.bool_))
    jit._inner_spread(grey, quads, 0.6, 8)
    jit._otsu_split(np.zeros((1, 4)))
    jit._box_means(np.zeros(4), np.zeros((4, 1), np.int64), np.ones(1), np.zeros(1))
    jit._clockwise(quads)
    jit._borders_bright(grey, quads, 7)
    jit._left_jacobian(0.1, 0.2, 0.3)
    jit._pose_covariances(np.zeros((9, 2, 3)), np.ones((9, 2, 3)), np.ones(9, np.bool_), np.zeros((1, 3)), 1e-3, 0.2)
