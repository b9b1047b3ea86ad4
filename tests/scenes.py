"""Minimal scene rendering for core tests: an ArUco code warped under a known pose.

Deliberately independent of ``imarker.sim`` (the simulator has its own physics tests) so the core's
tests do not depend on the simulator being right. Every image is built from
``cv2.aruco.generateImageMarker`` + a perspective warp with 4x supersampling + noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from imarker.dictionaries import get_dictionary
from imarker.types import CameraIntrinsics

W, H = 640, 480
K = CameraIntrinsics.from_fov(W, H, 69.0)
SS = 4  # supersampling


@dataclass
class Truth:
    id: int
    corners: np.ndarray  # (4, 2)
    rvec: np.ndarray
    tvec: np.ndarray
    size: float


def pose_at(distance: float, angle_deg: float = 0.0, roll_deg: float = 0.0, offset=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Marker facing the camera at ``distance`` m, tilted by ``angle_deg`` about its vertical axis."""
    # marker z toward the camera: rotate 180 deg about x, then tilt about y, then roll about z
    r0 = cv2.Rodrigues(np.array([np.pi, 0.0, 0.0]))[0]
    ry = cv2.Rodrigues(np.array([0.0, np.radians(angle_deg), 0.0]))[0]
    rz = cv2.Rodrigues(np.array([0.0, 0.0, np.radians(roll_deg)]))[0]
    r = ry @ r0 @ rz
    return cv2.Rodrigues(r)[0].reshape(3), np.array([offset[0], offset[1], distance])


def project(size: float, rvec, tvec, k: CameraIntrinsics = K) -> np.ndarray:
    h = size / 2
    obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], dtype=np.float64)
    pts, _ = cv2.projectPoints(obj, rvec, tvec, k.matrix, k.distortion)
    return pts.reshape(4, 2)


def code_image(dictionary: str, marker_id: int, cells_px: int = 40, border_cells: int = 1) -> np.ndarray:
    """Marker code (0 black, 255 white) with ``border_cells`` of white quiet zone, and its side in px."""
    d = get_dictionary(dictionary)
    n = d.markerSize + 2
    side = n * cells_px
    img = cv2.aruco.generateImageMarker(d, marker_id, side)
    q = border_cells * cells_px
    return cv2.copyMakeBorder(img, q, q, q, q, cv2.BORDER_CONSTANT, value=255), side, q


