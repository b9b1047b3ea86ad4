"""The naive baseline the throughput benchmark compares against (not part of the library).

What a straightforward port of the reference code does per frame: a new
``cv2.aruco.ArucoDetector`` with default ``DetectorParameters`` for every frame, the reference's
saturating ``cv2.subtract`` for temporal and spatial differences, ORB + ``findHomography``
re-estimated on every dual-vision pair, and ``solvePnP`` (IPPE_SQUARE) for each marker.
"""

from __future__ import annotations

import cv2
import numpy as np

from imarker.config import COLOR_PRESETS
from imarker.dictionaries import get_dictionary
from imarker.types import CameraIntrinsics, Frame


class NaiveDetector:
    def __init__(self, mode: str, intrinsics: CameraIntrinsics, size: float = 0.07, dictionary: str = "DICT_ARUCO_ORIGINAL"):
        self.mode = mode
        self.k = intrinsics
        self.dictionary = get_dictionary(dictionary)
        h = size / 2
        self.obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], np.float64)
        self.previous: np.ndarray | None = None
        lo, hi = COLOR_PRESETS["green"]
        self.lo, self.hi = np.array(lo), np.array(hi)

    def _gray(self, img: np.ndarray) -> np.ndarray:
        return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)

    def _reveal(self, frame: Frame) -> np.ndarray | None:
        if self.mode == "masking":
            hsv = cv2.cvtColor(frame.image, cv2.COLOR_BGR2HSV)
            return cv2.bitwise_not(cv2.inRange(hsv, self.lo, self.hi))
        if self.mode == "thresholding":
            return cv2.threshold(self._gray(frame.image), 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)[1]
        if self.mode == "temporal":
            g = self._gray(frame.image)
            prev, self.previous = self.previous, g
            if prev is None:
                return None
            diff = cv2.subtract(g, prev)  # saturating: one polarizer transition in two clips to black
            return cv2.threshold(diff, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)[1]
        if self.mode == "spatial":
            g1, g2 = self._gray(frame.image), self._gray(frame.second)
            orb = cv2.ORB_create(nfeatures=3000)
            k1, d1 = orb.detectAndCompute(g1, None)
            k2, d2 = orb.detectAndCompute(cv2.flip(g2, 1), None)
            h = None
            if d1 is not None and d2 is not None and len(k1) >= 4 and len(k2) >= 4:
                matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(d2, d1)
                if len(matches) >= 4:
                    src = np.float32([k2[m.queryIdx].pt for m in matches])
                    dst = np.float32([k1[m.trainIdx].pt for m in matches])
                    h, _ = cv2.findHomography(src, dst, cv2.RANSAC, 5.0)
            flip = cv2.flip(g2, 1)
            aligned = cv2.warpPerspective(flip, h, (g1.shape[1], g1.shape[0])) if h is not None else flip
            diff = cv2.subtract(g1, aligned)
            return cv2.threshold(diff, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)[1]
        return self._gray(frame.image)  # printed

    def process(self, frame: Frame) -> list[tuple[int, np.ndarray]]:
        binary = self._reveal(frame)
        if binary is None:
            return []
        detector = cv2.aruco.ArucoDetector(self.dictionary, cv2.aruco.DetectorParameters())
        corners, ids, _ = detector.detectMarkers(binary)
        if ids is None and self.mode != "printed":
            corners, ids, _ = detector.detectMarkers(cv2.bitwise_not(binary))
        out = []
        for c, i in zip(corners, [] if ids is None else ids.reshape(-1)):
            ok, rvec, tvec = cv2.solvePnP(self.obj, c.reshape(4, 2), self.k.matrix, self.k.distortion, flags=cv2.SOLVEPNP_IPPE_SQUARE)
            out.append((int(i), tvec))
        return out
