"""Recorded evaluation: TUM reading, time association, transforms, end-to-end against rendered frames."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

import scenes
from imarker.camera import save_intrinsics
from imarker.cli.main import main
from imarker.evaluation.recorded import (
    Trajectory,
    associate,
    evaluate_recorded,
    parse_transform,
    pose_matrix,
    read_tum,
    write_tum,
)
from imarker.geometry import matrix_to_quaternion, quaternion_to_matrix
from imarker.pipeline import Pipeline
from imarker.config import PipelineConfig
from imarker.sources import open_source
from imarker.types import ImarkerError

FPS = 30.0  # the folder source's default time base: t = index / 30


def _t(rvec, tvec):
    m = np.eye(4)
    m[:3, :3] = cv2.Rodrigues(np.asarray(rvec, float))[0]
    m[:3, 3] = tvec
    return m


def _tum(mats, times):
    pos = [m[:3, 3] for m in mats]
    quat = [matrix_to_quaternion(m[:3, :3]) for m in mats]
    return Trajectory(np.asarray(times), np.asarray(pos), np.asarray(quat))


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """Printed marker id 7 at five poses; mocap world frame with camera and marker bodies."""
    d = tmp_path_factory.mktemp("rec")
    frames = d / "frames"
    frames.mkdir()
    t_cam_marker = []
    for i, (dist, ang) in enumerate([(0.4, 0), (0.45, 15), (0.5, 30), (0.55, 45), (0.6, 20)]):
        img, truth = scenes.printed_scene(marker_id=7, distance=dist, angle=ang, seed=i)
        cv2.imwrite(str(frames / f"{i:03d}.png"), img)
        t_cam_marker.append(_t(truth.rvec, truth.tvec))
    t_w_cb = [_t([0.1, 0.2, -0.1], [1.0 + 0.01 * i, 2.0, 0.5]) for i in range(5)]
    t_cb_c = _t([0.0, 0.3, 0.0], [0.02, 0.0, 0.01])
    t_mb_m = _t([0.0, 0.0, 0.5], [0.0, 0.05, 0.0])
    t_w_mb = [wcb @ t_cb_c @ cm @ np.linalg.inv(t_mb_m) for wcb, cm in zip(t_w_cb, t_cam_marker)]
    times = np.arange(5) / FPS + 0.002  # mocap clock 2 ms off the frame clock
    write_tum(d / "marker.txt", _tum(t_w_mb, times))
    write_tum(d / "camera.txt", _tum(t_w_cb, times))
    save_intrinsics(scenes.K, d / "camera.yaml")

    def fmt(m):
        return ",".join(f"{v:.12f}" for v in (*m[:3, 3], *matrix_to_quaternion(m[:3, :3])))

    return d, fmt(t_cb_c), fmt(t_mb_m)


def test_quaternion_round_trip_and_transform_parsing():
    r = cv2.Rodrigues(np.array([0.4, -0.3, 1.2]))[0]
    assert np.allclose(quaternion_to_matrix(matrix_to_quaternion(r)), r, atol=1e-12)
    m = parse_transform("1,2,3,0,0,0,1")
    assert np.allclose(m, pose_matrix([1, 2, 3], [0, 0, 0, 1]))
    assert np.allclose(parse_transform(None), np.eye(4))
    with pytest.raises(ImarkerError, match="--marker-to-body must be 7 numbers"):
        parse_transform("1,2,3", "--marker-to-body")
    with pytest.raises(ImarkerError, match="zero quaternion"):
        quaternion_to_matrix([0, 0, 0, 0])


def test_read_tum_reads_comments_and_reports_bad_lines(tmp_path):
    p = tmp_path / "gt.txt"
    p.write_text("# t tx ty tz qx qy qz qw\n0.0 1 2 3 0 0 0 1\n\n0.1 1 2 3 0 0 0 2  # unnormalised\n")
    tr = read_tum(p)
    assert len(tr) == 2 and np.allclose(tr.quaternions[1], [0, 0, 0, 1]) and tr.positions[0, 2] == 3
    (tmp_path / "bad.txt").write_text("0.0 1 2 3\n")
    with pytest.raises(ImarkerError, match=r"bad.txt:1: a TUM line needs 8 values"):
        read_tum(tmp_path / "bad.txt")
    (tmp_path / "unsorted.txt").write_text("1 0 0 0 0 0 0 1\n0 0 0 0 0 0 0 1\n")
    with pytest.raises(ImarkerError, match="non-decreasing"):
        read_tum(tmp_path / "unsorted.txt")
    with pytest.raises(ImarkerError, match="ground-truth file not found"):
        read_tum(tmp_path / "missing.txt")
    (tmp_path / "empty.txt").write_text("# nothing\n")
    assert len(read_tum(tmp_path / "empty.txt")) == 0


def test_associate_picks_nearest_within_max_dt():
    idx = associate(np.array([0.0, 0.049, 0.11, 5.0]), np.array([0.0, 0.05, 0.1]), max_dt=0.02)
    assert idx.tolist() == [0, 1, 2, -1]
    assert associate(np.array([1.0]), np.array([]), 0.1).tolist() == [-1]
    assert associate(np.array([0.3]), np.array([0.3]), 0.01).tolist() == [0]
    with pytest.raises(ImarkerError, match="max_dt must be > 0"):
        associate(np.array([0.0]), np.array([0.0]), 0)


def test_evaluate_recorded_against_known_poses(recording):
    d, cam_body, marker_body = recording
    cfg = PipelineConfig(mode="printed")
    with open_source(str(d / "frames")) as src:
        pipe = Pipeline(cfg, intrinsics=scenes.K)
        ev = evaluate_recorded(
            pipe.run(src), read_tum(d / "marker.txt"), intrinsics=scenes.K, marker_id=7, marker_size=0.07,
            marker_to_body=parse_transform(marker_body), camera_truth=read_tum(d / "camera.txt"),
            camera_to_body=parse_transform(cam_body), max_dt=0.005,
        )
    s = ev.summary
    assert s["with_truth"] == 5 and s["detection_rate"]["rate"] == 1.0 and s["false_positive_rate"]["k"] == 0
    assert s["translation_error_mm"]["median"] < 5.0
    assert s["rotation_error_deg"]["median"] < 3.0
    assert s["corner_rmse_px"]["max"] < 1.0


def test_evaluate_recorded_wrong_transform_moves_the_marker_and_counts_false_positives(recording):
    d, cam_body, _ = recording
    with open_source(str(d / "frames")) as src:
        ev = evaluate_recorded(
            Pipeline(PipelineConfig(mode="printed"), intrinsics=scenes.K).run(src), read_tum(d / "marker.txt"),
            intrinsics=scenes.K, marker_id=7, marker_size=0.07, camera_truth=read_tum(d / "camera.txt"),
            camera_to_body=parse_transform(cam_body), max_dt=0.005,
        )
    # without the 5 cm marker-to-body offset the detections sit at the wrong place
    assert ev.summary["detection_rate"]["rate"] == 0.0 and ev.summary["false_positive_rate"]["rate"] == 1.0


def test_evaluate_recorded_without_time_overlap_has_no_truth(recording):
    d, _, _ = recording
    with open_source(str(d / "frames")) as src:
        ev = evaluate_recorded(
            Pipeline(PipelineConfig(mode="printed"), intrinsics=scenes.K).run(src), read_tum(d / "marker.txt"),
            intrinsics=scenes.K, marker_id=7, marker_size=0.07, time_offset=100.0,
        )
    assert ev.summary["with_truth"] == 0 and {r["status"] for r in ev.rows} == {"no_truth"}
    with pytest.raises(ImarkerError, match="marker_size must be > 0"):
        evaluate_recorded([], read_tum(d / "marker.txt"), intrinsics=scenes.K, marker_id=7, marker_size=0)


def test_cli_evaluate_recorded_writes_report(recording, tmp_path, capsys):
    d, cam_body, marker_body = recording
    out = tmp_path / "out"
    rc = main([
        "evaluate", "recorded", "--frames", str(d / "frames"), "--truth", str(d / "marker.txt"),
        "--camera-truth", str(d / "camera.txt"), "--camera-to-body", cam_body, "--marker-to-body", marker_body,
        "--marker-id", "7", "--mode", "printed", "--camera", str(d / "camera.yaml"), "--max-dt", "0.005", "--out", str(out),
    ])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["detection_rate"]["rate"] == 1.0
    assert (out / "report.md").read_text().startswith("# Recorded evaluation")
    assert len((out / "frames.csv").read_text().splitlines()) == 6


def test_cli_evaluate_recorded_needs_intrinsics(recording, capsys):
    d, _, _ = recording
    rc = main(["evaluate", "recorded", "--frames", str(d / "frames"), "--truth", str(d / "marker.txt"),
               "--marker-id", "7", "--mode", "printed"])
    assert rc == 2 and "needs the camera intrinsics" in capsys.readouterr().err


def test_cli_evaluate_recorded_reads_what_detect_wrote(recording, tmp_path, capsys):
    """detect --json --out FILE, then evaluate recorded --results FILE: the same scores as --frames."""
    d, cam_body, marker_body = recording
    results = tmp_path / "results.jsonl"
    assert main(["detect", str(d / "frames"), "--mode", "printed", "--camera", str(d / "camera.yaml"), "--format", "json",
                 "--out", str(results)]) == 0
    capsys.readouterr()
    common = ["--truth", str(d / "marker.txt"), "--camera-truth", str(d / "camera.txt"), "--camera-to-body", cam_body,
              "--marker-to-body", marker_body, "--marker-id", "7", "--mode", "printed", "--camera", str(d / "camera.yaml"),
              "--max-dt", "0.005"]
    assert main(["evaluate", "recorded", "--results", str(results), *common]) == 0
    from_results = json.loads(capsys.readouterr().out)
    assert main(["evaluate", "recorded", "--frames", str(d / "frames"), *common]) == 0
    from_frames = json.loads(capsys.readouterr().out)
    assert from_results["with_truth"] == 5 and from_results["detection_rate"]["rate"] == 1.0
    assert from_results["rotation_error_deg"]["median"] == pytest.approx(from_frames["rotation_error_deg"]["median"], abs=1e-6)
    rc = main(["evaluate", "recorded", "--results", str(results), "--frames", str(d / "frames"), *common])
    assert rc == 2 and "either --frames" in capsys.readouterr().err
