"""End-to-end pipeline tests per mode on rendered scenes with known corners and poses.

Tolerances: corners within 0.6 px (max over the four corners) on clean scenes, translation
within 1.5 % of the distance, rotation within 1.5 degrees (3 degrees for a fronto-parallel
marker, where the planar pose ambiguity turns 0.1 px of corner noise into degrees of tilt).
"""

from __future__ import annotations

import numpy as np
import pytest

import scenes as S
from imarker.config import PipelineConfig, with_overrides
from imarker.pipeline import Pipeline
from imarker.types import STAGES, Frame, FrameResult, ImarkerError, Polarization

CORNER_TOL_PX = 0.6
POSE_T_TOL = 0.015  # fraction of distance
POSE_R_TOL_DEG = 1.5


def _pipe(mode: str, **over) -> Pipeline:
    return Pipeline(with_overrides(PipelineConfig(), {"mode": mode, **over}), intrinsics=S.K)


def _rot_err_deg(rvec_a, rvec_b) -> float:
    import cv2

    ra, _ = cv2.Rodrigues(np.asarray(rvec_a, float))
    rb, _ = cv2.Rodrigues(np.asarray(rvec_b, float))
    c = (np.trace(ra.T @ rb) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


def _check(result: FrameResult, truth: S.Truth, corner_tol=CORNER_TOL_PX):
    r_tol = POSE_R_TOL_DEG * (2.0 if abs(truth.rvec[0] - np.pi) < 1e-9 and not truth.rvec[1:].any() else 1.0)
    assert not result.skipped, result.skipped
    ids = [d.id for d in result.detections]
    assert ids == [truth.id], ids
    d = result.detections[0]
    assert S.corner_error(d.corners, truth.corners) < corner_tol
    assert d.pose is not None
    dist = np.linalg.norm(truth.tvec)
    assert np.linalg.norm(d.pose.tvec - truth.tvec) < POSE_T_TOL * dist
    assert _rot_err_deg(d.pose.rvec, truth.rvec) < r_tol
    assert 0.0 <= d.pose.ambiguity <= 1.0
    assert d.pose.reprojection_error_px < 1.0


@pytest.mark.parametrize("angle", [0, 30, 55])
def test_printed_mode_decodes_with_accurate_pose(angle):
    img, truth = S.printed_scene(distance=0.45, angle=angle, roll=12, seed=angle)
    # this scene's grey levels are linear (no camera encoding): edges are located on them as they are
    _check(_pipe("printed", **{"recognition.edge_gamma": 1.0}).process(Frame(img)), truth)


@pytest.mark.parametrize("angle", [0, 30, 55])
def test_masking_mode_reveals_camouflaged_green_marker(angle):
    img, truth = S.masking_scene(distance=0.45, angle=angle, roll=0 if angle == 0 else -20, seed=angle)
    _check(_pipe("masking").process(Frame(img)), truth)


def test_masking_mode_with_explicit_hsv_bounds():
    img, truth = S.masking_scene(distance=0.5, angle=20)
    p = _pipe("masking", **{"reveal.masking.hsv_lower": (50, 100, 60), "reveal.masking.hsv_upper": (80, 255, 255)})
    _check(p.process(Frame(img)), truth)


def test_masking_mode_rejects_grey_frames():
    img, _ = S.uv_scene()
    with pytest.raises(ImarkerError, match="colour .*thresholding"):
        _pipe("masking").process(Frame(img))


@pytest.mark.parametrize("angle", [0, 30, 50])
def test_thresholding_mode_decodes_uv_marker_under_torch_hot_spot(angle):
    img, truth = S.uv_scene(distance=0.45, angle=angle, seed=angle, hotspot=True)
    _check(_pipe("thresholding").process(Frame(img)), truth)


def test_thresholding_mode_with_fixed_range():
    img, truth = S.uv_scene(distance=0.5, angle=20, hotspot=False)
    p = _pipe("thresholding", **{"reveal.thresholding.range": (0, 85)})
    _check(p.process(Frame(img)), truth)


def test_temporal_mode_decodes_both_transition_directions():
    frames, truth = S.temporal_frames(n=5, distance=0.45, angle=25)
    p = _pipe("temporal")
    results = [p.process(Frame(f, index=i)) for i, f in enumerate(frames)]
    assert results[0].skipped.startswith("first frame")
    for r in results[1:]:  # ON->OFF and OFF->ON alike
        _check(r, truth)


def test_temporal_mode_skips_undefined_frame_and_recovers():
    frames, truth = S.temporal_frames(n=7, distance=0.45, angle=20, undefined=(3,))
    p = _pipe("temporal")
    results = [p.process(Frame(f, index=i)) for i, f in enumerate(frames)]
    assert "undefined" in results[3].skipped
    # frame 4 has the same state as frame 2 (the last good reference): nothing to subtract
    assert results[4].skipped
    for i in (1, 2, 5, 6):
        _check(results[i], truth)


def test_temporal_mode_honours_source_polarization_flags():
    frames, truth = S.temporal_frames(n=4, distance=0.45)
    p = _pipe("temporal")
    states = [Polarization.ON, Polarization.OFF, Polarization.UNDEFINED, Polarization.ON]
    results = [p.process(Frame(f, index=i, polarization=s)) for i, (f, s) in enumerate(zip(frames, states))]
    assert "flagged" in results[2].skipped
    _check(results[1], truth)


def test_temporal_mode_compensates_camera_motion():
    frames, truth = S.temporal_frames(n=3, distance=0.45, shift=(1.5, -1.0))
    p = _pipe("temporal")
    results = [p.process(Frame(f, index=i)) for i, f in enumerate(frames)]
    assert results[2].info.get("aligned") is True
    d = results[2].detections
    assert [x.id for x in d] == [truth.id]
    moved = truth.corners + np.array([1.5 * 2, -1.0 * 2])
    assert S.corner_error(d[0].corners, moved) < 1.0


@pytest.mark.parametrize("mirrored", [True, False])
def test_spatial_mode_estimates_alignment_and_decodes(mirrored):
    first, second, truth, _h = S.dual_pair(distance=0.45, angle=20, mirrored=mirrored)
    p = _pipe("spatial")
    r = p.process(Frame(first, second=second))
    _check(r, truth)
    assert r.info["estimated"]["mirrored"] is mirrored
    # the cached homography is reused on the next frames
    for _ in range(3):
        _check(p.process(Frame(first, second=second)), truth)
    assert p.revealer.estimates == 1


def test_spatial_mode_uses_rig_file(tmp_path):
    from imarker.rig import RigCalibration, save_rig

    first, second, truth, h = S.dual_pair(distance=0.45, angle=10)
    rig = save_rig(RigCalibration(h, (S.W, S.H), (S.W, S.H), mirrored=True, gain_ratio=1.15), tmp_path / "rig.yaml")
    p = _pipe("spatial", **{"reveal.spatial.rig": str(rig)})
    r = p.process(Frame(first, second=second))
    _check(r, truth)
    assert p.revealer.estimates == 0


def test_spatial_mode_refuses_rig_of_other_size(tmp_path):
    from imarker.rig import RigCalibration, save_rig

    first, second, _, h = S.dual_pair()
    rig = save_rig(RigCalibration(h, (1280, 720), (1280, 720)), tmp_path / "rig.yaml")
    p = _pipe("spatial", **{"reveal.spatial.rig": str(rig)})
    with pytest.raises(ImarkerError, match="valid for 1280x720"):
        p.process(Frame(first, second=second))


def test_spatial_mode_needs_second_view():
    first, *_ = S.dual_pair()
    with pytest.raises(ImarkerError, match="pair of views"):
        _pipe("spatial").process(Frame(first))


def test_spatial_pair_of_different_sizes_is_an_error_or_resized():
    import cv2

    first, second, truth, _ = S.dual_pair(distance=0.45)
    small = cv2.resize(second, (S.W // 2, S.H // 2))
    with pytest.raises(ImarkerError, match="differ in size"):
        _pipe("spatial").process(Frame(first, second=small))
    r = _pipe("spatial", **{"reveal.spatial.resize_second": True}).process(Frame(first, second=cv2.resize(small, (S.W // 2, S.H // 2))))
    assert not r.skipped


def test_every_result_carries_the_five_stage_timings():
    img, _ = S.masking_scene()
    r = _pipe("masking").process(Frame(img, acquisition_ms=3.5))
    t = r.timings.to_dict()
    assert list(t) == list(STAGES)
    assert t["acquisition"] == 3.5
    assert all(v >= 0 for v in t.values()) and t["recognition"] > 0
    js = r.to_dict()
    assert set(js) >= {"frame", "source", "markers", "timings_ms"}


def test_no_intrinsics_gives_null_pose_and_one_warning(caplog):
    img, truth = S.printed_scene()
    p = Pipeline(with_overrides(PipelineConfig(), {"mode": "printed"}))
    with caplog.at_level("WARNING", logger="imarker"):
        r1 = p.process(Frame(img))
        p.process(Frame(img))
    assert r1.detections and r1.detections[0].pose is None
    assert sum("no camera intrinsics" in m for m in caplog.messages) == 1


def test_blank_frame_gives_empty_result_not_none():
    blank = np.full((S.H, S.W, 3), 128, np.uint8)
    for mode in ("masking", "thresholding", "printed"):
        r = _pipe(mode).process(Frame(blank))
        assert r.detections == [] and r.skipped == ""


def test_per_id_marker_sizes_scale_the_pose():
    img, truth = S.printed_scene(distance=0.5, size=0.07)
    p = _pipe("printed", **{"marker.sizes": {7: 0.14}})
    d = p.process(Frame(img)).detections[0]
    assert d.pose.tvec[2] == pytest.approx(2 * truth.tvec[2], rel=0.02)


def test_marker_ids_filter_and_uniform_code_rejection():
    img, truth = S.printed_scene(marker_id=1023, distance=0.45)
    assert _pipe("printed").process(Frame(img)).detections == []  # blob-like code rejected by default
    r = _pipe("printed", **{"marker.ids": [1023]}).process(Frame(img))
    assert [d.id for d in r.detections] == [1023]
    img, truth = S.printed_scene(marker_id=7)
    assert _pipe("printed", **{"marker.ids": [3]}).process(Frame(img)).detections == []


def test_update_changes_parameters_and_keeps_temporal_state():
    frames, truth = S.temporal_frames(n=3, distance=0.45)
    p = _pipe("temporal")
    p.process(Frame(frames[0]))
    p.update(with_overrides(p.config, {"marker.size": 0.14}))
    r = p.process(Frame(frames[1], index=1))
    assert not r.skipped  # reference frame survived the parameter change
    assert r.detections[0].pose.tvec[2] == pytest.approx(2 * truth.tvec[2], rel=0.03)


def test_keep_images_returns_revealed_and_detector_input():
    img, _ = S.masking_scene()
    r = Pipeline(with_overrides(PipelineConfig(), {"mode": "masking"}), keep_images=True).process(Frame(img))
    assert r.revealed.shape == img.shape[:2] and r.detector_input.shape == img.shape[:2]
    assert set(np.unique(r.detector_input)) <= {0, 255}


def test_per_frame_intrinsics_and_keep_images_override_the_pipelines_own_for_that_frame_only():
    img, truth = S.printed_scene()
    p = Pipeline(with_overrides(PipelineConfig(), {"mode": "printed"}))  # no intrinsics, no images kept
    r = p.process(Frame(img), intrinsics=S.K, keep_images=True)
    assert r.detections[0].pose is not None and r.revealed is not None and r.detector_input is not None
    r = p.process(Frame(img))
    assert r.detections[0].pose is None and r.revealed is None and p.intrinsics is None and not p.keep_images
    posed = _pipe("printed")
    r = posed.process(Frame(img), intrinsics=None)  # None: no pose for this frame
    assert r.detections[0].pose is None and posed.intrinsics is S.K
    with pytest.raises(ImarkerError, match="intrinsics must be CameraIntrinsics or None"):
        posed.process(Frame(img), intrinsics="camera.yaml")


def test_verbose_line_says_how_each_frame_was_revealed_without_the_pipeline_naming_modes(caplog):
    img, _ = S.masking_scene()
    with caplog.at_level("INFO", logger="imarker"):
        _pipe("masking").process(Frame(img, source="a.png"))
        _pipe("masking", **{"reveal.masking.hsv_lower": [40, 80, 40], "reveal.masking.hsv_upper": [80, 255, 255]}).process(Frame(img))
    lines = [m for m in caplog.messages if m.startswith("frame ")]
    assert lines[0].startswith("frame 0 a.png: mode masking, colour green (value ratio 0.75), threshold none, detector input binary")
    assert lines[0].endswith("; 1 marker(s) (ids 7)")
    assert "HSV (40, 80, 40)-(80, 255, 255)" in lines[1]  # the revealer describes itself (Revealer.describe)


def test_pipeline_rejects_non_frames_and_bad_config():
    with pytest.raises(ImarkerError, match="Frame"):
        _pipe("masking").process(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ImarkerError, match="PipelineConfig"):
        Pipeline({"mode": "masking"})  # type: ignore[arg-type]


def test_frame_result_reports_the_recognition_stage_parts_within_its_time():
    img, truth = S.printed_scene(distance=0.45, angle=20, seed=3)
    result = _pipe("printed").process(Frame(img))
    parts = result.info["recognition_ms"]
    assert set(parts) == {"candidates", "escalation", "refinement"}
    assert all(v >= 0 for v in parts.values())
    # the parts are inside the recognition stage, which also counts pose estimation
    assert sum(parts.values()) <= result.timings.recognition + 1e-6
    assert [d.id for d in result.detections] == [truth.id]
