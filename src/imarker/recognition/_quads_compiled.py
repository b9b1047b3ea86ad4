"""The numba-compiled loops behind :mod:`imarker.quads` (imported on the first call there).
Compiled on first use and cached on disk."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .._compiled import _quad_sides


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
    longest = 0
    for k in range(k_n):
        longest = max(longest, starts[k + 1] - starts[k])
    keep_all = np.empty(longest, np.bool_)  # (scratch, shared by the contours)
    idx = np.empty(4, np.int64)
    lines = np.empty((4, 4))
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
        idx[0], idx[1], idx[2], idx[3] = i0, i1, i2, i3
        keep = keep_all[:n]
        keep[:] = True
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
def _boundary_points(binary: np.ndarray, dark: np.ndarray, bright: np.ndarray, n_dark: int, n_bright: int, min_len: int) -> tuple:
    """The boundary points between a dark and a bright pixel (right and lower neighbours) whose
    components both border at least ``min_len`` such points (a smaller component holds no
    cluster that long; on textured frames this leaves out most specks), grouped by dark label in
    scan order: (point codes (P,) int64: y << 20 | x << 2 | direction << 1 | dark first, bright
    labels (P,) int32, each dark label's first point (n_dark + 1,) int64)."""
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
                code[m] = (y << 20) | (x << 2) | (d << 1) | (1 if v == 0 else 0)
                m += 1
    first = np.zeros(n_dark + 1, np.int64)
    for i in range(m):
        if n_d[pd[i]] >= min_len and n_b[pb[i]] >= min_len:
            first[pd[i] + 1] += 1
    for k in range(n_dark):
        first[k + 1] += first[k]
    at = first[:n_dark].copy()
    out_code = np.empty(first[n_dark], np.int64)
    out_b = np.empty(first[n_dark], np.int32)
    for i in range(m):
        a = pd[i]
        if n_d[a] >= min_len and n_b[pb[i]] >= min_len:
            out_code[at[a]] = code[i]
            out_b[at[a]] = pb[i]
            at[a] += 1
    return out_code, out_b, first


@njit(cache=True, nogil=True)
def _by_bright_label(code: np.ndarray, lab_b: np.ndarray, first: np.ndarray, n_bright: int) -> None:
    """Each dark label's points (``first``) stably sorted by bright label in place: the points of
    each component pair one run, in scan order."""
    seen = np.full(n_bright, -1, np.int64)
    at = np.zeros(n_bright, np.int64)
    labels = np.empty(n_bright, np.int64)
    tmp_code = np.empty(len(code), np.int64)
    tmp_b = np.empty(len(code), np.int32)
    for a in range(len(first) - 1):
        s, e = first[a], first[a + 1]
        if e - s < 2:
            continue
        n_l = 0
        for i in range(s, e):
            b = lab_b[i]
            if seen[b] != a:
                seen[b] = a
                at[b] = 0
                labels[n_l] = b
                n_l += 1
            at[b] += 1
        if n_l == 1:
            continue
        lab = np.sort(labels[:n_l])
        run = s
        for t in range(n_l):
            c = at[lab[t]]
            at[lab[t]] = run
            run += c
        for i in range(s, e):
            b = lab_b[i]
            tmp_code[at[b]] = code[i]
            tmp_b[at[b]] = b
            at[b] += 1
        code[s:e] = tmp_code[s:e]
        lab_b[s:e] = tmp_b[s:e]


@njit(cache=True, nogil=True)
def boundary_clusters(
    binary: np.ndarray, dark: np.ndarray, n_dark: int, bright: np.ndarray, n_bright: int, min_len: int, max_len: int
) -> tuple:
    """The boundary points between each dark and each bright component of a ternary ``binary``
    (0 / 127 / 255; ``dark``, ``bright`` int32 4-connected labels, 0 = none), one cluster per pair
    and side: does the dark-to-bright step point away from the pair's centroid (a dark region
    inside) or towards it. Clusters of ``min_len`` .. ``max_len`` points are kept, each ordered by
    angle about its centroid (ties in scan order); the clusters by dark, then bright label.

    Returns (points (P, 2) float64, starts (K + 1,) int64, bright_inside (K,) bool)."""
    code, lab_b, first = _boundary_points(binary, dark, bright, n_dark, n_bright, min_len)
    _by_bright_label(code, lab_b, first, n_bright)
    xs, ys, sx, sy = _point_coords(code)
    return _pair_sides(xs, ys, sx, sy, lab_b, first, min_len, max_len)


@njit(cache=True, nogil=True)
def _point_coords(code: np.ndarray) -> tuple:
    """Boundary point codes (:func:`_boundary_points`) as midpoints (x, y) float64 and unit steps
    from the dark to the bright pixel (x, y) int64."""
    m = len(code)
    xs = np.empty(m)
    ys = np.empty(m)
    sx = np.empty(m, np.int64)
    sy = np.empty(m, np.int64)
    for i in range(m):
        c = code[i]
        d = (c >> 1) & 1
        x = (c >> 2) & 0x3FFFF
        y = c >> 20
        xs[i] = x + 0.5 * (1 - d)
        ys[i] = y + 0.5 * d
        if c & 1:  # the dark pixel first: the step points right or down
            sx[i], sy[i] = 1 - d, d
        else:
            sx[i], sy[i] = d - 1, -d
    return xs, ys, sx, sy


@njit(cache=True, nogil=True)
def _pair_sides(
    xs: np.ndarray, ys: np.ndarray, sx: np.ndarray, sy: np.ndarray, lab_b: np.ndarray, first: np.ndarray, min_len: int, max_len: int
) -> tuple:
    """The points of each component pair (runs of ``lab_b`` within each dark label's ``first``)
    split by side and ordered by angle: see :func:`boundary_clusters`."""
    m = len(xs)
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
    for a in range(len(first) - 1):
        i = first[a]
        e = first[a + 1]
        while i < e:
            j = i
            b = lab_b[i]
            cx = 0.0
            cy = 0.0
            while j < e and lab_b[j] == b:
                cx += xs[j]
                cy += ys[j]
                j += 1
            cnt = j - i
            if cnt < min_len:
                i = j
                continue
            cx /= cnt
            cy /= cnt
            n_out = 0
            n_in = 0
            for p in range(i, j):
                if (xs[p] - cx) * sx[p] + (ys[p] - cy) * sy[p] > 0:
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
                mx = 0.0
                my = 0.0
                for t in range(cnt):
                    mx += xs[src[t]]
                    my += ys[src[t]]
                mx /= cnt
                my /= cnt
                for t in range(cnt):
                    ang[t] = math.atan2(ys[src[t]] - my, xs[src[t]] - mx)
                _angle_order(ang, src, cnt, bucket, cl_pts[filled : filled + cnt])
                filled += cnt
                bright_inside[k_n] = side == 0
                k_n += 1
                starts[k_n] = filled
            i = j
    pts = np.empty((filled, 2), np.float64)
    for t in range(filled):
        pts[t, 0] = xs[cl_pts[t]]
        pts[t, 1] = ys[cl_pts[t]]
    return pts, starts[: k_n + 1].copy(), bright_inside[:k_n].copy()


# the 8 neighbours, clockwise on screen (y down): E, SE, S, SW, W, NW, N, NE
_DX = np.array([1, 1, 0, -1, -1, -1, 0, 1])
_DY = np.array([0, 1, 1, 1, 0, -1, -1, -1])


@njit(cache=True, nogil=True)
def _trace(labels: np.ndarray, lab: int, sx: int, sy: int, out: np.ndarray) -> int:
    """The outer boundary of component ``lab`` of ``labels`` from its first pixel in raster order
    (``sx``, ``sy``), clockwise, by Moore-neighbour tracing (the pixels of OpenCV's external
    contour): (x, y) into ``out`` (cap, 2); returns how many, or -1 when ``out`` is too short."""
    h, w = labels.shape
    n = 0
    x, y = sx, sy
    start = 5  # W, NW, N and NE of the first pixel in raster order are outside
    first_dir = -1
    cap = out.shape[0]
    while True:
        if n >= cap:
            return -1
        out[n, 0] = x
        out[n, 1] = y
        n += 1
        moved = False
        for k in range(8):
            d = (start + k) & 7
            xx, yy = x + _DX[d], y + _DY[d]
            if 0 <= xx < w and 0 <= yy < h and labels[yy, xx] == lab:
                if x == sx and y == sy and n > 1 and d == first_dir:
                    return n - 1
                if first_dir < 0:
                    first_dir = d
                x, y = xx, yy
                # the sweep resumes just after the neighbour it came from
                start = (d + 6) & 7 if d % 2 == 0 else (d + 5) & 7
                moved = True
                break
        if not moved:  # a single pixel
            return n


@njit(cache=True, nogil=True)
def _simplify(c: np.ndarray, n: int, eps: float, keep: np.ndarray, stack: np.ndarray) -> int:
    """Douglas-Peucker on the closed contour ``c[:n]`` (int (x, y)): marks the kept vertices in
    ``keep`` (n,) and returns how many (the two ends: point 0 and the point farthest from it)."""
    far, best = 0, -1.0
    for i in range(n):
        d = (c[i, 0] - c[0, 0]) ** 2 + (c[i, 1] - c[0, 1]) ** 2
        if d > best:
            far, best = i, d
    keep[:n] = False
    keep[0] = True
    keep[far] = True
    top = 0
    # spans (a, b) with b > a, indices modulo n: 0 -> far and far -> n (= 0)
    stack[top, 0], stack[top, 1] = 0, far
    top += 1
    stack[top, 0], stack[top, 1] = far, n
    top += 1
    while top > 0:
        top -= 1
        a, b = stack[top, 0], stack[top, 1]
        if b - a < 2:
            continue
        ax, ay = float(c[a, 0]), float(c[a, 1])
        bx, by = float(c[b % n, 0]), float(c[b % n, 1])
        dx, dy = bx - ax, by - ay
        norm = math.hypot(dx, dy)
        worst, wi = -1.0, a
        for i in range(a + 1, b):
            if norm > 1e-9:
                d = abs((c[i, 0] - ax) * dy - (c[i, 1] - ay) * dx) / norm
            else:
                d = math.hypot(c[i, 0] - ax, c[i, 1] - ay)
            if d > worst:
                worst, wi = d, i
        if worst > eps:
            keep[wi] = True
            stack[top, 0], stack[top, 1] = a, wi
            top += 1
            stack[top, 0], stack[top, 1] = wi, b
            top += 1
    m = 0
    for i in range(n):
        if keep[i]:
            m += 1
    return m


@njit(cache=True, nogil=True)
def _line_dist(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    dx, dy = bx - ax, by - ay
    norm = math.hypot(dx, dy)
    return abs((px - ax) * dy - (py - ay) * dx) / max(norm, 1e-9)


@njit(cache=True, nogil=True)
def _open_quads(poly: np.ndarray, m: int, min_side: float, max_turn_cos: float, out: np.ndarray, k_n: int, w: int, h: int) -> int:
    """The open-side quads of the closed polygon ``poly[:m]`` (see :func:`open_side_quads`) into
    ``out`` from ``k_n`` on (while it has room); returns the new count. A fourth side along the
    image's edge (``w`` x ``h``) is not one: the code may run on beyond the frame."""
    one = np.empty((1, 4, 2))  # (the shared convexity test takes a batch)
    q = one[0]
    for s in range(m):
        if k_n >= len(out):
            break
        for t in range(4):
            q[t, 0], q[t, 1] = poly[(s + t) % m, 0], poly[(s + t) % m, 1]
        longest, shortest = 0.0, 1e18
        for t in range(4):
            side = math.hypot(q[(t + 1) % 4, 0] - q[t, 0], q[(t + 1) % 4, 1] - q[t, 1])
            longest = max(longest, side)
            shortest = min(shortest, side)
        if shortest < min_side or shortest < 0.5 * longest:
            continue
        cx, cy = q[0, 0] - q[3, 0], q[0, 1] - q[3, 1]
        if (max(q[0, 0], q[3, 0]) <= 1 or min(q[0, 0], q[3, 0]) >= w - 2
                or max(q[0, 1], q[3, 1]) <= 1 or min(q[0, 1], q[3, 1]) >= h - 2):
            continue
        cl = math.hypot(cx, cy)
        px, py = poly[(s - 1) % m, 0], poly[(s - 1) % m, 1]
        nx, ny = poly[(s + 4) % m, 0], poly[(s + 4) % m, 1]
        # the side before v0 (p -> v0) and after v3 (v3 -> n) run along the closing side
        bx, by = q[0, 0] - px, q[0, 1] - py
        ax, ay = nx - q[3, 0], ny - q[3, 1]
        cb = abs(bx * cx + by * cy) / max(math.hypot(bx, by) * cl, 1e-9)
        ca = abs(ax * cx + ay * cy) / max(math.hypot(ax, ay) * cl, 1e-9)
        if cb < max_turn_cos or ca < max_turn_cos:
            continue
        if _line_dist(px, py, q[3, 0], q[3, 1], q[0, 0], q[0, 1]) > 0.25 * cl:
            continue
        if _line_dist(nx, ny, q[3, 0], q[3, 1], q[0, 0], q[0, 1]) > 0.25 * cl:
            continue
        if _quad_sides(one)[2][0]:
            out[k_n] = q
            k_n += 1
    return k_n


@njit(cache=True, nogil=True)
def open_side_quads(
    labels: np.ndarray, n_labels: int, min_side: float, eps: float, max_turn_cos: float, max_quads: int
) -> np.ndarray:
    """Quads with three sides on one component's outer boundary and the fourth along a straight
    stretch of it: a code whose border merges, along one side, with a region of its own class
    (a white border beside a brighter surface, a dark border on a dark object's edge) has no closed
    outline of its own, but its three other sides and the background's straight edge are there.

    Each component spanning at least ``min_side`` px is traced and simplified (Douglas-Peucker,
    ``eps`` px); for each run of three polygon sides v0-v1-v2-v3 of at least ``min_side`` px, the
    closing side v3-v0 is kept when the polygon's sides before v0 and after v3 run along it
    (|cos| >= ``max_turn_cos``, their far ends within a quarter of its length of its line), the
    quad is convex and no side is under half the longest. A boundary longer than three times its
    bounding box's perimeter (a textured network) is not traced to its end; a fourth side along the
    image's edge is none (the code may be cut by the frame). Returns (K, 4, 2)
    float64 pixel-centre corners, at most ``max_quads``."""
    h, w = labels.shape
    fx = np.full(n_labels, -1, np.int64)
    fy = np.full(n_labels, -1, np.int64)
    x0 = np.full(n_labels, w, np.int64)
    x1 = np.full(n_labels, -1, np.int64)
    y1 = np.full(n_labels, -1, np.int64)
    for y in range(h):
        for x in range(w):
            lab = labels[y, x]
            if lab == 0:
                continue
            if fx[lab] < 0:
                fx[lab], fy[lab] = x, y
            if x < x0[lab]:
                x0[lab] = x
            if x > x1[lab]:
                x1[lab] = x
            y1[lab] = y
    out = np.empty((max_quads, 4, 2))
    k_n = 0
    cap = 2 * (h + w) * 4
    contour = np.empty((cap, 2), np.int64)
    keep = np.empty(cap, np.bool_)
    stack = np.empty((cap, 2), np.int64)
    poly = np.empty((cap, 2), np.float64)
    for lab in range(1, n_labels):
        if fx[lab] < 0 or max(x1[lab] - x0[lab], y1[lab] - fy[lab]) + 1 < min_side:
            continue
        limit = min(cap, 6 * (x1[lab] - x0[lab] + y1[lab] - fy[lab] + 2) + 16)
        n = _trace(labels, lab, fx[lab], fy[lab], contour[:limit])
        if n < 8:  # too short, or longer than cap (a component winding through the frame)
            continue
        m = _simplify(contour, n, eps, keep, stack)
        if m < 6:
            continue
        j = 0
        for i in range(n):
            if keep[i]:
                poly[j, 0], poly[j, 1] = contour[i, 0], contour[i, 1]
                j += 1
        k_n = _open_quads(poly, m, min_side, max_turn_cos, out, k_n, w, h)
    return out[:k_n].copy()
