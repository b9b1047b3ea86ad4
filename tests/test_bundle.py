"""Marker maps: layouts (YAML, apriltag_ros, OpenCV boards), bundle pose, outliers, calibration."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml

from imarker.bundle import (
    BundlePose,
    MapMember,
    MarkerMap,
    calibrate_map,
    estimate_bundle_poses,
    load_maps,
    map_from_board,
    maps_from_apriltag_ros,
    maps_from_dict,
    save_maps,
)
from imarker.config import MapParams, PipelineConfig
from imarker.geometry import rotation_angle_deg
from imarker.pipeline import Pipeline
from imarker.pose import estimate_pose
from imarker.sim import render_frame
from imarker.sim.scene import bundle_layout, bundle_pose_of, make_bundle_scene
from imarker.types import CameraIntrinsics, Detection, Frame, ImarkerError

K = CameraIntrinsics.from_fov(640, 480, 60.0)


def _t(rvec, tvec) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0]
    t[:3, 3] = tvec
    return t


def _facing(distance=0.7, tilt_deg=0.0) -> np.ndarray:
    r = cv2.Rodrigues(np.array([0.0, np.radians(tilt_deg), 0.0]))[0] @ cv2.Rodrigues(np.array([np.pi, 0.0, 0.0]))[0]
    return _t(cv2.Rodrigues(r)[0], [0.0, 0.0, distance])


def _detections(mmap: MarkerMap, t_cam_bundle: np.ndarray, noise_px=0.3, rng=0, shift: dict | None = None) -> list[Detection]:
    """Members' projected corners under a known bundle pose plus Gaussian noise (px)."""
    rng = np.random.default_rng(rng)
    rvec = cv2.Rodrigues(t_cam_bundle[:3, :3])[0]
    out = []
    for m in mmap.members:
        pts, _ = cv2.projectPoints(m.corners(), rvec, t_cam_bundle[:3, 3], K.matrix, K.distortion)
        pts = pts.reshape(4, 2) + rng.normal(0, noise_px, (4, 2))
        if shift and m.id in shift:
            pts = pts + np.asarray(shift[m.id])
        out.append(Detection(m.id, pts.astype(np.float32), "DICT_ARUCO_ORIGINAL"))
    return out


PLANE = maps_from_dict(bundle_layout("plane", markers=4, size=0.05, spacing=1.6))[0]


# ------------------------------------------------------------------------------------- layouts
def test_yaml_layout_round_trips(tmp_path):
    p = tmp_path / "map.yaml"
    save_maps(p, [PLANE])
    back = load_maps(p)[0]
    assert back.name == PLANE.name and back.ids == PLANE.ids
    for a, b in zip(back.members, PLANE.members):
        np.testing.assert_allclose(a.corners(), b.corners(), atol=1e-9)


def test_apriltag_ros_tag_bundles_import_places_members():
    data = yaml.safe_load("""
tag_bundles:
  - name: door
    layout:
      - {id: 0, size: 0.1, x: 0.0, y: 0.0, z: 0.0, qw: 1.0, qx: 0.0, qy: 0.0, qz: 0.0}
      - {id: 4, size: 0.1, x: 0.3, y: 0.0, z: 0.0, qw: 0.7071068, qx: 0.0, qy: 0.0, qz: 0.7071068}
""")
    m = maps_from_apriltag_ros(data["tag_bundles"])[0]
    assert m.name == "door" and m.frame == "door" and m.ids == [0, 4]
    # member 4 is turned 90 deg about z: its top-left corner (-0.05, 0.05) goes to (-0.05, -0.05) + (0.3, 0)
    np.testing.assert_allclose(m.member(4).corners()[0], [0.25, -0.05, 0.0], atol=1e-6)
    assert maps_from_dict(data)[0].ids == [0, 4]


