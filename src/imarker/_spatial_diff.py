"""The compiled dual-vision difference behind :func:`imarker.kernels.spatial_difference_warped`
(numba; imported on the first spatial frame, compiled once and cached on disk): in one pass per
row, the second view's grey sampled bilinearly where the homography puts each pixel of the first
view, the gain, and the absolute difference with the first view, 0 where the second view does
not reach.

Per pixel it is the arithmetic of OpenCV 5's ``warpPerspective(INTER_LINEAR, BORDER_CONSTANT)``
(float32 interpolation ``v0 + fy (v1 - v0)`` between the rows' ``p0 + fx (p1 - p0)``, rounded to
nearest even), ``convertScaleAbs`` (``rint(a * gain)``, saturated), ``absdiff`` and ``bitwise_and``
with the coverage mask. What differs is where the samples are taken:

- Along each row of the first view, the source position is a projective function of x. Within a
  segment of ``seg`` pixels (segments start at multiples of ``seg`` in frame coordinates) it is
  replaced by its minimax line (the chord moved half way to the exact middle); the caller chooses
  ``seg`` so that the chord's error, ``seg**2 / 8`` times the largest second derivative, stays
  within its coordinate tolerance.
- Along such a line, the pixels whose source columns step by exactly one (down for a mirrored
  rig) and whose source row stays the same form a run: their four neighbours are contiguous bytes
  of two source rows, so a run is one vectorized loop (LLVM, 8 float lanes). The run lengths
  follow from the line's slopes; a run ends 1e-6 px before a sample would cross a pixel boundary,
  so each pixel's integer position, and hence every rounding, is the pixel's own, however the row
  is cut into runs: a window of the frame (``x0``, ``y0``) gets the values of the whole frame there.
- Runs are computed in whole blocks of 16 pixels; the pixels past a run's end belong to the runs
  after it and are written again by them (no scalar remainder loop).
- Pixels whose neighbours touch the second view's border are sampled one at a time with the
  border's 0, as OpenCV does.
"""

from __future__ import annotations

import math

import numpy as np
from numba import float32, njit, uintp

_F = float32
#: contraction (FMA) only: no reassociation, the per-pixel rounding stays the written one
_MATH = {"contract"}
#: a run ends this far (px) before a sample would cross into the next source pixel
_EDGE = 1e-6
#: runs are computed in whole blocks of this many pixels
_BLOCK = 16


@njit(cache=True, nogil=True, boundscheck=False, fastmath=_MATH)
def _sample(src, rx0, ry0, sw, sh, x, y):
    """Bilinear sample of the second view at its (x, y) with the border's 0 (``src``: its region
    from (rx0, ry0); pixels outside the view or the region count 0)."""
    fl_x, fl_y = math.floor(x), math.floor(y)
    ix, iy = int(fl_x), int(fl_y)
    fx, fy = _F(x - fl_x), _F(y - fl_y)
    p00 = _pixel(src, rx0, ry0, sw, sh, ix, iy)
    p01 = _pixel(src, rx0, ry0, sw, sh, ix + 1, iy)
    p10 = _pixel(src, rx0, ry0, sw, sh, ix, iy + 1)
    p11 = _pixel(src, rx0, ry0, sw, sh, ix + 1, iy + 1)
    v0 = p00 + fx * (p01 - p00)
    v1 = p10 + fx * (p11 - p10)
    return v0 + fy * (v1 - v0)


@njit(cache=True, nogil=True, boundscheck=False)
def _pixel(src, rx0, ry0, sw, sh, x, y):
    """The second view's grey at its (x, y) as float32, 0 outside the view or the region."""
    rh, rw = src.shape
    if 0 <= x < sw and 0 <= y < sh and 0 <= x - rx0 < rw and 0 <= y - ry0 < rh:
        return _F(src[y - ry0, x - rx0])
    return _F(0.0)


@njit(cache=True, nogil=True, boundscheck=False, fastmath=_MATH, inline="always")
def _lerp(r0, r1, i, ax, ay, g):
    """The gained bilinear sample between columns ``i``, ``i + 1`` of rows ``r0``, ``r1`` at
    fractions (``ax``, ``ay``), rounded and saturated as OpenCV's warp and ``convertScaleAbs``."""
    one = uintp(1)
    p00, p01 = _F(r0[i]), _F(r0[i + one])
    p10, p11 = _F(r1[i]), _F(r1[i + one])
    v0 = p00 + ax * (p01 - p00)
    v1 = p10 + ax * (p11 - p10)
    return np.uint8(min(max(np.rint(np.rint(v0 + ay * (v1 - v0)) * g), _F(0.0)), _F(255.0)))


@njit(cache=True, nogil=True, boundscheck=False, fastmath=_MATH)
def _run(r0, r1, arow, c, x, n, step, ax0, ay0, ex, ey, k0, g):
    """``n`` aligned pixels from ``x`` of ``arow``: source columns ``c + step * j`` and the next on
    rows ``r0``, ``r1``; fractions ``ax0 + ex * (k0 + j)`` and ``ay0 + ey * (k0 + j)``."""
    cu, xu = uintp(c), uintp(x)
    tk = _F(k0)  # (k0 + j < 2**24: the float sum is exact)
    # (two loops, the column falling or rising: an unsigned index, without the negative-index
    # wrap that would keep LLVM from vectorizing)
    if step < 0:
        for j in range(n):
            ju = uintp(j)
            t = tk + _F(np.int32(j))
            arow[xu + ju] = _lerp(r0, r1, cu - ju, ax0 + ex * t, ay0 + ey * t, g)
    else:
        for j in range(n):
            ju = uintp(j)
            t = tk + _F(np.int32(j))
            arow[xu + ju] = _lerp(r0, r1, cu + ju, ax0 + ex * t, ay0 + ey * t, g)


