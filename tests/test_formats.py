"""Output formats: timestamps on JSON lines, TUM files evo reads, CSV, and reading results back."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from imarker.bundle import BundlePose
from imarker.evaluation.recorded import read_tum
from imarker.results_io import CsvWriter, TumWriter, read_results
from imarker.sim.scene import bundle_layout
from imarker.types import Detection, FrameResult, ImarkerError, Pose, StageTimings

EVO_APE = Path(sys.executable).with_name("evo_ape")
SIM = "sim:setup=printed,bundle=plane,markers=4,size=0.05,width=480,height=360,path=arc,sweep=20,frames=4"


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "imarker", *args], capture_output=True, text=True, timeout=300, env=os.environ.copy())


def _result(k: int, t: float) -> FrameResult:
    pose = Pose(np.array([np.pi, 0.0, 0.01 * k]), np.array([0.01 * k, 0.0, 0.6]), 0.2, 0.1)
    det = Detection(7, np.zeros((4, 2), np.float32), "DICT_ARUCO_ORIGINAL", pose=pose, tracked_pose=pose)
    bp = BundlePose("door", "door_frame", pose, (7, 8), (9,), np.eye(6) * 1e-6, tracked=pose)
    return FrameResult(k, "x", [det], StageTimings(), timestamp=t, bundles=[bp])


def test_tum_writer_writes_one_file_per_marker_and_bundle(tmp_path):
    with TumWriter(tmp_path / "tum") as w:
        for k in range(3):
            w.write(_result(k, 0.5 + k / 30.0))
    names = sorted(p.name for p in (tmp_path / "tum").iterdir() if not p.name.startswith("camera_in_"))
    assert names == ["bundle_door.txt", "bundle_door_tracked.txt", "marker_7.txt", "marker_7_tracked.txt"]
    traj = read_tum(tmp_path / "tum" / "marker_7.txt")
    np.testing.assert_allclose(traj.times, [0.5, 0.5 + 1 / 30, 0.5 + 2 / 30])
    np.testing.assert_allclose(traj.positions[2], [0.02, 0.0, 0.6])
    assert np.all(np.einsum("ij,ij->i", traj.quaternions[1:], traj.quaternions[:-1]) > 0)  # sign-continuous


def test_tum_writer_writes_the_camera_in_each_marker_and_bundle_frame(tmp_path):
    with TumWriter(tmp_path / "tum") as w:
        for k in range(3):
            w.write(_result(k, 0.5 + k / 30.0))
    names = sorted(p.name for p in (tmp_path / "tum").iterdir() if p.name.startswith("camera_in_"))
    assert names == ["camera_in_bundle_door.txt", "camera_in_bundle_door_tracked.txt",
                     "camera_in_marker_7.txt", "camera_in_marker_7_tracked.txt"]
    cam = read_tum(tmp_path / "tum" / "camera_in_marker_7.txt")
    for k in range(3):  # the inverse of marker-in-camera, computed here with cv2
        r = cv2.Rodrigues(np.array([np.pi, 0.0, 0.01 * k]))[0]
        np.testing.assert_allclose(cam.positions[k], -r.T @ np.array([0.01 * k, 0.0, 0.6]), atol=1e-9)
        x, y, z, w_ = cam.quaternions[k]
        r_cam = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w_), 2 * (x * z + y * w_)],
                          [2 * (x * y + z * w_), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w_)],
                          [2 * (x * z - y * w_), 2 * (y * z + x * w_), 1 - 2 * (x * x + y * y)]])
        np.testing.assert_allclose(r_cam, r.T, atol=1e-9)
    assert "the camera in the marker's frame" in (tmp_path / "tum" / "camera_in_marker_7.txt").read_text().splitlines()[0]


def test_camera_in_bundle_trajectory_matches_the_simulated_camera_path(tum_run, tmp_path):
    """evo_ape (SE(3) alignment) of camera_in_bundle_bundle.txt against the sim's own camera path."""
    from imarker.evaluation.recorded import Trajectory, write_tum
    from imarker.sim.scene import camera_path

    out, _ = tum_run
    truth = camera_path(4, kind="arc", radius=0.6, sweep_deg=20.0)
    mats = [m for _, m in truth]
    quats = []
    for m in mats:  # xyzw from the rotation's axis and angle
        rv = cv2.Rodrigues(m[:3, :3])[0].reshape(3)
        a = np.linalg.norm(rv)
        quats.append(np.r_[rv / a * np.sin(a / 2), np.cos(a / 2)] if a > 1e-12 else np.array([0.0, 0.0, 0.0, 1.0]))
    write_tum(tmp_path / "truth.txt", Trajectory(np.array([t for t, _ in truth]), np.array([m[:3, 3] for m in mats]),
                                                 np.array(quats)))
    cam = read_tum(out / "camera_in_bundle_bundle.txt")
    assert len(cam) == 4
    # the camera stays 0.6 m from the bundle, in front of its face (+z), and sweeps along +x
    np.testing.assert_allclose(np.linalg.norm(cam.positions, axis=1), 0.6, atol=0.01)
    assert np.all(cam.positions[:, 2] > 0.55) and np.all(np.diff(cam.positions[:, 0]) > 0)
    r = subprocess.run([str(EVO_APE), "tum", str(tmp_path / "truth.txt"), str(out / "camera_in_bundle_bundle.txt"),
                        "-a", "--no_warnings"], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "MPLBACKEND": "Agg"})
    assert r.returncode == 0, r.stdout + r.stderr
    rmse = float(next(line.split()[-1] for line in r.stdout.splitlines() if line.strip().startswith("rmse")))
    # within 2 cm: a 13 cm planar bundle seen near head-on at 0.6 m has ~1 deg rotation error (0.6 m lever)
    assert rmse < 0.02


