"""The numba-compiled border following behind :func:`imarker.recognition.candidates.mask_quads`
(imported on the first call there; compiled on first use and cached on disk).

Suzuki and Abe's border following (1985), as ``cv2.findContours`` with ``RETR_LIST`` and
``CHAIN_APPROX_NONE`` runs it: every border of the foreground's 8-connected components, outer
ones and holes, each from its first pixel in raster order. OpenCV hands each border to Python as
its own array, and a speckled mask has thousands of specks' borders; here every border is traced
(tracing marks the pixels that tell later borders apart) but only those of a wanted length are
written out, into one buffer.
"""

from __future__ import annotations

import numpy as np
from numba import njit, uintp

# the 8 neighbours counter-clockwise on screen (row i down, column j right): E, NE, N, NW, W, SW, S, SE
_DI = np.array([0, -1, -1, -1, 0, 1, 1, 1])
_DJ = np.array([1, 1, 0, -1, -1, -1, 0, 1])


@njit(cache=True, nogil=True)
def _follow(f: np.ndarray, width: int, off: np.ndarray, k0: int, d0: int, out: np.ndarray, at: int, cap: int) -> int:
    """Suzuki-Abe step 3 on the framed image ``f`` (flat, rows of ``width`` bytes; ``off``: the
    flat offsets of the 8 neighbours): the border through pixel ``k0`` from its background
    neighbour in direction ``d0`` (0: east, 4: west); marks its pixels (2: on a border, -2: on a
    border with background to its right); writes its (x, y) points, less the frame, to
    ``out[at:]`` while they fit under ``cap``; returns its length."""
    d1 = -1
    for s in range(8):  # (3.1) clockwise about k0 from k2: the first foreground pixel
        d = (d0 - s) & 7
        if f[k0 + off[d]] != 0:
            d1 = d
            break
    if d1 < 0:  # an isolated pixel
        f[k0] = -2
        if at < cap:
            out[at, 0], out[at, 1] = k0 % width - 1, k0 // width - 1
        return 1
    k1 = k0 + off[d1]
    # (3.2) cur = (i3, j3); dp: the direction from cur to (i2, j2), the pixel before it
    cur, dp = k0, d1
    n = 0
    while True:
        # (3.3) counter-clockwise about cur from the neighbour after (i2, j2)
        east_zero = False
        d4 = dp
        for s in range(1, 9):
            d = (dp + s) & 7
            if f[cur + off[d]] != 0:
                d4 = d
                break
            if d == 0:
                east_zero = True
        # (3.4)
        if east_zero:
            f[cur] = -2
        elif f[cur] == 1:
            f[cur] = 2
        if at + n < cap:
            out[at + n, 0], out[at + n, 1] = cur % width - 1, cur // width - 1
        n += 1
        nxt = cur + off[d4]
        # (3.5) back at the start, about to repeat its first step
        if nxt == k0 and cur == k1:
            return n
        cur, dp = nxt, (d4 + 4) & 7


@njit(cache=True, nogil=True, boundscheck=False)
def _framed(mask: np.ndarray, width: int) -> np.ndarray:
    """1 where ``mask`` is 0, else 0, in rows of ``width`` (a multiple of 8) bytes with a frame
    of 0 about it (one row above and below, one column left, the rest of each row right)."""
    h, w = mask.shape
    f = np.zeros((h + 2) * width, np.int8)
    m = mask.ravel()
    for i in range(h):
        row = uintp((i + 1) * width + 1)
        src = uintp(i * w)
        for j in range(w):
            f[row + uintp(j)] = np.int8(m[src + uintp(j)] == 0)
    return f


@njit(cache=True, nogil=True, boundscheck=False)
def _next_start(f: np.ndarray, words: np.ndarray, k: int, end: int) -> tuple:
    """The first pixel from ``k`` (before ``end``) of the framed image ``f`` (and its 8-byte
    ``words``) where a border starts, raster order: (pixel, 1 for an outer border or 2 for a
    hole's), or (-1, 0). A border starts only at a foreground pixel beside a background one, so
    a word of background is passed over, of a word without a background byte only the first
    byte's left and the last byte's right neighbours are looked at, and of a run of unmarked
    foreground words only the run's ends."""
    lo, hi = np.uint64(0x0101010101010101), np.uint64(0x8080808080808080)
    while k < end:
        if k & 7 == 0:
            word = words[k >> 3]
            if word == 0:
                k += 8
                continue
            if word == lo:  # unmarked foreground: a run of such words has borders at its ends only
                if f[k - 1] == 0:
                    return k, 1
                q = k >> 3
                while words[q + 1] == lo:  # (a row ends in background bytes)
                    q += 1
                k = q * 8
                if f[k + 8] == 0:
                    return k + 7, 2
                k += 8
                continue
            if ((word - lo) & ~word & hi) == 0:  # no background byte
                if f[k] == 1 and f[k - 1] == 0:
                    return k, 1
                if f[k + 7] >= 1 and f[k + 8] == 0:
                    return k + 7, 2
                k += 8
                continue
        v = f[k]
        if v == 1 and f[k - 1] == 0:
            return k, 1
        if v >= 1 and f[k + 1] == 0:
            return k, 2
        k += 1
    return -1, 0


@njit(cache=True, nogil=True)
def dark_borders(mask: np.ndarray, min_len: int, max_len: int) -> tuple:
    """Every border of the dark (0) pixels of a binary ``mask``, outer and hole, as
    ``cv2.findContours(255 - mask, RETR_LIST, CHAIN_APPROX_NONE)`` finds them (OpenCV 5: beyond the
    image is background), keeping those of ``min_len`` to ``max_len`` points:
    (points (P, 2) int32 (x, y), starts (K + 1,) int64: border k is ``points[starts[k]:starts[k + 1]]``)."""
    h, w = mask.shape
    width = (w + 2 + 7) // 8 * 8
    f = _framed(mask, width)
    words = f.view(np.uint64)
    room = min(max_len, 4 * (h + 2) * (w + 2))  # (a border passes a pixel at most four times)
    cap = 4 * (h + w) + 16 + room
    out = np.empty((cap, 2), np.int32)
    starts = [0]
    at = 0
    off = _DI * width + _DJ
    k, end = width, (h + 1) * width
    while True:
        k, kind = _next_start(f, words, k, end)
        if k < 0:
            break
        n = _follow(f, width, off, k, 4 if kind == 1 else 0, out, at, cap)
        if min_len <= n <= max_len and at + n <= cap:
            at += n
            starts.append(at)
            if cap - at < room:  # room for the longest wanted border
                grown = np.empty((2 * cap, 2), np.int32)
                grown[:at] = out[:at]
                out = grown
                cap = grown.shape[0]
        k += 1
    return out[:at].copy(), np.array(starts, np.int64)
