"""The eyedropper: an HSV colour range (OpenCV scale) from the pixels under a click or a box."""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

from ..types import ImarkerError

__all__ = ["hsv_range_from_pixels", "pixel_box"]

HSV = tuple[int, int, int]


def pixel_box(shape: tuple[int, ...], region: Sequence[float], radius: int = 2) -> tuple[int, int, int, int]:
    """The clipped pixel box ``(x0, y0, x1, y1)`` (x1, y1 exclusive) of a point or a box.

    ``region`` is ``(x, y)`` (a click: the ``(2 radius + 1)``-pixel square around it) or
    ``(x0, y0, x1, y1)`` (a drag, corners in any order, inclusive), in image pixels.

    Raises
    ------
    ImarkerError
        If ``region`` does not have 2 or 4 finite numbers or falls outside the image.
    """
    vals = [float(v) for v in region]
    if len(vals) not in (2, 4) or not all(np.isfinite(vals)):
        raise ImarkerError(f"region must be a point (x, y) or a box (x0, y0, x1, y1) in pixels, got {list(region)!r}")
    if radius < 0:
        raise ImarkerError(f"radius must be >= 0 pixels, got {radius}")
    h, w = shape[:2]
    if len(vals) == 2:
        x, y = round(vals[0]), round(vals[1])
        x0, y0, x1, y1 = x - radius, y - radius, x + radius + 1, y + radius + 1
    else:
        xa, ya, xb, yb = vals
        x0, x1 = round(min(xa, xb)), round(max(xa, xb)) + 1
        y0, y1 = round(min(ya, yb)), round(max(ya, yb)) + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if x0 >= x1 or y0 >= y1:
        raise ImarkerError(f"region {list(region)!r} lies outside the {w}x{h} image")
    return x0, y0, x1, y1


def hsv_range_from_pixels(
    image: np.ndarray,
    region: Sequence[float],
    radius: int = 2,
    percentile: float = 2.0,
    hue_margin: int = 8,
    sat_margin: int = 40,
    val_margin: int = 50,
    min_saturation: int = 25,
) -> tuple[HSV, HSV]:
    """Lower and upper HSV bounds (H 0-179, S and V 0-255) covering the colour in ``region``.

    Hue is circular: the range is centred on the pixels' circular mean hue, so a red patch
    (hues near 0 and 179) gives a wrapping range with ``lower[0] > upper[0]``, the convention of
    :func:`imarker.reveal.masking.hsv_in_range`. Bounds are the ``percentile`` and
    ``100 - percentile`` percentiles (robust to a few stray pixels) widened by the margins.
    An achromatic patch (median saturation below ``min_saturation``) has no meaningful hue and
    gets the full hue range.

    Parameters
    ----------
    image : (H, W, 3) uint8, BGR
    region : (x, y) or (x0, y0, x1, y1)
        A click (with ``radius`` pixels around it) or a dragged box, image pixels.

    Raises
    ------
    ImarkerError
        If ``image`` is not a BGR uint8 image or ``region`` is invalid (see :func:`pixel_box`).

    Example
    -------
    >>> img = np.zeros((10, 10, 3), np.uint8); img[:] = (40, 160, 40)   # BGR green
    >>> hsv_range_from_pixels(img, (5, 5))
    ((52, 151, 110), (68, 231, 210))
    """
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ImarkerError("the eyedropper needs a BGR uint8 (H, W, 3) image; colour ranges do not apply to grey frames")
    if not 0 <= percentile < 50:
        raise ImarkerError(f"percentile must be in [0, 50), got {percentile}")
    x0, y0, x1, y1 = pixel_box(image.shape, region, radius)
    hsv = cv2.cvtColor(np.ascontiguousarray(image[y0:y1, x0:x1]), cv2.COLOR_BGR2HSV).reshape(-1, 3).astype(np.float64)
    h, s, v = hsv[:, 0], hsv[:, 1], hsv[:, 2]
    s_lo, s_hi = np.percentile(s, [percentile, 100 - percentile])
    v_lo, v_hi = np.percentile(v, [percentile, 100 - percentile])
    lower_sv = (int(max(0, np.floor(s_lo - sat_margin))), int(max(0, np.floor(v_lo - val_margin))))
    upper_sv = (int(min(255, np.ceil(s_hi + sat_margin))), int(min(255, np.ceil(v_hi + val_margin))))
    if np.median(s) < min_saturation:
        return (0, *lower_sv), (179, *upper_sv)
    angle = h * (np.pi / 90.0)
    mean = (np.degrees(np.arctan2(np.sin(angle).mean(), np.cos(angle).mean())) / 2.0) % 180.0
    shifted = (h - mean + 90.0) % 180.0  # the mean hue sits at 90: no wrap inside the patch
    h_lo, h_hi = np.percentile(shifted, [percentile, 100 - percentile])
    h_lo, h_hi = np.floor(h_lo - hue_margin), np.ceil(h_hi + hue_margin)
    if h_hi - h_lo >= 179:
        return (0, *lower_sv), (179, *upper_sv)
    lo = int(round(h_lo + mean - 90.0)) % 180
    hi = int(round(h_hi + mean - 90.0)) % 180
    return (lo, *lower_sv), (hi, *upper_sv)
