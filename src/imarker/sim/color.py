"""Colour difference: CIELAB from 8-bit BGR (sRGB, D65) and CIEDE2000, for the camouflage metric."""

from __future__ import annotations

import numpy as np
import cv2

from ..types import ImarkerError

__all__ = ["bgr_to_lab", "delta_e_2000", "camouflage_delta_e"]


def bgr_to_lab(bgr) -> np.ndarray:
    """CIELAB (L 0-100, a, b) of BGR colours, uint8 0-255 or float 0-1, shape (..., 3).

    The image is taken as sRGB-encoded (what a camera writes), D65 white.
    """
    a = np.asarray(bgr)
    if a.shape[-1] != 3:
        raise ImarkerError(f"bgr must have 3 channels in the last axis, got shape {a.shape}")
    f = a.astype(np.float32) / (255.0 if a.dtype == np.uint8 or a.max() > 1.0 else 1.0)
    lab = cv2.cvtColor(f.reshape(-1, 1, 3), cv2.COLOR_BGR2Lab)
    return lab.reshape(a.shape).astype(np.float64)


def delta_e_2000(lab1, lab2) -> np.ndarray:
    """CIEDE2000 colour difference between CIELAB colours (..., 3) (Sharma et al. 2005).

    >>> float(delta_e_2000([50, 2.6772, -79.7751], [50, 0, -82.7485]).round(4))
    2.0425
    """
    l1, a1, b1 = np.moveaxis(np.asarray(lab1, dtype=np.float64), -1, 0)
    l2, a2, b2 = np.moveaxis(np.asarray(lab2, dtype=np.float64), -1, 0)
    c1 = np.hypot(a1, b1)
    c2 = np.hypot(a2, b2)
    cm = (c1 + c2) / 2
    g = 0.5 * (1 - np.sqrt(cm**7 / (cm**7 + 25.0**7)))
    a1p, a2p = (1 + g) * a1, (1 + g) * a2
    c1p, c2p = np.hypot(a1p, b1), np.hypot(a2p, b2)
    h1p = np.degrees(np.arctan2(b1, a1p)) % 360
    h2p = np.degrees(np.arctan2(b2, a2p)) % 360
    dl = l2 - l1
    dc = c2p - c1p
    dh = h2p - h1p
    dh = np.where(c1p * c2p == 0, 0, np.where(dh > 180, dh - 360, np.where(dh < -180, dh + 360, dh)))
    dH = 2 * np.sqrt(c1p * c2p) * np.sin(np.radians(dh) / 2)
    lm = (l1 + l2) / 2
    cmp_ = (c1p + c2p) / 2
    hs = h1p + h2p
    hm = np.where(
        c1p * c2p == 0, hs, np.where(np.abs(h1p - h2p) <= 180, hs / 2, np.where(hs < 360, (hs + 360) / 2, (hs - 360) / 2))
    )
    t = 1 - 0.17 * np.cos(np.radians(hm - 30)) + 0.24 * np.cos(np.radians(2 * hm)) + 0.32 * np.cos(
        np.radians(3 * hm + 6)
    ) - 0.20 * np.cos(np.radians(4 * hm - 63))
    dtheta = 30 * np.exp(-(((hm - 275) / 25) ** 2))
    rc = 2 * np.sqrt(cmp_**7 / (cmp_**7 + 25.0**7))
    sl = 1 + 0.015 * (lm - 50) ** 2 / np.sqrt(20 + (lm - 50) ** 2)
    sc = 1 + 0.045 * cmp_
    sh = 1 + 0.015 * cmp_ * t
    rt = -np.sin(np.radians(2 * dtheta)) * rc
    return np.sqrt((dl / sl) ** 2 + (dc / sc) ** 2 + (dH / sh) ** 2 + rt * (dc / sc) * (dH / sh))


def camouflage_delta_e(image: np.ndarray, labels: np.ndarray, erode_px: int = 1) -> float:
    """CIEDE2000 between the mean colour of the CSR cells (label 2) and of the non-CSR marker
    area (label 1) in an 8-bit BGR image; means are taken first (noise averages out), on masks
    eroded by ``erode_px`` to leave out anti-aliased edges.

    Raises ImarkerError if the image is not BGR or a region is empty.
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ImarkerError(f"camouflage_delta_e needs an (H, W, 3) BGR image, got shape {img.shape}")
    if labels.shape != img.shape[:2]:
        raise ImarkerError(f"labels shape {labels.shape} does not match the image {img.shape[:2]}")
    k = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8)
    m2 = cv2.erode((labels == 2).astype(np.uint8), k) > 0
    m1 = cv2.erode((labels == 1).astype(np.uint8), k) > 0
    if not m1.any() or not m2.any():
        raise ImarkerError("labels have no CSR (2) or no glue (1) pixels after erosion; the marker is too small")
    lin = (img.astype(np.float64) / 255.0)
    c2 = lin[m2].mean(axis=0)
    c1 = lin[m1].mean(axis=0)
    return float(delta_e_2000(bgr_to_lab(c1[None]), bgr_to_lab(c2[None]))[0])
