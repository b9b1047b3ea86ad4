"""Marker recognition on the revealed binary (or grey) image with OpenCV's ``ArucoDetector``.

What this adds around the detector, and why:

- Polarity is automatic: CSR cells may form the black or the white cells of the code, so
  white-on-black markers are decoded too (``detectInvertedMarker``), and each detection says
  which it was.
- Mirror-image markers (seen from behind glass) are decoded on request by detecting on the
  flipped image; the corners are mapped back and keep the marker's own order.
- Small markers (down to ~40 px across in noisy masks, ~16 px in grey frames) and markers
  foreshortened at steep viewing angles are retried: rejected candidates with a short side and
  contrast inside are cropped from the grey refine image (raw frame, V channel or difference
  image), upscaled up to 3x and decoded again with multi-window thresholding, in both polarities.
- Corners are refined on the grey image by fitting lines to the four outer edges (with the
  marker's polarity measured along them): OpenCV's contour sits up to half a cell inside
  fronto-parallel or blurred markers, which a local corner search cannot undo.
- Degenerate decodes are dropped: codes without 2-D structure (ARUCO_ORIGINAL 0/341/682/1023,
  what blobs decode as), non-convex or tiny quads. The same marker found twice (two polarities,
  two scales) is reported once.
"""

from __future__ import annotations

import logging
from dataclasses import replace

import cv2
import numpy as np

from .config import MarkerParams, RecognitionParams
from .dictionaries import get_dictionary, uniform_code_ids
from .types import Detection, ImarkerError

__all__ = ["MarkerDetector", "detect_markers", "deduplicate", "refine_corners_by_edges"]

_log = logging.getLogger("imarker")
_UPSCALE = 3
_MAX_RETRIES = 3
#: candidates with a shorter side (px) are retried upscaled; larger ones decode natively
_RETRY_MAX_SIDE = 48.0


def _quad_ok(c: np.ndarray, min_side: float) -> bool:
    sides = np.linalg.norm(c - c[[1, 2, 3, 0]], axis=1)
    if sides.mean() < min_side or sides.min() < 3.0:
        return False
    return bool(cv2.isContourConvex(c.reshape(-1, 1, 2).astype(np.float32)))


_EDGE_T = np.linspace(0.12, 0.88, 14)