def test_grid_board_map_matches_opencv_object_points():
    m = map_from_board("grid:3x2:0.04:0.01:DICT_4X4_50:5")
    board = cv2.aruco.GridBoard((3, 2), 0.04, 0.01, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), np.arange(5, 11))
    assert m.ids == list(range(5, 11))
    for mid, obj in zip(board.getIds().reshape(-1), board.getObjPoints()):
        np.testing.assert_allclose(m.member(int(mid)).corners(), np.asarray(obj).reshape(4, 3), atol=1e-6)
    assert m.member(5).size == pytest.approx(0.04)


def test_charuco_board_map_has_every_marker():
    m = map_from_board("charuco:5x7:0.04:0.02:DICT_6X6_250")
    assert len(m.members) == 17 and all(mm.size == pytest.approx(0.02) for mm in m.members)


@pytest.mark.parametrize(
    "data, match",
    [
        ({"bundles": [{"name": "a", "layout": []}]}, "no members"),
        ({"bundles": [{"name": "a", "layout": [{"id": 1, "size": 0.1}, {"id": 1, "size": 0.1}]}]}, "unique"),
        ({"bundles": [{"name": "a", "layout": [{"id": 1}]}]}, "no 'size'"),
        ({"bundles": [{"name": "a", "layout": [{"id": 1, "size": 0.1, "w": 2}]}]}, "unknown layout keys"),
        ({"bundles": [{"name": "a", "layout": [{"id": 1, "size": -0.1}]}]}, "positive"),
        ({"markers": []}, "needs a 'bundles' list"),
    ],
)
def test_bad_layouts_are_rejected_with_the_reason(data, match):
    with pytest.raises(ImarkerError, match=match):
        maps_from_dict(data)


def test_load_maps_names_missing_file(tmp_path):
    with pytest.raises(ImarkerError, match="not found"):
        load_maps(tmp_path / "nope.yaml")
    with pytest.raises(ImarkerError, match="board .* not understood"):
        map_from_board("grid:3x2:0.04")


# ---------------------------------------------------------------------------------- the pose
def test_bundle_pose_recovers_the_true_pose_from_noisy_corners():
    truth = _facing(0.7, 20.0)
    bp = estimate_bundle_poses(_detections(PLANE, truth, noise_px=0.1), [PLANE], K)[0]
    assert isinstance(bp, BundlePose) and bp.members == tuple(PLANE.ids) and bp.rejected == ()
    assert rotation_angle_deg(bp.pose.rotation_matrix, truth[:3, :3]) < 0.5
    assert np.linalg.norm(bp.pose.tvec - truth[:3, 3]) < 0.002
    assert bp.pose.reprojection_error_px < 0.3
    sd = np.sqrt(np.diag(bp.covariance))
    assert np.all(np.isfinite(sd)) and sd[5] < 0.005  # depth standard deviation, m
    assert json.loads(json.dumps(bp.to_dict()))["members"] == PLANE.ids


def test_bundle_rotation_error_is_well_below_the_best_single_member_at_0_deg():
    """0.1 px corner noise, 5 cm members 8 cm apart at 0.7 m: medians 0.70 deg vs 1.53 deg."""
    truth = _facing(0.7, 0.0)
    b_err, s_best = [], []
    for seed in range(20):
        dets = _detections(PLANE, truth, noise_px=0.1, rng=seed)
        bp = estimate_bundle_poses(dets, [PLANE], K)[0]
        b_err.append(rotation_angle_deg(bp.pose.rotation_matrix, truth[:3, :3]))
        singles = []
        for d in dets:
            p = estimate_pose(d.corners, 0.05, K)
            t_b = _t(p.rvec, p.tvec) @ np.linalg.inv(PLANE.member(d.id).matrix)
            singles.append(rotation_angle_deg(t_b[:3, :3], truth[:3, :3]))
        s_best.append(min(singles))
    assert np.median(b_err) < 0.6 * np.median(s_best)


def _inset(dets: list[Detection], px: float) -> list[Detection]:
    """Every member's corners moved ``px`` towards its centre (a corner detector's common bias)."""
    out = []
    for d in dets:
        c = d.corners.astype(np.float64)
        v = c - c.mean(axis=0)
        out.append(Detection(d.id, (c - px * v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32), d.dictionary))
    return out


