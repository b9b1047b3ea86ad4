"""Dual-vision: spatial subtraction of two synchronized, oppositely polarized views (Algorithm 1).

The second (reflected) view is registered onto the first with a homography: from a rig file, or
estimated from the pair itself (ORB + RANSAC, refined by ECC), trying the mirrored and unmirrored
hypotheses and keeping the better registration. The homography is cached and re-estimated only
when the registration quality (normalised cross-correlation at 1/4 resolution) drops. The second
camera's gain is matched to the first once, on the registered view, before subtracting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..config import SpatialParams
from ..kernels import warp_difference, warp_segment
from ..postprocess import otsu_of_histogram
from ..rig import RigCalibration, load_rig
from ..types import Frame, ImarkerError
from .base import RevealOutput, Revealer, _memo, check_image, ecc_warp, reduced_map, reducer, to_gray

__all__ = [
    "AlignmentEstimate",
    "ViewPair",
    "mirror_matrix",
    "estimate_homography",
    "registration_quality",
    "estimate_gain_ratio",
    "align_second_view",
    "apply_gain",
    "spatial_difference",
    "SpatialRevealer",
]

_DOWN = 4


@dataclass(frozen=True)
class AlignmentEstimate:
    """A registration of the second view onto the first."""

    homography: np.ndarray  #: (3, 3), second-view px -> first-view px
    mirrored: bool
    inliers: int
    quality: float  #: normalised cross-correlation of the registered views, -1..1


def mirror_matrix(width: int) -> np.ndarray:
    """Homography of a horizontal flip of an image ``width`` px wide (x -> width - 1 - x)."""
    return np.array([[-1.0, 0.0, width - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def _scale_matrix(f: float) -> np.ndarray:
    # pixel-centre convention: x_small = (x + 0.5) * f - 0.5
    return np.array([[f, 0, 0.5 * f - 0.5], [0, f, 0.5 * f - 0.5], [0, 0, 1.0]])


def _small(gray: np.ndarray) -> np.ndarray:
    h, w = gray.shape
    return cv2.resize(gray, (max(8, w // _DOWN), max(8, h // _DOWN)), interpolation=cv2.INTER_AREA)


def registration_quality(first: np.ndarray, second: np.ndarray, homography: np.ndarray) -> float:
    """Normalised cross-correlation (-1..1) of ``first`` and the registered ``second`` at 1/4 size.

    Only pixels covered by the warped second view count.
    """
    first = check_image(first, "first", color=False)
    second = check_image(second, "second", color=False)
    a, b = _small(first), _small(second)
    s = _scale_matrix(1.0 / _DOWN)
    hs = s @ np.asarray(homography, dtype=np.float64) @ np.linalg.inv(s)
    size = (a.shape[1], a.shape[0])
    warped = cv2.warpPerspective(b, hs, size, flags=cv2.INTER_LINEAR)
    valid = cv2.warpPerspective(np.full(b.shape, 255, np.uint8), hs, size, flags=cv2.INTER_NEAREST) > 0
    if valid.sum() < 64:
        return -1.0
    x = a[valid].astype(np.float64)
    y = warped[valid].astype(np.float64)
    x -= x.mean()
    y -= y.mean()
    den = np.sqrt((x * x).sum() * (y * y).sum())
    return float((x * y).sum() / den) if den > 0 else -1.0


def _orb_homography(first: np.ndarray, second: np.ndarray, max_features: int) -> tuple[np.ndarray | None, int]:
    orb = cv2.ORB_create(nfeatures=max_features, fastThreshold=7)
    k1, d1 = orb.detectAndCompute(first, None)
    k2, d2 = orb.detectAndCompute(second, None)
    if d1 is None or d2 is None or len(k1) < 8 or len(k2) < 8:
        return None, 0
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(d2, d1)
    if len(matches) < 8:
        return None, 0
    src = np.float32([k2[m.queryIdx].pt for m in matches])
    dst = np.float32([k1[m.trainIdx].pt for m in matches])
    h, inl = cv2.findHomography(src, dst, cv2.USAC_MAGSAC, 2.5, maxIters=5000, confidence=0.999)
    if h is None:
        return None, 0
    return h, int(inl.sum())


def _ecc_refine(first: np.ndarray, second: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Refine ``h`` (second -> first) by ECC at half resolution; returns ``h`` if ECC fails."""
    s = _scale_matrix(0.5)
    a = cv2.resize(first, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA).astype(np.float32)
    b = cv2.resize(second, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA).astype(np.float32)
    hs = s @ h @ np.linalg.inv(s)
    warp = np.linalg.inv(hs).astype(np.float32)  # ECC's warp maps template (first) -> input (second)
    warp /= warp[2, 2]
    warp, _ = ecc_warp(a, b, "homography", warp, iterations=60, eps=1e-5, gauss_size=5)
    if warp is None:
        return h
    refined = np.linalg.inv(s) @ np.linalg.inv(warp.astype(np.float64)) @ s
    return refined / refined[2, 2]


