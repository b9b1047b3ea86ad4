"""The eyedropper: an HSV colour range (OpenCV scale) from the pixels under a click or a box."""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

from ..types import ImarkerError, check_image

__all__ = ["hsv_range_from_pixels", "pixel_box", "marker_cells_hint", "image_for_seq"]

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


def _half_width(values: np.ndarray, center: float, spread: float, floor: float) -> float:
    sigma = 1.4826 * float(np.median(np.abs(values - center)))  # MAD: robust to stray pixels
    return max(spread * sigma, floor)


def hsv_range_from_pixels(
    image: np.ndarray,
    region: Sequence[float],
    radius: int = 2,
    spread: float = 3.5,
    hue_margin: float = 5.0,
    sat_margin: float = 25.0,
    val_fraction: float = 0.2,
    min_saturation: int = 25,
) -> tuple[HSV, HSV]:
    """Lower and upper HSV bounds (H 0-179, S and V 0-255) covering the colour in ``region``.

    Each channel's range is its median +- ``spread`` robust standard deviations (from the median
    absolute deviation, so a few pixels of another colour at the box's edge do not widen it), and
    at least +- ``hue_margin`` (hue), ``sat_margin`` (saturation) and ``val_fraction`` x the median
    value (brightness varies multiplicatively with the light). Hue is circular: the range is
    centred on the pixels' circular mean, so a red patch (hues near 0 and 179) gives a wrapping
    range with ``lower[0] > upper[0]``, the convention of
    :func:`imarker.reveal.masking.hsv_in_range`. An achromatic patch (median saturation below
    ``min_saturation``) has no meaningful hue and gets the full hue range.

    Parameters
    ----------
    image : (H, W, 3) uint8, BGR
    region : (x, y) or (x0, y0, x1, y1)
        A click (with ``radius`` pixels around it) or a dragged box, image pixels.

    Raises
    ------
    ImarkerError
        If ``image`` is not a BGR uint8 image, ``region`` is invalid (see :func:`pixel_box`) or a
        width parameter is negative.

    Example
    -------
    >>> img = np.zeros((10, 10, 3), np.uint8); img[:] = (40, 160, 40)   # BGR green
    >>> hsv_range_from_pixels(img, (5, 5))
    ((55, 166, 128), (65, 216, 192))
    """
    image = check_image(image, "image", color=True, why=" for the eyedropper; colour ranges do not apply to grey frames")
    if min(spread, hue_margin, sat_margin, val_fraction) < 0:
        raise ImarkerError("spread, hue_margin, sat_margin and val_fraction must be >= 0")
    x0, y0, x1, y1 = pixel_box(image.shape, region, radius)
    hsv = cv2.cvtColor(np.ascontiguousarray(image[y0:y1, x0:x1]), cv2.COLOR_BGR2HSV).reshape(-1, 3).astype(np.float64)
    h, s, v = hsv[:, 0], hsv[:, 1], hsv[:, 2]
    s_mid, v_mid = float(np.median(s)), float(np.median(v))
    s_half = _half_width(s, s_mid, spread, sat_margin)
    v_half = _half_width(v, v_mid, spread, val_fraction * v_mid)
    lower_sv = (int(max(0, np.floor(s_mid - s_half))), int(max(0, np.floor(v_mid - v_half))))
    upper_sv = (int(min(255, np.ceil(s_mid + s_half))), int(min(255, np.ceil(v_mid + v_half))))
    if s_mid < min_saturation:
        return (0, *lower_sv), (179, *upper_sv)
    angle = h * (np.pi / 90.0)
    mean = (np.degrees(np.arctan2(np.sin(angle).mean(), np.cos(angle).mean())) / 2.0) % 180.0
    shifted = (h - mean + 90.0) % 180.0  # the mean hue sits at 90: no wrap inside the patch
    h_mid = float(np.median(shifted))
    h_half = _half_width(shifted, h_mid, spread, hue_margin)
    if 2 * h_half >= 179:
        return (0, *lower_sv), (179, *upper_sv)
    lo = int(np.floor(h_mid - h_half + mean - 90.0)) % 180
    hi = int(np.ceil(h_mid + h_half + mean - 90.0)) % 180
    return (lo, *lower_sv), (hi, *upper_sv)


def marker_cells_hint(shape: tuple[int, ...], region: Sequence[float], markers: dict[int, np.ndarray], radius: int = 2) -> str:
    """A hint when the eyedropper's ``region`` lies on a detected marker rather than the board.

    In masking mode the polarizer-blocked CSR cells fall *out* of the target range, so the range
    must come from the board or background around the marker. ``markers`` maps ids to ``(4, 2)``
    corners (px) of the markers found in the sampled frame; the hint names the marker that holds
    at least half of the sampled pixels, and is ``""`` when none does.
    """
    x0, y0, x1, y1 = pixel_box(shape, region, radius)
    for marker_id, corners in markers.items():
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        pts = np.round(np.asarray(corners, np.float64) - (x0, y0)).astype(np.int32).reshape(-1, 1, 2)
        cv2.fillPoly(mask, [pts], 1)
        if mask.mean() >= 0.5:
            return (
                f"the sampled region lies on marker {marker_id}'s cells; in masking mode sample the board or "
                "background colour around the marker (the CSR cells fall out of the range)"
            )
    return ""


def image_for_seq(images, seq: int | None) -> np.ndarray:
    """The raw image of published frame ``seq`` from ``images`` (``(seq, image)`` pairs, oldest
    first); the latest when ``seq`` is None or forgotten. Raises ImarkerError when there is none."""
    for s, img in reversed(images):
        if seq is None or s == seq:
            return img
    if not images:
        raise ImarkerError("no frame yet: wait for the first frame before using the eyedropper")
    return images[-1][1]
