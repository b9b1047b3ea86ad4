"""The reveal stages on the iMarker authors' three real captures (read from ../shared/real/,
never copied into the repository).

The published figures are small composites (panels ~335 px wide, JPEG-compressed, markers ~45 px
with thin outlines), too degraded to decode with a standard ArUco detector, so these tests check
what the captures do show: that each reveal stage separates the CSR pattern from its
surroundings only where the physics says it should, and that the simulator's photometry matches.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from conftest import REAL_DIR
from imarker.config import COLOR_PRESETS, MaskingParams
from imarker.reveal.masking import reveal_color
from imarker.reveal.spatial import estimate_homography, registration_quality
from imarker.reveal.thresholding import auto_threshold

pytestmark = pytest.mark.skipif(not REAL_DIR.is_dir(), reason=f"real captures not found at {REAL_DIR}")


def _read(name: str) -> np.ndarray:
    img = cv2.imread(str(REAL_DIR / name))
    assert img is not None, name
    return img


def test_masking_reveals_the_real_camouflaged_marker_only_through_the_polarizer():
    im = _read("marker-detected-4.png")
    no_pol, pol = im[55:435, 0:334], im[55:435, 344:679]
    lo, hi = COLOR_PRESETS["green"]
    ratio = MaskingParams().value_ratio
    bar = (slice(244, 249), slice(146, 173))  # the marker's CSR bar, on the green folder
    folder = (slice(300, 330), slice(130, 200))
    m_pol = reveal_color(pol, lo, hi, ratio)
    m_no = reveal_color(no_pol, lo, hi, ratio)
    assert m_pol[bar].mean() / 255 > 0.9  # revealed through the polarizer
    assert m_no[bar].mean() / 255 < 0.1  # camouflaged without it
    assert m_pol[folder].mean() / 255 < 0.1  # the folder itself stays in the colour range


def test_blocked_csr_cells_are_about_half_the_board_value_as_the_simulator_models():
    pol = _read("marker-detected-4.png")[55:435, 344:679]
    v = cv2.cvtColor(pol, cv2.COLOR_BGR2HSV)[..., 2].astype(float)
    ratio = v[244:249, 146:173].mean() / np.median(v[260:330, 130:200])
    assert 0.45 < ratio < 0.8
    # the masking default sits above that ratio, so the cells are revealed at any exposure
    assert MaskingParams().value_ratio > ratio


def test_uv_capture_code_cells_separate_from_the_sheet_where_the_standard_camera_sees_nothing():
    im = _read("marker-detected-3.png")
    std = cv2.cvtColor(im[123:378, 0:334], cv2.COLOR_BGR2GRAY).astype(float)
    uv = cv2.cvtColor(im[123:378, 344:679], cv2.COLOR_BGR2GRAY)
    cell, sheet = (slice(115, 130), slice(170, 187)), (slice(119, 131), slice(205, 218))
    assert abs(std[cell].mean() - std[sheet].mean()) < 15  # invisible to the standard camera
    assert uv[sheet].mean() > 2 * uv[cell].mean()  # dark cells, bright sheet under the UV torch
    for method, block in (("adaptive", 31), ("otsu", 0)):
        binary = auto_threshold(uv, method, block, 4.0)
        assert binary[cell].mean() / 255 < 0.1 and binary[sheet].mean() / 255 > 0.9, method


def test_real_dual_pair_registration_is_plausible_and_no_worse_than_the_raw_pair():
    im = _read("marker-detected-2.png")
    g1 = cv2.cvtColor(im[91:400, 0:336], cv2.COLOR_BGR2GRAY)
    g2 = cv2.resize(cv2.cvtColor(im[91:400, 346:680], cv2.COLOR_BGR2GRAY), (g1.shape[1], g1.shape[0]))
    est = estimate_homography(g1, g2)
    raw = registration_quality(g1, g2, np.eye(3))
    assert est.quality >= raw - 0.01
    # a beamsplitter rig: close to a similarity, a few pixels of misregistration at most
    corners = np.float32([[0, 0], [335, 0], [335, 308], [0, 308]]).reshape(-1, 1, 2)
    moved = cv2.perspectiveTransform(corners, est.homography).reshape(4, 2)
    assert np.max(np.linalg.norm(moved - corners.reshape(4, 2), axis=1)) < 30
