"""Dynamic single-vision: temporal subtraction of alternately polarized frames (Algorithm 2).

Differences from the reference implementation, each deliberate:

- The difference is absolute (``cv2.absdiff``), so OFF->ON and ON->OFF pairs both carry signal;
  a saturating ``f_t - f_{t-1}`` clips every other pair to black.
- Frames whose polarization is undefined (liquid crystal still relaxing) are skipped: a frame is
  undefined when its difference to the reference is weak relative to the typical signal of
  recent good pairs, or when the source flags it. A skipped frame does not become the reference,
  so the next frame is paired with the last well-defined one.
- Small camera motion between the two frames is compensated by a global translation from ECC
  (enhanced correlation coefficient) on a 4x downsampled image, applied only when it lowers the
  background residual (motion of at least 0.3 px on a textured scene). Measured on textured
  scenes with sigma-2 noise: ECC recovers the shift to
  0.05 px (median), where phase correlation was off by 1.5-4 px (it whitens the spectrum, so the
  sensor noise and the changing CSR pattern weigh as much as the scene), so it is not offered.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..config import TemporalParams
from ..kernels import SUBSAMPLE_FROM_PX
from ..postprocess import otsu_of_histogram, sample_histogram
from ..types import Frame, ImarkerError, Polarization
from .base import RevealOutput, Revealer, _memo, check_image, ecc_first_step, ecc_warp, reduced_map, reducer, to_gray

__all__ = ["temporal_difference", "difference_signal", "estimate_shift", "alignment_image", "TemporalRevealer"]

_DOWN = 4  # downsampling factor for motion estimation


def temporal_difference(previous: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Absolute difference of two grey frames, ``(H, W) uint8``.

    Both polarizer transitions give the same positive signal (no saturation to zero).
    """
    previous = check_image(previous, "previous", color=False)
    current = check_image(current, "current", color=False)
    if previous.shape != current.shape:
        raise ImarkerError(f"frames differ in size: {previous.shape} vs {current.shape}; temporal mode needs one camera")
    return cv2.absdiff(previous, current)


def difference_signal(diff: np.ndarray) -> float:
    """Strength of a difference image: the 99.9th percentile minus the median, grey levels.

    Computed on every second pixel of every second row; a polarization flip makes the CSR
    pattern stand out (large value), an undefined frame or a repeat of the same state does not.
    """
    sub = np.ascontiguousarray(diff[::2, ::2])
    return _signal_of(cv2.calcHist([sub], [0], None, [256], [0, 256]).ravel())


def _signal_of(hist: np.ndarray) -> float:
    """:func:`difference_signal` of the histogram of the subsample."""
    cdf = np.cumsum(hist)
    n = cdf[-1]
    if n == 0:
        return 0.0
    p50 = int(np.searchsorted(cdf, 0.5 * n))
    p999 = int(np.searchsorted(cdf, 0.999 * n))
    return float(p999 - p50)


def alignment_image(gray: np.ndarray) -> np.ndarray:
    """The (H/4, W/4) float32 image the frames' shift is measured on (``estimate_shift``, ECC)."""
    # two Gaussian pyramid levels: a proper low-pass, and cheaper than INTER_AREA resizing
    return cv2.pyrDown(cv2.pyrDown(gray)).astype(np.float32)


@dataclass(frozen=True)
class Shift:
    dx: float  #: px, full resolution; current ~ previous shifted by (dx, dy)
    dy: float
    response: float  #: ECC correlation coefficient, 0-1 (0: ECC did not converge)
    #: (2, 3) full-resolution warp taking ``previous`` coordinates to ``current`` ones; None when
    #: ECC did not converge
    warp: np.ndarray | None = field(default=None, compare=False, repr=False)

    @property
    def converged(self) -> bool:
        return self.warp is not None


