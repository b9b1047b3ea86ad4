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
samples per cell through each quad's homography). :func:`inner_spread`: the grey-level spread inside each quad.

Compiled on first use and cached on disk (``NUMBA_CACHE_DIR`` chooses where): the first call in a
fresh install takes some seconds, later processes load the cached machine code.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numba import njit

from .types import ImarkerError

__all__ = ["cell_levels", "clockwise", "edge_lines", "inner_spread", "quad_sides"]

_STEP = 0.5  # px between profile samples
_IDENT = np.arange(256).astype(np.float64)  # the identity level table


@njit(cache=True, nogil=True, error_model="numpy")
def _bilinear(img: np.ndarray, lut: np.ndarray, x: float, y: float) -> float:
    """Bilinear sample of lut[img] at (x, y), indices clamped to the image (BORDER_REPLICATE)."""
    h, w = img.shape
    xf, yf = math.floor(x), math.floor(y)
    fx, fy = x - xf, y - yf
    x0, y0 = int(xf), int(yf)
    x1, y1 = min(max(x0 + 1, 0), w - 1), min(max(y0 + 1, 0), h - 1)
    x0, y0 = min(max(x0, 0), w - 1), min(max(y0, 0), h - 1)
    top = lut[img[y0, x0]] * (1.0 - fx) + lut[img[y0, x1]] * fx
    bottom = lut[img[y1, x0]] * (1.0 - fx) + lut[img[y1, x1]] * fx
    return top * (1.0 - fy) + bottom * fy


