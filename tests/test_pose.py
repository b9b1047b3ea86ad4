"""Unit tests of imarker.pose: IPPE pose against rendered ground truth, ambiguity, mirroring."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import scenes
from imarker.config import MarkerParams, RecognitionParams
from imarker.pose import estimate_pose, estimate_poses, marker_object_points, square_poses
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


def test_estimate_poses_keeps_every_other_field_of_a_detection():
    import dataclasses

    rvec, tvec = scenes.pose_at(0.5)
    c = scenes.project(0.07, rvec, tvec).astype(np.float32)
    d = Detection(3, c, "DICT_4X4_50", mirrored=False, inverted=True, hamming=2, margin=0.4,
                  tracked_pose=estimate_pose(c, 0.07, scenes.K))
    (out,) = estimate_poses([d], scenes.K)
    assert out.pose is not None
    for f in dataclasses.fields(Detection):
        if f.name != "pose":
            assert getattr(out, f.name) is getattr(d, f.name), f.name


def test_pose_uses_the_distortion_model():
    k = CameraIntrinsics(scenes.K.matrix, np.array([-0.2, 0.05, 0.0, 0.0, 0.0]), scenes.W, scenes.H)
    rvec, tvec = scenes.pose_at(0.6, 30.0, 0.0, (0.1, 0.05))
    c = scenes.project(0.07, rvec, tvec, k)
    pose = estimate_pose(c, 0.07, k)
    np.testing.assert_allclose(pose.tvec, tvec, atol=1e-5)


def _random_views(n: int, seed: int, distortion: np.ndarray):
    """``n`` random poses of random-size squares in front of scenes.K, their projected corners
    (0.3 px noise on half of them) and a mirrored flag for every third."""
    rng = np.random.default_rng(seed)
    k = CameraIntrinsics(scenes.K.matrix, distortion, scenes.W, scenes.H)
    out = []
    while len(out) < n:
        size = rng.uniform(0.02, 0.3)
        rvec = rng.normal(0, 1, 3)
        rvec *= rng.uniform(0.0, 3.1) / np.linalg.norm(rvec)
        tvec = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(0.3, 3.0)])
        obj = marker_object_points(size)
        if ((obj @ cv2.Rodrigues(rvec)[0].T + tvec)[:, 2] < 0.05).any():
            continue
        px = cv2.projectPoints(obj, rvec, tvec, k.matrix, k.distortion)[0].reshape(4, 2)
        px = px + rng.normal(0, 0.3, px.shape) * (len(out) % 2)
        out.append((size, px, len(out) % 3 == 0, rvec, tvec))
    return k, out


@pytest.mark.parametrize("distortion", [np.zeros(5), np.array([-0.2, 0.05, 0.001, -0.002, 0.01])])
def test_square_poses_equal_opencvs_ippe_square_on_random_views(distortion):
    k, views = _random_views(300, 3, distortion)
    poses = square_poses(np.stack([v[1] for v in views]), [v[0] for v in views], k, [v[2] for v in views])
    flip = np.diag([-1.0, 1.0, -1.0])
    compared = 0
    for (size, px, mirrored, rvec, tvec), pose in zip(views, poses):
        img = px[[1, 0, 3, 2]] if mirrored else px
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(marker_object_points(size), img.reshape(4, 1, 2), k.matrix, k.distortion,
                                                    flags=cv2.SOLVEPNP_IPPE_SQUARE)
        errs = np.ravel(errs)
        if abs(errs[0] - errs[1]) < 1e-6:
            continue  # a tie: either order is right
        compared += 1
        best, other = int(np.argmin(errs)), int(np.argmax(errs))
        for mine_r, mine_t, i in ((pose.rvec, pose.tvec, best), (pose.alternative_rvec, pose.alternative_tvec, other)):
            theirs = cv2.Rodrigues(rvecs[i])[0] @ (flip if mirrored else np.eye(3))
            np.testing.assert_allclose(cv2.Rodrigues(mine_r)[0], theirs, atol=1e-7)
            np.testing.assert_allclose(mine_t, tvecs[i].ravel(), atol=1e-8)
        assert pose.reprojection_error_px == pytest.approx(errs.min(), abs=1e-6)
        assert pose.ambiguity == pytest.approx(min(1.0, errs.min() / errs.max()), abs=1e-6)
        exact = cv2.projectPoints(marker_object_points(size), rvec, tvec, k.matrix, k.distortion)[0].reshape(4, 2)
        if not mirrored and not distortion.any() and np.all(px == exact):
            # noise-free corners, a pinhole camera: the true pose (with strong distortion at the
            # image edge OpenCV's iterative undistortion, its and ours, is some 10 um off)
            np.testing.assert_allclose(pose.tvec, tvec, atol=1e-6)
    assert compared >= 250


def test_the_compiled_rotation_vector_equals_rodrigues_at_zero_pi_and_between():
    from imarker.kernels import rotation_vector

    rng = np.random.default_rng(0)
    axes = [np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, -1.0, 0.0])] + list(rng.normal(0, 1, (20, 3)))
    for axis in axes:
        axis = axis / np.linalg.norm(axis)
        for angle in (0.0, 1e-9, 1e-4, 0.7, 2.0, np.pi - 1e-4, np.pi - 1e-8, np.pi):
            r = cv2.Rodrigues(axis * angle)[0]
            back = rotation_vector(r)
            np.testing.assert_allclose(cv2.Rodrigues(back)[0], r, atol=1e-7), (axis, angle)
            assert np.linalg.norm(back) == pytest.approx(angle, abs=1e-7)


def test_square_poses_check_their_input_and_give_nothing_for_no_markers():
    c = scenes.project(0.07, *scenes.pose_at(0.5))
    assert square_poses(np.zeros((0, 4, 2)), [], scenes.K) == []
    with pytest.raises(ImarkerError, match=r"corners must be a finite \(K, 4, 2\) array"):
        square_poses(c, [0.07], scenes.K)
    with pytest.raises(ImarkerError, match="sizes must be 2 positive side lengths in metres"):
        square_poses(np.stack([c, c]), [0.07], scenes.K)
    with pytest.raises(ImarkerError, match="sizes must be 1 positive side lengths"):
        square_poses(c[None], [0.0], scenes.K)
    with pytest.raises(ImarkerError, match="mirrored must give one flag per marker: 2 for 1 markers"):
        square_poses(c[None], [0.07], scenes.K, [True, False])
    with pytest.raises(ImarkerError, match="intrinsics must be a CameraIntrinsics"):
        square_poses(c[None], [0.07], scenes.K.matrix)  # type: ignore[arg-type]
    with pytest.raises(ImarkerError, match="no solution for the corners of marker 1"):
        square_poses(np.stack([c, np.zeros((4, 2))]), [0.07, 0.07], scenes.K)


def test_a_degenerate_quad_in_a_stream_loses_its_pose_only():
    # the pipeline's form (estimate_poses): None where there is no pose, the others posed
    c = scenes.project(0.07, *scenes.pose_at(0.5)).astype(np.float32)
    dets = [Detection(k, q, "DICT_ARUCO_ORIGINAL") for k, q in enumerate([c, np.zeros((4, 2), np.float32), c])]
    poses = [d.pose for d in estimate_poses(dets, scenes.K, default_size=0.07)]
    assert poses[1] is None and poses[0] is not None and poses[2] is not None
    np.testing.assert_allclose(poses[0].tvec, poses[2].tvec)


# ------------------------------------------------------------------------------- covariance
def _spread(img: np.ndarray, size: float, intr: CameraIntrinsics, sigma: float, n: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """(predicted std, observed std) of (rvec, tvec) over ``n`` draws of corner noise ``sigma``;
    the draws on the other IPPE branch (a flip, which the covariance does not describe) are left out."""
    rng = np.random.default_rng(rng)
    p0 = square_poses(img[None], [size], intr)
    from imarker.pose import pose_covariances

    cov = pose_covariances(img[None], [size], intr, p0, sigma)[0]
    poses = square_poses(img[None] + rng.normal(0, sigma, (n, 4, 2)), [size] * n, intr)
    x = np.array([np.r_[p.rvec, p.tvec] for p in poses])
    same_branch = np.linalg.norm(x[:, :3] - p0[0].rvec, axis=1) < 0.3
    assert same_branch.mean() > 0.8
    return np.sqrt(np.diag(cov)), x[same_branch].std(axis=0)


@pytest.mark.parametrize("distance, tilt, sigma", [(0.5, 30.0, 0.3), (1.0, 10.0, 0.3), (0.3, 55.0, 0.5), (2.0, 40.0, 0.2)])
def test_pose_covariance_predicts_the_spread_of_poses_over_simulated_corner_noise(distance, tilt, sigma):
    intr = CameraIntrinsics.from_fov(1024, 768, 60.0)
    rvec = np.array([np.pi + np.radians(tilt), 0.2, 0.1])
    img = cv2.projectPoints(marker_object_points(0.07), rvec, np.array([0.05, -0.03, distance]), intr.matrix, None)[0].reshape(4, 2)
    predicted, observed = _spread(img, 0.07, intr, sigma, 1500, rng=int(distance * 10 + tilt))
    ratio = predicted / observed
    assert np.all((ratio > 1 / 1.5) & (ratio < 1.5)), ratio


def test_pose_covariance_holds_through_lens_distortion():
    intr = CameraIntrinsics(scenes.K.matrix, np.array([-0.25, 0.08, 0.001, -0.001, 0.0]), scenes.K.width, scenes.K.height)
    rvec, tvec = np.array([np.pi + 0.5, -0.3, 0.0]), np.array([0.12, 0.08, 0.6])
    img = cv2.projectPoints(marker_object_points(0.08), rvec, tvec, intr.matrix, intr.distortion)[0].reshape(4, 2)
    predicted, observed = _spread(img, 0.08, intr, 0.4, 1500, rng=4)
    ratio = predicted / observed
    assert np.all((ratio > 1 / 1.5) & (ratio < 1.5)), ratio


def test_estimate_poses_attaches_covariances_scaled_by_the_corner_noise_and_json_carries_them():
    rvec, tvec = scenes.pose_at(0.5, 30.0, 0.0, (0.0, 0.0))
    det = Detection(7, scenes.project(0.1, rvec, tvec).astype(np.float32), "DICT_ARUCO_ORIGINAL")
    without = estimate_poses([det], scenes.K, {}, 0.1)[0].pose
    assert without.covariance is None and "covariance" not in without.to_dict()
    one = estimate_poses([det], scenes.K, {}, 0.1, corner_noise_px=0.1)[0].pose
    two = estimate_poses([det], scenes.K, {}, 0.1, corner_noise_px=0.2)[0].pose
    np.testing.assert_allclose(two.covariance, 4 * one.covariance, rtol=1e-9)
    assert np.all(np.linalg.eigvalsh(one.covariance) > 0)
    assert np.asarray(one.to_dict()["covariance"]).shape == (6, 6)


def test_estimate_poses_covariances_are_computed_on_first_read_and_equal_the_batch_ones(monkeypatch):
    import pickle

    import imarker.pose as pose_module

    dets = []
    for k, (yaw, x) in enumerate([(30.0, -0.1), (0.0, 0.0), (-20.0, 0.12)]):
        rvec, tvec = scenes.pose_at(0.6, yaw, 0.0, (x, 0.0))
        dets.append(Detection(k, scenes.project(0.08, rvec, tvec).astype(np.float32), "DICT_ARUCO_ORIGINAL"))
    calls = []
    real = pose_module.pose_covariances
    monkeypatch.setattr(pose_module, "pose_covariances", lambda *a, **k: calls.append(1) or real(*a, **k))
    got = estimate_poses(dets, scenes.K, {}, 0.08, corner_noise_px=0.2)
    assert calls == []  # nothing computed until a consumer reads a covariance
    covs = [d.pose.covariance for d in got]
    assert len(calls) == 1  # all the frame's markers in one pass
    corners = np.stack([d.corners for d in dets]).astype(np.float64)
    eager = real(corners, [0.08] * 3, scenes.K, [d.pose for d in got], 0.2)
    for c, e in zip(covs, eager):
        np.testing.assert_array_equal(c, e)
    again = pickle.loads(pickle.dumps(estimate_poses(dets, scenes.K, {}, 0.08, corner_noise_px=0.2)[1].pose))
    np.testing.assert_array_equal(again.covariance, eager[1])


def test_pose_covariances_reject_a_negative_noise():
    from imarker.pose import pose_covariances

    c = np.array([[[0, 0], [10, 0], [10, 10], [0, 10]]], np.float64) + 300
    p = square_poses(c, [0.05], scenes.K)
    with pytest.raises(ImarkerError, match="sigma_px must be"):
        pose_covariances(c, [0.05], scenes.K, p, -1.0)
