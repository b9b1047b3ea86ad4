"""The `imarker detect` / `imarker config` contract: JSON lines, exit codes, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
import yaml

import scenes as S
from imarker.camera import save_intrinsics
from imarker.cli.main import main


def _run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def _error_line(err: str) -> str:
    lines = [line for line in err.strip().splitlines() if line]
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture
def cam(tmp_path):
    return str(save_intrinsics(S.K, tmp_path / "cam.yaml"))


@pytest.fixture
def masking_png(tmp_path):
    img, truth = S.masking_scene(distance=0.45, angle=20)
    p = tmp_path / "masking.png"
    cv2.imwrite(str(p), img)
    return str(p), truth


def test_detect_json_lines_follow_the_contract(masking_png, cam, capsys):
    path, truth = masking_png
    code, out, err = _run(["detect", path, "--mode", "masking", "--camera", cam, "--json"], capsys)
    assert code == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 1
    obj = json.loads(lines[0])
    assert obj["frame"] == 0 and obj["source"].endswith("masking.png")
    assert list(obj["timings_ms"]) == ["acquisition", "preprocessing", "processing", "postprocessing", "recognition"]
    (m,) = obj["markers"]
    assert m["id"] == truth.id
    assert np.max(np.abs(np.array(m["corners"]) - truth.corners)) < 0.6
    assert set(m["pose"]) >= {"rvec", "tvec", "reprojection_error_px", "ambiguity"}
    assert m["pose"]["tvec"][2] == pytest.approx(truth.tvec[2], rel=0.02)


def test_detect_without_camera_reports_null_pose(masking_png, capsys):
    path, _ = masking_png
    code, out, err = _run(["detect", path, "--json"], capsys)
    assert code == 0
    assert json.loads(out)["markers"][0]["pose"] is None
    assert "no camera intrinsics" in err


def test_detect_human_summary_and_exit_zero_without_markers(tmp_path, capsys):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((120, 160, 3), 90, np.uint8))
    code, out, _ = _run(["detect", str(blank)], capsys)
    assert code == 0
    assert "frame 0 (blank.png): no markers" in out


def test_detect_spatial_pair_of_images(tmp_path, cam, capsys):
    first, second, truth, _ = S.dual_pair(distance=0.45, angle=15)
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    cv2.imwrite(str(a), first)
    cv2.imwrite(str(b), second)
    code, out, err = _run(["detect", "--mode", "spatial", str(a), str(b), "--camera", cam, "--json"], capsys)
    assert code == 0, err
    assert [m["id"] for m in json.loads(out)["markers"]] == [truth.id]


def test_detect_temporal_sequence_of_images_and_save_dir(tmp_path, capsys):
    frames, truth = S.temporal_frames(n=3, distance=0.45)
    paths = []
    for i, f in enumerate(frames):
        p = tmp_path / f"f{i}.png"
        cv2.imwrite(str(p), f)
        paths.append(str(p))
    out_dir = tmp_path / "out"
    code, out, err = _run(["detect", "--mode", "temporal", *paths, "--json", "--save-dir", str(out_dir)], capsys)
    assert code == 0, err
    objs = [json.loads(line) for line in out.strip().splitlines()]
    assert [o["frame"] for o in objs] == [0, 1, 2]
    assert "skipped" in objs[0]
    assert [m["id"] for m in objs[2]["markers"]] == [truth.id]
    names = {p.name for p in out_dir.iterdir()}
    assert {"000002_raw.png", "000002_revealed.png", "000002_detector_input.png", "000002_detections.png"} <= names


def test_detect_max_frames(tmp_path, capsys):
    frames, _ = S.temporal_frames(n=4)
    paths = []
    for i, f in enumerate(frames):
        p = tmp_path / f"{i}.png"
        cv2.imwrite(str(p), f)
        paths.append(str(p))
    code, out, _ = _run(["detect", *paths, "--mode", "printed", "--json", "--max-frames", "2"], capsys)
    assert code == 0 and len(out.strip().splitlines()) == 2


@pytest.mark.parametrize(
    "argv_tail, match",
    [
        (["--dictionary", "5x5_9999"], "unknown dictionary.*4x4_50"),
        (["--hsv-lower", "200,50,50", "--hsv-upper", "90,255,255"], "hue must be in 0-179"),
        (["--hsv-lower", "30,50,50", "--hsv-upper", "90,300,255"], "0-255"),
        (["--set", "postprocess.blur_kernel=4"], "blur_kernel must be 0 \\(off\\) or an odd"),
        (["--set", "postprocess.erode_kernel=-3"], "erode_kernel"),
        (["--set", "postprocess.bogus=1"], "unknown config key 'postprocess.bogus'"),
        (["--set", "recognition.upscale=off"], "^error: recognition.upscale is now recognition.escalate$"),
        (["--set", "recognition.retry.max_crops=2"], "recognition.retry.max_crops is now recognition.escalation.max_crops$"),
        (["--set", "recognition.corner_refinement=subpix"], "recognition.corner_refinement 'subpix' is now 'edges'"),
        (["--range", "10"], "LOW,HIGH"),
    ],
)
def test_detect_bad_options_give_one_error_line(masking_png, capsys, argv_tail, match):
    path, _ = masking_png
    code, _, err = _run(["detect", path, *argv_tail], capsys)
    assert code == 2
    import re

    assert re.search(match, _error_line(err))


def test_detect_bad_inputs_give_one_error_line(tmp_path, masking_png, capsys):
    path, _ = masking_png
    not_image = tmp_path / "notes.png"
    not_image.write_text("this is not an image")
    empty_video = tmp_path / "empty.avi"
    empty_video.write_bytes(b"")
    nan_cam = tmp_path / "nan.yaml"
    nan_cam.write_text(yaml.safe_dump({"image_width": 640, "image_height": 480,
                                       "camera_matrix": {"rows": 3, "cols": 3, "data": [float("nan"), 0, 320, 0, 500, 240, 0, 0, 1]}}))
    zero_cam = tmp_path / "zero.yaml"
    zero_cam.write_text(yaml.safe_dump({"image_width": 640, "image_height": 480,
                                        "camera_matrix": {"rows": 3, "cols": 3, "data": [0, 0, 320, 0, 0, 240, 0, 0, 1]}}))
    bad_cfg = tmp_path / "cfg.yaml"
    bad_cfg.write_text("marker:\n  sise: 0.05\n")
    cases = [
        (["detect", str(tmp_path / "missing.png")], "not found"),
        (["detect", str(not_image)], "not a readable image"),
        (["detect", str(empty_video)], "neither an image nor a video|no frames|not a readable video"),
        (["detect", "--mode", "temporal", path], "at least two frames"),
        (["detect", "--mode", "spatial", path], "needs two views"),
        (["detect", path, "--camera", str(nan_cam)], "NaN"),
        (["detect", path, "--camera", str(zero_cam)], "focal lengths must be positive"),
        (["detect", path, "--config", str(bad_cfg)], "unknown config key 'marker.sise'.*valid keys.*size"),
        (["detect", path, "--camera", str(tmp_path / "none.yaml")], "camera file not found"),
    ]
    for argv, match in cases:
        code, _, err = _run(argv, capsys)
        assert code == 2, (argv, err)
        import re

        assert re.search(match, _error_line(err)), (argv, err)


def test_spatial_pair_with_different_sizes_errors_or_resizes(tmp_path, capsys):
    first, second, truth, _ = S.dual_pair(distance=0.45)
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    cv2.imwrite(str(a), first)
    cv2.imwrite(str(b), cv2.resize(second, (S.W // 2, S.H // 2)))
    code, _, err = _run(["detect", "--mode", "spatial", str(a), str(b)], capsys)
    assert code == 2 and "differ in size" in _error_line(err)
    code, out, err = _run(["detect", "--mode", "spatial", str(a), str(b), "--resize-second", "--json"], capsys)
    assert code == 0, err


def test_config_defaults_round_trip(tmp_path, capsys, masking_png):
    code, out, _ = _run(["config", "--defaults"], capsys)
    assert code == 0 and "mode: masking" in out
    cfg = tmp_path / "defaults.yaml"
    cfg.write_text(out)
    code, out2, _ = _run(["config", "--check", str(cfg)], capsys)
    assert code == 0
    path, _ = masking_png
    code, _, err = _run(["detect", path, "--config", str(cfg), "--json"], capsys)
    assert code == 0, err


def test_cli_flags_override_config_file(tmp_path, capsys, masking_png):
    path, truth = masking_png
    cfg = tmp_path / "c.yaml"
    cfg.write_text("mode: thresholding\nmarker:\n  ids: [3]\n")
    code, out, _ = _run(["detect", path, "--config", str(cfg), "--mode", "masking", "--set", "marker.ids=[]", "--json"], capsys)
    assert code == 0
    assert [m["id"] for m in json.loads(out)["markers"]] == [truth.id]


def test_console_script_runs_as_module_without_traceback(tmp_path):
    r = subprocess.run([sys.executable, "-m", "imarker", "detect", str(tmp_path / "nope.png")], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.startswith("error: ") and "Traceback" not in r.stderr


def test_a_ctrl_c_wrapped_by_a_c_extension_still_exits_130(monkeypatch):
    # numba loading a cached kernel when SIGINT lands turns the KeyboardInterrupt into a SystemError
    from imarker.cli import detect, main as cli

    def interrupted(_args):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise SystemError("<function _numba_unpickle> returned a result with an exception set") from exc

    monkeypatch.setattr(detect, "run", interrupted)
    assert cli.main(["detect", "sim:frames=1"]) == 130
    assert not cli.raised_from(SystemError("other"), KeyboardInterrupt)

    def broken(_args):
        raise SystemError("not an interrupt")

    monkeypatch.setattr(detect, "run", broken)
    with pytest.raises(SystemError, match="not an interrupt"):
        cli.main(["detect", "sim:frames=1"])