@pytest.mark.parametrize("tilt", [0.0, 25.0])
def test_corner_offset_fit_removes_the_depth_bias_of_inset_corners(tilt):
    """Corners 0.3 px inside the outline (0.05 px noise): every member looks 0.6 % farther (4 mm at
    0.7 m); the plain bundle pose, held by the members' spacing, is still about 2 mm too far.
    Fitting one common offset removes it."""
    truth = _facing(0.7, tilt)
    plain, fitted = [], []
    for seed in range(5):
        dets = _inset(_detections(PLANE, truth, noise_px=0.05, rng=seed), 0.3)
        plain.append(estimate_bundle_poses(dets, [PLANE], K, MapParams(corner_offset=False))[0].pose.tvec[2] - truth[2, 3])
        fitted.append(estimate_bundle_poses(dets, [PLANE], K)[0].pose.tvec[2] - truth[2, 3])
    assert np.median(plain) > 0.0015, plain
    assert abs(np.median(fitted)) < 0.25 * np.median(plain), fitted


def test_corner_offset_fit_costs_little_without_an_offset():
    truth = _facing(0.7, 10.0)
    plain, fitted = [], []
    for seed in range(10):
        dets = _detections(PLANE, truth, noise_px=0.1, rng=seed)
        plain.append(np.linalg.norm(estimate_bundle_poses(dets, [PLANE], K, MapParams(corner_offset=False))[0].pose.tvec - truth[:3, 3]))
        fitted.append(np.linalg.norm(estimate_bundle_poses(dets, [PLANE], K)[0].pose.tvec - truth[:3, 3]))
    assert np.median(fitted) < 2.5 * np.median(plain) and np.median(fitted) < 0.003


def test_a_displaced_member_is_rejected_as_an_outlier():
    truth = _facing(0.7, 15.0)
    dets = _detections(PLANE, truth, noise_px=0.1, shift={12: (6.0, -4.0)})
    bp = estimate_bundle_poses(dets, [PLANE], K)[0]
    assert bp.rejected == (12,) and 12 not in bp.members
    assert rotation_angle_deg(bp.pose.rotation_matrix, truth[:3, :3]) < 1.0
    kept = estimate_bundle_poses(dets, [PLANE], K, MapParams(outlier_px=50.0))[0]
    assert kept.rejected == () and kept.pose.reprojection_error_px > bp.pose.reprojection_error_px


def test_no_visible_member_gives_no_bundle_and_foreign_ids_are_ignored():
    assert estimate_bundle_poses([], [PLANE], K) == []
    other = Detection(99, np.array([[0, 0], [10, 0], [10, 10], [0, 10]], np.float32), "d")
    assert estimate_bundle_poses([other], [PLANE], K) == []
    dets = _detections(PLANE, _facing(), rng=1)[:1]
    assert estimate_bundle_poses(dets, [PLANE], K, MapParams(min_members=2)) == []


def test_estimate_bundle_poses_rejects_bad_arguments():
    with pytest.raises(ImarkerError, match="CameraIntrinsics"):
        estimate_bundle_poses([], [PLANE], None)  # type: ignore[arg-type]
    with pytest.raises(ImarkerError, match="list of MarkerMap"):
        estimate_bundle_poses([], PLANE, K)  # type: ignore[arg-type]


def test_single_member_bundle_keeps_the_flip_as_alternative():
    one = MarkerMap("one", (MapMember(3, 0.05, np.zeros(3), np.zeros(3)),))
    d = _detections(one, _facing(0.7, 2.0), rng=3)
    bp = estimate_bundle_poses(d, [one], K)[0]
    assert bp.pose.alternative_rvec is not None and bp.pose.ambiguity > 0.2


