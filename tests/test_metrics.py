"""Metrics: pose/rotation errors, corner RMSE, detection matching, Wilson intervals."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from imarker.evaluation.metrics import (
    TruthMarker,
    corner_rmse,
    match_detections,
    rate_estimate,
    relative_increase,
    rotation_error_deg,
    summarize,
    translation_error,
    truth_from_meta,
    wilson_interval,
)
from imarker.types import Detection, ImarkerError

SQUARE = np.array([[100, 100], [140, 100], [140, 140], [100, 140]], np.float64)


def det(mid, corners=SQUARE, shift=(0.0, 0.0)):
    return Detection(mid, (np.asarray(corners) + np.asarray(shift)).astype(np.float32), "DICT_ARUCO_ORIGINAL")


def test_rotation_error_is_the_angle_between_orientations():
    r = cv2.Rodrigues(np.array([0.3, -0.2, 0.1]))[0]
    delta = cv2.Rodrigues(np.array([0.0, 0.0, math.radians(7.0)]))[0]
    assert rotation_error_deg(r @ delta, r) == pytest.approx(7.0, abs=1e-6)
    assert rotation_error_deg(np.array([0.3, -0.2, 0.1]), r) == pytest.approx(0.0, abs=1e-5)
    assert rotation_error_deg(np.zeros(3), np.array([math.pi, 0, 0])) == pytest.approx(180.0, abs=1e-4)


def test_rotation_error_rejects_bad_shapes():
    with pytest.raises(ImarkerError, match="estimate must be a Rodrigues vector"):
        rotation_error_deg(np.zeros(4), np.zeros(3))


def test_translation_error_is_euclidean():
    assert translation_error([0, 0, 1], [0.003, 0.004, 1]) == pytest.approx(0.005)
    with pytest.raises(ImarkerError, match="3-vectors"):
        translation_error([0, 0], [0, 0, 1])


def test_corner_rmse_matches_hand_computation():
    shifted = SQUARE + np.array([[3, 4], [0, 0], [0, 0], [0, 0]])
    assert corner_rmse(shifted, SQUARE) == pytest.approx(math.sqrt(25 / 4))
    assert corner_rmse(SQUARE, SQUARE) == 0.0
    with pytest.raises(ImarkerError, match="both be"):
        corner_rmse(SQUARE[:3], SQUARE)
    with pytest.raises(ImarkerError, match="at least one corner"):
        corner_rmse(np.zeros((0, 2)), np.zeros((0, 2)))


def test_match_counts_wrong_id_and_wrong_place_as_false_positives():
    truth = [TruthMarker(7, SQUARE)]
    m = match_detections([det(7), det(3), det(7, shift=(200, 0))], truth)
    assert [d.id for d, _ in m.matched] == [7]
    assert sorted(d.id for d in m.false_positives) == [3, 7]
    assert m.missed == [] and m.detected(7) and not m.detected(3)


def test_match_tolerance_defaults_to_half_the_side():
    truth = [TruthMarker(7, SQUARE)]  # side 40 px -> 20 px tolerance
    assert match_detections([det(7, shift=(19, 0))], truth).detected()
    assert not match_detections([det(7, shift=(21, 0))], truth).detected()
    assert match_detections([det(7, shift=(21, 0))], truth, max_center_px=30).detected()
    with pytest.raises(ImarkerError, match="max_center_px"):
        match_detections([], truth, max_center_px=0)


def test_match_with_empty_inputs_is_empty():
    m = match_detections([], [])
    assert m.matched == [] and m.false_positives == [] and m.missed == []
    assert match_detections([], [TruthMarker(1, SQUARE)]).missed[0].id == 1


def test_each_truth_marker_is_matched_once():
    m = match_detections([det(7), det(7, shift=(2, 0))], [TruthMarker(7, SQUARE)])
    assert len(m.matched) == 1 and len(m.false_positives) == 1
    assert np.allclose(m.matched[0][0].center, SQUARE.mean(axis=0))


def test_wilson_interval_reference_values():
    # reference values (Wilson score, z = 1.96): 16/18 -> [0.672, 0.969]; 0/10 -> [0, 0.278]
    lo, hi = wilson_interval(16, 18)
    assert lo == pytest.approx(0.6720, abs=2e-3) and hi == pytest.approx(0.9690, abs=2e-3)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=2e-3)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo, hi = wilson_interval(500, 1000)
    assert hi - lo == pytest.approx(2 * 1.96 * math.sqrt(0.25 / 1000), rel=0.01)


def test_wilson_interval_rejects_impossible_counts():
    with pytest.raises(ImarkerError, match="0 <= k <= n"):
        wilson_interval(5, 3)
    with pytest.raises(ImarkerError, match="z must be"):
        wilson_interval(1, 3, z=0)


def test_rate_estimate_and_summaries():
    r = rate_estimate(9, 18)
    assert r.rate == 0.5 and r.low < 0.5 < r.high and r.to_dict()["n"] == 18
    assert rate_estimate(0, 0).rate == 0.0
    s = summarize([1.0, 2.0, 3.0, float("nan"), None])
    assert s["n"] == 3 and s["median"] == 2.0 and s["max"] == 3.0
    assert summarize([])["n"] == 0 and math.isnan(summarize([])["median"])
    assert relative_increase(1.1, 1.0) == pytest.approx(0.1)
    assert math.isnan(relative_increase(1.0, 0.0))


def test_truth_from_meta_accepts_mappings_and_nested_poses():
    meta = {"truth": [{"id": 3, "corners": SQUARE.tolist(), "pose": {"rvec": [0, 0, 0], "tvec": [0, 0, 1]}, "size": 0.07}]}
    (t,) = truth_from_meta(meta)
    assert t.id == 3 and t.tvec[2] == 1.0 and t.size == 0.07 and t.side_px == pytest.approx(40.0)
    assert truth_from_meta({}) == []
    assert truth_from_meta({"truth": {"markers": []}}) == []
    with pytest.raises(ImarkerError, match="needs 'id' and 'corners'"):
        truth_from_meta({"truth": [{"id": 1}]})
    with pytest.raises(ImarkerError, match=r"shape \(4, 2\)"):
        TruthMarker(1, np.zeros((3, 2)))


def test_detection_errors_report_corner_and_pose_errors_of_a_match():
    from imarker.evaluation.metrics import TruthMarker, detection_errors
    from imarker.types import Detection, Pose

    corners = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], np.float32)
    truth = TruthMarker(3, corners, np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.07)
    no_pose = detection_errors(Detection(3, corners + 1.0, "DICT_4X4_50"), truth)
    assert no_pose == {"corner_rmse_px": pytest.approx(np.sqrt(2))}
    pose = Pose(np.zeros(3), np.array([0.0, 0.0, 1.002]), 0.1, 0.2)
    both = detection_errors(Detection(3, corners, "DICT_4X4_50", pose=pose), truth)
    assert both["translation_error_mm"] == pytest.approx(2.0) and both["rotation_error_deg"] == pytest.approx(0.0)
