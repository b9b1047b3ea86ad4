"""Static single-vision, visible range: HSV colour masking (the paper's Algorithm 3).

Through the blocking polarizer the CSR cells lose their colour (they go dark), so they fall out of
the target colour range; the mask marks every pixel *outside* the range white (255).

A fixed lower V bound depends on exposure: a camera metering through the polarizer puts the board
at V ~100 and the blocked cells at V ~52, both inside a fixed "V >= 40" green range. The cells
are consistently about 0.55x the board's value (simulator and the authors' real capture alike),
so the effective lower V bound is raised to ``value_ratio`` times the median V of the
target-coloured pixels, measured on every 4th pixel of every 4th row of the frame.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..config import MaskingParams
from ..kernels import hsv_outside, hsv_outside_tiled, hsv_value
from ..types import Frame, ImarkerError
from .base import RevealOutput, Revealer, check_image

__all__ = ["hsv_in_range", "outside_range", "outside_range_tiled", "relative_lower_bound", "reveal_color", "ColorRevealer"]

_REMEASURE = 8  # frames between measurements of the board's value


def _check_bound(name: str, b) -> tuple[int, int, int]:
    if len(b) != 3:
        raise ImarkerError(f"{name} must be three values H,S,V, got {b!r}")
    h, s, v = (int(x) for x in b)
    if not 0 <= h <= 179:
        raise ImarkerError(f"{name} hue must be in 0-179 (OpenCV scale: degrees / 2), got {h}")
    if not (0 <= s <= 255 and 0 <= v <= 255):
        raise ImarkerError(f"{name} saturation/value must be in 0-255, got S={s}, V={v}")
    return h, s, v


def hsv_in_range(hsv: np.ndarray, lower, upper) -> np.ndarray:
    """Mask (255) of pixels of an HSV image inside ``[lower, upper]``.

    Parameters
    ----------
    hsv : (H, W, 3) uint8
        OpenCV HSV (H 0-179).
    lower, upper : (h, s, v)
        Inclusive bounds. ``lower[0] > upper[0]`` selects hues that wrap around 0 (red):
        ``h >= lower[0] or h <= upper[0]``.

    Returns
    -------
    (H, W) uint8, 0 or 255.
    """
    lo, hi = _bounds(lower, upper)
    if lo[0] <= hi[0]:
        return cv2.inRange(hsv, lo, hi)
    a = cv2.inRange(hsv, lo, (179, hi[1], hi[2]))
    b = cv2.inRange(hsv, (0, lo[1], lo[2]), hi)
    return cv2.bitwise_or(a, b)


def relative_lower_bound(hsv: np.ndarray, lower, upper, value_ratio: float) -> tuple[int, int, int]:
    """``lower`` with V raised to ``value_ratio`` x the median V of the in-range pixels.

    The median is taken on a 1/16 subsample; with no in-range pixel ``lower`` is returned.
    """
    lo = _check_ratio(lower, value_ratio)
    if value_ratio == 0:
        return lo
    sub = np.ascontiguousarray(hsv[::4, ::4])
    return _raised(lo, np.ascontiguousarray(sub[:, :, 2]), hsv_in_range(sub, lo, upper), value_ratio)


def _check_ratio(lower, value_ratio: float) -> tuple[int, int, int]:
    lo = _check_bound("lower", lower)
    if not 0 <= value_ratio < 1:
        raise ImarkerError(f"value_ratio must be in [0, 1), got {value_ratio}")
    return lo


def _raised(lo: tuple[int, int, int], value: np.ndarray, inside: np.ndarray, value_ratio: float) -> tuple[int, int, int]:
    """``lo`` with V raised to ``value_ratio`` x the median of ``value`` where ``inside`` (255)."""
    hist = cv2.calcHist([value], [0], inside, [256], [0, 256]).ravel()
    n = hist.sum()
    if n < 16:
        return lo
    median_v = int(np.searchsorted(np.cumsum(hist), 0.5 * n))
    return lo[0], lo[1], max(lo[2], min(255, int(round(value_ratio * median_v))))


def _bounds(lower, upper) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
    lo = _check_bound("lower", lower)
    hi = _check_bound("upper", upper)
    if lo[1] > hi[1] or lo[2] > hi[2]:
        raise ImarkerError(f"lower S,V must not exceed upper S,V, got {lo} and {hi}")
    return lo, hi


def outside_range(image: np.ndarray, lower, upper) -> tuple[np.ndarray, np.ndarray]:
    """(mask, value) of a BGR frame, both (H, W) uint8: 255 where its HSV colour is outside
    ``[lower, upper]``, bit for bit the mask of ``cv2.bitwise_not(hsv_in_range(cv2.cvtColor(image,
    cv2.COLOR_BGR2HSV), lower, upper))``, and V = max(B, G, R). One compiled pass without the HSV
    image (:func:`imarker.kernels.hsv_outside`, compiled on first use; measurements in docs/performance.md).

    >>> img = np.zeros((8, 8, 3), np.uint8); img[:] = (40, 160, 40)   # green
    >>> mask, value = outside_range(img, (35, 50, 40), (95, 255, 255))
    >>> int(mask.max()), int(value[0, 0])
    (0, 160)
    """
    image = np.ascontiguousarray(check_image(image, "image", color=True))
    lo, hi = _bounds(lower, upper)
    return hsv_outside(image, lo, hi)


def outside_range_tiled(image: np.ndarray, lower, upper, tile: int = 32) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`outside_range` tested in full only where it matters: every third row (and the last)
    first, then the other rows of each ``tile`` px tile (a positive multiple of 4) where those rows
    within 4 px of it hold both sides of the range; the other tiles take the side their rows hold.
    Returns (mask, value, state): V is every pixel's, ``state`` (tiles down, across) each tile's
    verdict (0 / 1: filled with 0 / 255, 2: tested in full).

    Every sampled row and every tested tile equals :func:`outside_range`. Any 3 x 3 block lies on a
    sampled row, so a filled tile holds no 3 x 3 block of the other side: it misses features at
    most two rows high. After the 3 x 3 opening of ``postprocess.despeckle`` a tile filled with 0
    (inside the range: the board) equals the full test's, and one filled with 255 lacks only such
    thin inside-range features (docs/performance.md).

    >>> img = np.zeros((64, 64, 3), np.uint8); img[:] = (40, 160, 40); img[20:30, 20:30] = 0
    >>> mask, value, state = outside_range_tiled(img, (35, 50, 40), (95, 255, 255), 16)
    >>> int(mask[25, 25]), int(mask[0, 0]), state.tolist()[1]   # tiles of rows 16-31
    (255, 0, [0, 2, 2, 0])
    """
    image = np.ascontiguousarray(check_image(image, "image", color=True))
    lo, hi = _bounds(lower, upper)
    if isinstance(tile, bool) or not isinstance(tile, (int, np.integer)) or tile <= 0 or tile % 4:
        raise ImarkerError(f"tile must be a positive multiple of 4 px, got {tile!r}")
    return hsv_outside_tiled(image, lo, hi, int(tile))


