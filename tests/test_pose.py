"""Unit tests of imarker.pose: IPPE pose against rendered ground truth, ambiguity, mirroring."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import scenes
from imarker.config import MarkerParams, RecognitionParams
from imarker.pose import estimate_pose, estimate_poses, marker_object_points
from imarker.recognition import MarkerDetector
from imarker.types import CameraIntrinsics, Detection, ImarkerError


def _rot_error_deg(rvec, rvec_true) -> float:
    r = cv2.Rodrigues(np.asarray(rvec, np.float64))[0] @ cv2.Rodrigues(np.asarray(rvec_true, np.float64))[0].T
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))


def test_marker_object_points_follow_the_corner_convention():
    p = marker_object_points(0.1)
    np.testing.assert_allclose(p, [[-0.05, 0.05, 0], [0.05, 0.05, 0], [0.05, -0.05, 0], [-0.05, -0.05, 0]])


@pytest.mark.parametrize("size", [0, -0.1, float("nan"), "7cm"])
def test_marker_object_points_reject_bad_sizes(size):
    with pytest.raises(ImarkerError, match="marker size must be a positive number of metres"):
        marker_object_points(size)


@pytest.mark.parametrize("angle", [0.0, 20.0, 40.0, 60.0])
def test_pose_from_detected_corners_is_accurate_on_clean_scenes(angle):
    img, truth = scenes.printed_scene(marker_id=7, angle=angle, distance=0.5, size=0.1, noise=1.0, roll=5.0)
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    # this scene's grey levels are linear (no camera encoding): edges are located on them as they are
    dets = MarkerDetector(params=RecognitionParams(edge_gamma=1.0), binary_input=False).detect(gray)
    assert [d.id for d in dets] == [7]
    pose = estimate_pose(dets[0].corners, truth.size, scenes.K)
    dist = float(np.linalg.norm(truth.tvec))
    assert np.linalg.norm(pose.tvec - truth.tvec) < 0.01 * dist
    # Facing the camera, tilt is ill-conditioned: a 0.1 m marker at 0.5 m moves its corners by
    # only ~0.08 px per degree of tilt, so 0.05 px of corner noise is about a degree.
    assert _rot_error_deg(pose.rvec, truth.rvec) < (2.0 if angle == 0.0 else 1.0)
    assert 0.0 <= pose.ambiguity <= 1.0
    assert pose.reprojection_error_px < 1.0


@pytest.mark.parametrize("angle", [0.0, 30.0, 60.0])
def test_pose_from_exact_corners_recovers_the_truth(angle):
    rvec, tvec = scenes.pose_at(0.8, angle, 15.0, (0.05, -0.02))
    corners = scenes.project(0.07, rvec, tvec)
    pose = estimate_pose(corners, 0.07, scenes.K)
    np.testing.assert_allclose(pose.tvec, tvec, atol=1e-6)
    assert _rot_error_deg(pose.rvec, rvec) < 1e-3
    assert 0.0 <= pose.ambiguity <= 1.0 and pose.alternative_rvec is not None


def test_marker_z_axis_points_toward_the_camera():
    rvec, tvec = scenes.pose_at(0.5, 20.0)
    pose = estimate_pose(scenes.project(0.07, rvec, tvec), 0.07, scenes.K)
    z_cam = pose.rotation_matrix[:, 2]
    assert float(z_cam @ pose.tvec) < 0  # z out of the marker face, toward the camera


def test_mirrored_pose_is_the_marker_seen_from_behind():
    # a marker seen through glass from behind: its front faces away from the camera
    rvec, tvec = scenes.pose_at(0.6, 25.0)
    r_front = cv2.Rodrigues(rvec)[0]
    r_back = r_front @ np.diag([-1.0, 1.0, -1.0])  # rotate 180 deg about the marker's y axis
    h = 0.035
    obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])
    corners = cv2.projectPoints(obj, cv2.Rodrigues(r_back)[0], tvec, scenes.K.matrix, scenes.K.distortion)[0].reshape(4, 2)
    pose = estimate_pose(corners, 0.07, scenes.K, mirrored=True)
    np.testing.assert_allclose(pose.tvec, tvec, atol=1e-6)
    assert _rot_error_deg(pose.rvec, cv2.Rodrigues(r_back)[0]) < 1e-3
    assert float(pose.rotation_matrix[:, 2] @ pose.tvec) > 0  # z points away from the camera


def test_mirrored_flag_from_a_mirrored_detection_gives_the_same_position():
    img, truth = scenes.printed_scene(marker_id=7, angle=30.0, size=0.1, noise=1.0)
    gray = cv2.flip(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), 1)
    dets = MarkerDetector(MarkerParams(allow_mirrored=True, ids=[7]), binary_input=False).detect(gray)
    assert [(d.id, d.mirrored) for d in dets] == [(7, True)]
    pose = estimate_pose(dets[0].corners, truth.size, scenes.K, mirrored=True)
    # the flipped image is the scene mirrored about the principal point's column
    expected = truth.tvec * np.array([-1.0, 1.0, 1.0]) + np.array([(scenes.W - 1 - 2 * scenes.K.cx) * truth.tvec[2] / scenes.K.fx, 0, 0])
    assert np.linalg.norm(pose.tvec - expected) < 0.01 * np.linalg.norm(truth.tvec)
    assert float(pose.rotation_matrix[:, 2] @ pose.tvec) > 0


def test_fronto_parallel_small_marker_is_more_ambiguous_than_a_tilted_one():
    def amb(angle):
        rvec, tvec = scenes.pose_at(2.0, angle)
        c = scenes.project(0.07, rvec, tvec) + np.random.default_rng(0).normal(0, 0.3, (4, 2))
        return estimate_pose(c, 0.07, scenes.K).ambiguity

    assert 0.0 <= amb(50.0) < amb(0.0) <= 1.0


@pytest.mark.parametrize("corners", [np.zeros((3, 2)), np.zeros((4, 3)), np.full((4, 2), np.nan)])
def test_estimate_pose_rejects_bad_corners(corners):
    with pytest.raises(ImarkerError, match=r"corners must be a finite \(4, 2\) array"):
        estimate_pose(corners, 0.07, scenes.K)


def test_estimate_pose_rejects_bad_size_and_intrinsics():
    c = scenes.project(0.07, *scenes.pose_at(0.5))
    with pytest.raises(ImarkerError, match="marker size must be a positive number"):
        estimate_pose(c, -0.07, scenes.K)
    with pytest.raises(ImarkerError, match="intrinsics must be a CameraIntrinsics, got ndarray"):
        estimate_pose(c, 0.07, scenes.K.matrix)  # type: ignore[arg-type]


def test_estimate_poses_uses_per_id_sizes():
    rvec, tvec = scenes.pose_at(0.5)
    c = scenes.project(0.1, rvec, tvec).astype(np.float32)
    dets = [Detection(1, c, "D"), Detection(2, c, "D")]
    out = estimate_poses(dets, scenes.K, sizes={1: 0.1}, default_size=0.05)
    assert out[0].pose.tvec[2] == pytest.approx(0.5, rel=1e-6)
    assert out[1].pose.tvec[2] == pytest.approx(0.25, rel=1e-6)
    assert dets[0].pose is None  # inputs untouched
    assert estimate_poses([], scenes.K) == []


def test_pose_uses_the_distortion_model():
    k = CameraIntrinsics(scenes.K.matrix, np.array([-0.2, 0.05, 0.0, 0.0, 0.0]), scenes.W, scenes.H)
    rvec, tvec = scenes.pose_at(0.6, 30.0, 0.0, (0.1, 0.05))
    c = scenes.project(0.07, rvec, tvec, k)
    pose = estimate_pose(c, 0.07, k)
    np.testing.assert_allclose(pose.tvec, tvec, atol=1e-5)