def estimate_shift(previous: np.ndarray, current: np.ndarray, motion: str = "translation") -> Shift:
    """Global motion from ``previous`` to ``current`` (full-resolution px) by ECC on 1/4-size images.

    ``motion`` is ``"translation"`` or ``"euclidean"`` (translation plus a small rotation).
    ``response`` is ECC's final correlation coefficient (0-1); 0 when ECC did not converge.
    """
    previous = check_image(previous, "previous", color=False)
    current = check_image(current, "current", color=False)
    if previous.shape != current.shape:
        raise ImarkerError(f"frames differ in size: {previous.shape} vs {current.shape}")
    if motion not in ("translation", "euclidean"):
        raise ImarkerError(f"motion must be 'translation' or 'euclidean', got {motion!r}")
    # 20 iterations to a 1e-3 step: the revealer's settings behind the module docstring's
    # 0.05 px median accuracy on textured 1/4-size frames
    return _shift_of_small(alignment_image(previous), alignment_image(current), motion)


def _shift_of_small(previous: np.ndarray, current: np.ndarray, motion: str, still_px: float = 0.0) -> Shift:
    """:func:`estimate_shift` of two frames already reduced by :func:`alignment_image`. With ``still_px``
    > 0, ECC's first iteration is taken alone when its step moves less than ``still_px``
    (full-resolution px; no rotation above 1e-3 rad): a camera that did not move costs one
    iteration (OpenCV's ECC stops on the change of its correlation, so it needs two or more)."""
    warp, rho, start = None, 0.0, None
    if still_px > 0:
        if motion == "translation":
            # the first iteration without OpenCV's per-iteration warps (the same step, 0.3 against 0.8 ms)
            step = ecc_first_step(previous, current)
            if step is not None:
                warp, rho = np.array([[1.0, 0.0, step[0]], [0.0, 1.0, step[1]]], np.float32), step[2]
        else:
            warp, rho = ecc_warp(previous, current, motion, iterations=1, eps=1e-3)
            if warp is None:
                return Shift(0.0, 0.0, 0.0)
            start = warp
        if warp is not None and math.hypot(float(warp[0, 2]), float(warp[1, 2])) * _DOWN < still_px \
                and abs(float(warp[0, 1])) < 1e-3:
            return _full_shift(warp, rho)
    # it moved: to convergence (a translation from the identity, a rotation on from its first step)
    warp, rho = ecc_warp(previous, current, motion, start, iterations=20 if start is None else 19, eps=1e-3)
    return _full_shift(warp, rho)


def _full_shift(warp: np.ndarray | None, rho: float) -> Shift:
    """The :class:`Shift` of a warp found on :func:`alignment_image` images (None: ECC did not converge)."""
    if warp is None:
        return Shift(0.0, 0.0, 0.0)
    full = warp.copy()
    full[:, 2] *= _DOWN
    return Shift(float(full[0, 2]), float(full[1, 2]), rho, full)