def _plausible(h: np.ndarray, shape: tuple[int, int]) -> bool:
    """A beamsplitter rig's homography keeps the frame a convex quad of similar area."""
    hh, ww = shape
    box = np.float32([[0, 0], [ww - 1, 0], [ww - 1, hh - 1], [0, hh - 1]]).reshape(-1, 1, 2)
    try:
        q = cv2.perspectiveTransform(box, h).reshape(4, 2)
    except cv2.error:
        return False
    if not np.all(np.isfinite(q)):
        return False
    area = abs(cv2.contourArea(q.astype(np.float32)))
    return bool(cv2.isContourConvex(q.astype(np.float32)) and 0.5 < area / float(ww * hh) < 2.0)


def _feature_image(gray: np.ndarray) -> np.ndarray:
    # dark, low-contrast rigs (the paper's low-light dual captures) need contrast for ORB
    return cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8)).apply(gray)


def estimate_homography(
    first: np.ndarray,
    second: np.ndarray,
    mirrored: str = "auto",
    max_features: int = 3000,
    refine: bool = True,
) -> AlignmentEstimate:
    """Register ``second`` onto ``first`` from the image content.

    For each mirror hypothesis, two starting points are refined by ECC and scored by the
    registration quality: ORB features matched with MAGSAC (on contrast-equalised images), and
    the rig's nominal geometry (identity, or the bare mirror flip), which rescues dark,
    low-texture pairs where features fail. Implausible homographies (a non-convex or much
    shrunk/grown frame) are discarded; the best-scoring candidate wins.

    Parameters
    ----------
    first, second : (H, W) uint8 grey views of one dual-vision pair.
    mirrored : ``"auto"`` (try both, keep the better), ``"yes"`` or ``"no"``.

    Raises
    ------
    ImarkerError
        When no candidate registers the views (a textureless scene): calibrate the rig once on a
        textured scene and pass the file with ``--rig``.
    """
    first = check_image(first, "first", color=False)
    second = check_image(second, "second", color=False)
    if mirrored not in ("auto", "yes", "no"):
        raise ImarkerError(f"mirrored must be 'auto', 'yes' or 'no', got {mirrored!r}")
    hypotheses = {"no": [False], "yes": [True], "auto": [False, True]}[mirrored]
    f1 = _feature_image(first)
    f2 = _feature_image(second)
    featured: list[AlignmentEstimate] = []
    nominal_cands: list[AlignmentEstimate] = []
    for flip in hypotheses:
        nominal = mirror_matrix(second.shape[1]) if flip else np.eye(3)
        starts: list[tuple[np.ndarray, int]] = [(nominal, 0)]
        src = cv2.flip(f2, 1) if flip else f2
        h, inliers = _orb_homography(f1, src, max_features)
        if h is not None and inliers >= 12:
            starts.append((h @ nominal, inliers))
        for h0, inliers in starts:
            tries = [h0, _ecc_refine(first, second, h0)] if refine else [h0]
            for h in tries:
                if not _plausible(h, first.shape):
                    continue
                cand = AlignmentEstimate(h / h[2, 2], flip, inliers, registration_quality(first, second, h))
                (featured if inliers else nominal_cands).append(cand)
    # Feature-based registrations are the precise ones; the nominal geometry only wins when it
    # registers clearly better (low-texture pairs where the features went wrong).
    best_f = max(featured, key=lambda c: c.quality, default=None)
    best_n = max(nominal_cands, key=lambda c: c.quality, default=None)
    if best_f is not None and (best_n is None or best_f.quality >= best_n.quality - 0.01):
        best = best_f
    else:
        best = best_n
    if best is None or best.quality < 0.2:
        raise ImarkerError(
            "could not register the two views (no candidate aligned them); calibrate the rig on a "
            "textured scene with imarker calibrate rig and pass it with --rig"
        )
    return best


