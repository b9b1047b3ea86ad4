"""Pose tracking: flip rejection, frontal merging, constant-velocity filter, resets."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from imarker.geometry import rotation_angle_deg
from imarker.config import PipelineConfig, TrackingParams
from imarker.pipeline import Pipeline
from imarker.pose import estimate_pose
from imarker.sim import make_scene, render_sequence
from imarker.tracking import PoseTracker, branch_tilt, frontal_separation_deg, image_side_px, mean_rotation, select_solution
from imarker.types import CameraIntrinsics, Detection, Frame, ImarkerError, Pose

K = CameraIntrinsics.from_fov(640, 480, 60.0)
ON = TrackingParams(enabled=True)


def _corners(tilt_deg: float, distance=0.6, noise=0.0, rng=0, size=0.07) -> tuple[np.ndarray, np.ndarray]:
    r = cv2.Rodrigues(np.array([0.0, np.radians(tilt_deg), 0.0]))[0] @ cv2.Rodrigues(np.array([np.pi, 0.0, 0.0]))[0]
    h = size / 2
    obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], float)
    pts, _ = cv2.projectPoints(obj, cv2.Rodrigues(r)[0], np.array([0.0, 0.0, distance]), K.matrix, K.distortion)
    return pts.reshape(4, 2) + np.random.default_rng(rng).normal(0, noise, (4, 2)), r


def _pose(tilt_deg: float, distance=0.6, noise=0.0, rng=0) -> tuple[Pose, np.ndarray]:
    r = cv2.Rodrigues(np.array([0.0, np.radians(tilt_deg), 0.0]))[0] @ cv2.Rodrigues(np.array([np.pi, 0.0, 0.0]))[0]
    h = 0.035
    obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], float)
    pts, _ = cv2.projectPoints(obj, cv2.Rodrigues(r)[0], np.array([0.0, 0.0, distance]), K.matrix, K.distortion)
    pts = pts.reshape(4, 2) + np.random.default_rng(rng).normal(0, noise, (4, 2))
    return estimate_pose(pts, 0.07, K), r


def test_select_solution_takes_the_alternative_nearer_the_prediction():
    p, r_true = _pose(12.0, noise=0.4, rng=0)
    raw_alt = cv2.Rodrigues(p.alternative_rvec)[0]
    # predicted rotation = the alternative: it must be chosen whenever the pose is ambiguous enough
    params = TrackingParams(enabled=True, ambiguity_threshold=0.0, corner_noise_px=0.0)
    chosen, how = select_solution(p, raw_alt, params)
    assert how == "alternative"
    np.testing.assert_allclose(chosen.rvec, p.alternative_rvec)
    np.testing.assert_allclose(chosen.alternative_rvec, p.rvec)
    same, how = select_solution(p, p.rotation_matrix, params)
    assert how == "best" and same is p


def test_unambiguous_poses_pass_unchanged():
    p, _ = _pose(40.0)
    assert p.ambiguity < ON.ambiguity_threshold
    chosen, how = select_solution(p, np.eye(3), ON)
    assert how == "best" and chosen is p


def test_close_solutions_are_merged_to_their_mean():
    corners, r_true = _corners(0.0, noise=0.15, rng=3)
    p = estimate_pose(corners, 0.07, K)
    side = image_side_px(corners)
    sep = rotation_angle_deg(p.rotation_matrix, cv2.Rodrigues(p.alternative_rvec)[0])
    assert sep < ON.frontal_margin * frontal_separation_deg(side, ON.corner_noise_px)
    for prediction in (None, p.rotation_matrix):  # frontal within noise: the mean, whatever the prediction
        chosen, how = select_solution(p, prediction, ON, side_px=side)
        assert how == "merged"
        assert rotation_angle_deg(chosen.rotation_matrix, r_true) < 0.3 * rotation_angle_deg(p.rotation_matrix, r_true)
    assert select_solution(p, None, ON)[1] == "best"  # no image size: no frontal test


def test_frontal_separation_matches_monte_carlo():
    """The IPPE pair of a face-on square with noisy corners is 4 sqrt(noise / side) rad apart:
    Monte Carlo median 0.92x, 95th percentile 1.30x (the default frontal_margin)."""
    seps, side = [], None
    for k in range(300):
        corners, _ = _corners(0.0, noise=0.25, rng=k)
        p = estimate_pose(corners, 0.07, K)
        seps.append(rotation_angle_deg(p.rotation_matrix, cv2.Rodrigues(p.alternative_rvec)[0]))
        side = image_side_px(_corners(0.0)[0])
    expected = frontal_separation_deg(side, 0.25)
    assert 0.85 < np.median(seps) / expected < 1.0
    assert 1.2 < np.percentile(seps, 95) / expected < 1.4
    # a real 20 deg tilt is far outside it: not merged
    corners, _ = _corners(20.0, noise=0.25, rng=0)
    p = estimate_pose(corners, 0.07, K)
    params = TrackingParams(enabled=True, ambiguity_threshold=0.0)
    assert select_solution(p, p.rotation_matrix, params, image_side_px(corners))[1] != "merged"


def test_image_side_px_is_a_squares_side():
    sq = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    assert image_side_px(sq) == pytest.approx(10.0)
    assert image_side_px(np.concatenate([sq, sq + 30])) == pytest.approx(np.sqrt(40 * 40 - 2 * 30 * 30 / 2))
    with pytest.raises(ImarkerError, match="at least 3"):
        image_side_px(sq[:2])
    with pytest.raises(ImarkerError, match="side_px"):
        frontal_separation_deg(0.0, 0.2)
    with pytest.raises(ImarkerError, match="corner_noise_px"):
        frontal_separation_deg(50.0, float("nan"))


def test_select_solution_rejects_bad_input():
    with pytest.raises(ImarkerError, match="Pose"):
        select_solution("pose", None, ON)  # type: ignore[arg-type]
    p, _ = _pose(0.0)
    with pytest.raises(ImarkerError, match="3, 3"):
        select_solution(p, np.eye(4), ON)
    with pytest.raises(ImarkerError, match="at least one"):
        mean_rotation([])
    with pytest.raises(ImarkerError, match="TrackingParams"):
        PoseTracker({"enabled": True})  # type: ignore[arg-type]
    with pytest.raises(ImarkerError, match="side_px"):
        select_solution(p, None, ON, side_px=-1.0)
    with pytest.raises(ImarkerError, match="branch"):
        select_solution(p, None, ON, side_px=50.0, branch=np.array([1.0, np.nan, 0.0]))
    with pytest.raises(ImarkerError, match="alternative"):
        branch_tilt(Pose(p.rvec, p.tvec, 0.1, 0.0))
    for bad in ({"evidence_ratio": -1.0}, {"evidence_frames": 0.0}, {"evidence_min_frames": 0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            TrackingParams(enabled=True, **bad)


def test_branch_picks_the_solution_tilted_along_it_inside_the_frontal_test():
    corners, _ = _corners(0.0, noise=0.15, rng=3)
    p = estimate_pose(corners, 0.07, K)
    v = branch_tilt(p)
    np.testing.assert_allclose(branch_tilt(Pose(p.alternative_rvec, p.alternative_tvec, 0.1, p.ambiguity, p.rvec, p.tvec)),
                               -v, atol=1e-6)  # the mirror solution tilts the other way
    same, how = select_solution(p, None, ON, side_px=image_side_px(corners), branch=v)
    assert how == "evidence" and same is p
    other, how = select_solution(p, None, ON, side_px=image_side_px(corners), branch=-v)
    assert how == "evidence"
    np.testing.assert_allclose(other.rvec, p.alternative_rvec)


def test_filter_smooths_a_static_pose_and_resets_on_a_jump():
    tr = PoseTracker(TrackingParams(enabled=True, ambiguity_threshold=1.0))
    p0, r_true = _pose(30.0)
    rng = np.random.default_rng(0)
    raw_err, trk_err = [], []
    for k in range(40):
        t = np.array([0.0, 0.0, 0.6]) + rng.normal(0, 0.002, 3)
        p = Pose(p0.rvec, t, 0.1, 0.0)
        out = tr.update("m", p, k / 30.0)
        raw_err.append(np.linalg.norm(t - [0, 0, 0.6]))
        trk_err.append(np.linalg.norm(out.tvec - [0, 0, 0.6]))
    assert np.mean(trk_err[10:]) < 0.7 * np.mean(raw_err[10:])
    jumped = tr.update("m", Pose(p0.rvec, np.array([0.2, 0.0, 0.6]), 0.1, 0.0), 40 / 30.0)
    assert tr.resets == 1
    np.testing.assert_allclose(jumped.tvec, [0.2, 0.0, 0.6])


def test_filter_follows_constant_velocity_without_lag():
    tr = PoseTracker(TrackingParams(enabled=True, alpha=0.3, beta=0.1))
    p0, _ = _pose(30.0)
    for k in range(60):
        t = np.array([0.1 * k / 30.0, 0.0, 0.6])
        out = tr.update("m", Pose(p0.rvec, t, 0.1, 0.0), k / 30.0)
    assert np.linalg.norm(out.tvec - t) < 0.001  # lag below 1 mm at 0.1 m/s after 2 s


def test_tracker_restarts_after_a_gap_and_on_time_going_back():
    tr = PoseTracker(TrackingParams(enabled=True, max_gap_s=0.2))
    p0, _ = _pose(30.0)
    tr.update("m", p0, 0.0)
    later = Pose(p0.rvec, p0.tvec + [0.01, 0, 0], 0.1, 0.0)
    np.testing.assert_allclose(tr.update("m", later, 1.0).tvec, later.tvec)  # gap: the raw pose again
    np.testing.assert_allclose(tr.update("m", p0, 0.5).tvec, p0.tvec)  # time went back: restart
    with pytest.raises(ImarkerError, match="timestamp"):
        tr.update("m", p0, float("nan"))


def test_track_fills_tracked_pose_and_skips_duplicates():
    p0, _ = _pose(30.0)
    c = np.zeros((4, 2), np.float32)
    dets = [Detection(1, c, "d", pose=p0), Detection(2, c, "d", pose=p0), Detection(2, c, "d", pose=p0), Detection(3, c, "d")]
    out, bundles = PoseTracker(ON).track(dets, [], 0.0)
    assert out[0].tracked_pose is not None and out[1].tracked_pose is None and out[3].tracked_pose is None
    assert bundles == [] and "tracked_pose" in out[0].to_dict() and "tracked_pose" not in out[3].to_dict()


def _raw_and_tracked_rotation_errors(pipe: Pipeline, scene, frames: int = 20) -> tuple[list[float], list[float]]:
    """Per detection over ``frames`` rendered frames: the raw and the tracked pose's rotation error, deg."""
    raw, tracked = [], []
    for r in render_sequence(scene, frames, rng=1):
        res = pipe.process(Frame(r.image, index=r.truth.index, timestamp=r.truth.timestamp))
        r_true = cv2.Rodrigues(r.truth.markers[0].rvec)[0]
        for d in res.detections:
            raw.append(rotation_angle_deg(d.pose.rotation_matrix, r_true))
            tracked.append(rotation_angle_deg(d.tracked_pose.rotation_matrix, r_true))
    return raw, tracked


