"""Decoding: the cells of a quad read, their errors corrected, the code identified and scored.

- :class:`CellReader`: the direct read of quads OpenCV did not decode (mean and median cell
  levels, Otsu's split, the border ring's polarity, the dictionary's own identification, with
  only as many corrected bits as a random pattern would rarely match), and which ids are wanted
  (the listed ones; codes without 2-D structure, what blobs decode as, are dropped).
- :func:`read_codes` and :func:`code_errors`: one read of quads against the codes they should carry
  (a tracked marker's identity rule), :func:`decode_confidence`: ``hamming`` and ``margin`` per
  detection from the same read, :func:`reidentify_quads`: the edge fit and that read in one pass.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache
from math import comb
from typing import NamedTuple

import cv2
import numpy as np

from ..config import MarkerParams, RecognitionParams
from ..dictionaries import get_dictionary, uniform_code_ids
from ..kernels import EdgeFit, box_means, cell_levels, clockwise, code_read, otsu_split, quad_sides, reidentify
from ..types import Detection, ImarkerError
from .corners import edge_fit

__all__ = ["random_match", "CellReader", "direct_read_bits", "alignments",
           "CodeRead", "read_codes", "code_errors", "Reidentified", "reidentify_quads", "decode_confidence",
           "MAX_SHIFT_CELLS"]

#: largest move of a re-identified corner from its prediction (cells, plus 1 px) accepted without a
#: new detection: a constant-velocity prediction is within ~1 px on simulated pans at 3 px/frame;
#: a corner that moved further converged on another feature (the code can still read right)
MAX_SHIFT_CELLS = 0.2

#: (id, corners (4, 2) float32 in the marker's own order): one decoded quad
Decoded = tuple[int, np.ndarray]


def random_match(dictionary: cv2.aruco.Dictionary, corrected: int) -> float:
    """The chance that a random cell pattern reads as some code of ``dictionary`` (any of its 4
    rotations) when ``corrected`` bit errors are corrected (0 for ``corrected`` < 0: no read)."""
    if corrected < 0:
        return 0.0
    bits = dictionary.markerSize**2
    return 4 * dictionary.bytesList.shape[0] * sum(comb(bits, e) for e in range(corrected + 1)) / 2.0**bits


def direct_read_bits(dictionaries: list[cv2.aruco.Dictionary], rate: float, bound: float) -> list[int]:
    """Bit errors the direct read may correct in each of ``dictionaries`` (read on the same quads):
    at most ``rate`` of each one's correction capacity, and few enough that the chances of a random
    cell pattern reading as a code of any of them add up to at most ``bound``; -1 for a dictionary
    left to OpenCV's read (dense ones such as 4X4_1000, where even an exact match is likelier).

    The budget is spent level by level: exact reads first, then one corrected bit more at a time,
    within a level the cheapest dictionary first; one dictionary gets what it would alone."""
    allowed = [-1] * len(dictionaries)
    caps = [int(d.maxCorrectionBits * rate) for d in dictionaries]
    spent = 0.0
    for level in range(max(caps, default=-1) + 1):
        rises = sorted(
            (random_match(d, level) - random_match(d, level - 1), k) for k, d in enumerate(dictionaries)
            if level <= caps[k] and allowed[k] == level - 1
        )
        for cost, k in rises:
            if spent + cost <= bound:
                spent += cost
                allowed[k] = level
    return allowed


def alignments(reach: float, shift: float, step: float) -> np.ndarray:
    """The grid alignments an aligned read tries: (J, 3) float64 rows (grow, dx, dy) in cells, the
    outline grown by ``grow`` cells on every side (negative: shrunk) for ``grow`` in
    -reach..reach and then shifted by (dx, dy) in -shift..shift, all in steps of ``step``; the
    unmoved grid (0, 0, 0) first. Empty when ``reach`` and ``shift`` are both 0."""
    if not step > 0 or reach < 0 or shift < 0:
        raise ImarkerError(f"step must be > 0 and reach, shift >= 0 cells, got step {step}, reach {reach}, shift {shift}")
    if reach == 0 and shift == 0:
        return np.zeros((0, 3))
    grows = np.arange(-np.floor(reach / step + 1e-9), np.floor(reach / step + 1e-9) + 1) * step
    moves = np.arange(-np.floor(shift / step + 1e-9), np.floor(shift / step + 1e-9) + 1) * step
    g, x, y = np.meshgrid(grows, moves, moves, indexing="ij")
    out = np.stack([g.ravel(), x.ravel(), y.ravel()], axis=1)
    first = np.flatnonzero((np.abs(out) < 1e-12).all(axis=1))
    return np.concatenate([out[first], np.delete(out, first, axis=0)])


#: samples per cell and axis of the aligned read's warped patch (an alignment step of 1/4 cell is 2 samples)
_ALIGN_SAMPLES = 8


def _aligned_cells(images: list[np.ndarray], quads: np.ndarray, n: int, align: np.ndarray, span: float) -> np.ndarray:
    """The mean grey level of every cell of an ``n`` x ``n`` grid at each alignment ``align`` (J, 3)
    of each of K ``quads`` (K, 4, 2) in each of ``images``: (K, len(images) * J, n * n). Each quad
    and a margin are warped once per image to a patch of ``_ALIGN_SAMPLES`` samples per cell
    (bilinear), and each cell's central ``span`` is a box mean of it through the patch's integral
    image (area-weighted: a 2-5 px cell is read from its whole centre, not from 9 points)."""
    s = _ALIGN_SAMPLES
    m = int(np.ceil(np.abs(align).max(initial=0.0) * 2 + 0.5))  # margin, cells: a grown, shifted grid stays inside
    side = (n + 2 * m) * s
    src = np.float32([[m * s - 0.5, m * s - 0.5], [(n + m) * s - 0.5, m * s - 0.5], [(n + m) * s - 0.5, (n + m) * s - 0.5],
                      [m * s - 0.5, (n + m) * s - 0.5]])
    grow, dx, dy = align[:, 0:1], align[:, 1:2], align[:, 2:3]
    width = (n + 2 * grow) / n  # cells of the moved grid, in cells of the found one
    idx = np.arange(n)[None] + 0.5
    half = 0.5 * span * width * s
    # cell boxes in patch samples (sample i covers [i, i + 1)), the same for every quad
    cu = (m - grow + idx * width + dx) * s
    cv_ = (m - grow + idx * width + dy) * s
    u0 = np.clip(np.rint(cu - half), 0, side - 1).astype(np.int64)
    u1 = np.clip(np.maximum(np.rint(cu + half), u0 + 1), 1, side).astype(np.int64)
    v0 = np.clip(np.rint(cv_ - half), 0, side - 1).astype(np.int64)
    v1 = np.clip(np.maximum(np.rint(cv_ + half), v0 + 1), 1, side).astype(np.int64)
    area = ((v1 - v0)[:, :, None] * (u1 - u0)[:, None, :]).ravel().astype(np.float64)
    row = side + 1  # the integral image's width
    corners = np.stack([(v1[:, :, None] * row + u1[:, None, :]).ravel(), (v0[:, :, None] * row + u1[:, None, :]).ravel(),
                        (v1[:, :, None] * row + u0[:, None, :]).ravel(), (v0[:, :, None] * row + u0[:, None, :]).ravel()])
    out = np.empty((len(quads), len(images), len(align) * n * n))
    for k, quad in enumerate(quads):
        h = cv2.getPerspectiveTransform(src, np.asarray(quad, np.float32))
        for i, img in enumerate(images):
            patch = cv2.warpPerspective(img, h, (side, side), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                        borderMode=cv2.BORDER_REPLICATE)
            box_means(cv2.integral(patch, sdepth=cv2.CV_64F).ravel(), corners, area, out[k, i])
    return out.reshape(len(quads), len(images) * len(align), n * n)


def _aligned_quads(quad: np.ndarray, n: int, align: np.ndarray) -> np.ndarray:
    """The outline corners of each alignment (J, 3) of ``quad``'s n-cell grid: (J, 4, 2) px,
    through the quad's homography (perspective-correct)."""
    unit = np.float32([[0, 0], [1, 0], [1, 1], [0, 1]])
    h = cv2.getPerspectiveTransform(unit, np.asarray(quad, np.float32))
    grow, dx, dy = align[:, 0:1], align[:, 1:2], align[:, 2:3]
    u = (np.array([0.0, n, n, 0.0])[None] + np.array([-1.0, 1, 1, -1])[None] * grow + dx) / n
    v = (np.array([0.0, 0, n, n])[None] + np.array([-1.0, -1, 1, 1])[None] * grow + dy) / n
    w = h[2, 0] * u + h[2, 1] * v + h[2, 2]
    x = (h[0, 0] * u + h[0, 1] * v + h[0, 2]) / w
    y = (h[1, 0] * u + h[1, 1] * v + h[1, 2]) / w
    return np.stack([x, y], axis=2)