# -------------------------------------------------------------------------------- calibration
def test_calibrate_map_recovers_a_box_layout():
    box = maps_from_dict(bundle_layout("box", markers=3, size=0.05, spacing=1.6))[0]
    views = []
    rng = np.random.default_rng(5)
    for k in range(12):
        base = _facing(0.6, 0.0)
        turn = cv2.Rodrigues(np.array([np.radians(20 + 3 * k), np.radians(-40 + 4 * k), 0.0]))[0]
        base[:3, :3] = base[:3, :3] @ turn
        views.append(_detections(box, base, noise_px=0.2, rng=int(rng.integers(1 << 30))))
    cal = calibrate_map(views, K, {-1: 0.05}, name="box", reference_id=box.ids[0])
    # 0.2 px noise: residual 0.23 px, members within 0.3 mm of the truth (bundle frame = the reference member)
    assert cal.residual_px < 0.3 and cal.frames_used == 12 and cal.observations == {i: 12 for i in box.ids}
    to_ref = np.linalg.inv(box.member(box.ids[0]).matrix)
    for m in box.members:
        true_corners = m.corners() @ to_ref[:3, :3].T + to_ref[:3, 3]
        np.testing.assert_allclose(cal.map.member(m.id).corners(), true_corners, atol=0.001)


def test_calibrate_map_needs_members_seen_together():
    with pytest.raises(ImarkerError, match="two or more"):
        calibrate_map([_detections(PLANE, _facing())[:1]], K, {-1: 0.05})


# ------------------------------------------------------------------------------- simulation
def test_simulated_plane_bundle_beats_its_median_member_in_the_pipeline(tmp_path):
    """A rendered 4-member plane bundle at 10 deg, one frame: the bundle's rotation error is below
    half the median member's, its translation error below the median member's. (Seeds 0-2: 0.16-0.21
    deg against members 0.9-4.7 deg; the oracle best member, 0.9 deg here, is not beaten on every
    single frame once corners improve: with edge-centroid corners the members were 0.2-2.4 deg and
    the bundle 0.39-0.42 deg.)"""
    kw = dict(markers=4, size=0.05, spacing=1.6)
    scene = make_bundle_scene("plane", setup="printed", width=640, height=480, distance=0.7, angle=10, **kw)
    layout = bundle_layout("plane", **kw)
    p = tmp_path / "map.yaml"
    p.write_text(yaml.safe_dump({"bundles": [layout]}))
    truth = bundle_pose_of(scene, layout)
    cfg = PipelineConfig(mode="printed", marker={"size": 0.05}, map={"file": str(p)})
    pipe = Pipeline(cfg, intrinsics=scene.camera.intrinsics())
    img, ft = render_frame(scene, rng=2)
    res = pipe.process(Frame(img))
    assert len(res.bundles) == 1 and sorted(res.bundles[0].members) == layout_ids(layout)
    bundle = res.bundles[0].pose
    by_id = {m.id: m for m in ft.markers}
    member_rot = [rotation_angle_deg(d.pose.rotation_matrix, cv2.Rodrigues(by_id[d.id].rvec)[0]) for d in res.detections]
    member_tr = [np.linalg.norm(d.pose.tvec - np.asarray(by_id[d.id].tvec)) for d in res.detections]
    assert rotation_angle_deg(bundle.rotation_matrix, truth[:3, :3]) < 0.5 * np.median(member_rot)
    assert np.linalg.norm(bundle.tvec - truth[:3, 3]) < np.median(member_tr)
    assert "bundles" in res.to_dict()


def layout_ids(layout: dict) -> list[int]:
    return sorted(e["id"] for e in layout["layout"])