@pytest.mark.parametrize("mode,setup,distance,size", [("masking", "static", 0.6, 0.07), ("printed", "printed", 0.7, 0.05)])
def test_tracking_brings_the_0_deg_rotation_error_below_1_deg(mode, setup, distance, size):
    """Simulated static marker at 0 deg (1 px/frame camera jitter), 20 frames: raw median rotation
    error ~5 deg (the IPPE pair straddles the truth), tracked ~0.1 deg (the pair is within the
    separation corner noise gives a face-on marker: merged)."""
    scene = make_scene(setup, width=640, height=480, distance=distance, size=size, angle=0.0, markers=1, motion=1.0)
    pipe = Pipeline(PipelineConfig(mode=mode, marker={"size": size}, tracking={"enabled": True}), intrinsics=scene.camera.intrinsics())
    raw, tracked = _raw_and_tracked_rotation_errors(pipe, scene)
    assert len(raw) >= 18
    assert np.median(tracked) < 1.0 < np.median(raw)


def test_a_still_5_deg_tilt_is_tracked_no_worse_than_raw():
    """Simulated masking marker (7 cm, 0.6 m, 54 px) held at 5 deg, 20 frames: its IPPE pair lies
    within the frontal test (merged alone: 5.0 deg off), but the true solution fits better frame
    after frame, the branch evidence picks it after evidence_min_frames, and the tracked median
    is no worse than the raw one (benchmarks/flip_sequences.py, 3 seeds x 30 frames: raw 1.44,
    tracked 0.96, merged only 5.00)."""
    scene = make_scene("static", width=640, height=480, distance=0.6, size=0.07, angle=5.0, markers=1, motion=1.0)
    pipe = Pipeline(PipelineConfig(mode="masking", marker={"size": 0.07}, tracking={"enabled": True}),
                    intrinsics=scene.camera.intrinsics())
    raw, tracked = _raw_and_tracked_rotation_errors(pipe, scene)
    assert len(raw) >= 18
    assert np.median(tracked) < np.median(raw) + 0.3, (np.median(tracked), np.median(raw))
    assert np.median(tracked[8:]) < 3.0  # not the 5 deg of a merge