def warp_layer(
    texture: np.ndarray, side_px: int, quiet_px: int, corners: np.ndarray, shape=(H, W), fill=0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Warp ``texture`` (float) so its marker square lands on ``corners``; returns (layer, coverage)."""
    lo, hi = quiet_px, quiet_px + side_px
    src = np.float32([[lo, lo], [hi, lo], [hi, hi], [lo, hi]])
    # texture pixel edges -> image pixel centres: corners are pixel-centre coordinates
    dst = (np.float32(corners) + 0.5) * SS
    m = cv2.getPerspectiveTransform(src, dst)
    big = (shape[1] * SS, shape[0] * SS)
    tex = texture.astype(np.float32)
    layer = cv2.warpPerspective(tex, m, big, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=fill)
    cover = cv2.warpPerspective(np.ones(texture.shape[:2], np.float32), m, big, flags=cv2.INTER_LINEAR)
    small = cv2.resize(layer, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
    cov = cv2.resize(cover, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
    return small, cov


def noisy(img: np.ndarray, sigma: float, rng) -> np.ndarray:
    out = img.astype(np.float32) + rng.normal(0, sigma, img.shape).astype(np.float32)
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def printed_scene(marker_id=7, dictionary="DICT_ARUCO_ORIGINAL", size=0.07, distance=0.5, angle=0.0, roll=0.0, noise=2.0, seed=0,
                  offset=(0.0, 0.0)):
    rng = np.random.default_rng(seed)
    rvec, tvec = pose_at(distance, angle, roll, offset)
    corners = project(size, rvec, tvec)
    code, side, q = code_image(dictionary, marker_id)
    layer, cov = warp_layer(code.astype(np.float32), side, q, corners)
    bg = np.full((H, W), 150.0, np.float32)
    img = bg * (1 - cov) + layer * cov * 0.85 + 10 * cov
    gray = noisy(img, noise, rng)
    return cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR), Truth(marker_id, corners, rvec, tvec, size)


def masking_scene(marker_id=7, dictionary="DICT_ARUCO_ORIGINAL", size=0.07, distance=0.5, angle=0.0, roll=0.0, noise=2.0, seed=0):
    """Green board; the CSR (black) cells are dark through the polarizer."""
    rng = np.random.default_rng(seed)
    rvec, tvec = pose_at(distance, angle, roll)
    corners = project(size, rvec, tvec)
    code, side, q = code_image(dictionary, marker_id)
    csr = (code < 128).astype(np.float32)
    layer, cov = warp_layer(csr, side, q, corners)
    csr_img = layer * cov
    green = np.array([40, 120, 35], np.float32)  # BGR board
    dark = np.array([18, 30, 16], np.float32)  # blocked CSR cells
    img = green[None, None, :] * (1 - csr_img[..., None]) + dark[None, None, :] * csr_img[..., None]
    return noisy(img, noise, rng), Truth(marker_id, corners, rvec, tvec, size)


def uv_scene(marker_id=7, dictionary="DICT_ARUCO_ORIGINAL", size=0.07, distance=0.5, angle=0.0, noise=3.0, seed=0, hotspot=True):
    """Grey UV frame: sheet brighter than its surround, CSR (black) cells dark, torch hot spot."""
    rng = np.random.default_rng(seed)
    rvec, tvec = pose_at(distance, angle)
    corners = project(size, rvec, tvec)
    code, side, q = code_image(dictionary, marker_id)
    value = np.where(code < 128, 70.0, 150.0).astype(np.float32)
    layer, cov = warp_layer(value, side, q, corners)
    img = 40.0 * (1 - cov) + layer
    if hotspot:
        yy, xx = np.mgrid[0:H, 0:W]
        spot = np.exp(-(((xx - W * 0.45) ** 2 + (yy - H * 0.5) ** 2) / (2 * (0.35 * W) ** 2)))
        img = img * (0.45 + 0.75 * spot)
    return noisy(img, noise, rng), Truth(marker_id, corners, rvec, tvec, size)


def polarized_pair_layers(marker_id, dictionary, size, distance, angle, roll=0.0, shape=(H, W)):
    rvec, tvec = pose_at(distance, angle, roll)
    corners = project(size, rvec, tvec)
    code, side, q = code_image(dictionary, marker_id)
    csr = (code < 128).astype(np.float32)
    layer, cov = warp_layer(csr, side, q, corners, shape)
    return layer * cov, Truth(marker_id, corners, rvec, tvec, size)


def textured_background(seed=0, shape=(H, W)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = rng.uniform(40, 200, (shape[0] // 8, shape[1] // 8)).astype(np.float32)
    bg = cv2.resize(small, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)
    return cv2.GaussianBlur(bg, (0, 0), 1.5)


def temporal_frames(n=6, marker_id=7, dictionary="DICT_ARUCO_ORIGINAL", size=0.07, distance=0.5, angle=0.0, noise=2.0, seed=0,
                    undefined=(), shift=(0.0, 0.0)):
    """Alternating ON/OFF frames; frames listed in ``undefined`` are half-way; ``shift`` px/frame camera motion."""
    rng = np.random.default_rng(seed)
    csr, truth = polarized_pair_layers(marker_id, dictionary, size, distance, angle)
    bg = textured_background(seed)
    frames = []
    for i in range(n):
        state = 1.0 if i % 2 == 0 else 0.0
        if i in undefined:
            state = 0.5
        img = bg * (1 - csr) + csr * (bg * 0.3 + state * 140.0)
        dx, dy = shift[0] * i, shift[1] * i
        m = np.float32([[1, 0, dx], [0, 1, dy]])
        img = cv2.warpAffine(img, m, (W, H), borderMode=cv2.BORDER_REFLECT)
        frames.append(cv2.cvtColor(noisy(img, noise, rng), cv2.COLOR_GRAY2BGR))
    return frames, truth


def dual_pair(marker_id=7, dictionary="DICT_ARUCO_ORIGINAL", size=0.07, distance=0.5, angle=0.0, noise=2.0, seed=0, mirrored=True,
              gain=1.15):
    """First view with CSR visible, second view (mirrored, misregistered, other gain) with CSR blocked.

    Returns first, second, truth, H (second px -> first px).
    """
    rng = np.random.default_rng(seed)
    csr, truth = polarized_pair_layers(marker_id, dictionary, size, distance, angle)
    bg = textured_background(seed)
    first = bg * (1 - csr) + csr * (bg * 0.3 + 150.0)
    second_reg = bg * (1 - csr) + csr * (bg * 0.3)
    # misregistration: small rotation/translation/perspective, then mirror
    a = np.radians(1.5)
    mis = np.array([[np.cos(a), -np.sin(a), 6.0], [np.sin(a), np.cos(a), -4.0], [1e-5, -1e-5, 1.0]])
    f = np.array([[-1.0, 0, W - 1.0], [0, 1, 0], [0, 0, 1]]) if mirrored else np.eye(3)
    h_first_to_second = f @ mis
    second = cv2.warpPerspective(second_reg, h_first_to_second, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    second = second / gain
    h = np.linalg.inv(h_first_to_second)
    return (
        cv2.cvtColor(noisy(first, noise, rng), cv2.COLOR_GRAY2BGR),
        cv2.cvtColor(noisy(second, noise, rng), cv2.COLOR_GRAY2BGR),
        truth,
        h / h[2, 2],
    )


def corner_error(found: np.ndarray, truth: np.ndarray) -> float:
    """Max corner distance, px."""
    return float(np.max(np.linalg.norm(np.asarray(found, np.float64) - truth, axis=1)))


def uv_two_marker_scene(seed=0, noise=3.0, floor=0.5, peak=1.4, distance=0.6, size=0.07):
    """Grey UV frame with two markers: id 7 in a narrow torch hot spot, id 12 in the dim surround.

    Gain runs from ``peak`` at the centre of marker 7 down to ``floor``: marker 7's dark cells are
    brighter than marker 12's white cells, so no single global grey level separates both codes.
    Returns the image and a list of Truth (ids 7 and 12).
    """
    rng = np.random.default_rng(seed)
    img = np.full((H, W), 40.0, np.float32)
    truths = []
    for marker_id, offset in ((7, (-0.12, 0.0)), (12, (0.16, 0.08))):
        rvec, tvec = pose_at(distance, 0.0, 0.0, offset)
        corners = project(size, rvec, tvec)
        code, side, q = code_image("DICT_ARUCO_ORIGINAL", marker_id)
        value = np.where(code < 128, 70.0, 150.0).astype(np.float32)
        layer, cov = warp_layer(value, side, q, corners)
        img = img * (1 - cov) + layer
        truths.append(Truth(marker_id, corners, rvec, tvec, size))
    yy, xx = np.mgrid[0:H, 0:W]
    cx, cy = truths[0].corners.mean(axis=0)
    spot = np.exp(-(((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * (0.15 * W) ** 2)))
    img = img * (floor + (peak - floor) * spot)
    return noisy(img, noise, rng), truths
