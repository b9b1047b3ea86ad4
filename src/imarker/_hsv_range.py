"""The compiled HSV range test behind :func:`imarker.kernels.hsv_outside` and :mod:`imarker.reveal.masking` (numba; imported on the first
masking call, compiled once and cached on disk): the mask of ``cv2.inRange`` of
``cv2.cvtColor(image, cv2.COLOR_BGR2HSV)``, bit for bit, without the HSV image.

OpenCV's 8-bit BGR->HSV (``color_hsv.simd.hpp``) computes, with ``v = max(b, g, r)`` and
``d = v - min(b, g, r)``, ``s = (d * sdiv[v] + 2048) >> 12`` and ``h = (num * hdiv[d] + 2048) >> 12``
(+180 when negative), ``num`` being ``g - b``, ``b - r + 2d`` or ``r - g + 4d`` as r, g or b is the
maximum, from the tables ``sdiv[v] = round(255 * 4096 / v)`` and ``hdiv[d] = round(30 * 4096 / d)``.

Here each pixel is one pass of float32 arithmetic that LLVM vectorizes (8 pixels a lane; a table
look-up would be a gather, which it does not vectorize): the table entries are the float32
quotients rounded to the nearest integer (equal to OpenCV's tables for every entry: none of the
exact quotients is within float32's error of a half),
``d * sdiv[v]`` and ``num * hdiv[d]`` stay below 2^24 (``d <= v``; ``|num| <= 5d``), so exact,
and ``s >= a`` is ``d * sdiv[v] >= 4096 a - 2048``: integer comparisons, no rounding anywhere.
The hue's branch (which channel is the maximum) and ``num`` are chosen in bytes and 16-bit lanes.
tests/test_reveal_masking.py holds the mask equal to OpenCV's on every one of the 2^24 colours.
"""

from __future__ import annotations

import numpy as np
from numba import njit, uintp

#: no NaN, infinity or signed zero arises, and every value is an integer below 2^24, so exact
#: under contraction (FMA); no reciprocal approximation ("arcp", "afn"): the quotients must be
#: correctly rounded
_EXACT_MATH = {"nnan", "ninf", "nsz", "contract"}


@njit(cache=True, nogil=True, boundscheck=False, fastmath=_EXACT_MATH)
def _outside(flat, lim, vb, mask, val):
    """:func:`_outside_span` of every pixel."""
    _outside_span(flat, lim, vb, mask, val, 0, mask.size)


@njit(cache=True, nogil=True, boundscheck=False, fastmath=_EXACT_MATH, inline="always")
def _outside_span(flat, lim, vb, mask, val, a, b):
    """Pixels ``a`` to ``b`` (flat indices): ``mask`` 255 where the pixel is outside, 0 inside; ``val`` = V. ``lim`` float32: s-product
    bounds (lo, hi), raw-hue-product bounds (lo, hi), inverted hue, capped (an upper S or V bound
    below 255); ``vb`` uint8: V bounds. The capped test is loop-invariant: LLVM unswitches it into
    two loops, the presets' (upper S and V 255) one compare lighter."""
    xlo, xhi, ylo, yhi = lim[0], lim[1], lim[2], lim[3]
    inv = lim[4] != 0
    capped = lim[5] != 0
    vlo, vhi = vb[0], vb[1]
    one, c255 = np.float32(1.0), np.float32(255.0)
    ks, kh = np.float32(255 * 4096), np.float32(30 * 4096)
    for k in range(a, b):
        j = uintp(k)  # unsigned: no negative-index wrap, which would keep LLVM from vectorizing
        i = j * uintp(3)
        bi, gi, ri = flat[i], flat[i + uintp(1)], flat[i + uintp(2)]
        vi = max(bi, max(gi, ri))
        val[j] = vi
        di = np.uint8(vi - min(bi, min(gi, ri)))
        isr, isg = vi == ri, vi == gi
        x1 = gi if isr else (bi if isg else ri)
        x2 = bi if isr else (ri if isg else gi)
        off = np.uint8(0) if isr else (np.uint8(2) if isg else np.uint8(4))
        # num + 255 in 0..1530: truncated to 16 bits, so LLVM computes it in 16-bit lanes
        w = np.uint16(np.int64(x1) - np.int64(x2) + 255 + np.int64(off) * np.int64(di))
        v, d = np.float32(vi), np.float32(di)
        x = d * np.rint(ks / max(v, one))  # d = 0 (v = 0 too): 0, as OpenCV's s and h
        y = (np.float32(w) - c255) * np.rint(kh / max(d, one))
        hin = (y >= ylo) & (y < yhi)
        ok = (vi >= vlo) & (x >= xlo) & (hin != inv)
        if capped:
            ok = ok & (vi <= vhi) & (x < xhi)
        mask[j] = np.uint8(0) if ok else np.uint8(255)


