"""Unit tests of imarker.drawing: annotations go on a copy, with outlines, ids and axes."""

from __future__ import annotations

import numpy as np
import pytest

import scenes
from imarker.types import ImarkerError
from imarker.drawing import draw_detections, label_layout, to_bgr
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


def _row_of_markers(n=4, side=54.0, gap=20.0, y=150.0, with_pose=True):
    dets = []
    for i in range(n):
        x = 60.0 + i * (side + gap)
        c = np.float32([[x, y], [x + side, y], [x + side, y + side], [x, y + side]])
        pose = estimate_pose(c, 0.07, scenes.K) if with_pose else None
        dets.append(Detection(10 + i, c, "DICT_ARUCO_ORIGINAL", pose=pose))
    return dets


def test_labels_of_close_markers_do_not_overlap_and_stay_in_the_image():
    dets = _row_of_markers()
    layout = label_layout(dets, (480, 640))
    boxes = [lab["box"] for lab in layout]
    for i, a in enumerate(boxes):
        assert 0 <= a[0] < a[2] <= 640 and 0 <= a[1] < a[3] <= 480
        for b in boxes[i + 1:]:
            assert not (a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]), (a, b)
    assert [lab["lines"][0] for lab in layout] == ["id 10", "id 11", "id 12", "id 13"]
    assert all(lab["lines"][1].endswith(" m") for lab in layout)  # distance on its own line


def test_label_text_is_four_percent_of_the_short_side_and_readable_at_half_size():
    for shape in ((480, 640), (1080, 1920)):
        (lab,) = label_layout(_row_of_markers(1), shape)
        rows = lab["origins"][1][1] - lab["origins"][0][1]  # one text line plus the gap
        assert rows >= 0.04 * min(shape)
        assert 0.04 * min(shape) / 2 >= 9  # shown at half size: at least 9 px text


def test_draw_detections_draws_the_labels_white_on_black():
    img = np.full((480, 640, 3), 128, np.uint8)
    out = draw_detections(img, _row_of_markers(2))
    for lab in label_layout(_row_of_markers(2), img.shape):
        x0, y0, x1, y1 = lab["box"]
        patch = out[y0:y1, x0:x1]
        assert (patch.max(axis=2) < 30).mean() > 0.5 and (patch.min(axis=2) > 220).sum() > 20


def test_labels_avoid_covering_the_other_markers_of_a_grid():
    top, bottom = _row_of_markers(2, y=120.0), _row_of_markers(2, y=200.0)
    dets = top + [Detection(20 + i, d.corners, d.dictionary, pose=d.pose) for i, d in enumerate(bottom)]
    layout = label_layout(dets, (480, 640))
    quads = [(d.corners[:, 0].min(), d.corners[:, 1].min(), d.corners[:, 0].max(), d.corners[:, 1].max()) for d in dets]
    for i, lab in enumerate(layout):
        a = lab["box"]
        for j, q in enumerate(quads):
            if j != i:
                assert not (a[0] < q[2] and q[0] < a[2] and a[1] < q[3] and q[1] < a[3]), (i, j, a, q)
