"""What a user of OpenCV, AprilTag or apriltag_ros meets in the first hour (issue 25's table):
hints instead of silent defaults, one calibration-size check everywhere, a one-call API."""

from __future__ import annotations

import json
import logging

import cv2
import numpy as np
import pytest

import scenes as S
from imarker.camera import fit_intrinsics, save_intrinsics
from imarker.cli.main import main
from imarker.config import PipelineConfig, with_overrides
from imarker.pipeline import Pipeline
from imarker.types import CameraIntrinsics, Frame, ImarkerError


def _run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def printed_png(tmp_path):
    img, truth = S.printed_scene(marker_id=7, dictionary="DICT_4X4_50", size=0.05, distance=0.6, angle=20.0, noise=1.0)
    p = tmp_path / "printed.png"
    cv2.imwrite(str(p), img)
    return str(p), truth


@pytest.fixture
def cam(tmp_path):
    return str(save_intrinsics(S.K, tmp_path / "cam.yaml"))


# --- a printed photo with default flags -----------------------------------------------------------
def test_printed_photo_with_default_flags_says_how_to_detect_printed_markers(printed_png, capsys):
    path, _ = printed_png
    code, out, err = _run(["detect", path], capsys)
    assert code == 0 and "no markers" in out
    assert "masking mode" in err and "--mode printed --dictionary" in err
    code, out, err = _run(["detect", path, "--mode", "printed"], capsys)  # right mode, default dictionary
    assert code == 0 and "--dictionary NAME" in err and "DICT_ARUCO_ORIGINAL" in err
    code, out, err = _run(["detect", path, "--mode", "printed", "--dictionary", "4x4_50"], capsys)
    assert code == 0 and "1 marker(s)" in out and "note:" not in err


# --- the default marker size ----------------------------------------------------------------------
def test_camera_without_marker_size_warns_once_that_the_default_size_is_used(printed_png, cam, capsys):
    path, truth = printed_png
    argv = ["detect", path, "--mode", "printed", "--dictionary", "4x4_50", "--camera", cam, "--json"]
    code, out, err = _run(argv, capsys)
    assert code == 0
    assert err.count("default marker side 0.07 m") == 1 and err.startswith("warning: ")
    # 5 cm markers posed as 7 cm ones: 7/5 of the true distance, which is why the warning matters
    assert json.loads(out)["markers"][0]["pose"]["tvec"][2] == pytest.approx(truth.tvec[2] * 0.07 / 0.05, rel=0.03)
    code, out, err = _run(argv + ["--marker-size", "0.05"], capsys)
    assert code == 0 and "default marker side" not in err
    assert json.loads(out)["markers"][0]["pose"]["tvec"][2] == pytest.approx(truth.tvec[2], rel=0.03)


# --- calibration vs image size --------------------------------------------------------------------
def test_fit_intrinsics_accepts_equal_scales_exact_binning_and_refuses_other_sizes():
    calib = CameraIntrinsics.from_fov(1280, 960, 60.0)
    assert fit_intrinsics(calib, 1280, 960) == (calib, "")
    half, note = fit_intrinsics(calib, 640, 480)
    assert half.fx == pytest.approx(calib.fx / 2) and (half.width, half.height) == (640, 480) and "2x2 binning" in note
    with pytest.raises(ImarkerError, match="799x533 but the camera calibration is 1280x960"):
        fit_intrinsics(calib, 799, 533)
    unknown = CameraIntrinsics(calib.matrix, np.zeros(5), 0, 0)
    assert fit_intrinsics(unknown, 799, 533) == (unknown, "")


def test_cli_refuses_a_calibration_of_another_size_and_scales_an_exact_binning(tmp_path, printed_png, capsys):
    path, _ = printed_png
    other = str(save_intrinsics(CameraIntrinsics.from_fov(799, 533, 69.0), tmp_path / "other.yaml"))
    argv = ["detect", path, "--mode", "printed", "--dictionary", "4x4_50", "--marker-size", "0.05", "--json"]
    code, _, err = _run(argv + ["--camera", other], capsys)
    assert code == 2 and err.strip().splitlines()[-1].startswith("error: image is 640x480 but the camera calibration is 799x533")
    double = str(save_intrinsics(S.K.scaled(2 * S.W, 2 * S.H), tmp_path / "double.yaml"))
    code, out, err = _run(argv + ["--camera", double], capsys)
    assert code == 0 and "2x2 binning of the calibrated 1280x960: camera matrix scaled" in err
    assert json.loads(out)["markers"][0]["pose"] is not None


def test_library_pipeline_refuses_a_calibration_of_another_size(printed_png):
    img, _ = S.printed_scene(marker_id=7, dictionary="DICT_4X4_50", size=0.05)
    cfg = with_overrides(PipelineConfig(), {"mode": "printed", "marker.dictionary": "4x4_50"})
    pipe = Pipeline(cfg, intrinsics=CameraIntrinsics.from_fov(799, 533, 69.0))
    with pytest.raises(ImarkerError, match="640x480 but the camera calibration is 799x533"):
        pipe.process(Frame(img))


