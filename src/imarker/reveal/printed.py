"""No revealing: the grey frame goes to the detector as is (the printed-marker baseline)."""

from __future__ import annotations

import numpy as np

from ..types import Frame
from .base import RevealOutput, Revealer, check_image, to_gray

__all__ = ["PrintedRevealer"]


class PrintedRevealer(Revealer):
    """Pass-through: the detector's own adaptive thresholding handles printed markers."""

    stateless = True

    def preprocess(self, frame: Frame) -> np.ndarray:
        return to_gray(check_image(frame.image, "frame"))

    def process(self, gray: np.ndarray) -> RevealOutput:
        return RevealOutput(gray, binary=False)

    def refine_view(self, image: np.ndarray) -> np.ndarray:
        """The grey image corners are refined on (the frame's grey) of a frame or crop; a grey
        frame is returned as is."""
        return to_gray(check_image(image, "image"))