def estimate_gain_ratio(first: np.ndarray, second_aligned: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Factor that matches the registered second view's brightness to the first's.

    The median of the per-pixel ratio over valid, well-exposed pixels: robust to the CSR regions
    that legitimately differ between the views.

    Raises
    ------
    ImarkerError
        When fewer than 64 pixels (at 1/4 resolution) are well exposed in both views.
    """
    first = check_image(first, "first", color=False)
    second_aligned = check_image(second_aligned, "second_aligned", color=False)
    if first.shape != second_aligned.shape:
        raise ImarkerError(f"views differ in size: {first.shape} vs {second_aligned.shape}")
    a = _small(first).astype(np.float32)
    b = _small(second_aligned).astype(np.float32)
    ok = (a > 8) & (a < 247) & (b > 8) & (b < 247)
    if valid is not None:
        ok &= _small(valid) > 0
    if ok.sum() < 64:
        raise ImarkerError("cannot estimate the gain ratio: too few well-exposed pixels in both views (8..247)")
    return float(np.median(a[ok] / b[ok]))


def align_second_view(second: np.ndarray, homography: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Warp the second view into the first view's pixel grid (``size`` = (width, height))."""
    return cv2.warpPerspective(second, homography, size, flags=cv2.INTER_LINEAR)


def apply_gain(gray: np.ndarray, gain: float, tolerance: float = 0.0) -> np.ndarray:
    """``gray`` scaled by ``gain`` (saturating uint8); returned as is when ``|gain - 1| <= tolerance``."""
    if not gain > 0:
        raise ImarkerError(f"gain must be > 0, got {gain}")
    if abs(gain - 1.0) <= tolerance:
        return gray
    return cv2.convertScaleAbs(gray, alpha=float(gain))


def spatial_difference(first: np.ndarray, second_aligned: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Absolute difference of the first view and the registered second view, ``(H, W) uint8``.

    ``valid`` (same size, 0/255): the part of the first view the registered second view covers;
    the difference is 0 elsewhere.
    """
    first = check_image(first, "first", color=False)
    second_aligned = check_image(second_aligned, "second_aligned", color=False)
    if first.shape != second_aligned.shape:
        raise ImarkerError(f"views differ in size: {first.shape} vs {second_aligned.shape}")
    diff = cv2.absdiff(first, second_aligned)
    if valid is not None:
        if valid.shape != first.shape:
            raise ImarkerError(f"valid mask differs in size from the views: {valid.shape} vs {first.shape}")
        cv2.bitwise_and(diff, valid, dst=diff)
    return diff


class ViewPair:
    """A pair's two views (BGR or grey, same size), converted to grey only where asked: whole
    (:meth:`grey`) or one region at a time (:meth:`first_grey`, :meth:`second_grey`; a region
    of a view already converted whole is a slice of it). Unpacks as ``g1, g2 = pair``."""

    def __init__(self, first: np.ndarray, second: np.ndarray) -> None:
        if first.shape[:2] != second.shape[:2]:
            raise ImarkerError(f"views differ in size: {first.shape[:2]} vs {second.shape[:2]}")
        self.first, self.second = first, second
        self._whole: list[np.ndarray | None] = [None, None]

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the views."""
        return self.first.shape[:2]

    def grey(self) -> tuple[np.ndarray, np.ndarray]:
        """Both views whole, grey (converted once)."""
        for k, img in enumerate((self.first, self.second)):
            if self._whole[k] is None:
                self._whole[k] = to_gray(img)
        return self._whole[0], self._whole[1]

    def __iter__(self):
        return iter(self.grey())

    def _region(self, k: int, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        whole = self._whole[k]
        if whole is not None:
            return whole[y0:y1, x0:x1]
        return to_gray((self.first, self.second)[k][y0:y1, x0:x1])

    def first_grey(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """The first view's grey in ``[x0, x1) x [y0, y1)``."""
        return self._region(0, x0, y0, x1, y1)

    def second_grey(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """The second view's grey in ``[x0, x1) x [y0, y1)``."""
        return self._region(1, x0, y0, x1, y1)


class SpatialRevealer(Revealer):
    """Stateful dual-vision revealer: caches the registration and the gain ratio across frames.

    Per frame: register the raw second view (:func:`align_second_view`), match its gain to the
    first view's once (:func:`apply_gain`), subtract (:func:`spatial_difference`), all three in
    one compiled pass (:func:`imarker.kernels.warp_difference`: sample positions within
    :data:`imarker.kernels.WARP_POSITION_TOLERANCE` of OpenCV's, which also takes the Otsu
    histogram of the difference) where the homography suits it (:func:`imarker.kernels.warp_segment`),
    with OpenCV's calls otherwise. Every ``check_every`` frames the gain is re-measured and the
    registration re-qualified.
    """

    difference = True
    default_threshold = "otsu"

    def __init__(self, params: SpatialParams | None = None, rig: RigCalibration | None = None) -> None:
        self.params = params or SpatialParams()
        if rig is None and self.params.rig:
            rig = load_rig(self.params.rig)
        self.rig = rig
        self.reset()

    def reset(self) -> None:
        self._h: np.ndarray | None = None if self.rig is None else self.rig.homography
        self._valid: np.ndarray | None = None  #: first-view pixels the registered second view covers
        self._uncovered: np.ndarray | None = None  #: cv2.integral of the pixels it does not cover
        self._inv: np.ndarray | None = None
        self._inv_rows: list | None = None  #: the homography's inverse as it is, plain floats (the windows' corners)
        self._seg = 0
        self._gain = 1.0 if self.rig is None else self.rig.gain_ratio
        self._quality0: float | None = None
        self._count = 0
        self.estimates = 0  #: times the homography was estimated from the images

    @property
    def homography(self) -> np.ndarray | None:
        return self._h

    def _views(self, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        """The pair's two checked images, the second resized to the first when configured."""
        if frame.second is None:
            raise ImarkerError("spatial mode needs a pair of views: pass SOURCE and SOURCE2 (or a pair: source)")
        first = check_image(frame.image, "first view")
        second = check_image(frame.second, "second view")
        if first.shape[:2] != second.shape[:2] and self.rig is None:
            if not self.params.resize_second:
                raise ImarkerError(
                    f"the two views differ in size ({first.shape[1]}x{first.shape[0]} vs "
                    f"{second.shape[1]}x{second.shape[0]}); pass a rig file (--rig) or set "
                    "reveal.spatial.resize_second: true"
                )
            second = cv2.resize(second, (first.shape[1], first.shape[0]), interpolation=cv2.INTER_AREA)
        if self.rig is not None:
            self.rig.check_sizes(first.shape, second.shape)
        return first, second

    def preprocess(self, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        first, second = self._views(frame)
        return to_gray(first), to_gray(second)

    def preprocess_windowed(self, frame: Frame) -> "ViewPair":
        """:meth:`preprocess` for :meth:`process_windowed`: the views converted to grey only
        where a window asks (two whole-frame conversions, ~1 ms at 1024x768, are most of a
        windowed frame's reveal otherwise)."""
        return ViewPair(*self._views(frame))

    def _set_homography(self, h: np.ndarray, shape: tuple[int, int], second_shape: tuple[int, int]) -> None:
        self._h = h
        hh, ww = shape
        self._valid = cv2.warpPerspective(
            np.full(second_shape[:2], 255, np.uint8), h, (ww, hh), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT
        )
        #: the count of uncovered pixels above and left of each pixel (a window that covers none
        #: is differenced without the mask: two calls per window saved)
        self._uncovered = cv2.integral((self._valid == 0).view(np.uint8))
        #: first-view px -> second-view px, and the segment length of the fused difference
        #: (:func:`imarker.kernels.warp_difference`; 0: the homography is beyond it, OpenCV's warp
        #: serves it)
        inv = np.linalg.inv(h)
        self._inv_rows = inv.tolist()
        self._inv = inv / inv[2, 2]
        self._seg = warp_segment(self._inv, ww, hh)

    def _difference(self, g1: np.ndarray, g2: np.ndarray, gain: float) -> tuple[np.ndarray, np.ndarray, int | None]:
        """(the registered second view scaled by ``gain``, its difference with ``g1``, the
        difference's Otsu level or None): one fused pass (:func:`imarker.kernels.warp_difference`,
        which takes the level's histogram on the way), or :func:`align_second_view`,
        :func:`apply_gain` and :func:`spatial_difference` where the homography is beyond it."""
        if self._seg:
            aligned, diff, hist = warp_difference(g1, g2, self._inv, gain, self._valid, self._seg, g1.shape[1], histogram=True)
            return aligned, diff, otsu_of_histogram(hist)
        aligned = align_second_view(g2, self._h, (g1.shape[1], g1.shape[0]))
        if gain != 1.0:
            aligned = apply_gain(aligned, gain)
        return aligned, spatial_difference(g1, aligned, self._valid), None

    def _applied_gain(self) -> float:
        p = self.params
        return self._gain if p.gain_normalize and abs(self._gain - 1.0) > p.gain_tolerance else 1.0

    def _estimate(self, g1: np.ndarray, g2: np.ndarray, info: dict) -> None:
        est = estimate_homography(g1, g2, self.params.mirrored, self.params.max_features)
        self.estimates += 1
        self._set_homography(est.homography, g1.shape, g2.shape)
        self._quality0 = est.quality
        info["estimated"] = {"mirrored": est.mirrored, "inliers": est.inliers, "quality": round(est.quality, 4)}

    def process(self, prepared: tuple[np.ndarray, np.ndarray]) -> RevealOutput:
        g1, g2 = prepared
        p = self.params
        info: dict = {}
        if self._h is None:
            self._estimate(g1, g2, info)
        elif self._valid is None or self._valid.shape[:2] != g1.shape:
            self._set_homography(self._h, g1.shape, g2.shape)
        assert self._h is not None and self._valid is not None
        self._count += 1
        gain = self._applied_gain()
        if self._count == 1 or self._count % p.check_every == 0:
            # the gain and the registration are judged on the registered view as it is
            aligned, diff, level = self._difference(g1, g2, 1.0)
            if self._check(g1, g2, aligned, info):
                aligned, diff, level = self._difference(g1, g2, self._applied_gain())
            elif self._applied_gain() != 1.0:  # (the fused pass's arithmetic, on its output)
                aligned = apply_gain(aligned, self._applied_gain())
                diff, level = spatial_difference(g1, aligned, self._valid), None
        else:
            aligned, diff, level = self._difference(g1, g2, gain)
        # (the views: where the outline the difference cancels is seen)
        return RevealOutput(diff, info=info, level=level, views=(g1, aligned))

    def process_windowed(
        self, prepared: "tuple[np.ndarray, np.ndarray] | ViewPair", motion: tuple[float, float] | None = None
    ) -> RevealOutput:
        """:meth:`process` without the whole difference image: the output's ``crop(x0, y0, x1,
        y1)`` warps the second view into that region only (the registration's homography moved
        to the region's pixel grid) and subtracts it there, equal to the same region of
        :meth:`process`'s image. The gain and the registration are re-qualified on whole frames
        only (:meth:`process`). For streams searched in windows; ``motion`` is not used (the two
        views are taken at once). ``prepared`` is :meth:`preprocess`'s pair of grey views or
        :meth:`preprocess_windowed`'s :class:`ViewPair` (grey only where a window reads)."""
        views = prepared if isinstance(prepared, ViewPair) else ViewPair(*prepared)
        if self._h is None or self._valid is None or self._valid.shape[:2] != views.shape:
            return self.process(views.grey())  # registration first: a whole frame
        h, valid, uncovered = self._h, self._valid, self._uncovered
        hl = h.tolist()
        inv = self._inv_rows
        inv_m, seg, applied = self._inv, self._seg, self._applied_gain()
        hh, ww = views.shape
        small_second = None  # the whole second view reduced per factor (a strip at another than a whole factor)

        def source(x0: int, y0: int, x1: int, y1: int, step: int = 1) -> tuple[np.ndarray, tuple[int, int]] | None:
            # the second view's grey where the window's pixels come from: its corners mapped back
            # (plain floats: four points), 2 px more for the interpolation; with ``step``, the region's
            # start on multiples of it and its size too (where the frame allows)
            xs, ys = [], []
            for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1)):
                w = inv[2][0] * x + inv[2][1] * y + inv[2][2]
                if abs(w) < 1e-12:
                    return views.second_grey(0, 0, ww, hh), (0, 0)
                xs.append((inv[0][0] * x + inv[0][1] * y + inv[0][2]) / w)
                ys.append((inv[1][0] * x + inv[1][1] * y + inv[1][2]) / w)
            rx0, ry0 = max(0, math.floor(min(xs)) - 2), max(0, math.floor(min(ys)) - 2)
            rx1, ry1 = min(ww, math.ceil(max(xs)) + 3), min(hh, math.ceil(max(ys)) + 3)
            if step > 1:
                rx0, ry0 = rx0 - rx0 % step, ry0 - ry0 % step
                rx1, ry1 = min(ww, rx1 + (-(rx1 - rx0)) % step), min(hh, ry1 + (-(ry1 - ry0)) % step)
            if rx1 <= rx0 or ry1 <= ry0:
                return None
            return views.second_grey(rx0, ry0, rx1, ry1), (rx0, ry0)

        def crop(x0: int, y0: int, x1: int, y1: int, size: tuple[int, int] | None = None) -> np.ndarray:
            nonlocal small_second
            inside = valid[y0:y1, x0:x1]
            if size is None:
                first = views.first_grey(x0, y0, x1, y1)
                got = source(x0, y0, x1, y1)
                if got is not None and seg:  # the fused pass on the window: the whole frame's values there
                    return warp_difference(first, got[0], inv_m, applied, inside, seg, ww, (x0, y0), got[1], (ww, hh))[1]
                covered = int(uncovered[y1, x1]) - int(uncovered[y0, x1]) - int(uncovered[y1, x0]) + int(uncovered[y0, x0]) == 0
                inside = None if covered else np.ascontiguousarray(inside)
                if got is None:  # the window sees nothing of the second view
                    aligned = np.zeros(first.shape, np.uint8)
                else:
                    src, (rx0, ry0) = got
                    # region px -> window px: the translation to the region, h, the translation to the
                    # window (plain floats, three rows of three)
                    c = [r[0] * rx0 + r[1] * ry0 + r[2] for r in hl]
                    m = np.array([[hl[0][0] - x0 * hl[2][0], hl[0][1] - x0 * hl[2][1], c[0] - x0 * c[2]],
                                  [hl[1][0] - y0 * hl[2][0], hl[1][1] - y0 * hl[2][1], c[1] - y0 * c[2]],
                                  [hl[2][0], hl[2][1], c[2]]])
                    aligned = cv2.warpPerspective(src, m, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR)
            else:
                # reduced first, then warped and differenced (the border search's scale), each view
                # converted and reduced in the strip's region only (a side strip is an eighth of the
                # frame: two whole conversions were most of a strip frame's reveal); at a whole
                # reduction factor (the tracker's strips: powers of two) the second view's region
                # starts on its multiples, so its reduced pixels are the whole view's reduced ones
                fx, fy = size[0] / (x1 - x0), size[1] / (y1 - y0)
                k = round(1.0 / fx)
                step = k if k > 1 and abs(k * fx - 1.0) < 1e-9 and abs(k * fy - 1.0) < 1e-9 else 1
                first = cv2.resize(views.first_grey(x0, y0, x1, y1), size, interpolation=cv2.INTER_AREA)
                # (other factors: the second view reduced whole, as a region's reduction samples its
                # texture at another phase)
                got = source(x0, y0, x1, y1, step) if step > 1 else (views.grey()[1], (0, 0))
                if got is None:
                    aligned = np.zeros(first.shape, np.uint8)
                else:
                    src, (rx0, ry0) = got
                    if step > 1:
                        small = cv2.resize(src, (max(1, round(src.shape[1] * fx)), max(1, round(src.shape[0] * fy))),
                                           interpolation=cv2.INTER_AREA)
                    else:  # (reduced once per factor for every strip of the frame)
                        if small_second is None:
                            small_second = reducer(src)
                        small = small_second(fx, fy)
                    at = np.array([[1.0, 0.0, rx0], [0.0, 1.0, ry0], [0.0, 0.0, 1.0]])
                    m = reduced_map(h @ at, src.shape, small.shape[1::-1], (x0, y0, x1, y1), size)
                    aligned = cv2.warpPerspective(small, m, size, flags=cv2.INTER_LINEAR)
                inside = cv2.resize(inside, size, interpolation=cv2.INTER_NEAREST)
            if applied != 1.0:  # (the gain beyond its tolerance, as the whole frame's)
                aligned = apply_gain(aligned, applied)
            return spatial_difference(first, aligned, inside)

        return RevealOutput(None, crop=_memo(crop))

    def _check(self, g1: np.ndarray, g2: np.ndarray, aligned: np.ndarray, info: dict) -> bool:
        """Re-measure the gain and the registration quality; True when re-estimated."""
        p = self.params
        if p.gain_normalize:
            try:
                self._gain = estimate_gain_ratio(g1, aligned, self._valid)
            except ImarkerError as exc:
                info["gain_ratio"] = f"kept {self._gain:.4f}: {exc}"
            else:
                info["gain_ratio"] = round(self._gain, 4)
        q = registration_quality(g1, aligned, np.eye(3))  # NCC: the same with or without the gain
        info["registration_quality"] = round(q, 4)
        if self._quality0 is None:
            self._quality0 = q
            return False
        if q < self._quality0 - p.requalify_drop * abs(self._quality0):  # a fall, whatever the sign
            try:
                self._estimate(g1, g2, info)
            except ImarkerError as exc:
                info["reestimate_failed"] = str(exc)
                # the registration kept is judged against today's quality from now on: a scene
                # that cannot be registered (too little texture) is not re-estimated (~2 s) at
                # every check
                self._quality0 = q
                return False
            info["reestimated"] = True
            return True
        return False