@njit(cache=True, nogil=True, boundscheck=False, fastmath=_MATH)
def _point(m, x, y):
    w = m[2, 0] * x + m[2, 1] * y + m[2, 2]
    return (m[0, 0] * x + m[0, 1] * y + m[0, 2]) / w, (m[1, 0] * x + m[1, 1] * y + m[1, 2]) / w


@njit(cache=True, nogil=True, boundscheck=False, fastmath=_MATH)
def _difference(first, src, m, gain, valid, seg, width, x0, y0, rx0, ry0, sw, sh, aligned, diff, hist, hstep):
    """``aligned`` and ``diff`` (the first view's region ``first`` at (x0, y0) of a frame ``width``
    px wide): ``src`` is the second view's grey region at (rx0, ry0) of a view ``sw`` x ``sh``,
    ``m`` maps first-view px to second-view px, ``valid`` the coverage mask's region. With
    ``hstep`` 1 or 2, ``hist`` (4 * 256,) counts the difference's levels on every ``hstep``-th pixel
    of every ``hstep``-th row (four histograms taking turns: no chain of increments of one bin)."""
    h, w = first.shape
    rh, rw = src.shape
    g = _F(gain)
    zero, top = _F(0.0), _F(255.0)
    one, three, bins = uintp(1), uintp(3), uintp(256)
    for yy in range(h):
        y = y0 + yy
        arow = aligned[yy]
        for q in range(x0 // seg, (x0 + w - 1) // seg + 1):
            xs = q * seg
            n = min(seg, width - xs)
            xl = xs + n - 1
            sx0, sy0 = _point(m, xs, y)
            sx1, sy1 = _point(m, xl, y)
            sxm, sym = _point(m, 0.5 * (xs + xl), y)
            # the minimax line: the chord, moved half way to the exact middle
            dx = 0.5 * (sxm - 0.5 * (sx0 + sx1))
            dy = 0.5 * (sym - 0.5 * (sy0 + sy1))
            bx = (sx1 - sx0) / (n - 1) if n > 1 else 0.0
            by = (sy1 - sy0) / (n - 1) if n > 1 else 0.0
            sx0 += dx
            sy0 += dy
            step = -1 if bx < 0 else 1
            e = bx - step
            good = abs(e) < 0.5 and abs(by) < 0.5
            re = 1.0 / e if abs(e) > 1e-12 else 0.0  # (an e below this drifts < 1e-6 px a row)
            rb = 1.0 / by if abs(by) > 1e-12 else 0.0
            k = max(xs, x0) - xs
            k_end = min(xs + n, x0 + w) - xs
            while k < k_end:
                sx = sx0 + bx * k
                sy = sy0 + by * k
                xx = xs + k - x0
                fl_x, fl_y = math.floor(sx), math.floor(sy)
                ix, iy = int(fl_x), int(fl_y)
                cx, cy = ix - rx0, iy - ry0
                if good and 0 <= ix < sw - 1 and 0 <= iy < sh - 1 and 0 <= cx < rw - 1 and 0 <= cy < rh - 1:
                    fx, fy = sx - fl_x, sy - fl_y
                    run = k_end - k
                    if re > 0:
                        run = min(run, int((1.0 - _EDGE - fx) * re) + 1)
                    elif re < 0:
                        run = min(run, int((_EDGE - fx) * re) + 1)
                    if rb > 0:
                        run = min(run, int((1.0 - _EDGE - fy) * rb) + 1)
                    elif rb < 0:
                        run = min(run, int((_EDGE - fy) * rb) + 1)
                    run = max(1, min(run, cx + 1) if step < 0 else min(run, rw - 1 - cx))
                    nb = (run + _BLOCK - 1) // _BLOCK * _BLOCK
                    if xx + nb > w or (cx - nb + 1 < 0 if step < 0 else cx + nb >= rw):
                        nb = run
                    # the pixel's own base: its fractions do not depend on where its run starts
                    base = ix - step * k
                    _run(src[cy], src[cy + 1], arow, cx, xx, nb, step, _F(sx0 - base), _F(sy0 - iy), _F(e), _F(by), k, g)
                    k += run
                else:
                    a = zero
                    if -1.0 <= sx < sw and -1.0 <= sy < sh:
                        a = min(max(np.rint(np.rint(_sample(src, rx0, ry0, sw, sh, sx, sy)) * g), zero), top)
                    arow[xx] = np.uint8(a)
                    k += 1
        frow, vrow, drow = first[yy], valid[yy], diff[yy]
        for x in range(w):
            fa, aa = frow[x], arow[x]
            drow[x] = (max(fa, aa) - min(fa, aa)) & vrow[x]
        if hstep and yy % hstep == 0:
            for x in range(0, w, hstep):
                xu = uintp(x)
                hist[((xu >> one) & three) * bins + uintp(drow[xu])] += 1
