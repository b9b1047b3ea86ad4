"""Marker recognition on the revealed binary (or grey) image with OpenCV's ``ArucoDetector``.

What this adds around the detector, and why:

- Polarity is automatic: CSR cells may form the black or the white cells of the code, so
  white-on-black markers are decoded too (``detectInvertedMarker``, and the escalation pass reads
  both polarities), and each detection says which it was.
- Mirror-image markers (seen from behind glass) are decoded on request by detecting on the
  flipped image; the corners are mapped back and keep the marker's own order.
- Quads that OpenCV found but could not decode (small, blurred, speckled, foreshortened, faint)
  get a bounded escalation pass (:class:`~imarker.config.RetryParams`): their cells are read
  directly at edge-refined corners, then from a despeckled crop, then small or steep ones are
  searched again in an upscaled crop (plain, negative, CLAHE).
- Corners are refined on the grey image by fitting lines to the four outer edges (with the
  marker's polarity measured along them), all markers in one vectorised pass: OpenCV's contour
  sits up to half a cell inside fronto-parallel or blurred markers, which a local corner search
  cannot undo.
- Degenerate decodes are dropped: codes without 2-D structure (ARUCO_ORIGINAL 0/341/682/1023,
  what blobs decode as), non-convex or tiny quads. The same marker found twice (two polarities,
  two scales) is reported once.
"""

from __future__ import annotations

import logging
import time
from dataclasses import replace
from functools import lru_cache
from typing import NamedTuple

import cv2
import numpy as np

from .config import MarkerParams, RecognitionParams
from .dictionaries import get_dictionary, uniform_code_ids
from .kernels import EdgeRules, cell_levels, code_read, inner_spread, quad_sides, reidentify
from .kernels import clockwise as _clockwise
from .kernels import edge_lines as _edge_lines
from .types import Detection, ImarkerError

__all__ = [
    "MarkerDetector", "detect_markers", "deduplicate", "refine_corners_by_edges", "refine_corners_batch", "decode_confidence", "edge_rules",
    "CodeRead", "read_codes", "code_errors", "Reidentified", "reidentify_quads", "MAX_SHIFT_CELLS",
]

_log = logging.getLogger("imarker")
#: largest move of a re-identified corner from its prediction (cells, plus 1 px) accepted without a
#: new detection: a constant-velocity prediction is within ~1 px on simulated pans at 3 px/frame;
#: a corner that moved further converged on another feature (the code can still read right)
MAX_SHIFT_CELLS = 0.2
#: the clock of ``MarkerDetector.last_timings`` (wall time, as the pipeline's stage timings)
_clock = time.perf_counter


def _quads_ok(c: np.ndarray, min_side: float) -> np.ndarray:
    """(K,) True where a quad is convex, with a mean side >= ``min_side`` and every side >= 3 px."""
    mean_side, shortest, convex = quad_sides(np.asarray(c, np.float64).reshape(-1, 4, 2))
    return (mean_side >= min_side) & (shortest >= 3.0) & convex


def edge_rules(params: RecognitionParams) -> EdgeRules:
    """The edge-line fit's rules from ``params`` (``edge_step_px`` ... ``edge_outlier_floor_px``)."""
    return EdgeRules(params.edge_step_px, params.edge_min_step, params.edge_weight_fraction, params.edge_min_points,
                     params.edge_outlier_medians, params.edge_outlier_floor_px)


def refine_corners_by_edges(
    grey: np.ndarray,
    corners: np.ndarray,
    cell_px: float,
    dark_inside: bool | None = None,
    clockwise: bool = True,
    gamma: float = 1.0,
    peak_px: float = 2.5,
    peak_floor: float = 0.25,
    peak_cells: float = 0.3,
) -> np.ndarray | None:
    """Corners as intersections of lines fitted to the marker's four outer edges.

    Along each side, 14 points are moved to the strongest grey-level step of the expected sign
    along the side's outward normal (dark border to bright quiet zone, or the reverse for an
    inverted marker; within -0.5..+0.9 cell; sub-pixel at the centroid of the step's gradient,
    the contiguous samples within ``peak_px`` above ``peak_floor`` of its peak, on grey levels
    linearised as ``(v / 255) ** gamma``: pass ``RecognitionParams().edge_gamma`` for camera frames),
    a line is fitted to them (one round of outlier rejection), and adjacent lines are
    intersected. Unlike a corner search this uses the whole edge and knows which edge it wants,
    so a quad that a contour placed half a cell inside the border (OpenCV's contours do this on
    fronto-parallel printed markers) is pulled back to the true outline, as AprilTag's quad
    refinement does. ``dark_inside=None`` decides the polarity from the image: the sign whose
    steps are stronger along the four sides (the outline is the only full-length step there).
    :class:`MarkerDetector` runs the same computation on all markers of a frame at once.

    Returns the refined (4, 2) float32 corners, or None when an edge could not be found.
    """
    c = np.asarray(corners, dtype=np.float64)
    if c.shape not in ((4, 2), (4, 1, 2)):
        raise ImarkerError(f"corners must be (4, 2), got {c.shape}")
    out, ok = refine_corners_batch(grey, c.reshape(1, 4, 2), cell_px, dark_inside, clockwise,
                                   gamma=gamma, peak_px=peak_px, peak_floor=peak_floor, peak_cells=peak_cells)
    return out[0] if ok[0] else None