@njit(cache=True, nogil=True, error_model="numpy")
def _fit(wt: np.ndarray, t: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Weighted least-squares line y = slope t + icpt over one side's points."""
    sw = st = sy = stt = sty = 0.0
    for m in range(len(t)):
        sw += wt[m]
        st += wt[m] * t[m]
        sy += wt[m] * y[m]
        stt += wt[m] * t[m] * t[m]
        sty += wt[m] * t[m] * y[m]
    sw = max(sw, 1e-9)
    det = sw * stt - st * st
    slope = (sw * sty - st * sy) / det if abs(det) > 1e-9 else 0.0
    return slope, (sy - slope * st) / sw


@njit(cache=True, nogil=True, error_model="numpy")
def _gradients(grey, c, nx, ny, lo, ns, tt, lut, linear):
    """Central-difference gradients of every normal profile of one quad, (4, M, ns) twice: on the
    grey levels as they are and on ``lut`` of them (the same when not ``linear``); 0 at the ends."""
    points = len(tt)
    gp = np.zeros((4, points, ns))
    gl = np.zeros((4, points, ns))
    prof, lin = np.empty(ns), np.empty(ns)
    for e in range(4):
        ax, ay = c[e, 0], c[e, 1]
        dx, dy = c[(e + 1) % 4, 0] - ax, c[(e + 1) % 4, 1] - ay
        for m in range(points):
            px, py = ax + tt[m] * dx, ay + tt[m] * dy
            for s in range(ns):
                off = lo + _STEP * s
                x, y = px + off * nx[e], py + off * ny[e]
                prof[s] = _bilinear(grey, _IDENT, x, y)
                lin[s] = _bilinear(grey, lut, x, y) if linear else prof[s]
            for s in range(1, ns - 1):
                gp[e, m, s] = 0.5 * (prof[s + 1] - prof[s - 1])
                gl[e, m, s] = 0.5 * (lin[s + 1] - lin[s - 1])
    return gp, gl


@njit(cache=True, nogil=True, error_model="numpy")
def _dark_inside(gp):
    """The polarity whose strongest steps are stronger along the sides: dark inside when rising."""
    up = down = 0.0
    for e in range(gp.shape[0]):
        for m in range(gp.shape[1]):
            mx, mn = 0.0, 0.0
            for s in range(gp.shape[2]):
                mx, mn = max(mx, gp[e, m, s]), min(mn, gp[e, m, s])
            up += mx
            down -= mn
    return up >= down


@njit(cache=True, nogil=True, error_model="numpy")
def _step_at(gp, gl, sign, half, reach, peak_floor):
    """One profile: the strongest step of ``sign`` on ``gp`` (index j, strength), and the centroid
    of the ``gl`` gradient's lobe around its maximum within ``half`` samples of j (sample units)."""
    ns = len(gp)
    j, best = 0, -np.inf
    for s in range(1, ns - 1):
        if sign * gp[s] > best:
            j, best = s, sign * gp[s]
    jc, top = j, -1.0
    for i in range(j - half, j + half + 1):
        v = max(sign * gl[i], 0.0) if 0 <= i < ns else 0.0
        if v > top:
            jc, top = i, v
    floor = peak_floor * top
    tot = mom = 0.0
    if top >= floor:  # the contiguous samples above the floor, within reach of the peak
        for direction in (1, -1):
            for w in range(0 if direction == 1 else -1, direction * (half + 1), direction):
                i = jc + w
                v = max(sign * gl[i], 0.0) if 0 <= i < ns else 0.0
                if v < floor or abs(w) > reach + 1e-9:
                    break
                tot += v
                mom += v * i
    centre = mom / tot if tot > 1e-9 else float(j)
    return centre, sign * gp[j]


@njit(cache=True, nogil=True, error_model="numpy")
def _side_lines(ys, g1, length, tt):
    """Weighted line fits (slope, intercept) of the four sides' step positions ``ys`` (4, M): weights
    from the step strengths ``g1``, one round of outlier rejection; and whether enough points held."""
    points = len(tt)
    wgt = np.zeros((4, points))
    keep = np.zeros((4, points))
    tpos = np.empty((4, points))
    slope, icpt = np.empty(4), np.empty(4)
    good = refit = True
    for e in range(4):
        gmax = g1[e].max()
        for m in range(points):
            tpos[e, m] = tt[m] * length[e]
            wgt[e, m] = 1.0 if g1[e, m] > max(2.0, 0.3 * gmax) else 0.0
        good = good and wgt[e].sum() >= 6
        slope[e], icpt[e] = _fit(wgt[e], tpos[e], ys[e])
        res = np.abs(slope[e] * tpos[e] + icpt[e] - ys[e])
        sel = res[wgt[e] > 0]
        lim = max(0.5, 2.5 * (np.median(sel) * 1.25 if len(sel) else 0.0))
        for m in range(points):
            keep[e, m] = 1.0 if wgt[e, m] > 0 and res[m] < lim else 0.0
        refit = refit and keep[e].sum() >= 5
    if refit:
        for e in range(4):
            slope[e], icpt[e] = _fit(keep[e], tpos[e], ys[e])
    return slope, icpt, good


@njit(cache=True, nogil=True, error_model="numpy")
def _edge_lines(grey, corners, cell, clockwise, dark_given, dark_in, search_in, search_out, gamma, tt, peak_px, peak_floor, peak_cells):
    k_n, points = corners.shape[0], len(tt)
    out = np.zeros((k_n, 4, 2), np.float32)
    ok = np.zeros(k_n, np.bool_)
    dark_out = np.zeros(k_n, np.bool_)
    lut, lut_gamma = _IDENT.copy(), 1.0
    half = max(1, int(round(peak_px / _STEP)))
    for k in range(k_n):
        c = corners[k]
        lo = -search_in[k] * cell[k]
        ns = int(math.floor((search_out * cell[k] - lo) / _STEP + 1e-9)) + 1
        if gamma[k] != 1.0 and gamma[k] != lut_gamma:
            for v in range(256):
                lut[v] = 255.0 * (v / 255.0) ** gamma[k]
            lut_gamma = gamma[k]
        sgn = 1.0 if clockwise[k] else -1.0
        length, ux, uy, nx, ny = np.empty(4), np.empty(4), np.empty(4), np.empty(4), np.empty(4)
        for e in range(4):
            dx, dy = c[(e + 1) % 4, 0] - c[e, 0], c[(e + 1) % 4, 1] - c[e, 1]
            length[e] = math.sqrt(dx * dx + dy * dy)
            ux[e], uy[e] = dx / max(length[e], 1e-9), dy / max(length[e], 1e-9)
            nx[e], ny[e] = sgn * uy[e], -sgn * ux[e]  # outward normal
        gp, gl = _gradients(grey, c, nx, ny, lo, ns, tt, lut, gamma[k] != 1.0)
        dark = dark_in[k] if dark_given else _dark_inside(gp)
        sign = 1.0 if dark else -1.0
        reach = max(1.0, min(peak_px, peak_cells * cell[k]) / _STEP)
        ys, g1 = np.empty((4, points)), np.empty((4, points))
        for e in range(4):
            for m in range(points):
                centre, g1[e, m] = _step_at(gp[e, m], gl[e, m], sign, half, reach, peak_floor)
                ys[e, m] = lo + _STEP * centre
        slope, icpt, good = _side_lines(ys, g1, length, tt)
        good = good and ns >= 5 and length.min() >= 4.0
        # a point and a unit direction per fitted line; adjacent lines intersected
        p0x, p0y, dx_, dy_ = np.empty(4), np.empty(4), np.empty(4), np.empty(4)
        for e in range(4):
            p0x[e], p0y[e] = c[e, 0] + icpt[e] * nx[e], c[e, 1] + icpt[e] * ny[e]
            ddx, ddy = ux[e] + slope[e] * nx[e], uy[e] + slope[e] * ny[e]
            nd = max(math.sqrt(ddx * ddx + ddy * ddy), 1e-12)
            dx_[e], dy_[e] = ddx / nd, ddy / nd
        for e in range(4):
            p = (e + 3) % 4
            det = dx_[p] * (-dy_[e]) + dx_[e] * dy_[p]
            if abs(det) < 1e-6:
                good, det = False, 1.0
            s1 = ((p0x[e] - p0x[p]) * (-dy_[e]) + dx_[e] * (p0y[e] - p0y[p])) / det
            out[k, e, 0], out[k, e, 1] = p0x[p] + s1 * dx_[p], p0y[p] + s1 * dy_[p]
        ok[k], dark_out[k] = good, dark
    return out, ok, dark_out


def edge_lines(
    grey: np.ndarray,
    corners: np.ndarray,
    cell_px: np.ndarray,
    clockwise: np.ndarray,
    dark_inside: np.ndarray | None,
    points: int = 14,
    search_in: float | np.ndarray = 0.5,
    search_out: float = 0.9,
    gamma: float | np.ndarray = 1.0,
    peak_px: float = 2.5,
    peak_floor: float = 0.25,
    peak_cells: float = 0.3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edge-line corners of K quads: (corners (K, 4, 2) float32, ok (K,) bool, dark_inside (K,) bool).

    ``grey`` (H, W) uint8; ``corners`` (K, 4, 2) px in outline order (``clockwise`` (K,) says
    which way round, so the normals point out); ``cell_px``, ``search_in`` and ``gamma`` per quad
    or one value; ``dark_inside`` (K,) bool or None (measured per quad). ``ok`` is False where an
    edge was not found (that row holds no usable corners). The parameters are validated by the
    callers (:func:`imarker.recognition.refine_corners_batch`); this checks the arrays.
    """
    c = _checked(grey, corners, "corners")
    k_n = len(c)
    cells = np.broadcast_to(np.asarray(cell_px, np.float64), (k_n,))
    s_in = np.broadcast_to(np.asarray(search_in, np.float64), (k_n,))
    reach = float(np.max(np.maximum(s_in, search_out) * cells)) if k_n else 0.0
    g, offset = _contiguous(grey, c, reach + 3.0)
    out, ok, dark = _call(g, c - offset, cells, clockwise, dark_inside, points, s_in, search_out, gamma, peak_px, peak_floor, peak_cells)
    out += offset.astype(np.float32)
    return out, ok, dark


def _checked(grey: np.ndarray, quads: np.ndarray, name: str) -> np.ndarray:
    """(K, 4, 2) float64 quads, after checking that ``grey`` is a (H, W) uint8 image."""
    if not isinstance(grey, np.ndarray) or grey.dtype != np.uint8 or grey.ndim != 2 or grey.size == 0:
        raise ImarkerError(f"grey must be a non-empty (H, W) uint8 image, got {getattr(grey, 'dtype', type(grey).__name__)} "
                           f"{getattr(grey, 'shape', '')}; convert with cv2.cvtColor(..., cv2.COLOR_BGR2GRAY)")
    q = np.ascontiguousarray(quads, dtype=np.float64)
    if q.ndim != 3 or q.shape[1:] != (4, 2):
        raise ImarkerError(f"{name} must be (K, 4, 2) px, got {q.shape}")
    return q


def _contiguous(grey: np.ndarray, pts: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """``grey`` itself when it is C-contiguous, else (a strided view such as the V of HSV) the
    bounding box of ``pts`` plus ``margin`` px copied contiguous; and the box's (x, y) offset."""
    if grey.flags.c_contiguous or pts.size == 0:
        return grey if grey.flags.c_contiguous else np.ascontiguousarray(grey), np.zeros(2)
    p = pts.reshape(-1, 2)
    x0, y0 = (max(0, int(math.floor(v - margin))) for v in p.min(axis=0))
    x1, y1 = (int(math.ceil(v + margin)) + 1 for v in p.max(axis=0))
    x0, y0 = min(x0, grey.shape[1] - 1), min(y0, grey.shape[0] - 1)
    return np.ascontiguousarray(grey[y0 : max(y1, y0 + 1), x0 : max(x1, x0 + 1)]), np.array([x0, y0], np.float64)


def _call(g, c, cell_px, clockwise, dark_inside, points, search_in, search_out, gamma, peak_px, peak_floor, peak_cells):
    k_n = len(c)
    vec = lambda v, dt=np.float64: np.array(np.broadcast_to(np.asarray(v, dt), (k_n,)), dt)  # noqa: E731
    given = dark_inside is not None
    dark = vec(dark_inside if given else False, np.bool_)
    return _edge_lines(
        g, c, vec(cell_px), vec(clockwise, np.bool_), given, dark, vec(search_in), float(search_out), vec(gamma),
        _t(int(points)), float(peak_px), float(peak_floor), float(peak_cells),
    )


@lru_cache(maxsize=8)
def _t(points: int) -> np.ndarray:
    """Positions along a side, as fractions of its length (0.12 .. 0.88)."""
    return np.linspace(0.12, 0.88, points)


@njit(cache=True, nogil=True, error_model="numpy")
def _median_inplace(v):
    """The median of a short array, sorted in place (insertion sort: no allocation)."""
    for i in range(1, len(v)):
        x, j = v[i], i - 1
        while j >= 0 and v[j] > x:
            v[j + 1] = v[j]
            j -= 1
        v[j + 1] = x
    m = len(v) // 2
    return v[m] if len(v) % 2 else 0.5 * (v[m - 1] + v[m])


@njit(cache=True, nogil=True, error_model="numpy")
def _cell_levels(grey, quads, n, s, span):
    k_n = quads.shape[0]
    means = np.empty((k_n, n * n))
    medians = np.empty((k_n, n * n))
    vals = np.empty(s * s)
    sub = np.empty(s)
    for a in range(s):
        sub[a] = 0.5 + ((a + 0.5) / s - 0.5) * span
    for k in range(k_n):
        x0, y0 = quads[k, 0, 0], quads[k, 0, 1]
        x1, y1 = quads[k, 1, 0], quads[k, 1, 1]
        x2, y2 = quads[k, 2, 0], quads[k, 2, 1]
        x3, y3 = quads[k, 3, 0], quads[k, 3, 1]
        # the unit square to the quad (Heckbert's closed form), corners (0,0) (1,0) (1,1) (0,1)
        dx1, dx2, dx3 = x1 - x2, x3 - x2, x0 - x1 + x2 - x3
        dy1, dy2, dy3 = y1 - y2, y3 - y2, y0 - y1 + y2 - y3
        den = dx1 * dy2 - dx2 * dy1
        if abs(den) < 1e-12:
            den = 1e-12  # a degenerate quad: finite, unusable levels
        g = (dx3 * dy2 - dx2 * dy3) / den
        h = (dx1 * dy3 - dx3 * dy1) / den
        ha, hb, hd, he = x1 - x0 + g * x1, x3 - x0 + h * x3, y1 - y0 + g * y1, y3 - y0 + h * y3
        for r in range(n):
            for c in range(n):
                for a in range(s):
                    v = (r + sub[a]) / n
                    for b in range(s):
                        u = (c + sub[b]) / n
                        w = g * u + h * v + 1.0
                        if abs(w) < 1e-9:
                            w = 1e-9
                        vals[a * s + b] = _bilinear(grey, _IDENT, (ha * u + hb * v + x0) / w, (hd * u + he * v + y0) / w)
                means[k, r * n + c] = vals.mean()
                medians[k, r * n + c] = _median_inplace(vals)
    return means, medians


def cell_levels(grey: np.ndarray, quads: np.ndarray, n: int, s: int, span: float) -> tuple[np.ndarray, np.ndarray]:
    """The grey level of every cell of an n x n marker grid in K quads (corners in marker order):
    the mean and the median of s x s samples over ``span`` of the cell about its centre, through
    the quad's homography; two (K, n*n) arrays, cells row by row. ``grey`` (H, W) uint8."""
    q = _checked(grey, quads, "quads")
    g, offset = _contiguous(grey, q, 2.0)
    return _cell_levels(g, q - offset, int(n), int(s), float(span))


@njit(cache=True, nogil=True, error_model="numpy")
def _inner_spread(grey, quads, fraction, n):
    k_n = quads.shape[0]
    out = np.empty(k_n)
    vals = np.empty(n * n)
    for k in range(k_n):
        q = quads[k]
        cx, cy = 0.25 * (q[0, 0] + q[1, 0] + q[2, 0] + q[3, 0]), 0.25 * (q[0, 1] + q[1, 1] + q[2, 1] + q[3, 1])
        ix, iy = cx + (q[:, 0] - cx) * fraction, cy + (q[:, 1] - cy) * fraction
        for r in range(n):
            v = (r + 0.5) / n
            for c in range(n):
                u = (c + 0.5) / n
                w0, w1, w2, w3 = (1 - u) * (1 - v), u * (1 - v), u * v, (1 - u) * v
                x = w0 * ix[0] + w1 * ix[1] + w2 * ix[2] + w3 * ix[3]
                y = w0 * iy[0] + w1 * iy[1] + w2 * iy[2] + w3 * iy[3]
                vals[r * n + c] = _bilinear(grey, _IDENT, x, y)
        out[k] = vals.std()
    return out


def inner_spread(grey: np.ndarray, quads: np.ndarray, fraction: float, n: int = 8) -> np.ndarray:
    """(K,) standard deviation of the grey levels of n x n samples over each quad's inner part (the
    quad shrunk about its centre to ``fraction``; bilinear in its four corners). A code has
    contrast inside its quad; a grid or net cell, a blob or a window pane is flat inside."""
    q = _checked(grey, quads, "quads")
    g, offset = _contiguous(grey, q, 2.0)
    return _inner_spread(g, q - offset, float(fraction), int(n))


@njit(cache=True, nogil=True, error_model="numpy")
def _quad_sides(quads):
    k_n = quads.shape[0]
    mean_side, min_side = np.empty(k_n), np.empty(k_n)
    convex = np.empty(k_n, np.bool_)
    for k in range(k_n):
        tot, low, pos, neg = 0.0, np.inf, 0, 0
        for e in range(4):
            ex, ey = quads[k, (e + 1) % 4, 0] - quads[k, e, 0], quads[k, (e + 1) % 4, 1] - quads[k, e, 1]
            nx, ny = quads[k, (e + 2) % 4, 0] - quads[k, (e + 1) % 4, 0], quads[k, (e + 2) % 4, 1] - quads[k, (e + 1) % 4, 1]
            side = math.sqrt(ex * ex + ey * ey)
            tot += side
            low = min(low, side)
            cross = ex * ny - ey * nx
            pos += cross > 0
            neg += cross < 0
        mean_side[k], min_side[k], convex[k] = 0.25 * tot, low, pos == 4 or neg == 4
    return mean_side, min_side, convex


def quad_sides(quads: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per quad of (K, 4, 2) corners: mean side (px), shortest side (px), and whether it is convex."""
    q = np.ascontiguousarray(quads, dtype=np.float64)
    if q.ndim != 3 or q.shape[1:] != (4, 2):
        raise ImarkerError(f"quads must be (K, 4, 2) px, got {q.shape}")
    return _quad_sides(q)


@njit(cache=True, nogil=True, error_model="numpy")
def _clockwise(quads):
    out = quads.copy()
    for k in range(quads.shape[0]):
        d1x, d1y = quads[k, 1, 0] - quads[k, 0, 0], quads[k, 1, 1] - quads[k, 0, 1]
        d2x, d2y = quads[k, 2, 0] - quads[k, 0, 0], quads[k, 2, 1] - quads[k, 0, 1]
        if d1x * d2y - d1y * d2x < 0:  # counter-clockwise in the image (y down): 0 3 2 1
            out[k, 1], out[k, 3] = quads[k, 3], quads[k, 1]
    return out


def clockwise(quads: np.ndarray) -> np.ndarray:
    """(K, 4, 2) float64: the quads with their corners in image-clockwise order (y down), as OpenCV
    orders markers (a counter-clockwise quad keeps its first corner and runs the other way)."""
    q = np.ascontiguousarray(quads, dtype=np.float64)
    if q.ndim != 3 or q.shape[1:] != (4, 2):
        raise ImarkerError(f"quads must be (K, 4, 2) px, got {q.shape}")
    return _clockwise(q)
