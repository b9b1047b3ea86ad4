"""Candidate quads: where markers may be, with the decodes the search made on the way.

A candidate source takes the detector's image and returns :class:`Candidates`: the quads it
decoded (id and corners in the marker's own order) and the quads it found but did not decode
(their corners in any order; the detector's escalation pass reads the code-like ones). Sources
are interchangeable behind :class:`CandidateSource`, and the detector takes a tuple of them, so a
second source joins OpenCV's beside it.

:class:`OpenCVCandidates` is OpenCV's contour search (``ArucoDetector.detectMarkers``: adaptive
threshold, contours, polygon fit, and OpenCV's own read): one thresholding window on revealed
binary masks (searched in their foreground's bounding box), a window range on grey frames (on a
decimated copy when ``decimate`` > 1, AprilTag's ``quad_decimate``), and a coarse look at the
negative for large low-contrast outlines when nothing decoded.

:class:`MaskContours` is the same contour search on a revealed binary mask without OpenCV's
adaptive threshold, which a mask does not need (its dark regions' outlines and their holes are
the quads of both polarities, :func:`mask_quads`); the quads are read by the detector's direct
reads, in the mask. On the simulated masks of every binary mode it finds the same markers as
OpenCV's search with corners as accurate, on real photos turned into masks at least as many, in
0.4-0.9x its time (tests/test_mask_candidates.py, docs/performance.md).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple, Protocol

import cv2
import numpy as np

from ..config import RecognitionParams
from ..kernels import clockwise
from ..types import ImarkerError, check_image

__all__ = ["Candidates", "CandidateSource", "MaskContours", "OpenCVCandidates", "foreground_box", "mask_quads"]


class Candidates(NamedTuple):
    """What a candidate source found in one image, in its px."""

    decoded: list[tuple[int, np.ndarray]]  #: (id, (4, 2) float32 corners in the marker's own order)
    quads: np.ndarray  #: (K, 4, 2) float32 undecoded quads, corners in any order
    #: the dictionary of each decode (an index into the detector's ``marker.dictionaries``);
    #: empty for a source that decodes nothing or searches only the first dictionary
    which: tuple[int, ...] = ()

    def dictionary_indices(self) -> list[int]:
        """The dictionary index of each decode (0 for each where ``which`` is empty)."""
        return list(self.which) if self.which else [0] * len(self.decoded)


def no_candidates() -> Candidates:
    """Nothing found (the empty result)."""
    return Candidates([], np.zeros((0, 4, 2), np.float32))


def merged(found: list[Candidates]) -> Candidates:
    """One :class:`Candidates` of several sources' (their decodes, then their quads, in order)."""
    if not found:
        return no_candidates()
    if len(found) == 1:
        return found[0]
    return Candidates([d for c in found for d in c.decoded], np.concatenate([c.quads for c in found]).astype(np.float32),
                      tuple(k for c in found for k in c.dictionary_indices()))


class CandidateSource(Protocol):
    """Finds candidate quads in the detector's (H, W) uint8 image."""

    def find(self, image: np.ndarray) -> Candidates:
        """The quads of one image: decoded ones, and undecoded ones for the escalation pass."""
        ...

    def look_again(self, image: np.ndarray) -> np.ndarray:
        """(K, 4, 2) more quads for the escalation pass when :meth:`find` decoded nothing (may be empty)."""
        ...


