"""The numba-compiled loops behind :mod:`imarker.quads` (imported on the first call there).
Compiled on first use and cached on disk."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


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
        i += 1
        if i == n:
            i = 0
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
        i += 1
        if i == n:
            i = 0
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
        i += 1
        if i == n:
            i = 0
    lim = max(2.5 * np.median(res[:m]), 0.75) if m > 0 else 0.75
    i = a2
    m = 0
    while i != b2:
        if res[m] > lim:
            keep[i] = False
        m += 1
        i += 1
        if i == n:
            i = 0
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


@njit(cache=True, nogil=True)
def _counting_order(key: np.ndarray, n_keys: int, order_in: np.ndarray) -> np.ndarray:
    """``order_in`` stably reordered by ``key[order_in]`` (0 <= key < n_keys)."""
    counts = np.zeros(n_keys + 1, np.int64)
    for i in order_in:
        counts[key[i] + 1] += 1
    for k in range(n_keys):
        counts[k + 1] += counts[k]
    out = np.empty(len(order_in), np.int64)
    for i in order_in:
        out[counts[key[i]]] = i
        counts[key[i]] += 1
    return out


@njit(cache=True, nogil=True)
def _pair_points(binary: np.ndarray, dark: np.ndarray, n_dark: int, bright: np.ndarray, n_bright: int, min_len: int) -> tuple:
    """The boundary points between a dark and a bright pixel (right and lower neighbours) whose
    components both border at least ``min_len`` such points (a smaller component holds no
    cluster that long; on textured frames this leaves out most specks): (dark label (P,), bright
    label (P,), midpoint (P, 2) float64, unit step from the dark to the bright pixel (P, 2) int64)."""
    h, w = binary.shape
    n_d = np.zeros(n_dark, np.int64)
    n_b = np.zeros(n_bright, np.int64)
    cap = 2 * h * w
    pd = np.empty(cap, np.int32)
    pb = np.empty(cap, np.int32)
    code = np.empty(cap, np.int64)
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
                if v == 0:
                    ld, lb = dark[y, x], bright[yy, xx]
                else:
                    ld, lb = dark[yy, xx], bright[y, x]
                n_d[ld] += 1
                n_b[lb] += 1
                pd[m] = ld
                pb[m] = lb
                # pixel index, direction and which side is dark
                code[m] = ((y * w + x) * 2 + d) * 2 + (v == 0)
                m += 1
    keep_d = n_d >= min_len
    keep_b = n_b >= min_len
    n = 0
    for i in range(m):
        if keep_d[pd[i]] and keep_b[pb[i]]:
            n += 1
    out_d = np.empty(n, np.int64)
    out_b = np.empty(n, np.int64)
    xy = np.empty((n, 2), np.float64)
    step = np.empty((n, 2), np.int64)
    k = 0
    for i in range(m):
        if not (keep_d[pd[i]] and keep_b[pb[i]]):
            continue
        c = code[i]
        dark_first = c & 1
        d = (c >> 1) & 1
        pix = c >> 2
        y, x = pix // w, pix % w
        out_d[k] = pd[i]
        out_b[k] = pb[i]
        if dark_first:
            step[k, 0], step[k, 1] = 1 - d, d
        else:
            step[k, 0], step[k, 1] = d - 1, -d
        xy[k, 0] = x + 0.5 * (1 - d)
        xy[k, 1] = y + 0.5 * d
        k += 1
    return out_d, out_b, xy, step


@njit(cache=True, nogil=True)
def _angle_order(ang: np.ndarray, src: np.ndarray, cnt: int, counts: np.ndarray, out: np.ndarray) -> None:
    """``src[:cnt]`` stably sorted by ``ang[:cnt]`` (radians in [-pi, pi]) into ``out``: a counting
    sort into ``cnt`` equal buckets, then an insertion sort (about one point a bucket: linear time;
    the same order as a stable comparison sort). ``counts`` is scratch of >= cnt + 1."""
    scale = cnt / (2.0 * math.pi + 1e-9)
    counts[: cnt + 1] = 0
    for t in range(cnt):
        counts[min(int((ang[t] + math.pi) * scale), cnt - 1) + 1] += 1
    for k in range(cnt):
        counts[k + 1] += counts[k]
    idx = np.empty(cnt, np.int64)
    for t in range(cnt):
        k = min(int((ang[t] + math.pi) * scale), cnt - 1)
        idx[counts[k]] = t
        counts[k] += 1
    # buckets are in order; an insertion sort fixes the order inside them (stable)
    for t in range(1, cnt):
        cur = idx[t]
        a = ang[cur]
        j = t - 1
        while j >= 0 and ang[idx[j]] > a:
            idx[j + 1] = idx[j]
            j -= 1
        idx[j + 1] = cur
    for t in range(cnt):
        out[t] = src[idx[t]]


@njit(cache=True, nogil=True)
def _sides(pd: np.ndarray, pb: np.ndarray, xy: np.ndarray, step: np.ndarray, order: np.ndarray, min_len: int, max_len: int) -> tuple:
    """The points of ``order`` (grouped by pair) split by side and ordered by angle: see
    :func:`boundary_clusters`."""
    m = len(order)
    cl_pts = np.empty(m, np.int64)
    starts = np.empty(2 * m + 1, np.int64)
    bright_inside = np.empty(2 * m, np.bool_)
    tmp_out = np.empty(m, np.int64)
    tmp_in = np.empty(m, np.int64)
    ang = np.empty(m)
    bucket = np.empty(m + 1, np.int64)
    k_n = 0
    filled = 0
    starts[0] = 0
    i = 0
    while i < m:
        j = i
        a, b = pd[order[i]], pb[order[i]]
        cx = 0.0
        cy = 0.0
        while j < m and pd[order[j]] == a and pb[order[j]] == b:
            cx += xy[order[j], 0]
            cy += xy[order[j], 1]
            j += 1
        cnt = j - i
        if cnt < min_len:
            i = j
            continue
        cx /= cnt
        cy /= cnt
        n_out = 0
        n_in = 0
        for t in range(i, j):
            p = order[t]
            if (xy[p, 0] - cx) * step[p, 0] + (xy[p, 1] - cy) * step[p, 1] > 0:
                tmp_out[n_out] = p
                n_out += 1
            else:
                tmp_in[n_in] = p
                n_in += 1
        # the bright-inside side (the step points towards the centroid) first
        for side in range(2):
            src = tmp_in if side == 0 else tmp_out
            cnt = n_in if side == 0 else n_out
            if cnt < min_len or cnt > max_len:
                continue
            sx = 0.0
            sy = 0.0
            for t in range(cnt):
                sx += xy[src[t], 0]
                sy += xy[src[t], 1]
            sx /= cnt
            sy /= cnt
            for t in range(cnt):
                ang[t] = math.atan2(xy[src[t], 1] - sy, xy[src[t], 0] - sx)
            _angle_order(ang, src, cnt, bucket, cl_pts[filled : filled + cnt])
            filled += cnt
            bright_inside[k_n] = side == 0
            k_n += 1
            starts[k_n] = filled
        i = j
    pts = np.empty((filled, 2), np.float64)
    for t in range(filled):
        pts[t, 0] = xy[cl_pts[t], 0]
        pts[t, 1] = xy[cl_pts[t], 1]
    return pts, starts[: k_n + 1].copy(), bright_inside[:k_n].copy()


@njit(cache=True, nogil=True)
def boundary_clusters(
    binary: np.ndarray, dark: np.ndarray, n_dark: int, bright: np.ndarray, n_bright: int, min_len: int, max_len: int
) -> tuple:
    """The boundary points between each dark and each bright component of a ternary ``binary``
    (0 / 127 / 255; ``dark``, ``bright`` int32 4-connected labels, 0 = none), one cluster per pair
    and side: does the dark-to-bright step point away from the pair's centroid (a dark region
    inside) or towards it. Clusters of ``min_len`` .. ``max_len`` points are kept, each ordered by
    angle about its centroid (ties in scan order).

    Returns (points (P, 2) float64, starts (K + 1,) int64, bright_inside (K,) bool)."""
    pd, pb, xy, step = _pair_points(binary, dark, n_dark, bright, n_bright, min_len)
    # by component pair (a stable two-pass counting sort: bright label, then dark label)
    order = _counting_order(pb, n_bright, np.arange(len(pd)))
    order = _counting_order(pd, n_dark, order)
    # gathered once, so the pair runs are read in sequence
    return _sides(pd[order], pb[order], xy[order], step[order], np.arange(len(order)), min_len, max_len)