def _board_lower_bound(image: np.ndarray, lower, upper, value_ratio: float) -> tuple[int, int, int]:
    """:func:`relative_lower_bound` of a BGR frame (the same subsample, the same bound)."""
    lo = _check_ratio(lower, value_ratio)
    if value_ratio == 0:
        return lo
    out, value = hsv_outside(np.ascontiguousarray(image[::4, ::4]), lo, _check_bound("upper", upper))
    return _raised(lo, value, cv2.bitwise_not(out), value_ratio)


def reveal_color(image: np.ndarray, lower, upper, value_ratio: float = 0.0) -> np.ndarray:
    """Reveal mask of a BGR frame: 255 where the colour is outside the target HSV range.

    >>> img = np.zeros((8, 8, 3), np.uint8); img[:] = (40, 160, 40)   # green
    >>> int(reveal_color(img, (35, 50, 40), (95, 255, 255)).max())
    0
    """
    image = check_image(image, "image", color=True)
    lower = _board_lower_bound(image, lower, upper, value_ratio)
    return outside_range(image, lower, upper)[0]


class ColorRevealer(Revealer):
    """Masking revealer holding validated :class:`MaskingParams` (its only state: the board-value
    measurement behind the relative V bound, refreshed every few frames)."""

    #: crops are revealed with the last whole frame's bound (:meth:`process_crop`)
    stateless = True

    def __init__(self, params: MaskingParams | None = None) -> None:
        self.params = params or MaskingParams()
        lower, upper = self.params.bounds
        self._lower = _check_bound("hsv_lower", lower)
        self._upper = _check_bound("hsv_upper", upper)
        self.reset()

    def describe(self) -> str:
        m = self.params
        return f"HSV {m.hsv_lower}-{m.hsv_upper}" if m.hsv_lower else f"colour {m.color} (value ratio {m.value_ratio})"

    def preprocess(self, frame: Frame) -> np.ndarray:
        return np.ascontiguousarray(check_image(frame.image, "frame", color=True))

    def process(self, image: np.ndarray) -> RevealOutput:
        # The board's brightness follows exposure, which changes slowly: re-measure every
        # _REMEASURE frames (and whenever the frame size changes).
        if self._count % _REMEASURE == 0 or self._bound_shape != image.shape:
            self._lower_eff = _board_lower_bound(image, self._lower, self._upper, self.params.value_ratio)
            self._bound_shape = image.shape
        self._count += 1
        return self._reveal(image, self._lower_eff)

    def process_crop(self, image: np.ndarray) -> RevealOutput:
        """:meth:`process` of a crop (or a mosaic of crops) of the frame: the board-value bound
        measured on the last whole frame is used and kept (a crop around the markers holds
        another mix of board and cells than the frame)."""
        if self._bound_shape is None:
            return self.process(image)
        return self._reveal(image, self._lower_eff)

    def _reveal(self, image: np.ndarray, lower: tuple[int, int, int]) -> RevealOutput:
        # The blocked CSR cells differ from the board mostly in value: refine corners there
        # (V, from the same pass as the mask). With masking.coarse_tile, the full test runs only
        # in the tiles a pass over every third row finds both sides in.
        tile = self.params.coarse_tile
        if tile:
            mask, value, _ = outside_range_tiled(image, lower, self._upper, tile)
        else:
            mask, value = outside_range(image, lower, self._upper)
        return RevealOutput(mask, binary=True, refine=value)

    def refine_view(self, image: np.ndarray) -> np.ndarray:
        """The grey image corners are refined on (the V channel :meth:`process` returns as
        ``refine``) of a BGR frame or crop, without the rest of the reveal: V = max(B, G, R), the
        same values as OpenCV's HSV conversion, in one compiled pass (:func:`imarker.kernels.hsv_value`:
        9 us against 65 us for ``cv2.split`` and two ``cv2.max`` on an 824x144 mosaic). For streams,
        where tracked markers are re-identified on it."""
        return hsv_value(np.ascontiguousarray(check_image(image, "image", color=True)))

    def reset(self) -> None:
        self._count = 0
        self._lower_eff = self._lower
        self._bound_shape: tuple[int, ...] | None = None
