"""The numba-compiled loops behind :mod:`imarker.kernels` (imported on the first call there, so
commands that detect nothing do not pay numba's import). Compiled on first use and cached on disk."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, uintp



@njit(cache=True, nogil=True, error_model="numpy")
def _bilinear(img: np.ndarray, lut: np.ndarray, x: float, y: float) -> float:
    """Bilinear sample of lut[img] at (x, y), indices clamped to the image (BORDER_REPLICATE)."""
    h, w = img.shape
    x0, y0 = int(x + 4096.0) - 4096, int(y + 4096.0) - 4096  # floor without a call (exact above -4096)
    fx, fy = x - x0, y - y0
    if 0 <= x0 < w - 1 and 0 <= y0 < h - 1:  # inside: unsigned indices, no clamping (35 % faster)
        a, b = uintp(x0), uintp(y0)
        top = lut[img[b, a]] * (1.0 - fx) + lut[img[b, a + 1]] * fx
        bottom = lut[img[b + 1, a]] * (1.0 - fx) + lut[img[b + 1, a + 1]] * fx
        return top * (1.0 - fy) + bottom * fy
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
def _gradients(grey, c, nx, ny, lo, step, ns, tt, ident, lut, linear):
    """Central-difference gradients of every normal profile of one quad, (4, M, ns) twice: on the
    grey levels as they are (``ident``: the identity table) and on ``lut`` of them (the same when not
    ``linear``); 0 at the ends."""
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
                off = lo + step * s
                x, y = px + off * nx[e], py + off * ny[e]
                prof[s] = _bilinear(grey, ident, x, y)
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
def _side_lines(ys, g1, length, tt, rules):
    """Weighted line fits (slope, intercept) of the four sides' step positions ``ys`` (4, M): weights
    from the step strengths ``g1`` (a point counts when its step is above ``rules[1]`` grey levels
    and ``rules[2]`` of the side's strongest), one round of outlier rejection (residual under
    ``rules[4]`` median residuals, at least ``rules[5]`` px; a refit needs ``rules[3] - 1`` points
    per side); and whether every side kept ``rules[3]`` points. Scalar loops: array expressions
    cost numba seconds to compile."""
    points = len(tt)
    wgt = np.zeros((4, points))
    keep = np.zeros((4, points))
    tpos = np.empty((4, points))
    res = np.empty(points)
    sel = np.empty(points)
    slope, icpt = np.empty(4), np.empty(4)
    good = refit = True
    for e in range(4):
        gmax = -np.inf
        for m in range(points):
            gmax = max(gmax, g1[e, m])
        n_w = 0
        for m in range(points):
            tpos[e, m] = tt[m] * length[e]
            if g1[e, m] > max(rules[1], rules[2] * gmax):
                wgt[e, m] = 1.0
                n_w += 1
        good = good and n_w >= rules[3]
        slope[e], icpt[e] = _fit(wgt[e], tpos[e], ys[e])
        n_s = 0
        for m in range(points):
            res[m] = abs(slope[e] * tpos[e, m] + icpt[e] - ys[e, m])
            if wgt[e, m] > 0:
                sel[n_s] = res[m]
                n_s += 1
        lim = max(rules[5], rules[4] * _median_inplace(sel[:n_s])) if n_s else rules[5]
        n_k = 0
        for m in range(points):
            if wgt[e, m] > 0 and res[m] < lim:
                keep[e, m] = 1.0
                n_k += 1
        refit = refit and n_k >= rules[3] - 1
    if refit:
        for e in range(4):
            slope[e], icpt[e] = _fit(keep[e], tpos[e], ys[e])
    return slope, icpt, good


@njit(cache=True, nogil=True, error_model="numpy")
def _edge_lines(
    grey, corners, cell, clockwise, dark_given, dark_in, search_in, search_out, gamma, tt, peak_px, peak_floor, peak_cells, rules
):
    k_n, points = corners.shape[0], len(tt)
    out = np.zeros((k_n, 4, 2), np.float32)
    ok = np.zeros(k_n, np.bool_)
    dark_out = np.zeros(k_n, np.bool_)
    ident, lut, lut_gamma = np.empty(256), np.empty(256), 1.0  # local tables: a global array is unpickled per call
    for v in range(256):
        ident[v] = lut[v] = v
    step = rules[0]  # px between the samples of a profile
    half = max(1, int(round(peak_px / step)))
    for k in range(k_n):
        c = corners[k]
        lo = -search_in[k] * cell[k]
        ns = int(math.floor((search_out * cell[k] - lo) / step + 1e-9)) + 1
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
        gp, gl = _gradients(grey, c, nx, ny, lo, step, ns, tt, ident, lut, gamma[k] != 1.0)
        dark = dark_in[k] if dark_given else _dark_inside(gp)
        sign = 1.0 if dark else -1.0
        reach = max(1.0, min(peak_px, peak_cells * cell[k]) / step)
        ys, g1 = np.empty((4, points)), np.empty((4, points))
        for e in range(4):
            for m in range(points):
                centre, g1[e, m] = _step_at(gp[e, m], gl[e, m], sign, half, reach, peak_floor)
                ys[e, m] = lo + step * centre
        slope, icpt, good = _side_lines(ys, g1, length, tt, rules)
        good = good and ns >= 5 and min(min(length[0], length[1]), min(length[2], length[3])) >= 4.0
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


@njit(cache=True, nogil=True, error_model="numpy")
def _cell_levels(grey, quads, n, s, span):
    return _cell_grid(grey, quads, n, s, span, True)


@njit(cache=True, nogil=True, error_model="numpy")
def _cell_grid(grey, quads, n, s, span, with_medians):
    """Each cell's mean of s x s samples (K, n*n), and their median where ``with_medians``
    (else a (0, 0) array: the re-identification reads the means only)."""
    k_n = quads.shape[0]
    ident = np.empty(256)
    for v in range(256):
        ident[v] = v
    means = np.empty((k_n, n * n))
    medians = np.empty((k_n, n * n)) if with_medians else np.empty((0, 0))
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
                        vals[a * s + b] = _bilinear(grey, ident, (ha * u + hb * v + x0) / w, (hd * u + he * v + y0) / w)
                tot = 0.0
                for i in range(s * s):
                    tot += vals[i]
                means[k, r * n + c] = tot / (s * s)
                if with_medians:
                    medians[k, r * n + c] = _median_inplace(vals)
    return means, medians


@njit(cache=True, nogil=True, error_model="numpy")
def _box_means(ii, corners, area, out):
    """``out[j] = (ii[c0] - ii[c1] - ii[c2] + ii[c3]) / area[j]`` for the four index rows of
    ``corners`` (4, M) into the flat integral image ``ii``: M box means (the same arithmetic, in
    the same order, as numpy's)."""
    for j in range(corners.shape[1]):
        out[j] = (ii[corners[0, j]] - ii[corners[1, j]] - ii[corners[2, j]] + ii[corners[3, j]]) / area[j]


@njit(cache=True, nogil=True, error_model="numpy")
def _otsu_split(v):
    """Otsu's split of each row of sorted levels ``v`` (K, N): (threshold, low mean, high mean)
    (K,) each, every split scored from running sums (the first best split wins)."""
    k_n, m = v.shape
    thr = np.empty(k_n)
    lo = np.empty(k_n)
    hi = np.empty(k_n)
    for k in range(k_n):
        total = 0.0
        for i in range(m):
            total += v[k, i]
        cs = 0.0
        best = -1.0
        bi, blo, bhi = 1, 0.0, 0.0
        for i in range(1, m):
            cs += v[k, i - 1]
            m_lo = cs / i
            m_hi = (total - cs) / (m - i)
            d = m_hi - m_lo
            score = float(i * (m - i)) * (d * d)
            if score > best:
                best, bi, blo, bhi = score, i, m_lo, m_hi
        thr[k] = 0.5 * (v[k, bi - 1] + v[k, bi])
        lo[k] = blo
        hi[k] = bhi
    return thr, lo, hi


@njit(cache=True, nogil=True, error_model="numpy")
def _inner_spread(grey, quads, fraction, n):
    k_n = quads.shape[0]
    ident = np.empty(256)
    for v in range(256):
        ident[v] = v
    out = np.empty(k_n)
    ix, iy = np.empty(4), np.empty(4)
    for k in range(k_n):
        cx = 0.25 * (quads[k, 0, 0] + quads[k, 1, 0] + quads[k, 2, 0] + quads[k, 3, 0])
        cy = 0.25 * (quads[k, 0, 1] + quads[k, 1, 1] + quads[k, 2, 1] + quads[k, 3, 1])
        for i in range(4):
            ix[i], iy[i] = cx + (quads[k, i, 0] - cx) * fraction, cy + (quads[k, i, 1] - cy) * fraction
        tot = tot2 = 0.0
        for r in range(n):
            v = (r + 0.5) / n
            for c in range(n):
                u = (c + 0.5) / n
                w0, w1, w2, w3 = (1 - u) * (1 - v), u * (1 - v), u * v, (1 - u) * v
                x = w0 * ix[0] + w1 * ix[1] + w2 * ix[2] + w3 * ix[3]
                y = w0 * iy[0] + w1 * iy[1] + w2 * iy[2] + w3 * iy[3]
                val = _bilinear(grey, ident, x, y)
                tot += val
                tot2 += val * val
        mean = tot / (n * n)
        out[k] = math.sqrt(max(tot2 / (n * n) - mean * mean, 0.0))
    return out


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


@njit(cache=True, nogil=True, error_model="numpy")
def _borders_bright(image, quads, cells):
    """Per quad: the mean of 12 samples along the middle of its border ring above the mean of 12
    half a cell outside (3 per side, nearest pixel, clamped); numpy's arithmetic, in its order."""
    k_n = quads.shape[0]
    h, w = image.shape
    out = np.empty(k_n, np.bool_)
    f_in, f_out = 1.0 - 1.0 / cells, 1.0 + 0.5 / cells
    ring = np.empty((8, 2))
    for k in range(k_n):
        cx = (((quads[k, 0, 0] + quads[k, 1, 0]) + quads[k, 2, 0]) + quads[k, 3, 0]) / 4.0
        cy = (((quads[k, 0, 1] + quads[k, 1, 1]) + quads[k, 2, 1]) + quads[k, 3, 1]) / 4.0
        for i in range(4):
            dx, dy = quads[k, i, 0] - cx, quads[k, i, 1] - cy
            ring[i, 0], ring[i, 1] = cx + dx * f_in, cy + dy * f_in
            ring[4 + i, 0], ring[4 + i, 1] = cx + dx * f_out, cy + dy * f_out
        sums = np.zeros(2)
        for j in range(8):
            nj = (j + 1) % 4 + 4 * (j // 4)
            for t in (0.25, 0.5, 0.75):
                x = int(np.rint(ring[j, 0] + (ring[nj, 0] - ring[j, 0]) * t))
                y = int(np.rint(ring[j, 1] + (ring[nj, 1] - ring[j, 1]) * t))
                sums[j // 4] += image[min(max(y, 0), h - 1), min(max(x, 0), w - 1)]
        out[k] = sums[0] / 12.0 > sums[1] / 12.0
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _clockwise(quads):
    k_n = quads.shape[0]
    out = np.empty((k_n, 4, 2))
    for k in range(k_n):
        d1x, d1y = quads[k, 1, 0] - quads[k, 0, 0], quads[k, 1, 1] - quads[k, 0, 1]
        d2x, d2y = quads[k, 2, 0] - quads[k, 0, 0], quads[k, 2, 1] - quads[k, 0, 1]
        ccw = d1x * d2y - d1y * d2x < 0  # counter-clockwise in the image (y down): 0 3 2 1
        for i in range(4):
            src = (4 - i) % 4 if ccw else i
            out[k, i, 0], out[k, i, 1] = quads[k, src, 0], quads[k, src, 1]
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _code_read(cells, codes):
    k_n, n = cells.shape[0], cells.shape[1]
    m = n - 2
    out = np.empty((k_n, 4))
    for k in range(k_n):
        lo, hi = np.inf, -np.inf
        for i in range(n):
            for j in range(n):
                lo, hi = min(lo, cells[k, i, j]), max(hi, cells[k, i, j])
        mid = 0.5 * (lo + hi)
        border, ring_sum = 0, 0.0
        for i in range(n):
            for j in range(n):
                if i == 0 or j == 0 or i == n - 1 or j == n - 1:
                    border += cells[k, i, j] > mid
                    ring_sum += cells[k, i, j]
        flip = border > 2 * (n - 1)  # most border cells bright: the other polarity
        white_sum, n_white, inner_max, wrong = 0.0, 0, -np.inf, 0
        for i in range(m):
            for j in range(m):
                v = cells[k, i + 1, j + 1]
                inner_max = max(inner_max, v)
                if codes[k, i, j]:
                    white_sum += v
                    n_white += 1
                bit = (v > mid) != flip  # read white, in the marker's polarity
                wrong += bit != (codes[k, i, j] != 0)
        if hi - lo < 8.0:  # flat inside: no code here
            out[k, 0], out[k, 1] = 4 * (n - 1), n * n
        else:
            out[k, 0], out[k, 1] = (4 * (n - 1) - border) if flip else border, wrong
        black = ring_sum / (4 * (n - 1))
        white = white_sum / n_white if n_white > 0 else inner_max
        contrast = white - black  # negative: a white-on-black marker
        sign = 1.0 if contrast > 0 else (-1.0 if contrast < 0 else 0.0)
        thr = 0.5 * (white + black)
        hamming, low = 0, np.inf
        for i in range(m):
            for j in range(m):
                toward = (cells[k, i + 1, j + 1] - thr) * sign * (1.0 if codes[k, i, j] else -1.0)
                hamming += toward <= 0
                low = min(low, toward)
        out[k, 2] = hamming
        out[k, 3] = min(1.0, max(0.0, low / max(0.5 * abs(contrast), 1e-9))) + 0.0
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _reidentify(
    grey, predicted, cell, search_in, search_out, gamma, tt, peak_px, peak_floor, peak_cells, rules, max_shift, codes, s, span
):
    """Tracked markers found again in one pass: the edge-line fit from each ``predicted`` quad
    (clockwise, polarity measured), kept where no corner moved more than ``max_shift`` px, and
    the cells read at the fitted corners against each marker's ``codes`` (K, m, m) (the means of
    s x s samples per cell, :func:`_code_read`'s rules). Returns the fitted corners (K, 4, 2)
    float32, ok (K,) and the reads (K, 4) (-1 where not ok)."""
    k_n = predicted.shape[0]
    yes = np.ones(k_n, np.bool_)
    fitted, ok, _ = _edge_lines(grey, predicted, cell, yes, False, yes, search_in, search_out, gamma, tt, peak_px,
                                peak_floor, peak_cells, rules)
    n_ok = 0
    for k in range(k_n):
        if ok[k]:
            shift = 0.0
            for i in range(4):
                for j in range(2):
                    shift = max(shift, abs(np.float64(fitted[k, i, j]) - predicted[k, i, j]))
            ok[k] = shift <= max_shift[k]
            n_ok += ok[k]
    reads = np.full((k_n, 4), -1.0)
    if n_ok == 0:
        return fitted, ok, reads
    n = codes.shape[1] + 2
    quads = np.empty((n_ok, 4, 2))
    sub_codes = np.empty((n_ok, codes.shape[1], codes.shape[2]), np.uint8)
    at = 0
    for k in range(k_n):
        if ok[k]:
            for i in range(4):
                quads[at, i, 0], quads[at, i, 1] = fitted[k, i, 0], fitted[k, i, 1]
            sub_codes[at] = codes[k]
            at += 1
    means, _ = _cell_grid(grey, quads, n, s, span, False)
    got = _code_read(means.reshape(n_ok, n, n), sub_codes)
    at = 0
    for k in range(k_n):
        if ok[k]:
            reads[k] = got[at]
            at += 1
    return fitted, ok, reads


@njit(cache=True, nogil=True, error_model="numpy")
def _rotvec(r):
    """The Rodrigues vector of a 3x3 rotation matrix (robust near 0 and pi)."""
    out = np.empty(3)
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    c = min(1.0, max(-1.0, 0.5 * (tr - 1.0)))
    sx, sy, sz = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]
    s = 0.5 * math.sqrt(sx * sx + sy * sy + sz * sz)  # sin(theta)
    theta = math.atan2(s, c)
    if s > 1e-5:
        f = theta / (2.0 * s)
        out[0], out[1], out[2] = sx * f, sy * f, sz * f
    elif c > 0:  # theta near 0: the first-order term
        out[0], out[1], out[2] = 0.5 * sx, 0.5 * sy, 0.5 * sz
    else:  # theta near pi: the axis from the symmetric part, R = 2 a a^T - I
        ax = math.sqrt(max(0.0, 0.5 * (r[0, 0] + 1.0)))
        ay = math.sqrt(max(0.0, 0.5 * (r[1, 1] + 1.0)))
        az = math.sqrt(max(0.0, 0.5 * (r[2, 2] + 1.0)))
        # signs relative to the largest component, from the off-diagonal terms
        if ax >= ay and ax >= az:
            ay = math.copysign(ay, r[0, 1] + r[1, 0])
            az = math.copysign(az, r[0, 2] + r[2, 0])
        elif ay >= az:
            ax = math.copysign(ax, r[0, 1] + r[1, 0])
            az = math.copysign(az, r[1, 2] + r[2, 1])
        else:
            ax = math.copysign(ax, r[0, 2] + r[2, 0])
            ay = math.copysign(ay, r[1, 2] + r[2, 1])
        norm = math.sqrt(ax * ax + ay * ay + az * az)
        # the sine part fixes the sign of the axis where it is still measurable
        if sx * ax + sy * ay + sz * az < 0:
            norm = -norm
        out[0], out[1], out[2] = ax / norm * theta, ay / norm * theta, az / norm * theta
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _solve(a, b):
    """Solve a x = b in place (Gaussian elimination, partial pivoting; ``b`` becomes x); False
    when ``a`` is singular (a pivot below 1e-12 of the largest entry)."""
    n = a.shape[0]
    scale = 0.0
    for i in range(n):
        for j in range(n):
            scale = max(scale, abs(a[i, j]))
    if not scale > 0:
        return False
    for col in range(n):
        piv = col
        for r in range(col + 1, n):
            if abs(a[r, col]) > abs(a[piv, col]):
                piv = r
        if not abs(a[piv, col]) > 1e-12 * scale:
            return False
        if piv != col:
            for j in range(n):
                a[col, j], a[piv, j] = a[piv, j], a[col, j]
            b[col], b[piv] = b[piv], b[col]
        for r in range(col + 1, n):
            f = a[r, col] / a[col, col]
            for j in range(col, n):
                a[r, j] -= f * a[col, j]
            b[r] -= f * b[col]
    for col in range(n - 1, -1, -1):
        v = b[col]
        for j in range(col + 1, n):
            v -= a[col, j] * b[j]
        b[col] = v / a[col, col]
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def _square_homography(obj, img, out):
    """The homography (into ``out`` (3, 3), h33 = 1) taking the 4 object points (x, y) to the 4
    image points; False when they are degenerate."""
    a = np.zeros((8, 8))
    b = np.zeros(8)
    for i in range(4):
        x, y, u, v = obj[i, 0], obj[i, 1], img[i, 0], img[i, 1]
        a[2 * i, 0], a[2 * i, 1], a[2 * i, 2] = x, y, 1.0
        a[2 * i, 6], a[2 * i, 7] = -u * x, -u * y
        b[2 * i] = u
        a[2 * i + 1, 3], a[2 * i + 1, 4], a[2 * i + 1, 5] = x, y, 1.0
        a[2 * i + 1, 6], a[2 * i + 1, 7] = -v * x, -v * y
        b[2 * i + 1] = v
    if not _solve(a, b):
        return False
    for i in range(8):
        out[i // 3, i % 3] = b[i]
    out[2, 2] = 1.0
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def _ippe_rotations(hm, rs):
    """IPPE's two rotations (into ``rs`` (2, 3, 3)) from a square's homography ``hm`` (object
    plane -> normalized image, h33 = 1); False when the homography is degenerate."""
    p, q = hm[0, 2], hm[1, 2]  # the image of the square's centre
    j00, j01 = hm[0, 0] - p * hm[2, 0], hm[0, 1] - p * hm[2, 1]  # the Jacobian there
    j10, j11 = hm[1, 0] - q * hm[2, 0], hm[1, 1] - q * hm[2, 1]
    # Rv: the rotation taking the centre's viewing ray d to the optical axis (about d x z)
    nd = math.sqrt(p * p + q * q + 1.0)
    dx, dy, dz = p / nd, q / nd, 1.0 / nd
    rv = np.eye(3)
    s = math.sqrt(dx * dx + dy * dy)  # sin of the angle between d and z; the axis (dy, -dx, 0) / s
    if s > 1e-12:
        ux, uy = dy / s, -dx / s
        c = dz
        rv[0, 0], rv[0, 1], rv[0, 2] = c + ux * ux * (1 - c), ux * uy * (1 - c), uy * s
        rv[1, 0], rv[1, 1], rv[1, 2] = ux * uy * (1 - c), c + uy * uy * (1 - c), -ux * s
        rv[2, 0], rv[2, 1], rv[2, 2] = -uy * s, ux * s, c
    # J = (1/tz) [[1, 0, -p], [0, 1, -q]] Rv^T S: the first two columns of that product are B
    b00, b01 = rv[0, 0] - p * rv[0, 2], rv[1, 0] - p * rv[1, 2]
    b10, b11 = rv[0, 1] - q * rv[0, 2], rv[1, 1] - q * rv[1, 2]
    det = b00 * b11 - b01 * b10
    if abs(det) < 1e-15:
        return False
    a00, a01 = (b11 * j00 - b01 * j10) / det, (b11 * j01 - b01 * j11) / det
    a10, a11 = (-b10 * j00 + b00 * j10) / det, (-b10 * j01 + b00 * j11) / det
    # the largest singular value of A = B^-1 J is 1 / tz; A / gamma is the top of S's two columns
    m00, m01, m11 = a00 * a00 + a10 * a10, a00 * a01 + a10 * a11, a01 * a01 + a11 * a11
    gamma = math.sqrt(0.5 * (m00 + m11 + math.sqrt((m00 - m11) ** 2 + 4.0 * m01 * m01)))
    if not gamma > 1e-15:
        return False
    r00, r01, r10, r11 = a00 / gamma, a01 / gamma, a10 / gamma, a11 / gamma
    c0 = math.sqrt(max(0.0, 1.0 - r00 * r00 - r10 * r10))
    c1 = math.sqrt(max(0.0, 1.0 - r01 * r01 - r11 * r11))
    if r00 * r01 + r10 * r11 > 0:  # orthogonal columns: c0 c1 = -(col0 . col1)
        c1 = -c1
    for sol in range(2):  # the two completions of the columns: the two poses
        sg = 1.0 if sol == 0 else -1.0
        s1x, s1y, s1z = r00, r10, sg * c0
        s2x, s2y, s2z = r01, r11, sg * c1
        s3x, s3y, s3z = s1y * s2z - s1z * s2y, s1z * s2x - s1x * s2z, s1x * s2y - s1y * s2x
        for i in range(3):  # R = Rv^T S
            rs[sol, i, 0] = rv[0, i] * s1x + rv[1, i] * s1y + rv[2, i] * s1z
            rs[sol, i, 1] = rv[0, i] * s2x + rv[1, i] * s2y + rv[2, i] * s2z
            rs[sol, i, 2] = rv[0, i] * s3x + rv[1, i] * s3y + rv[2, i] * s3z
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def _ippe_translation(r, obj, img, t):
    """The translation (into ``t`` (3,)) of rotation ``r`` fitting the object points ``obj`` (4, 2)
    to the normalized image points ``img`` by least squares: u (r3.X + tz) = r1.X + tx, and v;
    False when the fit is singular."""
    ata = np.zeros((3, 3))
    atb = np.zeros(3)
    for i in range(4):
        x, y = obj[i, 0], obj[i, 1]
        xc, yc, zc = r[0, 0] * x + r[0, 1] * y, r[1, 0] * x + r[1, 1] * y, r[2, 0] * x + r[2, 1] * y
        u, v = img[i, 0], img[i, 1]
        # rows (1, 0, -u) . t = u zc - xc and (0, 1, -v) . t = v zc - yc
        ata[0, 0] += 1.0
        ata[1, 1] += 1.0
        ata[0, 2] -= u
        ata[1, 2] -= v
        ata[2, 2] += u * u + v * v
        atb[0] += u * zc - xc
        atb[1] += v * zc - yc
        atb[2] -= u * (u * zc - xc) + v * (v * zc - yc)
    ata[2, 0], ata[2, 1] = ata[0, 2], ata[1, 2]
    if not _solve(ata, atb):
        return False
    t[0], t[1], t[2] = atb[0], atb[1], atb[2]
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def _reprojection_rms(r, t, obj, pix, kmat):
    """RMS over the 8 coordinates of the pixel reprojection error of pose (r, t), pinhole
    ``kmat`` (fx, fy, cx, cy only: OpenCV's projection has no skew)."""
    tot = 0.0
    for i in range(4):
        x, y = obj[i, 0], obj[i, 1]
        xc = r[0, 0] * x + r[0, 1] * y + t[0]
        yc = r[1, 0] * x + r[1, 1] * y + t[1]
        zc = r[2, 0] * x + r[2, 1] * y + t[2]
        pu = kmat[0, 0] * xc / zc + kmat[0, 2] - pix[i, 0]
        pv = kmat[1, 1] * yc / zc + kmat[1, 2] - pix[i, 1]
        tot += pu * pu + pv * pv
    return math.sqrt(tot / 8.0)


@njit(cache=True, nogil=True, error_model="numpy")
def _ippe_square(norm, pix, halves, kmat, mirrored):
    """Both IPPE poses of K squares of half sides ``halves`` (K,) m from their normalized (undistorted)
    corners ``norm`` (K, 4, 2) and pixel corners ``pix`` (K, 4, 2) in the marker's corner order:
    rvecs, tvecs (K, 2, 3) and pinhole reprojection RMS errors (K, 2) px (intrinsics ``kmat``,
    no distortion), best first; ``ok`` (K,) False where the quad is degenerate.

    IPPE (Collins and Bartoli, "Infinitesimal Plane-based Pose Estimation", 2014): the homography
    of the square's four corners, its Jacobian at the centre, the rotation taking the centre's
    viewing ray to the optical axis; the largest singular value of the Jacobian so turned is
    1 / tz, and the two ways of completing its columns to a rotation are the two poses. The
    translation of each is the least-squares fit on the normalized image."""
    k_n = norm.shape[0]
    rvecs, tvecs = np.zeros((k_n, 2, 3)), np.zeros((k_n, 2, 3))
    errs = np.full((k_n, 2), np.inf)
    ok = np.zeros(k_n, np.bool_)
    obj, img, px = np.empty((4, 2)), np.empty((4, 2)), np.empty((4, 2))
    rs = np.empty((2, 3, 3))
    ts = np.empty((2, 3))
    hm = np.empty((3, 3))
    for k in range(k_n):
        half = halves[k]
        obj[0, 0], obj[0, 1], obj[1, 0], obj[1, 1] = -half, half, half, half
        obj[2, 0], obj[2, 1], obj[3, 0], obj[3, 1] = half, -half, -half, -half
        for i in range(4):
            src = (1, 0, 3, 2)[i] if mirrored[k] else i  # a mirrored marker's corners run the other way
            img[i, 0], img[i, 1] = norm[k, src, 0], norm[k, src, 1]
            px[i, 0], px[i, 1] = pix[k, src, 0], pix[k, src, 1]
        if not _square_homography(obj, img, hm) or not _ippe_rotations(hm, rs):
            continue
        if not (_ippe_translation(rs[0], obj, img, ts[0]) and _ippe_translation(rs[1], obj, img, ts[1])):
            continue
        for sol in range(2):
            errs[k, sol] = _reprojection_rms(rs[sol], ts[sol], obj, px, kmat)
        first = 0 if errs[k, 0] <= errs[k, 1] else 1
        errs[k, 0], errs[k, 1] = errs[k, first], errs[k, 1 - first]
        for j in range(2):
            sol = first if j == 0 else 1 - first
            if mirrored[k]:  # seen from behind: the marker's own z points away from the camera
                for i in range(3):
                    rs[sol, i, 0], rs[sol, i, 2] = -rs[sol, i, 0], -rs[sol, i, 2]
            rvecs[k, j] = _rotvec(rs[sol])
            tvecs[k, j] = ts[sol]
        ok[k] = True
    return rvecs, tvecs, errs, ok


@njit(cache=True, nogil=True, error_model="numpy")
def _rodrigues(r0: float, r1: float, r2: float, out: np.ndarray) -> None:
    """The rotation matrix of Rodrigues vector (r0, r1, r2) into ``out`` (3, 3)."""
    angle = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    if angle < 1e-12:
        for i in range(3):
            for j in range(3):
                out[i, j] = 1.0 if i == j else 0.0
        return
    x, y, z = r0 / angle, r1 / angle, r2 / angle
    c, s = math.cos(angle), math.sin(angle)
    v = 1.0 - c
    out[0, 0], out[0, 1], out[0, 2] = c + x * x * v, x * y * v - z * s, x * z * v + y * s
    out[1, 0], out[1, 1], out[1, 2] = y * x * v + z * s, c + y * y * v, y * z * v - x * s
    out[2, 0], out[2, 1], out[2, 2] = z * x * v - y * s, z * y * v + x * s, c + z * z * v


@njit(cache=True, nogil=True, error_model="numpy")
def _branch_turn(rv2: np.ndarray, tv2: np.ndarray, r0: np.ndarray, rk: np.ndarray, turn: np.ndarray,
                 theta: np.ndarray, tsel: np.ndarray, i: int) -> None:
    """Of one quad's two IPPE solutions (``rv2``, ``tv2`` (2, 3)) the one nearer rotation ``r0``:
    its small turn from ``r0`` (the axial vector of R r0^T) into ``theta[i]``, its translation
    into ``tsel[i]`` (``rk``, ``turn``: (3, 3) scratch)."""
    best, best_tr = 0, -10.0
    for b in range(2):
        _rodrigues(rv2[b, 0], rv2[b, 1], rv2[b, 2], rk)
        tr = 0.0
        for a in range(3):
            for c in range(3):
                tr += rk[a, c] * r0[a, c]  # trace(rk @ r0.T)
        if tr > best_tr:
            best, best_tr = b, tr
    _rodrigues(rv2[best, 0], rv2[best, 1], rv2[best, 2], rk)
    for a in range(3):
        for c in range(3):
            acc = 0.0
            for e in range(3):
                acc += rk[a, e] * r0[c, e]
            turn[a, c] = acc
    theta[i, 0] = 0.5 * (turn[2, 1] - turn[1, 2])
    theta[i, 1] = 0.5 * (turn[0, 2] - turn[2, 0])
    theta[i, 2] = 0.5 * (turn[1, 0] - turn[0, 1])
    for a in range(3):
        tsel[i, a] = tv2[best, a]


@njit(cache=True, nogil=True, error_model="numpy")
def _left_jacobian(x: float, y: float, z: float) -> np.ndarray:
    """SO(3)'s left Jacobian at Rodrigues vector (x, y, z): (3, 3) (plain loops: numba's matrix
    product and solver need SciPy's BLAS, which the base install does not have)."""
    angle = math.sqrt(x * x + y * y + z * z)
    sk = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    if angle < 1e-8:
        f1, f2 = 0.5, 0.0
    else:
        f1 = (1.0 - math.cos(angle)) / angle**2
        f2 = (angle - math.sin(angle)) / angle**3
    out = np.empty((3, 3))
    for a in range(3):
        for c in range(3):
            sk2 = sk[a, 0] * sk[0, c] + sk[a, 1] * sk[1, c] + sk[a, 2] * sk[2, c]
            out[a, c] = (1.0 if a == c else 0.0) + f1 * sk[a, c] + f2 * sk2
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _solve3(m: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """``out`` (3, N) = inverse(``m`` (3, 3)) @ ``b`` (3, N), by the adjugate (no BLAS)."""
    c00 = m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1]
    c01 = m[0, 2] * m[2, 1] - m[0, 1] * m[2, 2]
    c02 = m[0, 1] * m[1, 2] - m[0, 2] * m[1, 1]
    c10 = m[1, 2] * m[2, 0] - m[1, 0] * m[2, 2]
    c11 = m[0, 0] * m[2, 2] - m[0, 2] * m[2, 0]
    c12 = m[0, 2] * m[1, 0] - m[0, 0] * m[1, 2]
    c20 = m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]
    c21 = m[0, 1] * m[2, 0] - m[0, 0] * m[2, 1]
    c22 = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    det = m[0, 0] * c00 + m[0, 1] * c10 + m[0, 2] * c20
    inv = np.array([[c00, c01, c02], [c10, c11, c12], [c20, c21, c22]]) / det
    for a in range(3):
        for j in range(b.shape[1]):
            out[a, j] = inv[a, 0] * b[0, j] + inv[a, 1] * b[1, j] + inv[a, 2] * b[2, j]


@njit(cache=True, nogil=True, error_model="numpy")
def _pose_covariances(rvecs: np.ndarray, tvecs: np.ndarray, ok: np.ndarray, pose_rvecs: np.ndarray, h: float, sigma: float) -> np.ndarray:
    """(K, 6, 6) covariances over (rvec, tvec) from both IPPE solutions (K * 9, 2, 3) of each
    marker's quad as it is and with each of its 8 coordinates moved by ``h`` px (forward
    differences): per solution the branch nearer the reported rotation ``pose_rvecs`` (K, 3), its
    small turn from it mapped to a change of the rotation vector through SO(3)'s left Jacobian;
    ``sigma`` px of independent corner noise. Markers with a failed solve get inf."""
    k_n = pose_rvecs.shape[0]
    out = np.full((k_n, 6, 6), np.inf)
    r0 = np.empty((3, 3))
    rk = np.empty((3, 3))
    turn = np.empty((3, 3))
    theta = np.empty((9, 3))
    tsel = np.empty((9, 3))
    jac = np.empty((6, 8))
    turns = np.empty((3, 8))
    for k in range(k_n):
        if not ok[9 * k : 9 * k + 9].all():
            continue
        _rodrigues(pose_rvecs[k, 0], pose_rvecs[k, 1], pose_rvecs[k, 2], r0)
        for i in range(9):
            _branch_turn(rvecs[9 * k + i], tvecs[9 * k + i], r0, rk, turn, theta, tsel, i)
        for j in range(8):
            for a in range(3):
                turns[a, j] = (theta[1 + j, a] - theta[0, a]) / h
                jac[3 + a, j] = (tsel[1 + j, a] - tsel[0, a]) / h
        _solve3(_left_jacobian(pose_rvecs[k, 0], pose_rvecs[k, 1], pose_rvecs[k, 2]), turns, jac[:3])
        for a in range(6):
            for c in range(6):
                acc = 0.0
                for j in range(8):
                    acc += jac[a, j] * jac[c, j]
                out[k, a, c] = sigma * sigma * acc
    return out
