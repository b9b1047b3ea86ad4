"""Static single-vision, UV/IR: grey-level range thresholding (the paper's Algorithm 4).

The UV/IR camera sees CSR cells brighter or darker than their surround; a grey-level range on one
channel separates them. Without a user range the split is automatic:

- ``adaptive`` (default): local thresholds at several window sizes, done inside the marker
  detector on the grey channel. Measured on hot-spot UV scenes: any *single* adaptive window
  fails whenever it is much larger than the marker's cells (a dark surround drags the local mean
  down and merges the code) or much smaller (large cells go hollow), and a global Otsu level
  fails under a torch's hot spot; several windows with bit decoding on the grey image cope with
  both without per-image tuning.
- ``otsu``: one global level (fast, for evenly lit frames).
"""

from __future__ import annotations

import cv2
import numpy as np

from ..config import ThresholdingParams
from ..types import Frame, ImarkerError
from .base import RevealOutput, Revealer, check_image

__all__ = ["select_channel", "reveal_range", "auto_threshold", "auto_block_size", "RangeRevealer"]

_CHANNELS = {"blue": 0, "green": 1, "red": 2}


def select_channel(image: np.ndarray, channel: str = "gray") -> np.ndarray:
    """(H, W) uint8 channel of a frame: ``gray``, ``blue``, ``green`` or ``red``.

    A single-channel frame is returned as is (a UV/IR camera has only one channel).
    """
    image = check_image(image, "image")
    if channel not in ("gray", *_CHANNELS):
        raise ImarkerError(f"channel must be gray, blue, green or red, got {channel!r}")
    if image.ndim == 2:
        return image
    if channel == "gray":
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return cv2.extractChannel(image, _CHANNELS[channel])


def reveal_range(gray: np.ndarray, low: int, high: int) -> np.ndarray:
    """255 where ``low <= gray <= high`` (inclusive), else 0."""
    gray = check_image(gray, "gray", color=False)
    if not (0 <= int(low) <= int(high) <= 255):
        raise ImarkerError(f"range must satisfy 0 <= low <= high <= 255, got {low},{high}")
    return cv2.inRange(gray, int(low), int(high))


def auto_block_size(shape: tuple[int, ...]) -> int:
    """Adaptive window for a frame: about 1/12 of the short side, odd, at least 15 px."""
    b = max(15, int(min(shape[:2]) / 12))
    return b | 1


def auto_threshold(gray: np.ndarray, method: str = "adaptive", block_size: int = 0, c: float = 4.0) -> np.ndarray:
    """Binary image, 255 where the pixel is brighter than the automatic level.

    Parameters
    ----------
    gray : (H, W) uint8
    method : ``"adaptive"`` (mean of a ``block_size`` window minus ``c``) or ``"otsu"``.
    block_size : odd px >= 3, or 0 for :func:`auto_block_size`.
    """
    gray = check_image(gray, "gray", color=False)
    if method == "otsu":
        _, out = cv2.threshold(gray, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
        return out
    if method != "adaptive":
        raise ImarkerError(f"method must be 'adaptive' or 'otsu', got {method!r}")
    b = block_size or auto_block_size(gray.shape)
    if b < 3 or b % 2 == 0:
        raise ImarkerError(f"block_size must be odd and >= 3 (or 0 for automatic), got {block_size}")
    return cv2.adaptiveThreshold(gray, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, b, float(c))


class RangeRevealer(Revealer):
    """Thresholding revealer holding validated :class:`ThresholdingParams`."""

    stateless = True

    def __init__(self, params: ThresholdingParams | None = None) -> None:
        self.params = params or ThresholdingParams()

    def describe(self) -> str:
        return f"range {self.params.range}" if self.params.range else ""

    def preprocess(self, frame: Frame) -> np.ndarray:
        return select_channel(frame.image, self.params.channel)

    def process(self, gray: np.ndarray) -> RevealOutput:
        p = self.params
        if p.range is not None:
            return RevealOutput(reveal_range(gray, *p.range), binary=True, refine=gray)
        if p.method == "adaptive" and p.adaptive_block_size == 0:
            # Multi-window local thresholding happens in the detector (see the module docstring).
            # A 3x3 median first: UV/IR sensor noise in the dark surround otherwise breaks into
            # thousands of contour candidates. Measured on simulated UV/IR and hot-spot scenes
            # (90 frames): median 3x3 decoded the most markers (79, vs 79/75/77 for none, box,
            # Gaussian) at a third of the time of no filter; it keeps cell edges where a box
            # or Gaussian blurs them. Corners are refined on the raw frame.
            return RevealOutput(cv2.medianBlur(gray, 3), binary=False, refine=gray)
        return RevealOutput(auto_threshold(gray, p.method, p.adaptive_block_size, p.adaptive_c), binary=True, refine=gray)

    def refine_view(self, image: np.ndarray) -> np.ndarray:
        """The grey image corners are refined on (:meth:`process`'s ``refine``: the selected
        channel) of a frame or crop, without the reveal; a grey frame is returned as is."""
        return select_channel(image, self.params.channel)

