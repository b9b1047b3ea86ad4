"""The simulated camera's 8-bit stages: the gamma table, the ISP's denoise and sharpening, Bayer demosaicing."""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

__all__ = ["gamma_lut", "apply_isp", "bayer_roundtrip"]


@lru_cache(maxsize=8)
def gamma_lut(gamma: float) -> np.ndarray:
    x = np.arange(4096, dtype=np.float64) / 4095.0
    return np.clip(np.round(255.0 * x ** (1.0 / gamma)), 0, 255).astype(np.uint8)


def apply_isp(img: np.ndarray, denoise_sigma: float, amount: float, sharpen_sigma: float) -> np.ndarray:
    """A camera ISP's spatial stages on the encoded 8-bit image: Gaussian denoise, then unsharp
    masking (``out = x + amount (x - blur(x))``), re-quantized to 8 bit."""
    x = img.astype(np.float32)
    if denoise_sigma > 0.05:
        x = cv2.GaussianBlur(x, (0, 0), denoise_sigma)
    if amount > 0:
        x = x + np.float32(amount) * (x - cv2.GaussianBlur(x, (0, 0), max(sharpen_sigma, 0.3)))
    return np.clip(np.round(x), 0, 255).astype(np.uint8).reshape(img.shape)


def bayer_roundtrip(v: np.ndarray) -> np.ndarray:
    h, w, _ = v.shape
    raw = np.empty((h, w), np.float32)
    # BGGR-free layout: RGGB (R at (0,0)); channels of v are B, G, R
    raw[0::2, 0::2] = v[0::2, 0::2, 2]
    raw[0::2, 1::2] = v[0::2, 1::2, 1]
    raw[1::2, 0::2] = v[1::2, 0::2, 1]
    raw[1::2, 1::2] = v[1::2, 1::2, 0]
    q = np.clip(raw * 65535.0, 0, 65535).astype(np.uint16)
    bgr = cv2.cvtColor(q, cv2.COLOR_BayerRG2BGR)
    return bgr.astype(np.float32) / 65535.0
