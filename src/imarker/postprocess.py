"""Post-processing: from the reveal output to the clean binary image the detector reads.

Each step is a pure function with validated parameters; :func:`postprocess` chains them in the
order threshold -> invert -> despeckle -> median -> open -> close -> erode -> blur -> ROI.

``despeckle`` (on by default) opens binary masks with a 3x3 kernel. Measured on simulated
scenes at 1024x768: masking at 20 lux decoded 6/8 markers with it and 0/8 without; temporal at
20 lux 11/18 against 0/18; at 300 lux both decode everything. Sensor noise leaves isolated
pixels outside the colour range (or above the difference threshold) that break the marker's
contours; a 3x3 opening removes them and keeps every cell of 3 px or more.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from .config import MAX_KERNEL, PostprocessParams, RoiParams
from .kernels import SUBSAMPLE_FROM_PX
from .types import ImarkerError, check_image

__all__ = [
    "otsu_level",
    "otsu_of_histogram",
    "sample_histogram",
    "threshold_image",
    "median_filter",
    "morphology",
    "erode",
    "gaussian_blur",
    "apply_roi",
    "postprocess",
]


def _check_kernel(name: str, k: int) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1 or k % 2 == 0:
        raise ImarkerError(f"{name} must be an odd integer >= 1, got {k!r}")
    if k > MAX_KERNEL:
        raise ImarkerError(f"{name} must be at most {MAX_KERNEL} px, got {k!r}")
    return int(k)


def _check_gray(image: np.ndarray) -> np.ndarray:
    return check_image(image, "image", color=False)


@lru_cache(maxsize=64)
def _kernel(k: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))


def otsu_level(image: np.ndarray) -> int:
    """Otsu's threshold of a grey image, from the histogram of every second pixel of every second
    row (4x fewer pixels; the level differs from the full-image one by at most a grey level or
    two on natural images, and the threshold is 10x cheaper than OpenCV's THRESH_OTSU)."""
    return otsu_of_histogram(sample_histogram(image))


def sample_histogram(image: np.ndarray) -> np.ndarray:
    """(256,) float64 histogram of the pixels :func:`otsu_level` reads: every second pixel of
    every second row (the whole image below 4096 px). A revealer that has it already (the
    temporal pair's judge) hands the level on instead of a second histogram of the same pixels."""
    image = _check_gray(image)
    sub = np.ascontiguousarray(image[::2, ::2]) if image.size >= SUBSAMPLE_FROM_PX else image
    return cv2.calcHist([sub], [0], None, [256], [0, 256]).ravel().astype(np.float64)


def otsu_of_histogram(hist: np.ndarray) -> int:
    """Otsu's level of a (256,) grey-level histogram (0 when it is empty)."""
    hist = np.asarray(hist, np.float64).reshape(-1)
    if hist.shape != (256,) or not np.all(hist >= 0):
        raise ImarkerError(f"hist must be 256 non-negative counts, got shape {hist.shape}")
    total = hist.sum()
    if total == 0:
        return 0
    levels = np.arange(256, dtype=np.float64)
    w0 = np.cumsum(hist)
    m0 = np.cumsum(hist * levels)
    w1 = total - w0
    mean_all = m0[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (mean_all * w0 - m0 * total) ** 2 / (w0 * w1)
    between[~np.isfinite(between)] = -1.0
    return int(np.argmax(between))


def threshold_image(
    image: np.ndarray, method: str, value: int = 40, block_size: int = 31, c: float = -5.0, level: int | None = None
) -> np.ndarray:
    """Binary (0/255) image: 255 where ``image`` is bright.

    ``method``: ``binary`` (``> value``), ``otsu`` (automatic global level: :func:`otsu_level`, or
    ``level`` when the caller measured it on ``image`` already), ``adaptive`` (brighter than the
    ``block_size`` window mean minus ``c``; a negative ``c`` demands a margin).
    """
    image = _check_gray(image)
    if method == "binary":
        if not 0 <= value <= 255:
            raise ImarkerError(f"threshold value must be in 0-255, got {value}")
        return cv2.threshold(image, int(value), 255, cv2.THRESH_BINARY)[1]
    if method == "otsu":
        if level is not None and not 0 <= level <= 255:
            raise ImarkerError(f"level must be in 0-255, got {level}")
        return cv2.threshold(image, otsu_level(image) if level is None else int(level), 255, cv2.THRESH_BINARY)[1]
    if method == "adaptive":
        b = _check_kernel("adaptive_block_size", block_size)
        if b < 3:
            raise ImarkerError(f"adaptive_block_size must be >= 3, got {b}")
        return cv2.adaptiveThreshold(image, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, b, float(c))
    raise ImarkerError(f"threshold method must be binary, otsu or adaptive, got {method!r}")


def median_filter(image: np.ndarray, kernel_size: int) -> np.ndarray:
    """Median filter: removes isolated specks of either polarity while keeping edges straight."""
    image = _check_gray(image)
    k = _check_kernel("kernel_size", kernel_size)
    return cv2.medianBlur(image, k)


def morphology(image: np.ndarray, operation: str, kernel_size: int) -> np.ndarray:
    """Morphological ``open`` (removes specks) or ``close`` (fills holes) with a square kernel."""
    image = _check_gray(image)
    k = _check_kernel("kernel_size", kernel_size)
    ops = {"open": cv2.MORPH_OPEN, "close": cv2.MORPH_CLOSE}
    if operation not in ops:
        raise ImarkerError(f"operation must be 'open' or 'close', got {operation!r}")
    return cv2.morphologyEx(image, ops[operation], _kernel(k))


def erode(image: np.ndarray, kernel_size: int, iterations: int = 1) -> np.ndarray:
    """Erosion with a square kernel (the paper's post-processing step)."""
    image = _check_gray(image)
    k = _check_kernel("kernel_size", kernel_size)
    if not isinstance(iterations, (int, np.integer)) or iterations < 1:
        raise ImarkerError(f"iterations must be an integer >= 1, got {iterations!r}")
    return cv2.erode(image, _kernel(k), iterations=int(iterations))


def gaussian_blur(image: np.ndarray, kernel_size: int) -> np.ndarray:
    """Gaussian blur with an odd ``kernel_size`` (sigma from the size, as OpenCV derives it)."""
    image = _check_gray(image)
    k = _check_kernel("kernel_size", kernel_size)
    return cv2.GaussianBlur(image, (k, k), 0)


def apply_roi(image: np.ndarray, roi: RoiParams) -> np.ndarray:
    """Clear (set to 0) everything outside a rectangular or circular region of interest."""
    image = _check_gray(image)
    mask = np.zeros_like(image)
    if roi.shape == "rect":
        mask[roi.y : roi.y + roi.height, roi.x : roi.x + roi.width] = 255
    else:
        cv2.circle(mask, (roi.x, roi.y), roi.radius, 255, thickness=-1)
    return cv2.bitwise_and(image, mask)


def postprocess(
    image: np.ndarray, params: PostprocessParams, default_threshold: str = "none", input_binary: bool = False,
    otsu: int | None = None,
) -> np.ndarray:
    """Chain every configured step; ``threshold='auto'`` uses ``default_threshold`` (the mode's).

    ``input_binary`` says ``image`` is already a 0/255 mask (despeckling applies to masks only);
    ``otsu``: :func:`otsu_level` of ``image`` when the caller has it (used by an Otsu threshold).
    """
    out = _check_gray(image)
    method = default_threshold if params.threshold == "auto" else params.threshold
    if method != "none":
        out = threshold_image(out, method, params.threshold_value, params.adaptive_block_size, params.adaptive_c, otsu)
    if params.invert:
        out = cv2.bitwise_not(out)
    if params.despeckle and (input_binary or method != "none"):
        out = morphology(out, "open", 3)
    if params.median_kernel:
        out = median_filter(out, params.median_kernel)
    if params.open_kernel:
        out = morphology(out, "open", params.open_kernel)
    if params.close_kernel:
        out = morphology(out, "close", params.close_kernel)
    if params.erode_kernel:
        out = erode(out, params.erode_kernel, params.erode_iterations)
    if params.blur_kernel:
        out = gaussian_blur(out, params.blur_kernel)
    if params.roi is not None:
        out = apply_roi(out, params.roi)
    return out