def test_calibrate_bundle_command_writes_a_map_detect_reads(tmp_path):
    """Box of 3 members, edge 8 cm, 5 frames of a moving camera: members within 1 cm of the truth."""
    import os
    import subprocess
    import sys

    out = tmp_path / "box.yaml"
    sim = "sim:setup=printed,bundle=box,size=0.05,width=480,height=360,path=arc,sweep=30,frames=5"
    r = subprocess.run([sys.executable, "-m", "imarker", "calibrate", "bundle", sim, "--mode", "printed", "--marker-size", "0.05",
                        "--out", str(out), "--reference", "10", "--json"], capture_output=True, text=True, timeout=300,
                       env=os.environ.copy())
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["residual_px"] < 0.5 and res["frames_used"] == 5
    got = load_maps(out)[0]
    box = maps_from_dict(bundle_layout("box", markers=3, size=0.05, spacing=1.6))[0]
    to_ref = np.linalg.inv(box.member(10).matrix)
    for m in box.members:
        np.testing.assert_allclose(got.member(m.id).corners(), m.corners() @ to_ref[:3, :3].T + to_ref[:3, 3], atol=0.01)
    bad = subprocess.run([sys.executable, "-m", "imarker", "calibrate", "bundle", sim, "--out", str(out), "--ids", "a,b"],
                         capture_output=True, text=True, timeout=300, env=os.environ.copy())
    assert bad.returncode == 2 and bad.stderr.strip().startswith("error: --ids")


def test_draw_bundles_outlines_members_and_draws_axes():
    from imarker.drawing import draw_bundles

    truth = _facing(0.7, 15.0)
    dets = _detections(PLANE, truth, noise_px=0.1, shift={12: (6.0, -4.0)})
    bp = estimate_bundle_poses(dets, [PLANE], K)
    img = np.full((480, 640), 200, np.uint8)
    out = draw_bundles(img, bp, dets, K)
    assert out.shape == (480, 640, 3) and img.max() == 200  # a copy
    cyan = np.all(out == (255, 255, 0), axis=2)
    magenta = np.all(out == (255, 0, 255), axis=2)
    c11 = dets[1].corners.mean(axis=0).astype(int)
    assert cyan.sum() > 100 and magenta.sum() > 20  # used members cyan, the rejected one magenta
    assert not cyan[c11[1], c11[0]]  # outlines, not fills
    assert np.array_equal(draw_bundles(img, [], dets, K), np.dstack([img] * 3))
    with pytest.raises(ImarkerError, match="axis_length"):
        draw_bundles(img, bp, dets, K, axis_length=0)


def test_bundle_covariance_with_the_corner_noise_predicts_the_spread_of_bundle_poses():
    """Compared as position and rotation about the camera axes (ROS's layout): a face-on bundle's
    rotation vector is near pi, where its components wrap."""
    from imarker.rosmsg.convert import ros_pose_covariance

    truth = _facing(0.7, 25.0)
    poses, sds = [], []
    for seed in range(300):
        bp = estimate_bundle_poses(_detections(PLANE, truth, noise_px=0.3, rng=seed), [PLANE], K, corner_noise_px=0.3)[0]
        turn = cv2.Rodrigues(bp.pose.rotation_matrix @ truth[:3, :3].T)[0].reshape(3)
        poses.append(np.r_[bp.pose.tvec, turn])
        sds.append(np.sqrt(np.diag(np.reshape(ros_pose_covariance(bp.covariance, bp.pose.rvec), (6, 6)))))
    ratio = np.median(sds, axis=0) / np.std(poses, axis=0)
    assert np.all((ratio > 1 / 1.5) & (ratio < 1.5)), ratio


def test_a_one_member_bundle_is_no_surer_than_its_marker_under_the_corner_noise():
    from imarker.pose import estimate_poses
    from imarker.rosmsg.convert import ros_pose_covariance

    one = MarkerMap("one", (MapMember(3, 0.05, np.zeros(3), np.zeros(3)),))
    d = _detections(one, _facing(0.7, 30.0), noise_px=0.0, rng=3)  # exact corners: zero residual
    assert np.all(np.diag(estimate_bundle_poses(d, [one], K)[0].covariance) < 1e-12)
    bp = estimate_bundle_poses(d, [one], K, corner_noise_px=0.3)[0]
    pose = estimate_poses(d, K, {3: 0.05}, corner_noise_px=0.3)[0].pose
    bundle = np.reshape(ros_pose_covariance(bp.covariance, bp.pose.rvec), (6, 6))
    marker = np.reshape(ros_pose_covariance(pose.covariance, pose.rvec), (6, 6))
    np.testing.assert_allclose(np.sqrt(np.diag(bundle)), np.sqrt(np.diag(marker)), rtol=0.1)