def test_tum_writer_needs_a_folder(tmp_path):
    f = tmp_path / "file.txt"
    f.write_text("x")
    with pytest.raises(ImarkerError, match="must be a folder"):
        TumWriter(f)


def test_csv_has_a_row_per_marker_and_bundle(tmp_path):
    p = tmp_path / "out.csv"
    with open(p, "w", newline="") as fh:
        w = CsvWriter(fh)
        w.write(_result(0, 1.25))
    rows = list(csv.DictReader(open(p)))
    assert [(r["kind"], r["id"]) for r in rows] == [("marker", "7"), ("bundle", "door")]
    assert float(rows[0]["timestamp"]) == 1.25 and rows[1]["members"] == "7 8"
    assert float(rows[0]["tz"]) == pytest.approx(0.6) and rows[0]["tracked_qw"] != ""


def test_json_lines_round_trip_through_read_results(tmp_path):
    p = tmp_path / "r.jsonl"
    p.write_text("\n".join(json.dumps(_result(k, k * 0.1).to_dict()) for k in range(2)) + "\n")
    back = read_results(p)
    assert [r.timestamp for r in back] == [0.0, 0.1]
    assert back[1].detections[0].pose is not None and back[1].detections[0].tracked_pose is not None
    assert back[1].bundles[0].name == "door" and back[1].bundles[0].members == (7, 8)
    np.testing.assert_allclose(back[1].bundles[0].pose.tvec, [0.01, 0.0, 0.6])


def test_read_results_names_the_bad_line(tmp_path):
    p = tmp_path / "r.jsonl"
    p.write_text('{"frame": 0, "timestamp": 0, "markers": []}\nnot json\n')
    with pytest.raises(ImarkerError, match=r"r.jsonl:2: not JSON"):
        read_results(p)
    p.write_text('{"frame": 0}\n')
    with pytest.raises(ImarkerError, match="needs frame, timestamp and markers"):
        read_results(p)
    with pytest.raises(ImarkerError, match="not found"):
        read_results(tmp_path / "none.jsonl")


def test_json_lines_carry_the_source_timestamp_for_image_files(tmp_path):
    """A folder of images is played at the source fps: timestamps are index / fps."""
    for k in range(3):
        cv2.imwrite(str(tmp_path / f"{k:03d}.png"), np.full((60, 80, 3), 128, np.uint8))
    r = _run("detect", str(tmp_path), "--mode", "printed", "--json")
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in r.stdout.splitlines()]
    fps = 30.0
    assert [round(x["timestamp"] * fps, 6) for x in lines] == [0.0, 1.0, 2.0]


@pytest.fixture(scope="module")
def tum_run(tmp_path_factory):
    """detect on a moving-camera simulated bundle with --map --track --format tum."""
    d = tmp_path_factory.mktemp("tum")
    layout = d / "map.yaml"
    layout.write_text(yaml.safe_dump({"bundles": [bundle_layout("plane", markers=4, size=0.05)]}))
    r = _run("detect", SIM, "--mode", "printed", "--marker-size", "0.05", "--map", str(layout), "--track",
             "--format", "tum", "--out", str(d / "out"))
    assert r.returncode == 0, r.stderr
    return d / "out", r


def test_detect_format_tum_writes_bundle_and_marker_trajectories(tum_run):
    out, r = tum_run
    assert "wrote" in r.stderr
    bundle = read_tum(out / "bundle_bundle.txt")
    assert len(bundle) == 4
    np.testing.assert_allclose(np.diff(bundle.times), 1 / 30.0, atol=1e-6)
    # the camera circles the bundle at 0.6 m: the bundle stays 0.6 m away
    np.testing.assert_allclose(np.linalg.norm(bundle.positions, axis=1), 0.6, atol=0.01)
    assert (out / "bundle_bundle_tracked.txt").is_file() and (out / "marker_10.txt").is_file()


def test_evo_ape_reads_our_tum_files(tum_run):
    out, _ = tum_run
    assert EVO_APE.is_file(), "evo is in the test extra: pip install 'imarker[test]'"
    r = subprocess.run([str(EVO_APE), "tum", str(out / "bundle_bundle.txt"), str(out / "bundle_bundle_tracked.txt"),
                        "--no_warnings"], capture_output=True, text=True, timeout=120, env={**os.environ, "MPLBACKEND": "Agg"})
    assert r.returncode == 0, r.stdout + r.stderr
    assert "rmse" in r.stdout
    rmse = float(next(line.split()[-1] for line in r.stdout.splitlines() if line.strip().startswith("rmse")))
    assert rmse < 0.01  # the tracked and raw bundle trajectories agree within 1 cm


def test_detect_output_options_are_validated(tmp_path):
    r = _run("detect", SIM, "--format", "tum")
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1].startswith("error: --format tum")
    r = _run("detect", SIM, "--map", str(tmp_path / "none.yaml"))
    assert r.returncode == 2 and "--map" in r.stderr and "Traceback" not in r.stderr
