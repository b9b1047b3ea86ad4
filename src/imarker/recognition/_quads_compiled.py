"""The numba-compiled loops behind :mod:`imarker.quads` (imported on the first call there).
Compiled on first use and cached on disk."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def edge_points(binary: np.ndarray, dark: np.ndarray, bright: np.ndarray, keys: np.ndarray, xy: np.ndarray, step: np.ndarray) -> int:
    """The boundary points between dark and bright pixels of a ternary ``binary`` (0 / 127 / 255):
    for each pixel and its right and lower neighbour of the opposite class, the midpoint (x, y)
    into ``xy`` and the pair's cluster key ``dark_label * n_bright + bright_label`` into ``keys``
    (``dark``, ``bright`` int32 component labels; ``n_bright`` = bright.max() + 1), and the unit step
    from its dark to its bright pixel into ``step`` (P, 2) int8. Returns the
    number of points written, or -1 when ``keys`` is too short (the caller grows it)."""
    h, w = binary.shape
    nb = np.int64(0)
    for y in range(h):
        for x in range(w):
            if bright[y, x] > nb:
                nb = np.int64(bright[y, x])
    nb += 1
    cap = len(keys)
    m = 0
    for y in range(h):
        for x in range(w):
            v = binary[y, x]
            if v == 127:
                continue
            for d in range(2):
                yy = y + d
                xx = x + 1 - d
                if yy >= h or xx >= w:
                    continue
                u = binary[yy, xx]
                if u == 127 or u == v:
                    continue
                if m >= cap:
                    return -1
                if v == 0:
                    keys[m] = np.int64(dark[y, x]) * nb + bright[yy, xx]
                    step[m, 0] = 1 - d
                    step[m, 1] = d
                else:
                    keys[m] = np.int64(dark[yy, xx]) * nb + bright[y, x]
                    step[m, 0] = d - 1
                    step[m, 1] = -d
                xy[m, 0] = x + 0.5 * (1 - d)
                xy[m, 1] = y + 0.5 * d
                m += 1
    return m


@njit(cache=True, nogil=True)
def _line_fit(px: np.ndarray, py: np.ndarray, i0: int, i1: int, n: int, keep: np.ndarray) -> tuple:
    """Total-least-squares line through the kept contour points i0..i1 (cyclic, inclusive of i0,
    exclusive of i1): (cx, cy, nx, ny, rms) with (nx, ny) the unit normal."""
    sx = sy = sxx = syy = sxy = 0.0
    m = 0
    i = i0
    while i != i1:
        if keep[i]:
            x, y = px[i], py[i]
            sx += x
            sy += y
            sxx += x * x
            syy += y * y
            sxy += x * y
            m += 1
        i = (i + 1) % n
    if m < 2:
        return 0.0, 0.0, 0.0, 0.0, -1.0
    cx, cy = sx / m, sy / m
    a = sxx / m - cx * cx
    b = sxy / m - cx * cy
    c = syy / m - cy * cy
    # the normal is the eigenvector of the smaller eigenvalue of [[a, b], [b, c]]
    lam = 0.5 * (a + c) - math.sqrt(0.25 * (a - c) * (a - c) + b * b)
    nx, ny = b, lam - a
    if abs(nx) + abs(ny) < 1e-12:
        nx, ny = lam - c, b
    if abs(nx) + abs(ny) < 1e-12:
        nx, ny = 1.0, 0.0
    r = math.hypot(nx, ny)
    return cx, cy, nx / r, ny / r, math.sqrt(max(lam, 0.0))


@njit(cache=True, nogil=True)
def _farthest(px: np.ndarray, py: np.ndarray, i0: int, i1: int, n: int, ax: float, ay: float, bx: float, by: float) -> tuple:
    """The point between i0 and i1 (cyclic) farthest from the line a-b (or from a where a == b):
    (index, distance)."""
    dx, dy = bx - ax, by - ay
    norm = math.hypot(dx, dy)
    best, bi = -1.0, i0
    i = i0
    while i != i1:
        if norm > 1e-9:
            d = abs((px[i] - ax) * dy - (py[i] - ay) * dx) / norm
        else:
            d = math.hypot(px[i] - ax, py[i] - ay)
        if d > best:
            best, bi = d, i
        i = (i + 1) % n
    return bi, best


@njit(cache=True, nogil=True)
def _side_line(px: np.ndarray, py: np.ndarray, a: int, b: int, n: int, keep: np.ndarray, corner_skip: float) -> tuple:
    """The line of the side from point ``a`` to ``b`` (cyclic): ``corner_skip`` of it left out at
    both ends, one round of rejecting points beyond 2.5 median residuals (at least 0.75 px; a notch
    from a speck does not bend it). (cx, cy, nx, ny, rms); rms < 0 when too few points."""
    span = (b - a) % n
    skip = int(corner_skip * span)
    a2, b2 = (a + skip) % n, (b - skip) % n
    if (b2 - a2) % n < 3:
        a2, b2 = a, b
    lx, ly, nx, ny, rms = _line_fit(px, py, a2, b2, n, keep)
    if rms < 0:
        return lx, ly, nx, ny, rms
    res = np.empty((b2 - a2) % n)
    m = 0
    i = a2
    while i != b2:
        res[m] = abs((px[i] - lx) * nx + (py[i] - ly) * ny)
        m += 1
        i = (i + 1) % n
    lim = max(2.5 * np.median(res[:m]), 0.75) if m > 0 else 0.75
    i = a2
    m = 0
    while i != b2:
        if res[m] > lim:
            keep[i] = False
        m += 1
        i = (i + 1) % n
    return _line_fit(px, py, a2, b2, n, keep)


@njit(cache=True, nogil=True)
def _intersections(lines: np.ndarray, px: np.ndarray, py: np.ndarray, idx: np.ndarray, mean_side: float, out: np.ndarray) -> bool:
    """Adjacent side lines intersected into ``out`` (4, 2); False when two are parallel or a
    corner lands more than a quarter side (+2 px) from the contour's extreme point."""
    for j in range(4):
        p = lines[(j + 3) % 4]
        q = lines[j]
        # n_p . x = n_p . c_p and n_q . x = n_q . c_q
        det = p[2] * q[3] - p[3] * q[2]
        if abs(det) < 1e-6:
            return False
        rp = p[2] * p[0] + p[3] * p[1]
        rq = q[2] * q[0] + q[3] * q[1]
        x = (rp * q[3] - p[3] * rq) / det
        y = (p[2] * rq - rp * q[2]) / det
        if not (math.isfinite(x) and math.isfinite(y)) or math.hypot(x - px[idx[j]], y - py[idx[j]]) > 0.25 * mean_side + 2.0:
            return False
        out[j, 0] = x
        out[j, 1] = y
    return True