# --- imarker.detect -------------------------------------------------------------------------------
def test_detect_takes_one_numpy_image_like_opencv():
    import imarker

    img, truth = S.printed_scene(marker_id=7, dictionary="DICT_4X4_50", size=0.05, distance=0.6, angle=20.0)
    dets = imarker.detect(img, dictionary="4x4_50", mode="printed")
    assert [d.id for d in dets] == [7] and dets[0].pose is None
    (d,) = imarker.detect(img, dictionary="4x4_50", camera=S.K, marker_size=0.05, mode="printed")
    assert d.pose.tvec[2] == pytest.approx(truth.tvec[2], rel=0.03)
    assert imarker.detect(np.zeros((64, 64), np.uint8), dictionary="4x4_50", mode="printed") == []


@pytest.mark.parametrize("kwargs, match", [
    ({"image": [[0, 1]]}, "image must be a numpy array"),
    ({"image": np.zeros((64, 64), np.float32)}, "image must be uint8"),
    ({"dictionary": "5x5_1234"}, "dictionary"),
    ({"mode": "sideways"}, "mode"),
    ({"camera": 3}, "camera must be a CameraIntrinsics"),
    ({"camera": "missing.yaml"}, "camera file not found"),
    ({"marker_size": -1.0}, "marker.size"),
    ({"marker_size": "5cm"}, "marker_size must be a number"),
    ({"mode": "temporal"}, "needs a stream"),
    ({"config": {"recognition.nope": 1}}, "unknown config key"),
])
def test_detect_refuses_every_wrong_argument_with_an_imarker_error(kwargs, match):
    import imarker

    args = {"image": np.zeros((64, 64, 3), np.uint8), **kwargs}
    with pytest.raises(ImarkerError, match=match):
        imarker.detect(args.pop("image"), **args)


@pytest.mark.parametrize("bad", [{"width": "640"}, {"height": None}, {"width": 1.5}, {"matrix": "K"}])
def test_camera_intrinsics_with_a_wrong_field_raise_imarker_error_not_type_error(bad):
    fields = {"matrix": S.K.matrix, "distortion": np.zeros(5), "width": 640, "height": 480, **bad}
    with pytest.raises(ImarkerError, match="CameraIntrinsics|camera matrix"):
        CameraIntrinsics(**fields)


# --- compile time, file names, -v -----------------------------------------------------------------
def test_summary_reports_the_first_run_compile_apart_from_the_per_frame_times():
    from imarker.cli.detect import RunSummary
    from imarker.kernels import prepare

    prepare()
    assert prepare() == 0.0  # compiled once per process
    s = RunSummary()
    s.compile_s = 24.4
    assert s.line().endswith("pipeline 0.0; kernels compiled or loaded in 24 s, apart (not in the ms/frame)")
    s.compile_s = 0.2  # loading the cache is no compile worth naming
    assert "compile" not in s.line()


def test_folder_run_names_each_file_and_verbose_logs_each_frame(tmp_path, capsys):
    folder = tmp_path / "shots"
    folder.mkdir()
    for i, angle in enumerate((0.0, 25.0)):
        img, _ = S.printed_scene(marker_id=3 + i, dictionary="DICT_4X4_50", angle=angle)
        cv2.imwrite(str(folder / f"IMG_{i:04d}.png"), img)
    try:
        code, out, err = _run(["detect", str(folder), "--mode", "printed", "--dictionary", "4x4_50", "-v"], capsys)
    finally:
        logging.getLogger("imarker").setLevel(logging.WARNING)
    assert code == 0
    assert "frame 0 (IMG_0000.png): 1 marker(s): id 3" in out and "frame 1 (IMG_0001.png): 1 marker(s): id 4" in out
    lines = [line for line in err.splitlines() if line.startswith("info: frame")]
    assert len(lines) == 2 and "IMG_0001.png" in lines[1] and "mode printed" in lines[1] and "ids 4" in lines[1]
    assert not any(line.startswith("warning: frame") for line in err.splitlines())


def test_detections_come_in_id_order_whatever_order_they_were_found_in():
    img_a, _ = S.printed_scene(marker_id=9, dictionary="DICT_4X4_50", size=0.04, offset=(-0.08, 0.0))
    img_b, _ = S.printed_scene(marker_id=2, dictionary="DICT_4X4_50", size=0.04, offset=(0.08, 0.0))
    img = np.minimum(img_a, img_b)  # 9 on the left, 2 on the right
    import imarker

    assert [d.id for d in imarker.detect(img, dictionary="4x4_50", mode="printed")] == [2, 9]