def refine_corners_by_edges(
    grey: np.ndarray, corners: np.ndarray, cell_px: float, dark_inside: bool | None = None, clockwise: bool = True
) -> np.ndarray | None:
    """Corners as intersections of lines fitted to the marker's four outer edges.

    Along each side, 14 points are moved to the strongest grey-level step of the expected sign
    along the side's outward normal (dark border to bright quiet zone, or the reverse for an
    inverted marker; within -0.5..+0.9 cell, sub-pixel by a parabola through the gradient peak),
    a line is fitted to them (one round of outlier rejection), and adjacent lines are
    intersected. Unlike a corner search this uses the whole edge and knows which edge it wants,
    so a quad that a contour placed half a cell inside the border (OpenCV's contours do this on
    fronto-parallel printed markers) is pulled back to the true outline, as AprilTag's quad
    refinement does. ``dark_inside=None`` decides the polarity from the image: the sign whose
    steps are stronger along the four sides (the outline is the only full-length step there).

    Returns the refined (4, 2) float32 corners, or None when an edge could not be found.
    """
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    offs = np.arange(-0.5 * cell_px, 0.9 * cell_px + 1e-9, 0.5)
    ns = len(offs)
    if ns < 5:
        return None
    a, b = c, c[[1, 2, 3, 0]]
    length = np.linalg.norm(b - a, axis=1)
    if length.min() < 4:
        return None
    u = (b - a) / length[:, None]
    n = np.stack([u[:, 1], -u[:, 0]], axis=1) if clockwise else np.stack([-u[:, 1], u[:, 0]], axis=1)
    base = a[:, None, :] + _EDGE_T[None, :, None] * (b - a)[:, None, :]  # (4, M, 2)
    pts = base[:, :, None, :] + offs[None, None, :, None] * n[:, None, None, :]  # (4, M, S, 2)
    m = len(_EDGE_T)
    maps = pts.reshape(4 * m, ns, 2).astype(np.float32)
    prof = cv2.remap(grey, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    prof = prof.reshape(4, m, ns).astype(np.float32)
    grad = np.empty_like(prof)
    grad[..., 1:-1] = 0.5 * (prof[..., 2:] - prof[..., :-2])
    grad[..., 0] = grad[..., -1] = 0.0
    if dark_inside is None:
        up = float(grad.max(axis=2).sum())
        down = float((-grad).max(axis=2).sum())
        dark_inside = up >= down
    g = grad if dark_inside else -grad
    j = np.clip(np.argmax(g[..., 1:-1], axis=2) + 1, 1, ns - 2)  # (4, M)
    g0 = np.take_along_axis(g, (j - 1)[..., None], 2)[..., 0]
    g1 = np.take_along_axis(g, j[..., None], 2)[..., 0]
    g2 = np.take_along_axis(g, (j + 1)[..., None], 2)[..., 0]
    den = g0 - 2 * g1 + g2
    safe = np.where(np.abs(den) > 1e-6, den, 1.0)
    frac = np.where(np.abs(den) > 1e-6, 0.5 * (g0 - g2) / safe, 0.0)
    y = offs[j] + np.clip(frac, -0.5, 0.5) * 0.5  # edge offset along the normal, (4, M)
    wgt = (g1 > np.maximum(2.0, 0.3 * g1.max(axis=1, keepdims=True))).astype(np.float64)
    if (wgt.sum(axis=1) < 6).any():
        return None
    t = _EDGE_T[None, :] * length[:, None]  # (4, M) position along each side, px

    def fit(wt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sw = wt.sum(1)
        st, sy = (wt * t).sum(1), (wt * y).sum(1)
        stt, sty = (wt * t * t).sum(1), (wt * t * y).sum(1)
        det = sw * stt - st * st
        slope = np.where(np.abs(det) > 1e-9, (sw * sty - st * sy) / np.where(np.abs(det) > 1e-9, det, 1.0), 0.0)
        return slope, (sy - slope * st) / sw

    slope, icpt = fit(wgt)
    res = np.abs(slope[:, None] * t + icpt[:, None] - y)
    mean_res = (res * wgt).sum(axis=1) / wgt.sum(axis=1)
    keep = wgt * (res < np.maximum(0.5, 2.5 * mean_res)[:, None])
    if (keep.sum(axis=1) >= 5).all():
        slope, icpt = fit(keep)
    p0 = a + icpt[:, None] * n  # a point on each fitted line
    d = u + slope[:, None] * n
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    out = np.empty((4, 2))
    for k in range(4):
        p1, d1, p2, d2 = p0[k - 1], d[k - 1], p0[k], d[k]
        det = d1[0] * (-d2[1]) - (-d2[0]) * d1[1]
        if abs(det) < 1e-6:
            return None
        rx, ry = p2 - p1
        s1 = (rx * (-d2[1]) - (-d2[0]) * ry) / det
        out[k] = p1 + s1 * d1
    return out.astype(np.float32)


def _flip_x(corners: np.ndarray, width: int) -> np.ndarray:
    c = np.array(corners, dtype=np.float32)
    c[:, 0] = (width - 1) - c[:, 0]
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


def _border_is_bright(image: np.ndarray, corners: np.ndarray, cells: int) -> bool:
    """True when the marker's border cells are brighter than the quiet zone just outside."""
    c = corners.astype(np.float64)
    centre = c.mean(axis=0)
    d = c - centre
    # the middle of the border ring and a ring half a cell outside the marker: 3 samples per side
    a = np.concatenate([centre + d * (1.0 - 1.0 / cells), centre + d * (1.0 + 0.5 / cells)])
    pts = a[:, None, :] + (a[_NEXT] - a)[:, None, :] * _RING_T[None, :, None]
    h, w = image.shape[:2]
    xi = np.clip(np.rint(pts[..., 0]).astype(np.intp), 0, w - 1)
    yi = np.clip(np.rint(pts[..., 1]).astype(np.intp), 0, h - 1)
    vals = image[yi, xi].reshape(2, -1)
    return bool(vals[0].mean() > vals[1].mean())


class MarkerDetector:
    """Decodes markers of one dictionary; holds the configured OpenCV detector objects.

    Parameters
    ----------
    marker : MarkerParams
        Dictionary, ids to report, mirrored decoding.
    params : RecognitionParams
        Upscaling, corner refinement, rejection rules.
    binary_input : bool
        True when images are revealed binary masks (one thresholding window suffices);
        False for grey camera frames (printed mode), which use OpenCV's default windows.
    """

    def __init__(self, marker: MarkerParams | None = None, params: RecognitionParams | None = None, binary_input: bool = True) -> None:
        self.marker = marker or MarkerParams()
        self.params = params or RecognitionParams()
        self.binary_input = binary_input
        self.dictionary = get_dictionary(self.marker.dictionary)
        self._cells = self.dictionary.markerSize + 2
        self._ids = frozenset(self.marker.ids)
        self._uniform = uniform_code_ids(self.marker.dictionary) if self.params.reject_uniform else frozenset()
        self._detectors: dict[tuple[int, int, bool], cv2.aruco.ArucoDetector] = {}
        self._warned_twins: set[tuple[int, int]] = set()

    def _params_for(self, shape: tuple[int, int], binary: bool) -> cv2.aruco.DetectorParameters:
        p = cv2.aruco.DetectorParameters()
        p.detectInvertedMarker = bool(self.params.both_polarities)
        # "subpix" runs after detection on the grey refine image (see _refine), with a window
        # scaled to the marker's cell size; OpenCV's own window is capped too small for that.
        method = {
            "subpix": cv2.aruco.CORNER_REFINE_NONE,
            "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
            "none": cv2.aruco.CORNER_REFINE_NONE,
        }[self.params.corner_refinement]
        p.cornerRefinementMethod = method
        longest = float(max(shape))
        p.minMarkerPerimeterRate = max(0.001, 4.0 * 0.6 * self.params.min_side_px / longest)
        p.maxMarkerPerimeterRate = 4.0
        p.polygonalApproxAccuracyRate = 0.05
        p.minCornerDistanceRate = 0.05
        p.minDistanceToBorder = 1
        if binary:
            # a revealed mask is already binary: one thresholding window finds its contours
            p.adaptiveThreshWinSizeMin = 15
            p.adaptiveThreshWinSizeMax = 15
            p.adaptiveThreshWinSizeStep = 10
        else:
            # grey frames: windows of 5 and 21 px. Measured on 48 simulated UV/IR markers and 60
            # hot-spot scenes: 46/48 and 57/60 decoded, against 46/48 and 56/60 with OpenCV's
            # default 3/13/23 px, in 70 % of the time.
            p.adaptiveThreshWinSizeMin = 5
            p.adaptiveThreshWinSizeMax = 21
            p.adaptiveThreshWinSizeStep = 16
        return p

    def _detector(self, shape: tuple[int, int], binary: bool) -> cv2.aruco.ArucoDetector:
        key = (int(shape[0]), int(shape[1]), binary)
        det = self._detectors.get(key)
        if det is None:
            if len(self._detectors) > 32:
                self._detectors.clear()
            det = cv2.aruco.ArucoDetector(self.dictionary, self._params_for(shape, binary))
            self._detectors[key] = det
        return det

    def _raw(self, image: np.ndarray, binary: bool | None = None) -> tuple[list[tuple[int, np.ndarray]], list[np.ndarray]]:
        binary = self.binary_input if binary is None else binary
        corners, ids, rejected = self._detector(image.shape[:2], binary).detectMarkers(image)
        found = [] if ids is None else [(int(i), c.reshape(4, 2)) for i, c in zip(ids.ravel(), corners)]
        return found, [r.reshape(4, 2) for r in rejected]

    def _accept(self, marker_id: int, corners: np.ndarray) -> bool:
        if self._ids and marker_id not in self._ids:
            return False
        if marker_id in self._uniform and marker_id not in self._ids:
            return False
        return _quad_ok(corners, self.params.min_side_px)

    def _retry_small(
        self, image: np.ndarray, source: np.ndarray, rejected: list[np.ndarray], found: list[Detection], mirrored: bool
    ) -> list[Detection]:
        """Decode small rejected candidates again from 3x-upscaled crops of the grey ``source``."""
        h, w = image.shape[:2]
        if not rejected:
            return []
        rej = np.stack(rejected).astype(np.float32)  # (N, 4, 2)
        all_sides = np.linalg.norm(rej - np.roll(rej, -1, axis=1), axis=2)
        sides = all_sides.mean(axis=1)
        # small markers, and markers foreshortened at steep viewing angles (a short side)
        short, long_ = all_sides.min(axis=1), all_sides.max(axis=1)
        small = sides <= _RETRY_MAX_SIDE
        steep = (short <= _RETRY_MAX_SIDE) & (long_ >= 2.0 * short) & (long_ <= 3 * _RETRY_MAX_SIDE)
        keep = (small | steep) & (sides >= 0.5 * self.params.min_side_px)
        if found and keep.any():
            centres = rej.mean(axis=1)
            for d in found:
                keep &= np.linalg.norm(centres - d.center, axis=1) >= d.side_px
        cands = []
        for i in np.flatnonzero(keep):
            r = rej[i]
            # A code has contrast inside its quad (its cells); a grid or net cell, a blob or a
            # window pane is flat inside. Rank by the grey-level spread of the quad's inner half.
            centre = r.mean(axis=0)
            inner = centre + (r - centre) * 0.6
            x0, y0 = np.clip(np.floor(inner.min(axis=0)).astype(int), 0, [w - 1, h - 1])
            x1, y1 = np.clip(np.ceil(inner.max(axis=0)).astype(int), 0, [w - 1, h - 1])
            patch = source[y0 : y1 + 1, x0 : x1 + 1]
            if patch.size < 9:
                continue
            spread = float(patch.std())
            if spread >= 8.0:
                cands.append((spread, float(all_sides[i].min()), r))
        cands.sort(key=lambda t: -t[0])
        out: list[Detection] = []
        for _, short, r in cands[:_MAX_RETRIES]:
            centre = r.mean(axis=0)
            if any(np.linalg.norm(d.center - centre) < d.side_px for d in out):
                continue
            # upscale until the short side is ~75 px (at most 3x): enough pixels per cell to decode
            scale = float(np.clip(75.0 / max(short, 1.0), 1.5, _UPSCALE))
            m = short * 0.75 + 4
            x0, y0 = int(max(0, r[:, 0].min() - m)), int(max(0, r[:, 1].min() - m))
            x1, y1 = int(min(w, r[:, 0].max() + m + 1)), int(min(h, r[:, 1].max() + m + 1))
            crop = source[y0:y1, x0:x1]
            if crop.shape[0] < 8 or crop.shape[1] < 8:
                continue
            up = cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
            binary = source is image and self.binary_input
            got, _ = self._raw(up, binary=binary)
            if not got and self.params.both_polarities:
                # OpenCV's inverted-marker search misses low-contrast white-on-grey codes (an IR
                # marker whose CSR border saturates against a bright board); the negative finds them
                got, _ = self._raw(cv2.bitwise_not(up), binary=binary)
            for marker_id, c in got:
                scale = np.array(crop.shape[1::-1], np.float32) / np.array(up.shape[1::-1], np.float32)
                c = (c + 0.5) * scale - 0.5 + np.array([x0, y0], dtype=np.float32)
                out.append(self._make(image, marker_id, c, mirrored))
        return out

    def _make(self, image: np.ndarray, marker_id: int, corners: np.ndarray, mirrored: bool) -> Detection:
        corners = np.ascontiguousarray(corners, dtype=np.float32)
        # with sub-pixel refinement the polarity is measured once, on the final outline
        inverted = False if self.params.corner_refinement == "subpix" else _border_is_bright(image, corners, self._cells)
        return Detection(marker_id, corners, self.marker.dictionary, mirrored=mirrored, inverted=inverted)

    def _detect_once(self, image: np.ndarray, source: np.ndarray, mirrored: bool) -> list[Detection]:
        found, rejected = self._raw(image)
        dets = [self._make(image, i, c, mirrored) for i, c in found]
        if self.params.upscale == "auto":
            dets += self._retry_small(image, source, rejected, dets, mirrored)
        return dets

    def _refine(self, grey: np.ndarray, dets: list[Detection]) -> list[Detection]:
        out = []
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.01)
        h, w = grey.shape[:2]
        for d in dets:
            cell = d.side_px / self._cells
            half = int(min(10, max(2, round(0.5 * cell))))
            # refine inside a crop around the marker: a contiguous copy of a few hundred pixels
            # instead of the whole frame (``grey`` may be a strided view such as the V of HSV)
            m = int(cell) + 6
            x0, y0 = (max(0, int(v) - m) for v in d.corners.min(axis=0))
            x1, y1 = min(w, int(d.corners[:, 0].max()) + m + 1), min(h, int(d.corners[:, 1].max()) + m + 1)
            crop = np.ascontiguousarray(grey[y0:y1, x0:x1])
            offset = np.array([x0, y0], np.float32)
            c = (d.corners - offset).reshape(-1, 1, 2).astype(np.float32)
            edged = refine_corners_by_edges(crop, c.reshape(4, 2), cell, clockwise=not d.mirrored)
            if edged is not None and float(np.abs(edged - c.reshape(4, 2)).max()) <= max(1.5, 1.2 * cell):
                c = edged.reshape(-1, 1, 2)
            else:
                cv2.cornerSubPix(crop, c, (half, half), (-1, -1), crit)
            c = c.reshape(4, 2) + offset
            # keep the refinement only when it stayed near the detected corner
            if np.all(np.linalg.norm(c - d.corners, axis=1) <= max(1.5 * half, 1.3 * cell)) and _quad_ok(c, 1.0):
                d = Detection(d.id, c, d.dictionary, mirrored=d.mirrored, inverted=d.inverted)
            out.append(d)
        return out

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

    def detect(self, image: np.ndarray, refine_image: np.ndarray | None = None) -> list[Detection]:
        """Decode every marker in ``image``.

        Parameters
        ----------
        image : (H, W) uint8
            Revealed binary image (or a grey frame for printed markers).
        refine_image : (H, W) uint8, optional
            Grey image in which the marker's edges are soft (the difference image, the V channel):
            corners are refined there to sub-pixel accuracy, free of the binary mask's threshold
            bias. Defaults to ``image``.

        Returns
        -------
        list of Detection, without poses; empty when nothing decodes.
        """
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 2:
            shape = getattr(image, "shape", None)
            raise ImarkerError(f"image must be a (H, W) uint8 array, got {type(image).__name__} {shape}")
        if image.size == 0:
            raise ImarkerError(f"image is empty ({image.shape[1]}x{image.shape[0]} px); pass a frame with pixels")
        w = image.shape[1]
        flipped = cv2.flip(image, 1) if self.marker.allow_mirrored else image
        grey = image if refine_image is None else refine_image
        if grey.shape != image.shape or grey.dtype != np.uint8 or grey.ndim != 2:
            raise ImarkerError(f"refine_image must be (H, W) uint8 like image {image.shape}, got {grey.shape} {grey.dtype}")
        dets = self._detect_once(image, grey, mirrored=False)
        if self.marker.allow_mirrored:
            flipped_grey = flipped if grey is image else cv2.flip(grey, 1)
            for d in self._detect_once(flipped, flipped_grey, mirrored=True):
                dets.append(replace(d, corners=_flip_x(d.corners, w), mirrored=True))
        dets = deduplicate([d for d in dets if self._accept(d.id, d.corners)])
        if self.marker.allow_mirrored:
            dets = self._resolve_mirror_twins(dets)
        if dets and self.params.corner_refinement == "subpix":
            dets = self._refine(grey, dets)
            # polarity from the final outline (a contour a half cell inside the border misleads it)
            dets = [
                replace(d, inverted=_border_is_bright(flipped if d.mirrored else image,
                                                      _flip_x(d.corners, w) if d.mirrored else d.corners, self._cells))
                for d in dets
            ]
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
