"""Unit tests of imarker.rig: the dual-vision rig file."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from imarker.rig import RigCalibration, load_rig, save_rig
from imarker.types import ImarkerError

H = np.array([[-1.0, 0.02, 639.0], [0.01, 1.0, -3.0], [1e-5, 0.0, 1.0]])


def _rig(**kw) -> RigCalibration:
    args = dict(homography=H * 2.0, first_size=(640, 480), second_size=(640, 480), mirrored=True, gain_ratio=1.15, residual_px=0.2)
    args.update(kw)
    return RigCalibration(**args)


def test_rig_normalises_the_homography_scale():
    rig = _rig()
    assert rig.homography[2, 2] == 1.0
    np.testing.assert_allclose(rig.homography, H)


def test_save_and_load_rig_round_trip(tmp_path):
    rig = _rig()
    path = save_rig(rig, tmp_path / "rig.yaml")
    data = yaml.safe_load(path.read_text())
    assert data["imarker_rig"] == 1 and data["mirrored"] is True
    back = load_rig(path)
    np.testing.assert_allclose(back.homography, rig.homography)
    got = (back.first_size, back.second_size, back.mirrored, back.gain_ratio, back.residual_px)
    assert got == ((640, 480), (640, 480), True, 1.15, 0.2)


def test_rig_maps_second_view_points_to_first_view():
    rig = _rig(homography=np.array([[1.0, 0, 5.0], [0, 1.0, -2.0], [0, 0, 1.0]]))
    x2 = np.array([100.0, 50.0, 1.0])
    x1 = rig.homography @ x2
    np.testing.assert_allclose(x1[:2] / x1[2], [105.0, 48.0])


def test_check_sizes_accepts_matching_frames_and_names_the_sizes_otherwise():
    rig = _rig(second_size=(320, 240))
    rig.check_sizes((480, 640, 3), (240, 320))
    with pytest.raises(ImarkerError, match="rig file is valid for 640x480 / 320x240 frames, got 640x480 / 640x480"):
        rig.check_sizes((480, 640, 3), (480, 640, 3))


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"homography": np.eye(2)}, "finite 3x3"),
        ({"homography": np.full((3, 3), np.nan)}, "finite 3x3"),
        ({"homography": np.zeros((3, 3))}, "singular"),
        ({"first_size": (0, 480)}, "first_size must be"),
        ({"second_size": (640,)}, "second_size must be"),
        ({"gain_ratio": 0.0}, "gain_ratio must be > 0"),
        ({"gain_ratio": float("nan")}, "gain_ratio must be > 0"),
    ],
)
def test_rig_rejects_invalid_values(kw, match):
    with pytest.raises(ImarkerError, match=match):
        _rig(**kw)


def test_load_rig_missing_file(tmp_path):
    with pytest.raises(ImarkerError, match="rig file not found: .*imarker calibrate rig"):
        load_rig(tmp_path / "none.yaml")


def test_load_rig_without_homography(tmp_path):
    p = tmp_path / "r.yaml"
    p.write_text("mirrored: true\n")
    with pytest.raises(ImarkerError, match="has no homography"):
        load_rig(p)


def test_load_rig_malformed(tmp_path):
    p = tmp_path / "r.yaml"
    p.write_text(yaml.safe_dump({"homography": np.eye(3).tolist(), "first_size": [640, 480]}))
    with pytest.raises(ImarkerError, match="is malformed"):
        load_rig(p)
    p.write_text("homography: [unclosed\n")
    with pytest.raises(ImarkerError, match="not valid YAML"):
        load_rig(p)
