"""Unit tests of imarker.drawing: annotations go on a copy, with outlines, ids and axes."""

from __future__ import annotations

import numpy as np
import pytest

import scenes
from imarker.types import ImarkerError
from imarker.drawing import draw_detections, to_bgr
from imarker.pose import estimate_pose
from imarker.types import Detection


def _det(with_pose=False):
    rvec, tvec = scenes.pose_at(0.5, 20.0)
    c = scenes.project(0.07, rvec, tvec).astype(np.float32)
    pose = estimate_pose(c, 0.07, scenes.K) if with_pose else None
    return Detection(7, c, "DICT_ARUCO_ORIGINAL", pose=pose)


def test_to_bgr_converts_grey_and_copies_colour():
    g = np.full((8, 8), 9, np.uint8)
    assert to_bgr(g).shape == (8, 8, 3)
    c = np.zeros((8, 8, 3), np.uint8)
    out = to_bgr(c)
    out[:] = 1
    assert not c.any()


def test_draw_detections_returns_an_annotated_copy_and_leaves_the_input():
    img = np.zeros((scenes.H, scenes.W), np.uint8)
    det = _det()
    out = draw_detections(img, [det])
    assert out.shape == (scenes.H, scenes.W, 3) and not img.any()
    # outline green along the quad's first edge
    mid = np.round(det.corners[:2].mean(axis=0)).astype(int)
    assert tuple(out[mid[1], mid[0]]) == (0, 255, 0) or out[mid[1] - 1 : mid[1] + 2, mid[0] - 1 : mid[0] + 2, 1].max() > 200
    # first corner marked red
    c0 = np.round(det.corners[0]).astype(int)
    assert out[c0[1], c0[0], 2] > 200 and out[c0[1], c0[0], 0] < 50


def test_draw_detections_draws_axes_only_with_pose_and_intrinsics():
    img = np.zeros((scenes.H, scenes.W, 3), np.uint8)
    no_axes = draw_detections(img, [_det(with_pose=True)])
    axes = draw_detections(img, [_det(with_pose=True)], scenes.K)
    blue = (axes[..., 0] > 200) & (axes[..., 1] < 50) & (axes[..., 2] < 50)  # z axis
    assert blue.sum() > 10
    assert ((no_axes[..., 0] > 200) & (no_axes[..., 1] < 50) & (no_axes[..., 2] < 50)).sum() == 0


def test_draw_detections_with_no_detections_is_a_plain_copy():
    img = np.random.default_rng(0).integers(0, 255, (32, 32, 3), dtype=np.uint8)
    out = draw_detections(img, [])
    np.testing.assert_array_equal(out, img)
    assert out is not img


def test_draw_detections_rejects_a_non_image():
    with pytest.raises(ImarkerError, match="image must be"):
        draw_detections("frame.png", [])  # type: ignore[arg-type]