REAL = __import__("pathlib").Path(__file__).resolve().parents[2] / "shared" / "real-printed" / "pupil-rotation"


def test_real_turntable_steps_are_10_deg_and_never_flip():
    """pupil-rotation: one 36h11 tag turned -70..70 deg in 10 deg steps; consecutive tracked poses
    differ by the 10 deg step (a flip would show as 20-40 deg), the bearing to the tag matches the
    stated position (0.30, 0, 0.05) m within 5 deg."""
    if not REAL.is_dir():
        pytest.skip(f"{REAL} not present")
    import yaml

    info = yaml.safe_load((REAL / "test_info.yaml").read_text())["rotation_test"]
    k = CameraIntrinsics(np.array(info["K"]).reshape(3, 3), np.zeros(5), info["width"], info["height"])
    files = sorted(info["files"], key=lambda f: int(f.rsplit("_", 1)[1][:-4]))
    # flip rejection only: the constant-velocity filter is for video, not 10 deg steps
    cfg = PipelineConfig(mode="printed", marker={"dictionary": "apriltag_36h11", "size": 0.065},
                         tracking={"enabled": True, "filter": False})
    pipe = Pipeline(cfg, intrinsics=k)
    rots, steps, bearings = [], [], []
    for n, f in enumerate(files):
        dets = pipe.process(Frame(cv2.imread(str(REAL / f)), index=n, timestamp=n / 10.0)).detections
        assert [d.id for d in dets] == [76]
        rots.append(dets[0].tracked_pose.rotation_matrix)
        t = dets[0].pose.tvec
        bearings.append(np.degrees(np.arccos(t @ [0, -0.05, 0.30] / np.linalg.norm(t) / np.linalg.norm([0, -0.05, 0.30]))))
    steps = [rotation_angle_deg(a, b) for a, b in zip(rots, rots[1:])]
    assert 8.0 < np.median(steps) < 12.0 and max(steps) < 16.0, np.round(steps, 1)
    assert max(bearings) < 5.0


def test_a_marker_turning_through_face_on_never_locks_onto_the_mirror_branch():
    """Synthetic corners (0.2 px noise) of a 7 cm marker at 0.6 m turning -30..30 deg at 4 deg/frame:
    near face-on the pair is merged (the track's tilt direction is lost), so on the way out the
    prediction is as near both mirror solutions and must not pick one; a wrong pick would follow
    the mirror branch (20-60 deg off) while the ambiguity stays high."""
    worst = []
    for seed in range(5):
        tr = PoseTracker(ON)
        errs = []
        for k, tilt in enumerate(np.linspace(-30, 30, 16)):
            corners, r_true = _corners(float(tilt), noise=0.2, rng=100 * seed + k)
            out = tr.update("m", estimate_pose(corners, 0.07, K), k / 30.0, image_side_px(corners))
            errs.append(rotation_angle_deg(out.rotation_matrix, r_true))
        worst.append(max(errs))
    assert max(worst) < 12.0, np.round(worst, 1)