def _raw_hue_interval(lo: int, hi: int) -> tuple[int, int, bool]:
    """Final hues ``lo..hi`` (0-179, ``lo <= hi``) as raw hues: ``(a, b, inverted)``, the raw hue
    in ``[a, b]`` (or outside it, when inverted). The raw hue (before +180) lies in -30..150, and
    a final hue h is a raw hue h or h - 180; a range holding 150 is the two ends of the raw range,
    the complement of one interval."""
    if hi < 150:
        return lo, hi, False
    if lo > 150:
        return lo - 180, hi - 180, False
    return hi - 179, lo - 1, True  # raw [lo, 150] and [-30, hi - 180]


def _limits(lower: tuple[int, int, int], upper: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_outside`'s ``lim`` and ``vb`` of validated bounds (lower hue > upper hue wraps
    around red)."""
    hlo, hhi = lower[0], upper[0]
    if hlo <= hhi:
        a, b, inv = _raw_hue_interval(hlo, hhi)
    elif hhi + 1 <= hlo - 1:  # a red range: the complement of the hues between
        a, b, inv = _raw_hue_interval(hhi + 1, hlo - 1)
        inv = not inv
    else:  # lower hue = upper hue + 1: every hue
        a, b, inv = -30, 150, False
    capped = upper[1] < 255 or upper[2] < 255
    lim = np.array([4096 * lower[1] - 2048, 4096 * upper[1] + 2048, 4096 * a - 2048, 4096 * b + 2048, inv, capped], np.float32)
    return lim, np.array([lower[2], upper[2]], np.uint8)


def outside(image: np.ndarray, lower: tuple[int, int, int], upper: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(mask, value) of a C-contiguous (H, W, 3) uint8 BGR image and validated bounds (lower hue >
    upper hue wraps around red): 255 where the pixel's HSV lies outside, and V = max(B, G, R)."""
    lim, vb = _limits(lower, upper)
    mask = np.empty(image.shape[:2], np.uint8)
    val = np.empty(image.shape[:2], np.uint8)
    _outside(image.reshape(-1), lim, vb, mask.reshape(-1), val.reshape(-1))
    return mask, val


def outside_tiled(image: np.ndarray, lower: tuple[int, int, int], upper: tuple[int, int, int],
                  tile: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mask, value, state) of :func:`outside` with the full-resolution test only where a pass over
    every third row sees both sides of the range within ``_REACH`` px of a ``tile`` px tile
    (:func:`_outside_tiled`; ``state``: each tile's verdict). Every sampled row and every
    computed tile is :func:`outside`'s; a filled tile differs from it only by pixels of the other
    side that hold no 3 x 3 block (docs/performance.md)."""
    h, w = image.shape[:2]
    lim, vb = _limits(lower, upper)
    mask = np.empty((h, w), np.uint8)
    val = np.empty((h, w), np.uint8)
    state = np.empty((-(-h // tile), -(-w // tile)), np.uint8)
    _outside_tiled(image.reshape(-1), h, w, lim, vb, int(tile), mask.reshape(-1), val.reshape(-1), state)
    return mask, val, state


@njit(cache=True, nogil=True, boundscheck=False)
def _max_channel(flat, val):
    """``val`` = max(B, G, R) of each pixel of the flat BGR bytes (vectorized by LLVM)."""
    for k in range(val.size):
        j = uintp(k)  # unsigned: no negative-index wrap
        i = j * uintp(3)
        val[j] = max(flat[i], max(flat[i + uintp(1)], flat[i + uintp(2)]))


def value(image: np.ndarray) -> np.ndarray:
    """V = max(B, G, R) of a C-contiguous (H, W, 3) uint8 BGR image, (H, W) uint8: HSV's value."""
    val = np.empty(image.shape[:2], np.uint8)
    _max_channel(image.reshape(-1), val.reshape(-1))
    return val


#: the tile test's reach past a tile, px: a 3x3 opening at a pixel reads raw pixels up to 2 px
#: away, each through a 3 x 3 block up to 2 px further (docs/performance.md)
_REACH = 4


@njit(cache=True, nogil=True, boundscheck=False)
def _group_bits(row, gand, gor):
    """Per group of 4 px of ``row`` (the last one shorter): the AND and the OR of its bytes."""
    w = row.size
    full = w // 4
    for k in range(full):
        i = uintp(k) * uintp(4)
        a, b, c, d = row[i], row[i + uintp(1)], row[i + uintp(2)], row[i + uintp(3)]
        gand[k] = a & b & c & d
        gor[k] = a | b | c | d
    if full * 4 < w:
        a, o = np.uint8(255), np.uint8(0)
        for x in range(full * 4, w):
            a &= row[x]
            o |= row[x]
        gand[full] = a
        gor[full] = o


@njit(cache=True, nogil=True, boundscheck=False)
def _sampled(y, h):
    return y % 3 == 0 or y == h - 1


@njit(cache=True, nogil=True, boundscheck=False)
def _tile_row(flat, lim, vb, mask, val, states, tile, base, w):
    """One unsampled row (from flat pixel ``base``, ``w`` px) of a row of tiles with verdicts
    ``states``, a run of equal verdicts at a time: tested in full, or filled (and V computed)."""
    ntx = states.size
    tx = 0
    while tx < ntx:
        s = states[tx]
        end = tx + 1
        while end < ntx and states[end] == s:
            end += 1
        x0, x1 = tx * tile, min(w, end * tile)
        if s == 2:
            _outside_span(flat, lim, vb, mask, val, base + x0, base + x1)
        else:
            fill = np.uint8(255 * s)
            for x in range(base + x0, base + x1):
                j = uintp(x)
                i = j * uintp(3)
                mask[j] = fill
                val[j] = max(flat[i], max(flat[i + uintp(1)], flat[i + uintp(2)]))
        tx = end


@njit(cache=True, nogil=True, boundscheck=False)
def _outside_tiled(flat, h, w, lim, vb, tile, mask, val, state):
    """:func:`_outside` on every third row (and the last) of the (h, w) BGR bytes ``flat``, then
    on the other rows only of the ``tile`` x ``tile`` px tiles (``tile`` a multiple of 4) where
    those rows, within ``_REACH`` px of the tile, hold both 0 and 255; the other tiles' rows take
    the one value their sampled rows hold; ``val`` (V) is every pixel's. ``state``
    (tiles down, tiles across) uint8 gets each tile's verdict: 0 / 1 filled with 0 / 255, 2
    computed."""
    nty, ntx = state.shape
    ng = (w + 3) // 4
    per = tile // 4  # (_REACH: one group of 4 px)
    # each sampled row tested, and per group of 4 px its AND and OR (0/255 masks: equal where the
    # group is uniform)
    rows = np.empty(h // 3 + 2, np.int64)
    gand = np.empty((rows.size, ng), np.uint8)
    gor = np.empty((rows.size, ng), np.uint8)
    n = 0
    for y in range(h):
        if _sampled(y, h):
            _outside_span(flat, lim, vb, mask, val, y * w, (y + 1) * w)
            _group_bits(mask[y * w : (y + 1) * w], gand[n], gor[n])
            rows[n] = y
            n += 1
    vand = np.empty(ng, np.uint8)
    vor = np.empty(ng, np.uint8)
    r0 = 0
    for ty in range(nty):
        lo, hi = ty * tile - _REACH, (ty + 1) * tile + _REACH
        while r0 < n and rows[r0] < lo:
            r0 += 1
        vand[:] = 255
        vor[:] = 0
        r = r0
        while r < n and rows[r] < hi:
            for g in range(ng):
                vand[g] &= gand[r, g]
                vor[g] |= gor[r, g]
            r += 1
        for tx in range(ntx):
            a, o = np.uint8(255), np.uint8(0)
            for g in range(max(0, tx * per - 1), min(ng, (tx + 1) * per + 1)):
                a &= vand[g]
                o |= vor[g]
            state[ty, tx] = 2 if a != o else (1 if a == 255 else 0)
    for ty in range(nty):
        for y in range(ty * tile, min(h, (ty + 1) * tile)):
            if not _sampled(y, h):
                _tile_row(flat, lim, vb, mask, val, state[ty], tile, y * w, w)