class TemporalRevealer(Revealer):
    """Stateful temporal subtraction holding validated :class:`TemporalParams`.

    Feed frames in capture order; the first frame (and every skipped frame) yields a
    :class:`RevealOutput` with ``image=None`` and the reason in ``skipped``.
    """

    difference = True
    default_threshold = "otsu"

    def __init__(self, params: TemporalParams | None = None) -> None:
        self.params = params or TemporalParams()
        self.reset()

    def reset(self) -> None:
        self._ref: np.ndarray | None = None
        self._ref_half: np.ndarray | None = None
        #: the reference's motion-estimation image (:func:`alignment_image`), kept from when it was the current
        #: frame: each frame's pyramid is built once, not again as the next frame's reference
        self._ref_small: np.ndarray | None = None
        self._cur_small: tuple[np.ndarray, np.ndarray] | None = None  #: (frame, its alignment_image)
        self._age = 0  #: frames since the reference was taken
        self._ref_state = Polarization.UNKNOWN
        self._signals: deque[float] = deque(maxlen=self.params.history)

    @property
    def typical_signal(self) -> float:
        """Median signal of recent accepted pairs (0 before any)."""
        # (statistics.median: the same value as np.median, 0.6 against 23 us on eight floats)
        return float(statistics.median(self._signals)) if self._signals else 0.0

    def preprocess(self, frame: Frame) -> tuple[np.ndarray, Polarization]:
        gray = to_gray(check_image(frame.image, "frame"))
        state = frame.polarization if self.params.use_polarization_flags else Polarization.UNKNOWN
        return gray, state

    def _accept(self, gray: np.ndarray, state: Polarization, half: np.ndarray | None = None) -> None:
        # ``half``: gray's every second pixel of every second row, when already taken (the
        # windowed judge's sample, kept for the next frame's)
        self._ref, self._ref_state, self._age, self._ref_half = gray, state, 0, half
        cur = self._cur_small
        self._ref_small = cur[1] if cur is not None and cur[0] is gray else None
        self._cur_small = None

    def _warp(self, ref: np.ndarray, gray: np.ndarray, info: dict) -> np.ndarray | None:
        """The (2, 3) warp laying the reference over the current frame, or None (no camera
        motion worth compensating, or none measurable)."""
        p = self.params
        small = alignment_image(gray)
        self._cur_small = (gray, small)
        ref_small = self._ref_small if self._ref_small is not None else alignment_image(ref)
        shift = _shift_of_small(ref_small, small, "euclidean" if p.align == "ecc" else "translation", p.still_px)
        if not shift.converged:
            info["align"] = "ecc failed; frames used unaligned"
            return None
        if shift.response < 0.5:
            info["align"] = "ecc (too little texture to trust) failed; frames used unaligned"
            return None
        dx, dy = shift.dx, shift.dy
        info["shift_px"] = (round(dx, 3), round(dy, 3))
        if np.hypot(dx, dy) < 0.3 and abs(float(shift.warp[0, 1])) < 1e-3:
            # Apply only when it helps: below ECC's measured accuracy (~0.05 px) plus margin, a
            # warp would only blur the reference.
            return None
        if np.hypot(dx, dy) > p.max_shift_px:
            info["align"] = f"motion {np.hypot(dx, dy):.1f} px exceeds max_shift_px; frames used unaligned"
            return None
        # ECC's warp maps reference (template) coordinates to current (input) ones: warping the
        # reference forward with it lays it over the current frame.
        info["aligned"] = True
        return shift.warp

    def _align(self, ref: np.ndarray, gray: np.ndarray, info: dict) -> np.ndarray:
        """The reference laid over the current frame when the camera moved between them."""
        warp = self._warp(ref, gray, info)
        if warp is None:
            return ref
        return cv2.warpAffine(ref, warp, (ref.shape[1], ref.shape[0]), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def _pair(self, gray: np.ndarray, state: Polarization) -> tuple[RevealOutput | None, bool]:
        """The skip output when this frame cannot be paired with the reference (None: it can),
        and whether both polarization states are known."""
        if self._ref is None:
            if state is Polarization.UNDEFINED:
                return RevealOutput(None, skipped="undefined polarization (flagged by the source)"), False
            self._accept(gray, state)
            return RevealOutput(None, skipped="first frame: temporal mode needs a previous frame"), False
        if self._ref.shape != gray.shape:
            raise ImarkerError(
                f"frame size changed from {self._ref.shape} to {gray.shape}; temporal mode needs a fixed camera size"
            )
        if state is Polarization.UNDEFINED:
            return RevealOutput(None, skipped="undefined polarization (flagged by the source)"), False
        known = state is not Polarization.UNKNOWN and self._ref_state is not Polarization.UNKNOWN
        if known and state is self._ref_state:
            self._accept(gray, state)
            return RevealOutput(None, skipped="same polarization as the previous frame"), known
        return None, known

    def _judge(self, signal: float, known: bool, info: dict) -> RevealOutput | None:
        """The skip output when the pair's ``signal`` is too weak (undefined polarization)."""
        info["signal"] = signal
        typical = self.typical_signal
        if not known and len(self._signals) >= 2 and signal < self.params.undefined_ratio * typical:
            info["typical_signal"] = typical
            return RevealOutput(
                None,
                skipped=f"undefined polarization: weak difference ({signal:.0f} vs typical {typical:.0f})",
                info=info,
            )
        self._signals.append(signal)
        return None

    def _begin(self, prepared: tuple[np.ndarray, Polarization]) -> tuple[np.ndarray, Polarization, bool, RevealOutput | None]:
        """One frame in: (grey, state, known, skip), ``skip`` set when the frame pairs with nothing."""
        gray, state = prepared
        self._age += 1
        skip, known = self._pair(gray, state)
        return gray, state, known, skip

    def process(self, prepared: tuple[np.ndarray, Polarization]) -> RevealOutput:
        gray, state, known, skip = self._begin(prepared)
        if skip is not None:
            return skip
        info: dict = {}
        ref = self._ref if self.params.align == "off" else self._align(self._ref, gray, info)
        diff = temporal_difference(ref, gray)
        # the Otsu threshold's sample; the judge reads the same one (every second pixel of every
        # second row) but for a small image, which the threshold reads whole
        hist = sample_histogram(diff)
        signal = _signal_of(hist) if diff.size >= SUBSAMPLE_FROM_PX else difference_signal(diff)
        skip = self._judge(signal, known, info)
        if skip is not None:
            return skip
        self._accept(gray, state)
        return RevealOutput(diff, info=info, level=otsu_of_histogram(hist))

    def process_windowed(self, prepared: tuple[np.ndarray, Polarization], motion: tuple[float, float] | None = None) -> RevealOutput:
        """:meth:`process` without the whole difference image: the output's ``crop(x0, y0, x1, y1)``
        gives the difference of that region (the reference warped into it only), equal to the
        same region of :meth:`process`'s image. The pair is judged (undefined polarization) on
        every second pixel of every second row, as :func:`difference_signal` samples it, and the
        reference advances as in :meth:`process`. For streams searched in windows.

        ``motion`` (px per frame, the tracked markers' mean image motion) replaces the ECC
        estimate (3 ms at 1024x768) with a translation by ``motion`` times the frames since the
        reference, when alignment is on (``align`` not ``off``) and the motion is at least 0.3 px:
        the markers themselves are then laid over their last sighting."""
        gray, state, known, skip = self._begin(prepared)
        if skip is not None:
            return skip
        info: dict = {}
        ref = self._ref
        if self.params.align == "off":
            warp = None
        elif motion is not None:
            d = np.asarray(motion, np.float64).reshape(2) * self._age
            warp = np.array([[1.0, 0.0, d[0]], [0.0, 1.0, d[1]]]) if float(np.hypot(*d)) >= 0.3 else None
            if warp is not None:
                info["shift_px"] = (round(float(d[0]), 3), round(float(d[1]), 3))
                info["aligned"] = "tracks"
        else:
            warp = self._warp(ref, gray, info)
        sub_g = np.ascontiguousarray(gray[::2, ::2])
        # the reference's subsample was taken when it was judged itself (one strided copy per frame)
        ref_half = self._ref_half if self._ref_half is not None else np.ascontiguousarray(ref[::2, ::2])
        if warp is None:
            sub_r = ref_half
        else:
            half = warp.copy()
            half[:, 2] *= 0.5  # the warp in the half-size grid of the subsample
            sub_r = cv2.warpAffine(ref_half, half, (sub_g.shape[1], sub_g.shape[0]), flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_REPLICATE)
        skip = self._judge(difference_signal(cv2.absdiff(sub_r, sub_g)), known, info)
        if skip is not None:
            return skip
        self._accept(gray, state, sub_g)

        small_ref = reducer(ref)

        def crop(x0: int, y0: int, x1: int, y1: int, size: tuple[int, int] | None = None) -> np.ndarray:
            cur = gray[y0:y1, x0:x1]
            if size is not None:  # reduced first, then differenced (the border search's scale)
                cur = cv2.resize(cur, size, interpolation=cv2.INTER_AREA)
                if warp is None:
                    return cv2.absdiff(cv2.resize(ref[y0:y1, x0:x1], size, interpolation=cv2.INTER_AREA), cur)
                src = small_ref(size[0] / (x1 - x0), size[1] / (y1 - y0))
                m = reduced_map(warp, ref.shape, src.shape[1::-1], (x0, y0, x1, y1), size)[:2]
                return cv2.absdiff(cv2.warpAffine(src, m, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE), cur)
            if warp is None:
                return cv2.absdiff(ref[y0:y1, x0:x1], cur)
            m = warp.copy()
            m[:, 2] -= (x0, y0)  # the window's own pixel grid
            r = cv2.warpAffine(ref, m, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            return cv2.absdiff(r, cur)

        return RevealOutput(None, info=info, crop=_memo(crop))
