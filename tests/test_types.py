"""Unit tests of imarker.types: conventions, validation and serialisation of the shared types."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from imarker.types import (
    STAGES,
    CameraIntrinsics,
    Detection,
    Frame,
    FrameResult,
    ImarkerError,
    Mode,
    Polarization,
    Pose,
    StageTimings,
)


def test_imarker_error_is_a_value_error():
    assert issubclass(ImarkerError, ValueError)


@pytest.mark.parametrize(
    "text, mode", [("masking", Mode.MASKING), ("  Temporal ", Mode.TEMPORAL), ("SPATIAL", Mode.SPATIAL), (Mode.PRINTED, Mode.PRINTED)]
)
def test_mode_parse_is_case_insensitive(text, mode):
    assert Mode.parse(text) is mode


def test_mode_parse_unknown_lists_valid_modes():
    with pytest.raises(ImarkerError, match=r"mode must be one of masking, thresholding, temporal, spatial, printed, got 'uvmode'"):
        Mode.parse("uvmode")


def test_only_spatial_mode_needs_a_pair():
    assert [m for m in Mode if m.needs_pair] == [Mode.SPATIAL]


def test_polarization_has_the_four_states():
    assert {p.value for p in Polarization} == {"on", "off", "undefined", "unknown"}


def test_intrinsics_from_fov_matches_pinhole_geometry():
    k = CameraIntrinsics.from_fov(640, 480, 90.0)
    assert k.fx == pytest.approx(320.0) and k.fy == pytest.approx(320.0)
    assert (k.cx, k.cy) == (pytest.approx(319.5), pytest.approx(239.5))
    # a point at the edge of the FOV projects onto the image edge
    x = k.fx * math.tan(math.radians(45.0)) + k.cx
    assert x == pytest.approx(639.5)
    assert k.distortion.shape == (5,) and not k.distortion.any()


@pytest.mark.parametrize(
    "args, match", [((0, 480, 60.0), "width and height"), ((640, 480, 180.0), "hfov_deg"), ((640, 480, 0.0), "hfov_deg")]
)
def test_intrinsics_from_fov_rejects_bad_arguments(args, match):
    with pytest.raises(ImarkerError, match=match):
        CameraIntrinsics.from_fov(*args)


def test_intrinsics_scaled_halves_the_matrix_rows():
    k = CameraIntrinsics(np.array([[600.0, 0, 320], [0, 610, 240], [0, 0, 1]]), np.zeros(5), 640, 480)
    s = k.scaled(320, 240)
    np.testing.assert_allclose(s.matrix, [[300, 0, 160], [0, 305, 120], [0, 0, 1]])
    assert (s.width, s.height) == (320, 240)


def test_intrinsics_scaled_needs_a_known_size():
    k = CameraIntrinsics(np.eye(3))
    with pytest.raises(ImarkerError, match="image size is unknown"):
        k.scaled(320, 240)


@pytest.mark.parametrize(
    "matrix, dist, match",
    [
        (np.eye(2), np.zeros(5), "camera matrix must be 3x3"),
        (np.array([[np.nan, 0, 1], [0, 1, 1], [0, 0, 1]]), np.zeros(5), "NaN"),
        (np.eye(3), np.array([0.1, np.inf, 0, 0, 0]), "NaN or infinite"),
        (np.diag([0.0, 1.0, 1.0]), np.zeros(5), "focal lengths must be positive"),
        (np.diag([1.0, -1.0, 1.0]), np.zeros(5), "focal lengths must be positive"),
        (np.eye(3), np.zeros(3), "distortion must have"),
    ],
)
def test_intrinsics_rejects_invalid_calibrations(matrix, dist, match):
    with pytest.raises(ImarkerError, match=match):
        CameraIntrinsics(matrix, dist, 640, 480)


def test_intrinsics_rejects_negative_image_size():
    with pytest.raises(ImarkerError, match="image size must be non-negative"):
        CameraIntrinsics(np.eye(3), np.zeros(5), -1, 480)


def test_intrinsics_to_dict_is_json_serialisable():
    k = CameraIntrinsics.from_fov(64, 48, 60.0)
    d = json.loads(json.dumps(k.to_dict()))
    assert d["width"] == 64 and len(d["matrix"]) == 3 and len(d["distortion"]) == 5


def test_pose_distance_and_rotation_matrix():
    pose = Pose(np.array([0.0, 0.0, np.pi / 2]), np.array([0.3, 0.4, 1.2]), 0.1, 0.2)
    assert pose.distance == pytest.approx(1.3)
    np.testing.assert_allclose(pose.rotation_matrix, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    d = pose.to_dict()
    assert d["tvec"] == [0.3, 0.4, 1.2] and d["ambiguity"] == 0.2


def test_detection_center_side_and_dict():
    corners = np.float32([[10, 10], [30, 10], [30, 30], [10, 30]])
    det = Detection(5, corners, "DICT_4X4_50")
    np.testing.assert_allclose(det.center, [20, 20])
    assert det.side_px == pytest.approx(20.0)
    d = json.loads(json.dumps(det.to_dict()))
    assert d == {"id": 5, "corners": [[10, 10], [30, 10], [30, 30], [10, 30]], "pose": None, "dictionary": "DICT_4X4_50",
                 "mirrored": False, "inverted": False, "hamming": -1, "margin": -1.0}  # -1: not measured


def test_stage_timings_total_and_dict_cover_the_five_stages():
    t = StageTimings(1.0, 2.0, 3.0, 4.0, 5.123456)
    assert t.total == pytest.approx(15.123456)
    assert list(t.to_dict()) == list(STAGES) == ["acquisition", "preprocessing", "processing", "postprocessing", "recognition"]
    assert t.to_dict()["recognition"] == 5.1235


def test_frame_defaults():
    f = Frame(np.zeros((8, 8), np.uint8))
    assert f.second is None and f.polarization is Polarization.UNKNOWN and dict(f.meta) == {}


def test_frame_result_to_dict_has_skipped_only_when_skipped():
    det = Detection(3, np.float32([[0, 0], [9, 0], [9, 9], [0, 9]]), "DICT_ARUCO_ORIGINAL")
    r = FrameResult(2, "a.png", [det], StageTimings())
    d = json.loads(json.dumps(r.to_dict()))
    assert d["frame"] == 2 and d["source"] == "a.png" and d["markers"][0]["id"] == 3 and "skipped" not in d
    skipped = FrameResult(0, "x", [], StageTimings(), skipped="first frame").to_dict()
    assert skipped["skipped"] == "first frame" and skipped["markers"] == []


def test_stage_timings_timed_adds_each_blocks_time_to_its_stage_and_names_bad_stages():
    import time

    from imarker.types import StageTimings

    t = StageTimings(acquisition=1.0)
    with t.timed("recognition"):
        time.sleep(0.01)
    with t.timed("recognition"):
        pass
    assert 9.0 <= t.recognition < 1000.0 and t.preprocessing == 0.0 and t.acquisition == 1.0
    with pytest.raises(ValueError, match="boom"):
        with t.timed("processing"):
            raise ValueError("boom")
    assert t.processing >= 0.0
    with pytest.raises(ImarkerError, match="stage must be one of acquisition"):
        t.timed("pose")


def test_check_image_is_the_one_image_check_and_names_the_argument_and_the_fix():
    from imarker.types import check_image

    grey, bgr = np.zeros((10, 12), np.uint8), np.zeros((10, 12, 3), np.uint8)
    assert check_image(grey) is grey and check_image(bgr, color=True) is bgr
    assert check_image(grey[:, :, None], "view").shape == (10, 12)  # (H, W, 1) is grey
    for bad, match in [
        ([[0]], "frame must be a numpy array"),
        (grey.astype(np.float32), "frame must be uint8, got float32; convert with cv2.convertScaleAbs"),
        (np.zeros((4, 4, 2), np.uint8), r"frame must be \(H, W\) or \(H, W, 3\), got shape \(4, 4, 2\)"),
        (np.zeros((0, 5), np.uint8), r"frame is too small \(5x0 px\); need at least 1x1"),
    ]:
        with pytest.raises(ImarkerError, match=match):
            check_image(bad, "frame")
    with pytest.raises(ImarkerError, match=r"grey must be a single-channel \(H, W\) grey image.*cvtColor"):
        check_image(bgr, "grey", color=False)
    with pytest.raises(ImarkerError, match=r"image must be a colour \(H, W, 3\) BGR image for the demo"):
        check_image(grey, color=True, why=" for the demo")
    with pytest.raises(ImarkerError, match="need at least 16x16"):
        check_image(grey, min_side=16)