class CellReader:
    """The direct cell read and the identity rules of one dictionary.

    Parameters
    ----------
    marker : MarkerParams
        Dictionary and the ids to report.
    params : RecognitionParams
        ``escalation`` (samples, contrast, border errors, correction rate), ``both_polarities``,
        ``reject_uniform``.
    """

    def __init__(self, marker: MarkerParams, params: RecognitionParams, read_bits: int | None = None) -> None:
        self.marker = marker
        self.params = params
        if len(marker.dictionaries) != 1:
            raise ImarkerError(f"a CellReader reads one dictionary, got {marker.dictionary}; build one per dictionary")
        self.dictionary = get_dictionary(marker.dictionary)
        #: cells across a marker, its border included
        self.cells = self.dictionary.markerSize + 2
        #: bit errors the direct read corrects (-1: a dense dictionary, left to OpenCV's read); given
        #: by the detector when several dictionaries share the random-match bound (:func:`direct_read_bits`)
        rp = params.escalation
        self.read_bits = direct_read_bits([self.dictionary], rp.max_correction_rate, rp.max_random_match)[0] if read_bits is None \
            else int(read_bits)
        self._ids = frozenset(marker.ids)
        self._uniform = uniform_code_ids(marker.dictionary) if params.reject_uniform else frozenset()
        self._words: dict[int, dict[int, int]] = {}  # the aligned read's code lookups by corrected bits, built on first use

    def wanted(self, marker_id: int) -> bool:
        """True for an id to report: listed (or no list), and not a code without 2-D structure
        unless listed."""
        return (not self._ids or marker_id in self._ids) and (marker_id not in self._uniform or marker_id in self._ids)

    def read(self, grey: np.ndarray, quads: np.ndarray, confirm: bool = False) -> list[Decoded | None]:
        """Read the cells of K clockwise quads directly and identify them; (id, corners) or None each.

        Each cell is the mean of s x s samples about its centre (through the quad's homography,
        one compiled pass for all quads, :func:`imarker.kernels.cell_levels`); the cells are split
        into two classes by a 1-D 2-means; the border ring must fall in one class (dark: a normal
        marker, bright: an inverted one), the classes must differ by ``min_contrast``, and the
        inner bits must be within ``max_correction_rate`` of a dictionary code. ``confirm``: an
        exact read, to confirm a decode found another way.
        """
        return self.read_views(grey, quads, (False,), confirm)[0]

    def read_views(
        self, grey: np.ndarray, quads: np.ndarray, mirrored: tuple[bool, ...], confirm: bool = False
    ) -> list[list[Decoded | None]]:
        """:meth:`read` of K clockwise quads from one sampling, once per entry of ``mirrored``: as
        they are (False), or as mirror images (True: the bits' columns reversed; a mirrored code's
        corners in its own order as it reads mirrored, what a read of the flipped image gives,
        mapped back)."""
        rp = self.params.escalation
        k_n, n = len(quads), self.cells
        if k_n == 0:
            return [[] for _ in mirrored]
        cells, medians = cell_levels(grey, quads, n, rp.samples_per_cell, rp.sample_span)  # (K, N*N)
        if rp.despeckle_kernel:
            # and the median of each cell's samples: a speck of CSR glitter covers few of them
            cells = np.concatenate([cells, medians])
        k_n = len(cells)
        high, inverted, good = self._split(cells)
        if self.read_bits < 0 and not confirm:
            good[:] = False
        corrected = 0 if confirm else self.read_bits
        rate = (corrected + 0.5) / max(1, self.dictionary.maxCorrectionBits)
        plain = (high ^ inverted[:, None, None])[:, 1:-1, 1:-1].astype(np.uint8)
        exact = _exact_words(self.marker.dictionary)
        # (a pattern more than ``corrected`` bits from every code needs no identify: the aligned
        # read's table of the codes and their 1-bit neighbours says so)
        near = self._code_words(corrected) if corrected == 1 else None
        weights = 1 << np.arange((n - 2) ** 2, dtype=np.int64)[::-1]
        k_q = len(quads)
        views = []
        for mirror in mirrored:
            bits = np.ascontiguousarray(plain[:, :, ::-1]) if mirror else plain
            order = _MIRRORED if mirror else np.arange(4)
            # each read's bits as one integer: an exact read is a table look-up (OpenCV's identify
            # compares with every code, ~17 us a call for ARUCO_ORIGINAL), the rest go to identify
            words = bits.reshape(k_n, -1).astype(np.int64) @ weights
            out: list[Decoded | None] = [None] * k_q
            # the mean read where it decodes, else the median read (the second K rows)
            for k in np.flatnonzero(good):
                if out[k % k_q] is not None:
                    continue
                hit = exact.get(int(words[k]))
                if hit is None and corrected > 0 and (near is None or int(words[k]) in near):
                    found, marker_id, rot = self.dictionary.identify(bits[k], rate)
                    hit = (int(marker_id), int(rot)) if found else None
                if hit is not None:  # (np.roll by the rotation, as an index: np.roll costs ~10 us a call)
                    out[k % k_q] = (hit[0], quads[k % k_q][order][_ROLLED[hit[1]]].astype(np.float32))
            views.append(out)
        return views

    def _split(self, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell levels (R, N*N) split into high and low per read (Otsu), each read's polarity from
        its border ring, and whether the read may decode (border errors within
        ``escalation.max_border_errors``, classes ``escalation.min_contrast`` apart, an inverted read
        only with ``both_polarities``): (high (R, N, N) bool, inverted (R,), good (R,))."""
        rp = self.params.escalation
        n = self.cells
        thr, m_lo, m_hi = otsu_split(cells)
        high = (cells > thr[:, None]).reshape(-1, n, n)
        ring = np.ones((n, n), bool)
        ring[1:-1, 1:-1] = False
        ring_high = high[:, ring].mean(axis=1)
        inverted = ring_high > 0.5
        border_err = np.where(inverted, 1.0 - ring_high, ring_high)
        good = (border_err <= rp.max_border_errors) & (m_hi - m_lo >= rp.min_contrast)
        if not self.params.both_polarities:
            good &= ~inverted
        return high, inverted, good

    def aligned_reads(self, images: list[np.ndarray], align: np.ndarray) -> int:
        """Reads one quad's aligned read makes over ``images`` at ``align`` (J, 3): the count the
        random-match bound is applied to (:meth:`read_aligned`): one per alignment and image."""
        return len(images) * len(align)

    def aligned_bits(self, reads: int) -> int:
        """Bit errors an aligned read of ``reads`` reads per quad corrects: the most, up to the
        direct read's own, with which ``reads`` x :func:`random_match` stays within
        ``escalation.max_random_match``, and at most 1; -1: none (no aligned read)."""
        bound = self.params.escalation.max_random_match
        return max((b for b in range(min(self.read_bits, 1) + 1) if reads * random_match(self.dictionary, b) <= bound), default=-1)

    def read_aligned(self, images: list[np.ndarray], quads: np.ndarray, align: np.ndarray) -> list[Decoded | None]:
        """Reads of K clockwise quads at every grid alignment ``align`` (J, 3) (grow, dx, dy
        cells; :func:`alignments`) in each of ``images`` (the grey image and its despeckled copy):
        the code read most often, at the mean of the alignments that read it, as (id, corners
        there) or None.

        A quad's reads (:meth:`aligned_reads`, each with its polarity set by the border ring)
        correct :meth:`aligned_bits` bits, so a random pattern matches in any of them with at most
        ``escalation.max_random_match``: 36h11 at 90 reads corrects 1 bit; the read is off (all
        None) where not even exact reads fit (ARUCO_ORIGINAL, 4x4 and 5x5 dictionaries) or for a
        dictionary left to OpenCV's read."""
        return self.read_aligned_views(images, quads, align, (False,))[0]

    def read_aligned_views(
        self, images: list[np.ndarray], quads: np.ndarray, align: np.ndarray, mirrored: tuple[bool, ...]
    ) -> list[list[Decoded | None]]:
        """:meth:`read_aligned` from one sampling, once per entry of ``mirrored``: the quads as they
        are (False) or as mirror images (True; as :meth:`read_views`). Each view is bound as one
        aligned read (a read of the flipped image would be its own)."""
        rp = self.params.escalation
        k_n, n = len(quads), self.cells
        outs: list[list[Decoded | None]] = [[None] * k_n for _ in mirrored]
        corrected = self.aligned_bits(self.aligned_reads(images, align))
        if k_n == 0 or not len(align) or corrected < 0:
            return outs
        codes = self._code_words(corrected)
        weights = 1 << np.arange((n - 2) ** 2, dtype=np.int64)[::-1]
        per = len(images) * len(align)
        cells = _aligned_cells(images, quads, n, align, rp.sample_span).reshape(k_n * per, n * n)
        high, inverted, good = self._split(cells)
        plain = (high ^ inverted[:, None, None])[:, 1:-1, 1:-1]
        rate = (corrected + 0.5) / max(1, self.dictionary.maxCorrectionBits)
        for mirror, out in zip(mirrored, outs):
            bits = (plain[:, :, ::-1] if mirror else plain).reshape(len(cells), -1).astype(np.int64)
            words = bits @ weights
            hits = [(j, codes[int(words[j])]) for j in np.flatnonzero(good) if int(words[j]) in codes]
            for k in sorted(set(j // per for j, _ in hits)):
                mine = [(j, i) for j, i in hits if j // per == k]
                # the id read most often, at the mean of its alignments: the middle of the region of
                # alignments that read it (the first one found may sit at its rim)
                best = max(set(i for _, i in mine), key=lambda c: sum(i == c for _, i in mine))
                js = [j for j, i in mine if i == best]
                q = _aligned_quads(quads[k], n, align[np.array(js) % len(align)].mean(axis=0)[None])[0]
                if mirror:  # (the mirror image's grid runs from the quad's second corner, leftwards)
                    q = q[_MIRRORED]
                found, marker_id, rot = self.dictionary.identify(bits[js[0]].reshape(n - 2, n - 2).astype(np.uint8), rate)
                if found and int(marker_id) == best:
                    out[k] = (best, q[_ROLLED[rot]].astype(np.float32))
        return outs

    def _code_words(self, corrected: int) -> dict[int, int]:
        """Every code of the dictionary in its four rotations, and every pattern ``corrected``
        (0 or 1) bits from one, as integers of its bits row by row -> the code's id."""
        if corrected not in self._words:
            m = self.dictionary.markerSize
            weights = 1 << np.arange(m * m, dtype=np.int64)[::-1]
            words: dict[int, int] = {}
            for i, b in enumerate(_code_bits(self.marker.dictionary).astype(np.int64)):
                for r in range(4):
                    w = int(np.rot90(b, r).ravel() @ weights)
                    words[w] = i
                    if corrected:
                        for f in weights.tolist():
                            words[w ^ f] = i
            self._words[corrected] = words
        return self._words[corrected]

    def confirmed(self, source: np.ndarray, found: list[Decoded], max_side: float = np.inf, mirrored: bool = False) -> list[Decoded]:
        """``found`` without the decodes up to ``max_side`` px (mean side) that an exact direct read
        at their corners does not read as the same id (read as mirror images where ``mirrored``):
        a dense dictionary's guard (a random pattern is one of its codes with probability >
        ``max_random_match``)."""
        quad = clockwise(np.stack([c for _, c in found]).astype(np.float64))
        keep = np.ones(len(found), bool)
        idx = np.flatnonzero(quad_sides(quad)[0] <= max_side)
        for k, r in zip(idx, self.read_views(source, quad[idx], (mirrored,), confirm=True)[0] if len(idx) else []):
            keep[k] = r is not None and r[0] == found[k][0]
        return [f for f, good in zip(found, keep) if good]


#: np.roll(corners, r, axis=0) as an index, per rotation r
_ROLLED = tuple((np.arange(4) - r) % 4 for r in range(4))
#: a clockwise quad's corners as its mirror image's grid runs: the columns reversed (cell (r, c)
#: of the grid from these corners is cell (r, n - 1 - c) of the quad's)
_MIRRORED = np.array([1, 0, 3, 2])


@lru_cache(maxsize=16)
def _exact_words(dictionary: str) -> dict[int, tuple[int, int]]:
    """Every code of ``dictionary`` in its four rotations, as the integer of its bits row by row
    -> (id, rotation), the rotation OpenCV's ``identify`` reports (``np.rot90(code, r)`` reads as
    rotation r); where two readings share a pattern, the lowest id's, as ``identify`` finds it."""
    d = get_dictionary(dictionary)
    m = d.markerSize
    weights = 1 << np.arange(m * m, dtype=np.int64)[::-1]
    words: dict[int, tuple[int, int]] = {}
    for i, code in enumerate(_code_bits(dictionary).astype(np.int64)):
        for r in range(4):
            words.setdefault(int(np.rot90(code, r).ravel() @ weights), (i, r))
    return words


@lru_cache(maxsize=8)
def _code_bits(dictionary: str) -> np.ndarray:
    """(N, m, m) uint8: every code of ``dictionary`` at rotation 0 (1 = white cell)."""
    d = get_dictionary(dictionary)
    return np.stack([cv2.aruco.Dictionary.getBitsFromByteList(d.bytesList[i : i + 1], d.markerSize) for i in range(len(d.bytesList))])


class CodeRead(NamedTuple):
    """What one read of each quad's cells says (:func:`read_codes`), (K,) arrays."""

    border_errors: np.ndarray  #: border cells on the code side of the split (identity rule)
    code_errors: np.ndarray  #: inner bits unlike the expected code at rotation 0 (identity rule)
    hamming: np.ndarray  #: inner cells on the wrong side of the black/white threshold (confidence)
    margin: np.ndarray  #: the worst inner cell's distance from that threshold, 0..1 (confidence)


def code_errors(cells: np.ndarray, codes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The identity rule of a re-read marker: ``(border_errors, code_errors)`` per quad from its
    (K, n, n) cell levels and the (K, n-2, n-2) code it should carry (1 = white, rotation 0).

    The cells are split halfway between the darkest and the brightest; the polarity is the one
    that makes most border cells dark (a revealed mask, a difference image and a V channel show
    CSR cells bright or dark). ``border_errors`` counts the border cells of the wrong value,
    ``code_errors`` the inner bits unlike the code (OpenCV's ``getDistanceToId`` at rotation 0).
    A quad with less than 8 grey levels of contrast holds no code: every border cell and every
    cell of the grid count (``4 (n - 1)``, ``n * n``)."""
    r = code_read(cells, codes)
    return r[:, 0].astype(np.int64), r[:, 1].astype(np.int64)


def read_codes(grey: np.ndarray, quads: np.ndarray, dictionary: str, ids, params: RecognitionParams | None = None) -> CodeRead:
    """One read of every cell of K quads (corners (K, 4, 2) px in each marker's own order) against
    the codes of ``ids`` in ``dictionary``: the identity rule of :func:`code_errors` and the
    confidence of :func:`decode_confidence` from the same cell levels (the mean of
    ``escalation.samples_per_cell`` squared samples over ``escalation.sample_span`` of each cell, one compiled
    pass). A tracked marker is confirmed and scored with this one read.

    Raises
    ------
    ImarkerError
        When ``grey`` is not a (H, W) uint8 image, ``quads`` not (K, 4, 2), ``ids`` not one per quad
        or an id not in ``dictionary``.
    """
    q, codes = _read_inputs(grey, quads, "quads", dictionary, ids)
    if len(q) == 0:
        return _code_read_of(np.zeros((0, 4)))
    esc = (params or RecognitionParams()).escalation
    k_n, n = len(q), codes.shape[1] + 2
    cells = cell_levels(grey, q, n, esc.samples_per_cell, esc.sample_span)[0].reshape(k_n, n, n)
    return _code_read_of(code_read(cells, codes))


def _read_inputs(grey: np.ndarray, quads, name: str, dictionary: str, ids) -> tuple[np.ndarray, np.ndarray]:
    """The checks :func:`read_codes` and :func:`reidentify_quads` share: ``grey`` a (H, W) uint8
    image, ``quads`` (K, 4, 2) (called ``name``), one id per quad, each in ``dictionary``.
    Returns the quads as float64 and each id's code (K, m, m)."""
    if not isinstance(grey, np.ndarray) or grey.dtype != np.uint8 or grey.ndim != 2 or grey.size == 0:
        raise ImarkerError(f"grey must be a non-empty (H, W) uint8 image, got {getattr(grey, 'shape', type(grey).__name__)}")
    q = np.asarray(quads, np.float64)
    if q.ndim != 3 or q.shape[1:] != (4, 2):
        raise ImarkerError(f"{name} must be (K, 4, 2) corners, got shape {q.shape}")
    ids = np.asarray(ids, np.int64).reshape(-1)
    if len(ids) != len(q):
        raise ImarkerError(f"ids must give one id per quad: {len(ids)} ids for {len(q)} quads")
    codes = _code_bits(dictionary)
    listed = ids.tolist()  # (plain ints: a few ids, where each numpy reduction costs more)
    lo, hi = (min(listed), max(listed)) if listed else (0, 0)
    if lo < 0 or hi >= len(codes):
        raise ImarkerError(f"marker id {hi if hi >= len(codes) else lo} is not in {dictionary} (0..{len(codes) - 1})")
    return q, codes[ids]


def _code_read_of(r: np.ndarray) -> CodeRead:
    """:class:`CodeRead` of :func:`imarker.kernels.code_read`'s (K, 4) rows."""
    whole = r[:, :3].astype(np.int64)
    return CodeRead(whole[:, 0], whole[:, 1], whole[:, 2], r[:, 3])


class Reidentified(NamedTuple):
    """Markers found again at their predicted corners (:func:`reidentify_quads`)."""

    corners: np.ndarray  #: (K, 4, 2) float32 edge-line corners (no usable corners where not ok)
    ok: np.ndarray  #: (K,) bool: an outline found within the allowed shift of the prediction
    read: CodeRead  #: the cells read there against each marker's code (-1 where not ok)


def reidentify_quads(
    grey: np.ndarray,
    predicted: np.ndarray,
    cell_px: np.ndarray | float,
    dictionary: str,
    ids,
    params: RecognitionParams | None = None,
    search_out: float | None = None,
    gamma: float | None = None,
    max_shift_px: np.ndarray | float | None = None,
) -> Reidentified:
    """Tracked markers found again without a detection, in one compiled pass
    (:func:`imarker.kernels.reidentify`): the edge-line fit of
    :func:`~imarker.recognition.refine_corners_batch` from each predicted quad (clockwise, in the
    marker's corner order), kept where no corner moved more than ``max_shift_px`` (default: 0.2
    cells + 1 px), and :func:`read_codes` at the fitted corners against the code of each of ``ids``.
    The same numbers as those two calls.

    ``search_out`` (cells outside the outline the fit looks; default ``params.edge_search_out``)
    and ``gamma`` (default ``params.edge_gamma``; 1 for difference images) as there.

    Raises
    ------
    ImarkerError
        When ``grey`` is not a (H, W) uint8 image, ``predicted`` not (K, 4, 2) finite px,
        ``cell_px`` not positive, ``ids`` not one per quad or an id not in ``dictionary``.
    """
    rp = params or RecognitionParams()
    q, codes = _read_inputs(grey, predicted, "predicted", dictionary, ids)
    k_n = len(q)
    cell = np.asarray(cell_px, np.float64)
    if cell.shape not in ((), (k_n,)) or (k_n and not cell.min() > 0):
        raise ImarkerError(f"cell_px must be one positive value or one per quad ({k_n}), got {cell.tolist()}")
    if k_n == 0:
        return Reidentified(np.zeros((0, 4, 2), np.float32), np.zeros(0, bool), _code_read_of(np.zeros((0, 4))))
    shift = MAX_SHIFT_CELLS * cell + 1.0 if max_shift_px is None else np.asarray(max_shift_px, np.float64)
    if shift.shape not in ((), (k_n,)) or not shift.min() >= 0:
        raise ImarkerError(f"max_shift_px must be one value >= 0 or one per quad ({k_n}), got {shift.tolist()}")
    fit = _tracking_fit(rp, search_out, gamma)
    esc = rp.escalation
    out, ok, r = reidentify(np.ascontiguousarray(grey), q, cell, shift, codes, fit, esc.samples_per_cell, esc.sample_span)
    return Reidentified(out, ok, _code_read_of(r))


#: the last fit :func:`_tracking_fit` built: (params, search_out, gamma, fit)
_last_fit: tuple = (None, None, None, None)


def _tracking_fit(params: RecognitionParams, search_out: float | None, gamma: float | None) -> EdgeFit:
    """:func:`~imarker.recognition.edge_fit` of ``params`` with the given ``search_out`` and
    ``gamma`` (None: the configured ones), built once while the tracker asks with the same
    (frozen) ``params`` object each frame (hashing the model would cost as much as the build)."""
    global _last_fit
    last = _last_fit
    if last[0] is params and last[1] == search_out and last[2] == gamma:
        return last[3]
    fit = edge_fit(params)
    if search_out is not None or gamma is not None:
        fit = replace(fit, search_out=fit.search_out if search_out is None else search_out, gamma=fit.gamma if gamma is None else gamma)
    _last_fit = (params, search_out, gamma, fit)
    return fit


def decode_confidence(grey: np.ndarray, detections: list[Detection], params: RecognitionParams | None = None) -> list[Detection]:
    """The detections with ``hamming`` and ``margin`` measured on ``grey`` at their corners.

    Every cell is read as in the escalation's direct read (the mean of ``escalation.samples_per_cell``
    squared samples over ``escalation.sample_span`` of the cell, through the quad's homography; one
    compiled pass for all markers, :func:`read_codes`). The corners are in the marker's own order,
    so the cells line up with the code of ``id`` at rotation 0, mirrored or not. The black level is
    the mean of the border ring, the white level the mean of the inner cells the code says are
    white (their order gives the polarity, so white-on-black markers score alike), the threshold
    halfway between:

    - ``hamming``: inner cells on the other side of the threshold than the code says (AprilTag's
      ``hamming``; OpenCV's own read corrects such errors without reporting them; without
      contrast no cell reads either way and every bit counts);
    - ``margin``: the smallest distance of an inner cell from the threshold, toward the side the
      code expects, over half the black/white contrast, clipped to 0..1 (1: every cell at least as
      far out as the class means; 0: a cell at or past the threshold). AprilTag's
      ``decision_margin`` is a per-class mean in grey levels; this is the worst cell, normalised.

    Raises
    ------
    ImarkerError
        When ``grey`` is not a (H, W) uint8 image, a detection's corners are not (4, 2), its
        dictionary is unknown or its id is not in it.
    """
    if not isinstance(grey, np.ndarray) or grey.dtype != np.uint8 or grey.ndim != 2 or grey.size == 0:
        raise ImarkerError(f"grey must be a non-empty (H, W) uint8 image, got {getattr(grey, 'shape', type(grey).__name__)}")
    if not detections:
        return []
    out = list(detections)
    for name in dict.fromkeys(d.dictionary for d in detections):  # one vectorised pass per dictionary
        idx = [k for k, d in enumerate(detections) if d.dictionary == name]
        quads = [np.asarray(detections[k].corners, np.float32) for k in idx]
        if any(q.shape != (4, 2) for q in quads):
            raise ImarkerError(f"detection corners must be (4, 2), got {[q.shape for q in quads if q.shape != (4, 2)][0]}")
        read = read_codes(grey, np.stack(quads), name, [detections[k].id for k in idx], params)
        for j, k in enumerate(idx):
            out[k] = replace(detections[k], hamming=int(read.hamming[j]), margin=float(read.margin[j]))
    return out