@njit(cache=True, nogil=True)
def fit_quads(
    pts: np.ndarray, starts: np.ndarray, max_rms_frac: float, max_rms_px: float, corner_skip: float, out: np.ndarray
) -> np.ndarray:
    """Fit a quadrilateral to each closed contour ``pts[starts[k]:starts[k+1]]`` ((x, y) float).

    Corners: the point farthest from the centroid, the point farthest from it, and on each of the
    two arcs between them the point farthest from their chord; then a line is fitted to each side's
    points (``corner_skip`` of the side left out at both ends, one round of rejecting points
    beyond 2.5 times the median residual, so a notch from a speck does not bend it) and adjacent
    lines are intersected. A contour is a quad when every side's rms residual is within
    ``max_rms_frac`` of the mean side + ``max_rms_px``. ``out`` (K, 4, 2) receives the corners;
    returns (K,) bool."""
    k_n = len(starts) - 1
    ok = np.zeros(k_n, np.bool_)
    for k in range(k_n):
        s, e = starts[k], starts[k + 1]
        n = e - s
        if n < 8:
            continue
        px = pts[s:e, 0]
        py = pts[s:e, 1]
        cx = 0.0
        cy = 0.0
        for i in range(n):
            cx += px[i]
            cy += py[i]
        cx /= n
        cy /= n
        i0, _ = _farthest(px, py, 0, n - 1, n, cx, cy, cx, cy)
        # the contour from i0 all the way round
        i2, _ = _farthest(px, py, (i0 + 1) % n, i0, n, px[i0], py[i0], px[i0], py[i0])
        i1, d1 = _farthest(px, py, (i0 + 1) % n, i2, n, px[i0], py[i0], px[i2], py[i2])
        i3, d3 = _farthest(px, py, (i2 + 1) % n, i0, n, px[i0], py[i0], px[i2], py[i2])
        diag = math.hypot(px[i2] - px[i0], py[i2] - py[i0])
        if diag < 4.0 or d1 < 0.15 * diag or d3 < 0.15 * diag:
            continue
        idx = np.array([i0, i1, i2, i3])
        keep = np.ones(n, np.bool_)
        lines = np.empty((4, 4))
        side_sum = 0.0
        for j in range(4):
            a, b = idx[j], idx[(j + 1) % 4]
            side_sum += math.hypot(px[b] - px[a], py[b] - py[a])
        mean_side = side_sum / 4.0
        good = True
        for j in range(4):
            lx, ly, nx, ny, rms = _side_line(px, py, idx[j], idx[(j + 1) % 4], n, keep, corner_skip)
            if rms < 0 or rms > max_rms_frac * mean_side + max_rms_px:
                good = False
                break
            lines[j, 0], lines[j, 1], lines[j, 2], lines[j, 3] = lx, ly, nx, ny
        if good and _intersections(lines, px, py, idx, mean_side, out[k]):
            ok[k] = True
    return ok