def refine_corners_batch(
    grey: np.ndarray,
    corners: np.ndarray,
    cell_px: np.ndarray | float,
    dark_inside: np.ndarray | None = None,
    clockwise: np.ndarray | bool = True,
    points: int = 14,
    search_in: float = 0.5,
    search_out: float = 0.9,
    gamma: float = 1.0,
    peak_px: float = 2.5,
    peak_floor: float = 0.25,
    peak_cells: float = 0.3,
    rules: EdgeRules = EdgeRules(),
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`refine_corners_by_edges` for K quads in one compiled pass (:mod:`imarker.kernels`).

    ``grey`` (H, W) uint8, ``corners`` (K, 4, 2) px, ``cell_px`` (K,) or one value (px per
    marker cell), ``dark_inside`` (K,) bool or None (measured per quad), ``clockwise`` (K,) or
    one bool; ``points``, ``search_in``, ``search_out``, ``gamma``, ``peak_px``, ``peak_floor``,
    ``peak_cells`` as ``RecognitionParams.edge_points``, ``edge_search_in``, ``edge_search_out``,
    ``edge_gamma`` (camera grey levels; 1 for difference images), ``edge_peak_px``,
    ``edge_peak_floor``, ``edge_peak_cells``; ``rules`` the fit's other settings
    (:func:`edge_rules` of the ``RecognitionParams``). Returns ``(refined (K, 4, 2) float32, ok (K,) bool)``;
    where ``ok`` is False no edge was found and the row holds no usable corners. K = 0 gives
    empty arrays.
    """
    if not isinstance(grey, np.ndarray) or grey.ndim != 2:
        raise ImarkerError(f"grey must be a (H, W) array, got {getattr(grey, 'shape', type(grey).__name__)}")
    c = np.asarray(corners, dtype=np.float64)
    if c.ndim != 3 or c.shape[1:] != (4, 2):
        raise ImarkerError(f"corners must be (K, 4, 2), got {c.shape}")
    k_n = len(c)
    if k_n == 0:
        return np.zeros((0, 4, 2), np.float32), np.zeros(0, bool)
    cell = np.asarray(cell_px, np.float64)
    if cell.shape not in ((), (k_n,)):
        raise ImarkerError(f"cell_px must be one value or one per quad ({k_n}), got shape {cell.shape}")
    if not cell.min() > 0:
        raise ImarkerError("cell_px must be > 0 px")
    cw = clockwise if isinstance(clockwise, (bool, np.bool_)) else np.broadcast_to(np.asarray(clockwise, bool), (k_n,))
    dark = None if dark_inside is None else np.broadcast_to(np.asarray(dark_inside, bool), (k_n,))
    out, ok, _ = _edge_lines(grey, c, cell, cw, dark, points, search_in, search_out,
                             gamma, peak_px, peak_floor, peak_cells, rules)
    return out, ok


def _flip_x(corners: np.ndarray, width: int) -> np.ndarray:
    c = np.array(corners, dtype=np.float32)
    c[..., 0] = (width - 1) - c[..., 0]
    return c


def deduplicate(detections: list[Detection]) -> list[Detection]:
    """Keep one detection per marker: same id with centres closer than half a side."""
    out: list[Detection] = []
    for det in detections:
        dup = next(
            (i for i, o in enumerate(out) if o.id == det.id and np.linalg.norm(o.center - det.center) < 0.5 * max(o.side_px, 1.0)),
            None,
        )
        if dup is None:
            out.append(det)
        elif out[dup].mirrored and not det.mirrored:
            out[dup] = det
    return out


_RING_T = np.array([0.25, 0.5, 0.75])
_NEXT = np.array([1, 2, 3, 0, 5, 6, 7, 4])


def _borders_are_bright(image: np.ndarray, corners: np.ndarray, cells: int) -> np.ndarray:
    """(K,) True where a marker's border cells are brighter than the quiet zone just outside."""
    c = np.asarray(corners, np.float64).reshape(-1, 4, 2)
    centre = c.mean(axis=1, keepdims=True)
    d = c - centre
    # the middle of the border ring and a ring half a cell outside the marker: 3 samples per side
    a = np.concatenate([centre + d * (1.0 - 1.0 / cells), centre + d * (1.0 + 0.5 / cells)], axis=1)  # (K, 8, 2)
    pts = a[:, :, None, :] + (a[:, _NEXT] - a)[:, :, None, :] * _RING_T[None, None, :, None]
    h, w = image.shape[:2]
    xi = np.clip(np.rint(pts[..., 0]).astype(np.intp), 0, w - 1)
    yi = np.clip(np.rint(pts[..., 1]).astype(np.intp), 0, h - 1)
    vals = image[yi, xi].reshape(len(c), 2, -1).astype(np.float64)
    return vals[:, 0].mean(axis=1) > vals[:, 1].mean(axis=1)


def _direct_read_bits(dictionary: cv2.aruco.Dictionary, rate: float, bound: float) -> int:
    """Bit errors the direct read may correct in ``dictionary``: at most ``rate`` of its correction
    capacity, and few enough that a random cell pattern reads as some code (any of its 4
    rotations) with probability <= ``bound``; -1 when even an exact match is likelier (dense
    dictionaries such as 4X4_1000, ARUCO_ORIGINAL: only OpenCV's own read decodes those)."""
    from math import comb

    bits = dictionary.markerSize**2
    codes = 4 * dictionary.bytesList.shape[0]
    allowed = -1
    for c in range(int(dictionary.maxCorrectionBits * rate) + 1):
        if codes * sum(comb(bits, e) for e in range(c + 1)) / 2.0**bits > bound:
            break
        allowed = c
    return allowed


class MarkerDetector:
    """Decodes markers of one dictionary; holds the configured OpenCV detector objects.

    Parameters
    ----------
    marker : MarkerParams
        Dictionary, ids to report, mirrored decoding.
    params : RecognitionParams
        Thresholding windows, escalation pass, corner refinement, rejection rules.
    binary_input : bool
        True when images are revealed binary masks (one thresholding window suffices);
        False for grey camera frames (printed mode), which use ``params.grey_window_*``.

    Attributes
    ----------
    last_timings : dict[str, float]
        Milliseconds spent in the last :meth:`detect` call: ``candidates`` (OpenCV's search and
        read), ``escalation`` (the retry pass), ``refinement`` (edge lines and polarity).
    """

    def __init__(self, marker: MarkerParams | None = None, params: RecognitionParams | None = None, binary_input: bool = True) -> None:
        self.marker = marker or MarkerParams()
        self.params = params or RecognitionParams()
        if not isinstance(self.marker, MarkerParams):
            raise ImarkerError(f"marker must be a MarkerParams, got {type(self.marker).__name__}")
        if not isinstance(self.params, RecognitionParams):
            raise ImarkerError(f"params must be a RecognitionParams, got {type(self.params).__name__}")
        self.binary_input = binary_input
        self.dictionary = get_dictionary(self.marker.dictionary)
        self._cells = self.dictionary.markerSize + 2
        self._rules = edge_rules(self.params)
        self._ids = frozenset(self.marker.ids)
        self._uniform = uniform_code_ids(self.marker.dictionary) if self.params.reject_uniform else frozenset()
        self._detectors: dict[tuple[int, int, bool], cv2.aruco.ArucoDetector] = {}
        self._warned_twins: set[tuple[int, int]] = set()
        self._read_bits = _direct_read_bits(self.dictionary, self.params.retry.max_correction_rate, self.params.retry.max_random_match)
        self._clahe = cv2.createCLAHE(clipLimit=self.params.retry.clahe_clip or 1.0, tileGridSize=(2, 2))
        self.last_timings: dict[str, float] = {"candidates": 0.0, "escalation": 0.0, "refinement": 0.0}

    # --- OpenCV's search -------------------------------------------------------------------
    def _params_for(
        self, shape: tuple[int, int], binary: bool, scale: float = 1.0, window: int = 0
    ) -> cv2.aruco.DetectorParameters:
        rp = self.params
        p = cv2.aruco.DetectorParameters()
        p.detectInvertedMarker = bool(rp.both_polarities)
        # "subpix" runs after detection on the grey refine image (see _refine), with a window
        # scaled to the marker's cell size; OpenCV's own window is capped too small for that.
        method = {
            "subpix": cv2.aruco.CORNER_REFINE_NONE,
            "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
            "none": cv2.aruco.CORNER_REFINE_NONE,
        }[rp.corner_refinement]
        p.cornerRefinementMethod = method
        longest = float(max(shape))
        # candidates a little under the smallest accepted side: refinement may grow them
        p.minMarkerPerimeterRate = max(0.001, 4.0 * rp.candidate_side_factor * rp.min_side_px * scale / longest)
        p.maxMarkerPerimeterRate = 4.0
        p.polygonalApproxAccuracyRate = rp.polygon_accuracy
        p.minCornerDistanceRate = rp.min_corner_distance
        p.minDistanceToBorder = 1
        if window:
            p.adaptiveThreshWinSizeMin = p.adaptiveThreshWinSizeMax = window
            p.adaptiveThreshWinSizeStep = 10
        elif binary:
            # a revealed mask is already binary: one thresholding window finds its contours
            p.adaptiveThreshWinSizeMin = p.adaptiveThreshWinSizeMax = rp.binary_window
            p.adaptiveThreshWinSizeStep = 10
        else:
            p.adaptiveThreshWinSizeMin = rp.grey_window_min
            p.adaptiveThreshWinSizeMax = rp.grey_window_max
            p.adaptiveThreshWinSizeStep = rp.grey_window_step
        return p

    def _detector(self, shape: tuple[int, int], binary: bool, scale: float = 1.0, window: int = 0) -> cv2.aruco.ArucoDetector:
        key = (int(shape[0]), int(shape[1]), binary, scale, window)
        det = self._detectors.get(key)
        if det is None:
            if len(self._detectors) > 32:
                self._detectors.clear()
            det = cv2.aruco.ArucoDetector(self.dictionary, self._params_for(shape, binary, scale, window))
            self._detectors[key] = det
        return det

    def _raw(
        self, image: np.ndarray, binary: bool | None = None, scale: float = 1.0, window: int = 0
    ) -> tuple[list[tuple[int, np.ndarray]], np.ndarray]:
        binary = self.binary_input if binary is None else binary
        corners, ids, rejected = self._detector(image.shape[:2], binary, scale, window).detectMarkers(image)
        found = [] if ids is None else [(int(i), c.reshape(4, 2)) for i, c in zip(ids.ravel(), corners)]
        return found, np.asarray(rejected, np.float32).reshape(-1, 4, 2)

    def _foreground_box(self, image: np.ndarray) -> tuple[int, int, int, int] | None:
        """The part of a binary ``image`` OpenCV's search needs: the bounding box of its nonzero
        pixels grown by the thresholding window and 4 px (where the adaptive threshold, and
        OpenCV's border rule, see only background), its size rounded up to 64 px so the per-shape
        detectors are reused; None when that is more than half the image (searched whole)."""
        x, y, w, h = cv2.boundingRect(image)
        hh, ww = image.shape[:2]
        if w == 0:
            return 0, 0, min(ww, 64), min(hh, 64)  # nothing to find: the smallest search
        m = self.params.binary_window + 4
        bw = min(ww, -(-(w + 2 * m) // 64) * 64)
        bh = min(hh, -(-(h + 2 * m) // 64) * 64)
        if bw * bh > 0.5 * ww * hh:
            return None
        x0 = min(max(0, x - m - (bw - w - 2 * m) // 2), ww - bw)
        y0 = min(max(0, y - m - (bh - h - 2 * m) // 2), hh - bh)
        return x0, y0, x0 + bw, y0 + bh

    def _accept(self, dets: list[Detection]) -> list[Detection]:
        dets = [d for d in dets if (not self._ids or d.id in self._ids) and (d.id not in self._uniform or d.id in self._ids)]
        if not dets:
            return dets
        ok = _quads_ok(np.stack([d.corners for d in dets]), self.params.min_side_px)
        return [d for d, good in zip(dets, ok) if good]

    # --- the escalation pass ---------------------------------------------------------------
    def _read_cells(self, grey: np.ndarray, quads: np.ndarray, confirm: bool = False) -> list[tuple[int, np.ndarray] | None]:
        """Read the cells of K clockwise quads directly and identify them; (id, corners) or None each.

        Each cell is the mean of s x s samples about its centre (through the quad's homography,
        one compiled pass for all quads, :func:`imarker.kernels.cell_levels`); the cells are split into two classes by a 1-D 2-means; the
        border ring must fall in one class (dark: a normal marker, bright: an inverted one), the
        classes must differ by ``min_contrast``, and the inner bits must be within
        ``max_correction_rate`` of a dictionary code.
        """
        rp = self.params.retry
        k_n, n = len(quads), self._cells
        if k_n == 0:
            return []
        cells, medians = cell_levels(grey, quads, n, rp.samples_per_cell, rp.sample_span)  # (K, N*N)
        if rp.despeckle_kernel:
            # and the median of each cell's samples: a speck of CSR glitter covers few of them
            cells = np.concatenate([cells, medians])
        k_n = len(cells)
        # Otsu's split of each quad's cell values (sorted, all splits at once through cumulative sums)
        v = np.sort(cells, axis=1)
        cs = np.cumsum(v, axis=1)
        m = v.shape[1]
        i = np.arange(1, m)
        m_lo_all = cs[:, :-1] / i
        m_hi_all = (cs[:, -1:] - cs[:, :-1]) / (m - i)
        j = np.argmax(i * (m - i) * (m_hi_all - m_lo_all) ** 2, axis=1)
        rows = np.arange(k_n)
        m_lo, m_hi = m_lo_all[rows, j], m_hi_all[rows, j]
        thr = 0.5 * (v[rows, j] + v[rows, j + 1])
        high = (cells > thr[:, None]).reshape(k_n, n, n)
        ring = np.ones((n, n), bool)
        ring[1:-1, 1:-1] = False
        ring_high = high[:, ring].mean(axis=1)
        inverted = ring_high > 0.5
        border_err = np.where(inverted, 1.0 - ring_high, ring_high)
        good = (border_err <= rp.max_border_errors) & (m_hi - m_lo >= rp.min_contrast)
        if not self.params.both_polarities:
            good &= ~inverted
        if self._read_bits < 0 and not confirm:
            good[:] = False
        # confirm: an exact read, to confirm a decode found another way
        rate = (0.5 if confirm else self._read_bits + 0.5) / max(1, self.dictionary.maxCorrectionBits)
        bits = (high ^ inverted[:, None, None])[:, 1:-1, 1:-1].astype(np.uint8)
        out: list[tuple[int, np.ndarray] | None] = [None] * k_n
        for k in np.flatnonzero(good):
            found, marker_id, rot = self.dictionary.identify(bits[k], rate)
            if found:
                out[k] = (int(marker_id), np.roll(quads[k % len(quads)], rot, axis=0).astype(np.float32))
        if k_n > len(quads):  # the mean read where it decodes, else the median read
            out = [a if a is not None else b for a, b in zip(out[: len(quads)], out[len(quads) :])]
        return out

    def _code_like(self, source: np.ndarray, rejected: np.ndarray, found: list[tuple[int, np.ndarray]]) -> np.ndarray:
        """Rejected quads worth a second look, most inner contrast first, at most max_candidates."""
        rp = self.params.retry
        if not len(rejected) or rp.max_candidates == 0:
            return np.empty((0, 4, 2))
        rej = _clockwise(rejected)
        sides = quad_sides(rej)[0]
        keep = sides >= rp.min_side_factor * self.params.min_side_px
        centres = rej.mean(axis=1)
        if found:  # not within a side of a decoded marker's centre
            fq = np.stack([c for _, c in found]).astype(np.float64)
            side = quad_sides(fq)[0]
            near = ((centres[:, None, :] - fq.mean(axis=1)[None]) ** 2).sum(axis=2) < side[None] ** 2
            keep &= ~near.any(axis=1)
        if not keep.any():
            return np.empty((0, 4, 2))
        rej = rej[keep]
        # A code has contrast inside its quad (its cells); a grid or net cell, a blob or a window
        # pane is flat inside. Rank by the grey-level spread of 8 x 8 samples over the quad's inner part.
        spread = inner_spread(source, rej, rp.inner_fraction, 8)
        order = np.argsort(-spread, kind="stable")
        order = order[spread[order] >= rp.min_spread][: rp.max_candidates]
        return rej[order]

    def _escalate(
        self, image: np.ndarray, source: np.ndarray, quads: np.ndarray, edged: np.ndarray, ok: np.ndarray
    ) -> list[tuple[int, np.ndarray]]:
        rp = self.params.retry
        out: list[tuple[int, np.ndarray]] = []
        # 1. direct read at edge-refined corners (the contour may sit half a cell inside)
        sides = quad_sides(quads)[0]
        use = np.where(ok[:, None, None], edged, quads)
        reads = self._read_cells(source, use)
        out += [r for r in reads if r is not None]
        todo = [k for k, r in enumerate(reads) if r is None]
        # 2. small or steep quads: a contour search in an upscaled crop (plain, negative, CLAHE)
        budget = rp.max_crops
        for k in todo:
            if budget <= 0:
                break
            q = quads[k]
            all_sides = np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1)
            short, long_ = float(all_sides.min()), float(all_sides.max())
            small = sides[k] <= rp.crop_max_side_px
            steep = short <= rp.crop_max_side_px and long_ >= rp.crop_steep_ratio * short and long_ <= 3 * rp.crop_max_side_px
            if not (small or steep):
                continue
            centre = q.mean(axis=0)
            if any(np.linalg.norm(c.mean(axis=0) - centre) < np.linalg.norm(c[0] - c[2]) * 0.5 for _, c in out):
                continue
            got, budget = self._crop_search(image, source, q, short, budget)
            if got and self._read_bits < 0:
                # a dense dictionary (a random pattern is a code with probability > max_random_match):
                # keep a crop-search decode only when an exact direct read at its corners agrees
                # (a blob in a mask read as a 4x4 code does not survive this)
                reads = self._read_cells(source, _clockwise(np.stack([c for _, c in got])), confirm=True)
                got = [g for g, r in zip(got, reads) if r is not None and r[0] == g[0]]
            out += got
        return out

    def _crop_search(
        self, image: np.ndarray, source: np.ndarray, q: np.ndarray, short: float, budget: int
    ) -> tuple[list[tuple[int, np.ndarray]], int]:
        rp = self.params.retry
        h, w = image.shape[:2]
        scale = float(np.clip(rp.crop_target_side_px / max(short, 1.0), rp.crop_min_scale, rp.crop_max_scale))
        m = short * rp.crop_margin + 4
        x0, y0 = int(max(0, q[:, 0].min() - m)), int(max(0, q[:, 1].min() - m))
        x1, y1 = int(min(w, q[:, 0].max() + m + 1)), int(min(h, q[:, 1].max() + m + 1))
        crop = source[y0:y1, x0:x1]
        if crop.shape[0] < 8 or crop.shape[1] < 8:
            return [], budget
        up = cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
        binary = source is image and self.binary_input
        pol = self.params.both_polarities
        # OpenCV's inverted-marker search misses white-bordered codes on a darker surround (its
        # contour search follows dark outlines): the negative finds them
        attempts = [lambda: up] + ([lambda: cv2.bitwise_not(up)] if pol else [])
        if rp.despeckle_kernel and not binary:
            attempts.append(lambda: cv2.medianBlur(up, rp.despeckle_kernel))
            if pol:
                attempts.append(lambda: cv2.bitwise_not(cv2.medianBlur(up, rp.despeckle_kernel)))
        if rp.clahe_clip > 0 and not binary:
            attempts.append(lambda: self._clahe.apply(up))
        got: list[tuple[int, np.ndarray]] = []
        for make in attempts:
            if budget <= 0:
                break
            budget -= 1
            got, _ = self._raw(make(), binary=binary)
            if got:
                break
        sc = np.array(crop.shape[1::-1], np.float32) / np.array(up.shape[1::-1], np.float32)
        return [(i, (c + 0.5) * sc - 0.5 + np.float32([x0, y0])) for i, c in got], budget

    def _detect_once(
        self, image: np.ndarray, source: np.ndarray, gamma: float = 1.0
    ) -> tuple[list[tuple[int, np.ndarray, tuple | None]], tuple[float, float, float]]:
        """One pass: OpenCV's search, then one edge-line pass over its markers and the code-like
        rejected quads together, then the escalation. Items: (id, corners, (edge corners, ok,
        dark inside) or None)."""
        rp = self.params
        t0 = _clock()
        dec = rp.decimate
        if dec > 1.0 and not self.binary_input and min(image.shape) / dec >= 64:
            # AprilTag's quad_decimate: candidates on a smaller image, corners back at full
            # resolution (then refined there), undecoded quads read at full resolution
            small = cv2.resize(image, None, fx=1.0 / dec, fy=1.0 / dec, interpolation=cv2.INTER_AREA)
            found, rejected = self._raw(small, scale=1.0 / dec)
            sx = np.float32([image.shape[1] / small.shape[1], image.shape[0] / small.shape[0]])
            found = [(i, (c + 0.5) * sx - 0.5) for i, c in found]
            rejected = (rejected + 0.5) * sx - 0.5
        else:
            box = self._foreground_box(image) if self.binary_input and rp.binary_crop else None
            if box is None:
                found, rejected = self._raw(image)
            else:
                # OpenCV's search in the foreground's bounding box only (the same contours: beyond it
                # the thresholded mask is uniform), its quads moved back to the image's px
                x0, y0, x1, y1 = box
                found, rejected = self._raw(image[y0:y1, x0:x1])
                at = np.float32([x0, y0])
                found = [(i, c + at) for i, c in found]
                rejected = rejected + at
        if found and self._read_bits < 0:
            # a dense dictionary (a random pattern is a code with probability > max_random_match): a
            # small decode of OpenCV's own read is kept only when an exact direct read agrees (a
            # 10 px 4X4_1000 "code" on a real roof photo did not)
            quad = _clockwise(np.stack([c for _, c in found]).astype(np.float64))
            small = quad_sides(quad)[0] <= rp.retry.crop_max_side_px
            keep = np.ones(len(found), bool)
            idx = np.flatnonzero(small)
            for k, r in zip(idx, self._read_cells(source, quad[idx], confirm=True) if len(idx) else []):
                keep[k] = r is not None and r[0] == found[k][0]
            found = [f for f, good in zip(found, keep) if good]
        t1 = _clock()
        cf = rp.retry.coarse_factor
        if cf > 1 and not found and not self.binary_input and rp.upscale == "auto" and min(image.shape) / cf >= 32:
            # a coarse look at the negative for large low-contrast outlines: its quads (and its
            # decodes, read again at full resolution) join the rejected ones
            small = cv2.bitwise_not(cv2.resize(image, None, fx=1.0 / cf, fy=1.0 / cf, interpolation=cv2.INTER_AREA))
            got, extra = self._raw(small, scale=1.0 / cf, window=rp.retry.coarse_window)
            sx = np.float32([image.shape[1] / small.shape[1], image.shape[0] / small.shape[0]])
            more = np.concatenate([np.asarray([c for _, c in got], np.float32).reshape(-1, 4, 2), extra])
            rejected = np.concatenate([rejected, (more + 0.5) * sx - 0.5])
        quads = self._code_like(source, rejected, found) if rp.upscale == "auto" else np.empty((0, 4, 2))
        t1b = _clock()
        subpix = rp.corner_refinement == "subpix"
        items: list[tuple[int, np.ndarray, tuple | None]] = [(i, c, None) for i, c in found]
        if (found and subpix) or len(quads):
            nf = len(found) if subpix else 0
            batch = np.concatenate([np.array([c for _, c in found[:nf]], np.float64).reshape(-1, 4, 2), quads])
            cells = quad_sides(batch)[0] / self._cells
            # the escalated quads search less far inside: a small undecoded code's inner cells sit close
            search_in = np.r_[np.full(nf, rp.edge_search_in), np.full(len(quads), rp.retry.edge_search_in)]
            # the direct read of escalated quads reads at the encoded edges (where the contour search
            # and OpenCV's read put them; linearised ones lost a 26 px tag of 109 on the corridor
            # photos); a decode is refined again afterwards, linearised
            gammas = np.r_[np.full(nf, gamma), np.ones(len(quads))]
            edged, ok, dark = _edge_lines(
                source, batch, cells, np.ones(len(batch), bool), None, rp.edge_points, search_in, rp.edge_search_out,
                gammas, rp.edge_peak_px, rp.edge_peak_floor, rp.edge_peak_cells, self._rules,
            )
            ok &= np.abs(edged - batch).max(axis=(1, 2)) <= np.maximum(1.5, rp.edge_max_shift * cells)
            items[:nf] = [(i, c, (edged[k], bool(ok[k]), bool(dark[k]))) for k, (i, c) in enumerate(found[:nf])]
            t2 = _clock()
            if len(quads):
                items += [(i, c, None) for i, c in self._escalate(image, source, quads, edged[nf:], ok[nf:])]
        else:
            t2 = t1b
        t3 = _clock()
        # ms: OpenCV's search; the escalation; the shared edge-line pass (counted as refinement)
        return items, (1000.0 * (t1 - t0), 1000.0 * (t1b - t1 + t3 - t2), 1000.0 * (t2 - t1b))

    # --- corners and polarity --------------------------------------------------------------
    def _refine(
        self, grey: np.ndarray, image: np.ndarray, dets: list[Detection], pre: dict[int, tuple], gamma: float = 1.0
    ) -> list[Detection]:
        """Edge-line corners for every detection (from the pass that found it, else one batch
        now); cornerSubPix where an edge fails. The polarity is measured once, on the outline."""
        rp = self.params
        h, w = grey.shape[:2]
        corners = np.stack([d.corners for d in dets]).astype(np.float64)
        cells = quad_sides(corners)[0] / self._cells
        x0, y0 = (max(0, int(v) - int(cells.max()) - 6) for v in corners.reshape(-1, 2).min(axis=0))
        x1 = min(w, int(corners[..., 0].max()) + int(cells.max()) + 7)
        y1 = min(h, int(corners[..., 1].max()) + int(cells.max()) + 7)
        # the crop around all markers (a view; copied only where a C call needs it contiguous)
        crop = grey[y0:y1, x0:x1]
        offset = np.array([x0, y0], np.float32)
        local = (corners - offset).astype(np.float32)
        edged = np.empty_like(local)
        ok = np.zeros(len(dets), bool)
        dark = np.zeros(len(dets), bool)
        todo = []
        for k, d in enumerate(dets):
            got = pre.get(id(d))
            if got is None:
                todo.append(k)
            else:
                edged[k], ok[k], dark[k] = got[0] - offset, got[1], got[2]
        if todo:
            clockwise = np.array([not dets[k].mirrored for k in todo])
            e, o, dk = _edge_lines(crop, local[todo], cells[todo], clockwise, None, rp.edge_points, rp.edge_search_in, rp.edge_search_out,
                                   gamma, rp.edge_peak_px, rp.edge_peak_floor, rp.edge_peak_cells, self._rules)
            edged[todo], ok[todo], dark[todo] = e, o, dk
        shift = np.abs(edged - local).max(axis=(1, 2))
        ok &= shift <= np.maximum(1.5, rp.edge_max_shift * cells)
        half = np.clip(np.rint(0.5 * cells), 2, 10).astype(int)
        refined = np.where(ok[:, None, None], edged, local)
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.01)
        if not ok.all():
            crop = np.ascontiguousarray(crop)
        for k in np.flatnonzero(~ok):  # an edge was not found: a local corner search instead
            c = local[k].reshape(-1, 1, 2).copy()
            cv2.cornerSubPix(crop, c, (int(half[k]), int(half[k])), (-1, -1), crit)
            refined[k] = c.reshape(4, 2)
        refined = refined + offset
        # keep the refinement only when it stayed near the detected corner
        moved = np.sqrt(((refined - corners) ** 2).sum(axis=2)).max(axis=1)
        keep = (moved <= np.maximum(1.5 * half, 1.3 * cells)) & _quads_ok(refined, 1.0)
        final = np.where(keep[:, None, None], refined, corners).astype(np.float32)
        # polarity: from the edge profiles when they were measured on the detector's own image,
        # else from the border ring against the quiet zone (one vectorised sampling)
        if grey is image and ok.all():
            bright = ~dark
        else:
            bright = _borders_are_bright(image, final, self._cells)
            if grey is image:
                bright = np.where(ok, ~dark, bright)
        return [
            Detection(d.id, np.ascontiguousarray(final[k]), d.dictionary, mirrored=d.mirrored, inverted=bool(bright[k]))
            for k, d in enumerate(dets)
        ]

    def _resolve_mirror_twins(self, dets: list[Detection]) -> list[Detection]:
        """One reading per place when a code and its mirror image are both valid ids.

        Some dictionaries (ARUCO_ORIGINAL) contain mirror twins: id 832 is the mirror image of
        id 7. Where both readings land on the same quad, the unmirrored one is kept and a warning
        says how to resolve it (list the ids in ``marker.ids``).
        """
        out = [d for d in dets if not d.mirrored]
        for m in (d for d in dets if d.mirrored):
            twin = next((d for d in out if not d.mirrored and np.linalg.norm(d.center - m.center) < 0.5 * max(d.side_px, 1.0)), None)
            if twin is None:
                out.append(m)
            elif twin.id != m.id and (twin.id, m.id) not in self._warned_twins:
                self._warned_twins.add((twin.id, m.id))
                _log.warning(
                    "%s id %d reads as mirrored id %d too; kept %d. List your ids in marker.ids to resolve mirror twins",
                    self.marker.dictionary, twin.id, m.id, twin.id,
                )
        return out

    def detect(self, image: np.ndarray, refine_image: np.ndarray | None = None, refine_encoded: bool = True) -> list[Detection]:
        """Decode every marker in ``image``.

        Parameters
        ----------
        image : (H, W) uint8
            Revealed binary image (or a grey frame for printed markers).
        refine_image : (H, W) uint8, optional
            Grey image in which the marker's edges are soft (the difference image, the V channel):
            corners are refined there to sub-pixel accuracy, free of the binary mask's threshold
            bias, and the escalation pass reads cells there. Defaults to ``image``.
        refine_encoded : bool
            True when the refine image holds a camera's gamma-encoded grey levels (a frame, its grey
            or V channel): edges are located on linearised levels (``params.edge_gamma``). False for
            difference images (temporal, spatial modes), whose levels are not a camera encoding.

        Returns
        -------
        list of Detection, without poses; empty when nothing decodes.
        """
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 2:
            shape = getattr(image, "shape", None)
            raise ImarkerError(f"image must be a (H, W) uint8 array, got {type(image).__name__} {shape}")
        if image.size == 0:
            raise ImarkerError(f"image is empty ({image.shape[0]}x{image.shape[1]}); pass a frame with pixels")
        w = image.shape[1]
        grey = image if refine_image is None else refine_image
        if not isinstance(grey, np.ndarray) or grey.shape != image.shape or grey.dtype != np.uint8 or grey.ndim != 2:
            raise ImarkerError(
                f"refine_image must be (H, W) uint8 like image {image.shape}, "
                f"got {getattr(grey, 'shape', None)} {getattr(grey, 'dtype', None)}"
            )
        dictionary = self.marker.dictionary
        gamma = self.params.edge_gamma if refine_encoded else 1.0
        found, ms = self._detect_once(image, grey, gamma)
        pre: dict[int, tuple] = {}
        dets = []
        for i, c, e in found:
            dets.append(Detection(i, np.ascontiguousarray(c, np.float32), dictionary))
            if e is not None:
                pre[id(dets[-1])] = e
        if self.marker.allow_mirrored:
            flipped = cv2.flip(image, 1)
            flipped_grey = flipped if grey is image else cv2.flip(grey, 1)
            found, ms2 = self._detect_once(flipped, flipped_grey, gamma)
            ms = tuple(a + b for a, b in zip(ms, ms2))
            for i, c, e in found:
                dets.append(Detection(i, _flip_x(c, w), dictionary, mirrored=True))
                if e is not None:
                    pre[id(dets[-1])] = (_flip_x(e[0], w), e[1], e[2])
        t0 = _clock()
        dets = deduplicate(self._accept(dets))
        if self.marker.allow_mirrored:
            dets = self._resolve_mirror_twins(dets)
        if dets and self.params.corner_refinement == "subpix":
            dets = self._refine(grey, image, dets, pre, gamma)
        elif dets:
            bright = _borders_are_bright(image, np.stack([d.corners for d in dets]), self._cells)
            dets = [replace(d, inverted=bool(b)) for d, b in zip(dets, bright)]
        dets = decode_confidence(grey, dets, self.params)
        self.last_timings = {"candidates": ms[0], "escalation": ms[1], "refinement": ms[2] + (_clock() - t0) * 1000.0}
        return dets


def detect_markers(
    image: np.ndarray,
    dictionary: str = "DICT_ARUCO_ORIGINAL",
    allow_mirrored: bool = False,
    binary_input: bool = True,
) -> list[Detection]:
    """One-shot convenience over :class:`MarkerDetector` (build the class once for streams)."""
    marker = MarkerParams(dictionary=dictionary, allow_mirrored=allow_mirrored)
    return MarkerDetector(marker, RecognitionParams(), binary_input=binary_input).detect(image)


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
    ``retry.samples_per_cell`` squared samples over ``retry.sample_span`` of each cell, one compiled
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
    retry = (params or RecognitionParams()).retry
    k_n, n = len(q), codes.shape[1] + 2
    cells = cell_levels(grey, q, n, retry.samples_per_cell, retry.sample_span)[0].reshape(k_n, n, n)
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
    (:func:`imarker.kernels.reidentify`): the edge-line fit of :func:`refine_corners_batch` from
    each predicted quad (clockwise, in the marker's corner order), kept where no corner moved
    more than ``max_shift_px`` (default: 0.2 cells + 1 px), and :func:`read_codes` at the fitted
    corners against the code of each of ``ids``. The same numbers as those two calls.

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
    out, ok, r = reidentify(
        np.ascontiguousarray(grey), q, cell, shift, codes, rp.edge_points, rp.edge_search_in,
        rp.edge_search_out if search_out is None else search_out, rp.edge_gamma if gamma is None else gamma,
        rp.edge_peak_px, rp.edge_peak_floor, rp.edge_peak_cells, edge_rules(rp), rp.retry.samples_per_cell,
        rp.retry.sample_span,
    )
    return Reidentified(out, ok, _code_read_of(r))


def decode_confidence(grey: np.ndarray, detections: list[Detection], params: RecognitionParams | None = None) -> list[Detection]:
    """The detections with ``hamming`` and ``margin`` measured on ``grey`` at their corners.

    Every cell is read as in the escalation's direct read (the mean of ``retry.samples_per_cell``
    squared samples over ``retry.sample_span`` of the cell, through the quad's homography; one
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
