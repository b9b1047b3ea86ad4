"""The simulator's canvas geometry: the undistorted canvas both renderers draw on, plane
homographies, the supersampling affine, bounding boxes and the dual rig's homography."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["pair_homography", "distorted_canvas", "texture_to_plane", "plane_homography", "ss_affine", "bbox", "project_h"]


def pair_homography(setup, width: int) -> np.ndarray:
    """The dual rig's homography, ``x_first ~ H @ x_second``: mirror flip then misregistration."""
    flip = np.array([[-1.0, 0.0, width - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    a = math.radians(setup.second_rotation_deg)
    s = setup.second_scale
    c = (width - 1) / 2.0
    # rotation/scale about the image centre column, then shift, then a mild perspective term
    m = np.array(
        [
            [s * math.cos(a), -s * math.sin(a), setup.second_shift_px[0]],
            [s * math.sin(a), s * math.cos(a), setup.second_shift_px[1]],
            [setup.second_perspective[0], setup.second_perspective[1], 1.0],
        ]
    )
    t = np.array([[1.0, 0, -c], [0, 1.0, -c * 0.75], [0, 0, 1.0]])
    mis = np.linalg.inv(t) @ m @ t
    h = mis @ flip
    return h / h[2, 2]


def distorted_canvas(k: np.ndarray, w: int, h: int, und: np.ndarray | None, pad: int, margin: float, cap: int):
    """The undistorted canvas both renderers draw on before one remap applies the lens
    distortion: its offset ``(ox, oy)`` from the image, its size ``(cw, ch)`` and its camera
    matrix. ``und``: (N, 2) undistorted image points the canvas must hold (None: no
    distortion), ``pad`` px around the image, ``margin`` px beyond the points, at most ``cap``
    times the image size."""
    ox = oy = float(pad)
    cw, ch = w + 2 * pad, h + 2 * pad
    if und is not None:
        ox = float(max(pad, -und[:, 0].min() + margin))
        oy = float(max(pad, -und[:, 1].min() + margin))
        cw = min(int(math.ceil(max(w + pad, und[:, 0].max() + margin) + ox)), cap * w)
        ch = min(int(math.ceil(max(h + pad, und[:, 1].max() + margin) + oy)), cap * h)
    kc = k.copy()
    kc[0, 2] += ox
    kc[1, 2] += oy
    return ox, oy, cw, ch, kc


def texture_to_plane(margin_px: int, side_px: int, size: float) -> np.ndarray:
    """Marker texture pixels -> marker plane metres (centre origin, y up)."""
    k = size / side_px
    o = 0.5 - margin_px - side_px / 2.0
    return np.array([[k, 0.0, o * k], [0.0, -k, -o * k], [0.0, 0.0, 1.0]])


def plane_homography(k: np.ndarray, r: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Plane (z = 0) metres -> image pixels: ``K [r1 r2 t]``."""
    return k @ np.column_stack([r[:, 0], r[:, 1], t])


def ss_affine(x0: int, y0: int, ss: int) -> np.ndarray:
    """Canvas pixels -> the ``ss``-times supersampled box whose top-left pixel is ``(x0, y0)``."""
    o = (ss - 1) / 2.0
    return np.array([[ss, 0.0, -ss * x0 + o], [0.0, ss, -ss * y0 + o], [0.0, 0.0, 1.0]])


def bbox(pts: np.ndarray, w: int, h: int, pad: int = 2) -> tuple[int, int, int, int] | None:
    """Integer box ``(x0, y0, x1, y1)`` round ``pts`` plus ``pad``, clipped to ``w x h``; None if empty."""
    x0 = max(int(math.floor(pts[:, 0].min())) - pad, 0)
    y0 = max(int(math.floor(pts[:, 1].min())) - pad, 0)
    x1 = min(int(math.ceil(pts[:, 0].max())) + pad + 1, w)
    y1 = min(int(math.ceil(pts[:, 1].max())) + pad + 1, h)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1


def project_h(hm: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points ``(N, 2)`` through the homography ``hm``."""
    p = np.column_stack([pts, np.ones(len(pts))]) @ hm.T
    return p[:, :2] / p[:, 2:3]