def foreground_box(image: np.ndarray, window: int) -> tuple[int, int, int, int] | None:
    """The part of a binary ``image`` OpenCV's search needs: the bounding box of its nonzero
    pixels grown by the thresholding ``window`` and 4 px (where the adaptive threshold, and
    OpenCV's border rule, see only background), its size rounded up to 64 px so the per-shape
    detectors are reused; None when that is more than half the image (searched whole).
    Returns (x0, y0, x1, y1) px."""
    x, y, w, h = cv2.boundingRect(image)
    hh, ww = image.shape[:2]
    if w == 0:
        return 0, 0, min(ww, 64), min(hh, 64)  # nothing to find: the smallest search
    m = window + 4
    bw = min(ww, -(-(w + 2 * m) // 64) * 64)
    bh = min(hh, -(-(h + 2 * m) // 64) * 64)
    if bw * bh > 0.5 * ww * hh:
        return None
    x0 = min(max(0, x - m - (bw - w - 2 * m) // 2), ww - bw)
    y0 = min(max(0, y - m - (bh - h - 2 * m) // 2), hh - bh)
    return x0, y0, x0 + bw, y0 + bh


def _rescaled(found: Candidates, image: np.ndarray, small: np.ndarray) -> Candidates:
    """Candidates found in ``small`` (a resized ``image``) in ``image``'s px (pixel centres mapped)."""
    sx = np.float32([image.shape[1] / small.shape[1], image.shape[0] / small.shape[0]])
    return Candidates([(i, (c + 0.5) * sx - 0.5) for i, c in found.decoded], (found.quads + 0.5) * sx - 0.5, found.which)


class OpenCVCandidates:
    """OpenCV's contour search and read (``ArucoDetector``), its detector objects cached per shape.

    Parameters
    ----------
    dictionary : cv2.aruco.Dictionary or sequence of them
        The codes OpenCV's own read decodes; with several, one contour search reads each
        candidate in each dictionary (``detectMarkersMultiDict``) and every decode says its
        dictionary's index (``Candidates.which``).
    params : RecognitionParams
        Thresholding windows, polygon rules, smallest side, decimation, the coarse look.
    binary_input : bool
        True when images are revealed binary masks (one thresholding window), False for grey frames.
    """

    def __init__(self, dictionary, params: RecognitionParams, binary_input: bool) -> None:
        self.dictionaries = tuple(dictionary) if isinstance(dictionary, (list, tuple)) else (dictionary,)
        if not self.dictionaries:
            raise ImarkerError("OpenCVCandidates needs at least one dictionary")
        self.dictionary = self.dictionaries[0]
        self.params = params
        self.binary_input = binary_input
        self._detectors: dict[tuple, cv2.aruco.ArucoDetector] = {}

    def _params_for(self, shape: tuple[int, int], binary: bool, scale: float = 1.0, window: int = 0) -> cv2.aruco.DetectorParameters:
        rp = self.params
        p = cv2.aruco.DetectorParameters()
        p.detectInvertedMarker = bool(rp.both_polarities)
        # "edges" runs after detection on the grey refine image (see corners.refine_detections),
        # with a window scaled to the marker's cell size; OpenCV's own window is capped too small for that.
        method = {
            "edges": cv2.aruco.CORNER_REFINE_NONE,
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
            if len(self.dictionaries) > 1:
                det.setDictionaries(list(self.dictionaries))
            self._detectors[key] = det
        return det

    def search(self, image: np.ndarray, binary: bool | None = None, scale: float = 1.0, window: int = 0) -> Candidates:
        """One ``detectMarkers`` call on ``image`` as it is (``binary``: one thresholding window;
        default the source's input kind; ``scale``: the image's scale to the frame, for the
        smallest side; ``window``: one given thresholding window)."""
        binary = self.binary_input if binary is None else binary
        det = self._detector(image.shape[:2], binary, scale, window)
        if len(self.dictionaries) > 1:
            # one contour search, each candidate read in every dictionary
            corners, ids, rejected, which = det.detectMarkersMultiDict(image)
        else:
            (corners, ids, rejected), which = det.detectMarkers(image), None
        found = [] if ids is None else [(int(i), c.reshape(4, 2)) for i, c in zip(ids.ravel(), corners)]
        idx = () if which is None or not found else tuple(int(k) for k in np.asarray(which).ravel())
        return Candidates(found, np.asarray(rejected, np.float32).reshape(-1, 4, 2), idx)

    def find(self, image: np.ndarray) -> Candidates:
        """OpenCV's search of the frame: decimated for grey frames when ``decimate`` > 1, in the
        foreground's bounding box for binary masks (``binary_crop``), else whole."""
        rp = self.params
        dec = rp.decimate
        if dec > 1.0 and not self.binary_input and min(image.shape) / dec >= 64:
            # AprilTag's quad_decimate: candidates on a smaller image, corners back at full
            # resolution (then refined there), undecoded quads read at full resolution
            small = cv2.resize(image, None, fx=1.0 / dec, fy=1.0 / dec, interpolation=cv2.INTER_AREA)
            return _rescaled(self.search(small, scale=1.0 / dec), image, small)
        box = foreground_box(image, rp.binary_window) if self.binary_input and rp.binary_crop else None
        if box is None:
            return self.search(image)
        # OpenCV's search in the foreground's bounding box only (the same contours: beyond it
        # the thresholded mask is uniform), its quads moved back to the image's px
        x0, y0, x1, y1 = box
        found = self.search(image[y0:y1, x0:x1])
        at = np.float32([x0, y0])
        return Candidates([(i, c + at) for i, c in found.decoded], found.quads + at, found.which)

    def look_again(self, image: np.ndarray) -> np.ndarray:
        """A coarse look at the negative of a grey frame for large low-contrast outlines
        (``escalation.coarse_factor``; none for binary masks or without the escalation pass): its quads,
        decoded or not (the decodes are read again at full resolution), in the image's px."""
        rp = self.params
        cf = rp.escalation.coarse_factor
        if not (cf > 1 and not self.binary_input and rp.escalate == "auto" and min(image.shape) / cf >= 32):
            return np.zeros((0, 4, 2), np.float32)
        small = cv2.bitwise_not(cv2.resize(image, None, fx=1.0 / cf, fy=1.0 / cf, interpolation=cv2.INTER_AREA))
        got = self.search(small, scale=1.0 / cf, window=rp.escalation.coarse_window)
        more = np.concatenate([np.asarray([c for _, c in got.decoded], np.float32).reshape(-1, 4, 2), got.quads])
        return _rescaled(Candidates([], more), image, small).quads


@lru_cache(maxsize=1)
def _contours():
    """The compiled border following (numba), imported on first use."""
    from . import _contours_compiled

    return _contours_compiled


def mask_quads(mask: np.ndarray, params: RecognitionParams) -> np.ndarray:
    """The convex four-sided outlines of a binary ``mask``'s dark regions and of their holes
    (bright regions inside a dark one; the borders ``cv2.findContours`` gives the mask's negative,
    traced by :func:`~imarker.recognition._contours_compiled.dark_borders`), with the candidate
    rules of OpenCV's ``_findMarkerContours``: a contour of ``4 x candidate_side_factor x
    min_side_px`` to ``4 x`` the longest image side points, its polygon at ``polygon_accuracy`` x
    its length four convex corners, ``min_corner_distance`` x its length apart, none on the
    image's outermost pixel.
    Returns (K, 4, 2) float32 px, corners in any order. Dark is 0, bright any other level."""
    mask = np.ascontiguousarray(check_image(mask, "mask", color=False))
    hh, ww = mask.shape
    longest = float(max(hh, ww))
    least = max(0.001 * longest, 4.0 * params.candidate_side_factor * params.min_side_px)
    # (every border traced in one compiled pass, only those of a candidate's length handed over:
    # a speckled mask has thousands of specks' borders, docs/performance.md)
    points, starts = _contours().dark_borders(mask, int(math.ceil(least)), int(4.0 * longest))
    out = []
    for a, b in zip(starts[:-1].tolist(), starts[1:].tolist()):
        c = points[a:b]
        n = b - a
        poly = cv2.approxPolyDP(c, n * params.polygon_accuracy, True)
        if len(poly) != 4 or not cv2.isContourConvex(poly):
            continue
        q = poly.reshape(4, 2)
        (x0, y0), (x1, y1), (x2, y2), (x3, y3) = q.tolist()  # (plain ints: four points)
        closest = min((x0 - x1) ** 2 + (y0 - y1) ** 2, (x1 - x2) ** 2 + (y1 - y2) ** 2, (x2 - x3) ** 2 + (y2 - y3) ** 2,
                      (x3 - x0) ** 2 + (y3 - y0) ** 2)
        if closest < (n * params.min_corner_distance) ** 2:
            continue
        if min(x0, x1, x2, x3, y0, y1, y2, y3) < 1 or max(x0, x1, x2, x3) > ww - 2 or max(y0, y1, y2, y3) > hh - 2:
            continue
        out.append(q)
    return np.array(out, np.float32).reshape(-1, 4, 2)


class MaskContours:
    """The contour search of revealed binary masks (:func:`mask_quads`), each quad read by the
    detector's direct reads in the mask, in every dictionary.

    Parameters
    ----------
    readers : sequence of CellReader
        One per dictionary, in the detector's order (a decode's ``which`` is its index). A dense
        dictionary's (``read_bits`` < 0) quads are read exactly, without corrected bits.
    params : RecognitionParams
        The polygon rules and the smallest side.
    """

    def __init__(self, readers, params: RecognitionParams) -> None:
        self.readers = tuple(readers)
        if not self.readers:
            raise ImarkerError("MaskContours needs at least one CellReader")
        self.params = params

    def find(self, image: np.ndarray) -> Candidates:
        """The quads of a binary ``image``: decoded ones (marker order), and the rest."""
        quads = mask_quads(image, self.params)
        if not len(quads):
            return Candidates([], quads)
        quads = clockwise(quads)
        left = np.ones(len(quads), bool)
        found: list[tuple[int, np.ndarray]] = []
        which: list[int] = []
        # (every quad in every dictionary, as detectMarkersMultiDict: where two read it, the
        # detector keeps the reading least likely to be a random match)
        for k, reader in enumerate(self.readers):
            for j, got in enumerate(reader.read(image, quads, confirm=reader.read_bits < 0)):
                if got is not None:
                    found.append(got)
                    which.append(k)
                    left[j] = False
        return Candidates(found, quads[left].astype(np.float32), tuple(which))

    def look_again(self, image: np.ndarray) -> np.ndarray:
        """No more quads (empty): a mask's outlines are all found at full resolution."""
        return np.zeros((0, 4, 2), np.float32)
