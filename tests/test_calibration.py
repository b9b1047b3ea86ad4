"""Camera and rig calibration on simulated board views with known intrinsics and homographies."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

import scenes
from imarker.calibration import (
    Board,
    ViewCollector,
    board_homography,
    calibrate_camera,
    calibrate_rig,
    detect_board,
    parse_board,
    registration_residual_px,
    sharpness,
)
from imarker.camera import load_intrinsics
from imarker.cli.main import main
from imarker.rig import load_rig
from imarker.sim import render_planar
from imarker.types import CameraIntrinsics, ImarkerError

W, H = 640, 480
TRUE = CameraIntrinsics(np.array([[600.0, 0, 322.0], [0, 605.0, 238.0], [0, 0, 1]]), np.array([-0.25, 0.08, 0, 0, 0]), W, H)
PX = 40  # texture px per square


def board_views(board: Board, n: int, cam=TRUE, seed=0, noise=2.0):
    """``n`` renders of ``board`` at random poses through ``cam`` (with its distortion)."""
    tex = board.image(PX)
    plane = (tex.shape[1] / PX * board.square, tex.shape[0] / PX * board.square)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        ax, ay = rng.uniform(-0.5, 0.5, 2)
        r = cv2.Rodrigues(np.array([np.pi + ax, ay, rng.uniform(-0.3, 0.3)]))[0]
        tvec = np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.06, 0.06), rng.uniform(0.45, 0.7)])
        out.append(render_planar(tex, cv2.Rodrigues(r)[0].ravel(), tvec, plane, cam, background=128, noise_sigma=noise, rng=rng))
    return out


@pytest.fixture(scope="module")
def chess_views():
    return board_views(parse_board("chessboard:9x6:0.03"), 11)


def _check_recovered(intr: CameraIntrinsics):
    for got, want in ((intr.fx, TRUE.fx), (intr.fy, TRUE.fy), (intr.cx, TRUE.cx), (intr.cy, TRUE.cy)):
        assert abs(got - want) / want < 0.01
    assert intr.distortion[0] < 0 and np.sign(intr.distortion[0]) == np.sign(TRUE.distortion[0])
    assert (intr.width, intr.height) == (W, H)


def test_parse_board_and_errors():
    b = parse_board("chessboard:9x6:0.024")
    assert (b.kind, b.cols, b.rows, b.square, b.corner_count) == ("chessboard", 9, 6, 0.024, 54)
    np.testing.assert_allclose(b.object_points()[10], [0.024, 0.024, 0])
    c = parse_board("charuco:5x7:0.04:0.02:DICT_6X6_250")
    assert (c.corner_count, c.object_points().shape) == (24, (24, 3))
    with pytest.raises(ImarkerError, match="is not understood; use chessboard:COLSxROWS"):
        parse_board("chessboard:9by6")
    with pytest.raises(ImarkerError, match="marker size must be in"):
        parse_board("charuco:5x7:0.04:0.05:DICT_6X6_250")
    with pytest.raises(ImarkerError, match="square size must be > 0"):
        parse_board("chessboard:9x6:0")


def test_chessboard_calibration_recovers_known_intrinsics(chess_views):
    col = ViewCollector(parse_board("chessboard:9x6:0.03"))
    for i, img in enumerate(chess_views):
        assert col.add(img, i) == (True, "accepted")
    res = calibrate_camera(col.views)
    _check_recovered(res.intrinsics)
    assert res.rms_px < 0.2 and len(res.per_view_px) == 11 and max(res.per_view_px) < 0.3
    assert col.coverage_fraction > 0.4 and "#" in col.coverage_text()


def test_charuco_calibration_recovers_known_intrinsics():
    board = parse_board("charuco:7x5:0.04:0.03:DICT_6X6_250")
    col = ViewCollector(board)
    for i, img in enumerate(board_views(board, 10, seed=3)):
        col.add(img, i)
    assert len(col.views) >= 9
    _check_recovered(calibrate_camera(col.views).intrinsics)


def test_blurred_duplicate_and_boardless_views_are_rejected(chess_views):
    col = ViewCollector(parse_board("chessboard:9x6:0.03"))
    assert col.add(chess_views[0], 0)[0]
    ok, why = col.add(chess_views[0].copy(), 1)
    assert not ok and why == "duplicate of view 0"
    blurred = cv2.GaussianBlur(chess_views[1], (0, 0), 3.0)
    ok, why = col.add(blurred, 2)
    assert not ok and (why.startswith("blurred") or why == "no board")
    assert not col.add(np.full((H, W), 128, np.uint8), 3)[0]
    assert col.rejected["duplicate"] == 1 and col.rejected["no board"] >= 1
    assert sharpness(blurred) < sharpness(chess_views[1])


def test_calibration_refuses_too_few_views(chess_views):
    col = ViewCollector(parse_board("chessboard:9x6:0.03"))
    for i, img in enumerate(chess_views[:4]):
        col.add(img, i)
    with pytest.raises(ImarkerError, match="only 4 usable board view\\(s\\), at least 8 needed"):
        calibrate_camera(col.views)
    with pytest.raises(ImarkerError, match="model must be plumb_bob or rational"):
        calibrate_camera(col.views, model="fisheye")
    assert detect_board(np.zeros((50, 50), np.uint8), parse_board("chessboard:9x6:0.03")) is None


def test_calibrate_camera_cli_writes_both_formats_that_load_identically(tmp_path, chess_views, capsys):
    for i, img in enumerate(chess_views):
        cv2.imwrite(str(tmp_path / f"v{i:02d}.png"), img)
    out = tmp_path / "cam.yaml"
    assert main(["calibrate", "camera", str(tmp_path), "--board", "chessboard:9x6:0.03", "--out", str(out), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    a, b = load_intrinsics(out), load_intrinsics(tmp_path / "cam_camera_info.yaml")
    np.testing.assert_allclose(a.matrix, b.matrix)
    np.testing.assert_allclose(a.distortion, b.distortion)
    _check_recovered(a)
    assert len(data["per_view_px"]) == 11 and data["rms_px"] < 0.2


def test_calibrate_camera_cli_refuses_with_a_clear_message(tmp_path, chess_views, capsys):
    cv2.imwrite(str(tmp_path / "one.png"), chess_views[0])
    rc = main(["calibrate", "camera", str(tmp_path / "one.png"), "--board", "chessboard:9x6:0.03", "--out", str(tmp_path / "c.yaml")])
    assert rc == 2 and "error: only 1 usable board view(s), at least 8 needed" in capsys.readouterr().err
    assert not (tmp_path / "c.yaml").exists()


# ------------------------------------------------------------------------------------------ rig
def _grid_error(h, h_true):
    xs, ys = np.meshgrid(np.linspace(40, W - 40, 10), np.linspace(40, H - 40, 8))
    p = np.stack([xs.ravel(), ys.ravel()], 1).reshape(-1, 1, 2)
    return float(np.linalg.norm(cv2.perspectiveTransform(p, h) - cv2.perspectiveTransform(p, h_true), axis=2).max())


def _misregistration(mirrored):
    a = np.radians(1.5)
    mis = np.array([[np.cos(a), -np.sin(a), 6.0], [np.sin(a), np.cos(a), -4.0], [1e-5, -1e-5, 1.0]])
    f = np.array([[-1.0, 0, W - 1.0], [0, 1, 0], [0, 0, 1]]) if mirrored else np.eye(3)
    return f @ mis  # first px -> second px


@pytest.mark.parametrize("mirrored", [True, False])
def test_rig_from_texture_recovers_the_homography_sub_pixel(mirrored):
    first, second, _, h_true = scenes.dual_pair(mirrored=mirrored, seed=1)
    res = calibrate_rig([(first, second)])
    assert res.method == "features" and res.rig.mirrored is mirrored
    assert _grid_error(res.rig.homography, h_true) < 0.3
    assert res.rig.residual_px < 0.3
    assert res.rig.gain_ratio == pytest.approx(1.15, abs=0.03)
    assert res.rig.first_size == (W, H)


@pytest.mark.parametrize("spec", ["chessboard:9x6:0.03", "charuco:7x5:0.04:0.03:DICT_6X6_250"])
@pytest.mark.parametrize("mirrored", [True, False])
def test_rig_from_a_board_recovers_the_homography_sub_pixel(spec, mirrored):
    board = parse_board(spec)
    cam = CameraIntrinsics.from_fov(W, H, 69.0)
    h12 = _misregistration(mirrored)
    pairs = []
    for img in board_views(board, 2, cam=cam, seed=5, noise=1.0):
        sec = cv2.warpPerspective(img, h12, (W, H), flags=cv2.INTER_LINEAR, borderValue=128)
        pairs.append((img, np.clip(sec / 1.1, 0, 255).astype(np.uint8)))
    res = calibrate_rig(pairs, board=board)
    h_true = np.linalg.inv(h12)
    assert res.method == "board" and res.pairs_used == 2 and res.rig.mirrored is mirrored
    assert _grid_error(res.rig.homography, h_true / h_true[2, 2]) < 0.5
    assert res.rig.residual_px < 0.2
    assert res.rig.gain_ratio == pytest.approx(1.1, abs=0.03)


def test_rig_errors():
    first, second, _, h = scenes.dual_pair(seed=1)
    with pytest.raises(ImarkerError, match="at least one image pair"):
        calibrate_rig([])
    with pytest.raises(ImarkerError, match="rig pairs differ in size"):
        calibrate_rig([(first, second), (first[:200], second[:200])])
    with pytest.raises(ImarkerError, match="no pair could be registered"):
        flat = np.full((H, W), 90, np.uint8)
        calibrate_rig([(flat, flat)])
    with pytest.raises(ImarkerError, match="board was not found in both views"):
        board_homography([(first, second)], parse_board("chessboard:9x6:0.03"))
    with pytest.raises(ImarkerError, match="mirrored must be auto, yes or no"):
        calibrate_rig([(first, second)], mirrored="maybe")


def test_registration_residual_measures_a_known_offset():
    first, second, _, h = scenes.dual_pair(seed=2)
    assert registration_residual_px(first, second, h) < 0.1
    off = h.copy()
    off[0, 2] += 0.5
    assert registration_residual_px(first, second, off) == pytest.approx(0.5, abs=0.1)


def test_calibrate_rig_cli_writes_a_rig_that_refuses_other_sizes(tmp_path, capsys):
    first, second, _, h_true = scenes.dual_pair(mirrored=True, seed=1)
    a, b = tmp_path / "first.png", tmp_path / "second.png"
    cv2.imwrite(str(a), first)
    cv2.imwrite(str(b), second)
    out = tmp_path / "rig.yaml"
    assert main(["calibrate", "rig", str(a), str(b), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "mirrored: yes" in text and "residual" in text
    rig = load_rig(out)
    assert _grid_error(rig.homography, h_true) < 0.3
    rig.check_sizes(first.shape, second.shape)
    with pytest.raises(ImarkerError, match="rig file is valid for 640x480"):
        rig.check_sizes((240, 320, 3), (240, 320, 3))
    assert main(["calibrate", "rig", str(a), "--out", str(out)]) == 2
    assert "needs FIRST and SECOND" in capsys.readouterr().err
