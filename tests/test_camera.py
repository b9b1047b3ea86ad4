"""Unit tests of imarker.camera: OpenCV FileStorage and ROS camera_info intrinsics I/O."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from imarker.camera import intrinsics_from_camera_info, load_intrinsics, save_intrinsics
from imarker.types import CameraIntrinsics, ImarkerError

K = np.array([[612.5, 0.0, 318.25], [0.0, 611.0, 241.75], [0.0, 0.0, 1.0]])
D = np.array([0.11, -0.23, 0.001, -0.002, 0.05])

OPENCV_TEMPLATE = """%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ {fx}, 0., 318.25, 0., 611., 241.75, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ {k1}, -0.23, 0.001, -0.002, 0.05 ]
"""


def _ros_yaml(fx=612.5, k1=0.11) -> str:
    return yaml.safe_dump(
        {
            "image_width": 640,
            "image_height": 480,
            "camera_name": "cam",
            "camera_matrix": {"rows": 3, "cols": 3, "data": [fx, 0.0, 318.25, 0.0, 611.0, 241.75, 0.0, 0.0, 1.0]},
            "distortion_model": "plumb_bob",
            "distortion_coefficients": {"rows": 1, "cols": 5, "data": [k1, -0.23, 0.001, -0.002, 0.05]},
        }
    )


def _check(intr: CameraIntrinsics) -> None:
    np.testing.assert_allclose(intr.matrix, K)
    np.testing.assert_allclose(intr.distortion, D)
    assert (intr.width, intr.height) == (640, 480)


def test_load_intrinsics_reads_hand_written_opencv_yaml(tmp_path):
    p = tmp_path / "cam.yaml"
    p.write_text(OPENCV_TEMPLATE.format(fx="612.5", k1="0.11"))
    _check(load_intrinsics(p))


def test_load_intrinsics_reads_hand_written_ros_camera_info(tmp_path):
    p = tmp_path / "cam_info.yaml"
    p.write_text(_ros_yaml())
    _check(load_intrinsics(p))


@pytest.mark.parametrize("fmt, name", [("opencv", "c.yaml"), ("opencv", "c.xml"), ("ros", "c.yaml")])
def test_save_then_load_intrinsics_round_trips(tmp_path, fmt, name):
    intr = CameraIntrinsics(K, D, 640, 480)
    path = save_intrinsics(intr, tmp_path / name, fmt=fmt)
    _check(load_intrinsics(path))


def test_save_ros_writes_camera_info_fields(tmp_path):
    path = save_intrinsics(CameraIntrinsics(K, D, 640, 480), tmp_path / "r.yaml", fmt="ros", camera_name="left")
    data = yaml.safe_load(path.read_text())
    assert data["camera_name"] == "left" and data["distortion_model"] == "plumb_bob"
    assert len(data["projection_matrix"]["data"]) == 12


def test_save_intrinsics_unknown_format(tmp_path):
    with pytest.raises(ImarkerError, match="fmt must be 'opencv' or 'ros', got 'json'"):
        save_intrinsics(CameraIntrinsics(K, D, 640, 480), tmp_path / "x", fmt="json")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "fx, k1, match", [(".nan", "0.11", "NaN"), ("612.5", ".nan", "NaN"), ("0.", "0.11", "focal lengths must be positive")]
)
def test_opencv_calibration_with_nan_or_zero_focal_is_rejected(tmp_path, fx, k1, match):
    p = tmp_path / "bad.yaml"
    p.write_text(OPENCV_TEMPLATE.format(fx=fx, k1=k1))
    with pytest.raises(ImarkerError, match=match):
        load_intrinsics(p)


@pytest.mark.parametrize(
    "fx, k1, match", [(float("nan"), 0.11, "NaN"), (612.5, float("nan"), "NaN"), (0.0, 0.11, "focal lengths must be positive")]
)
def test_ros_calibration_with_nan_or_zero_focal_is_rejected(tmp_path, fx, k1, match):
    p = tmp_path / "bad_info.yaml"
    p.write_text(_ros_yaml(fx, k1))
    with pytest.raises(ImarkerError, match=match):
        load_intrinsics(p)


def test_load_intrinsics_missing_file(tmp_path):
    with pytest.raises(ImarkerError, match="camera file not found: .*none.yaml"):
        load_intrinsics(tmp_path / "none.yaml")


def test_load_intrinsics_rejects_yaml_without_calibration(tmp_path):
    p = tmp_path / "other.yaml"
    p.write_text("foo: 1\n")
    with pytest.raises(ImarkerError, match="neither OpenCV FileStorage nor ROS camera_info"):
        load_intrinsics(p)


def test_load_intrinsics_rejects_non_yaml(tmp_path):
    p = tmp_path / "junk.yaml"
    p.write_text("camera_matrix: [unclosed\n")
    with pytest.raises(ImarkerError, match="is not valid YAML"):
        load_intrinsics(p)


def test_load_intrinsics_rejects_opencv_file_without_camera_matrix(tmp_path):
    p = tmp_path / "nok.yaml"
    p.write_text("%YAML:1.0\n---\nimage_width: 640\n")
    with pytest.raises(ImarkerError, match="has no camera_matrix"):
        load_intrinsics(p)


def test_load_intrinsics_rejects_ros_file_without_data(tmp_path):
    p = tmp_path / "nodata.yaml"
    p.write_text(yaml.safe_dump({"camera_matrix": {"rows": 3, "cols": 3}}))
    with pytest.raises(ImarkerError, match="not a valid ROS camera_info YAML"):
        load_intrinsics(p)


def test_load_intrinsics_rejects_a_binary_file(tmp_path):
    p = tmp_path / "cam.xml"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    with pytest.raises(ImarkerError, match="camera file"):
        load_intrinsics(p)


def test_intrinsics_from_camera_info_uses_k_and_d():
    intr = intrinsics_from_camera_info(K.reshape(-1).tolist(), D.tolist(), 640, 480)
    _check(intr)


def test_intrinsics_from_camera_info_empty_d_means_no_distortion():
    intr = intrinsics_from_camera_info(K.reshape(-1), [], 640, 480)
    assert intr.distortion.shape == (5,) and not intr.distortion.any()


def test_intrinsics_from_camera_info_rectified_uses_p_without_distortion():
    p = np.hstack([K * 0.5 + np.diag([0, 0, 0.5]), np.array([[1.0], [0], [0]])])
    intr = intrinsics_from_camera_info(K.reshape(-1), D, 640, 480, p=p.reshape(-1), rectified=True)
    np.testing.assert_allclose(intr.matrix, p[:, :3])
    assert not intr.distortion.any()


def test_intrinsics_from_camera_info_errors_name_the_field():
    with pytest.raises(ImarkerError, match="camera_info K must have 9 elements, got 4"):
        intrinsics_from_camera_info([1, 2, 3, 4], D, 640, 480)
    with pytest.raises(ImarkerError, match="12-element projection matrix P"):
        intrinsics_from_camera_info(K.reshape(-1), D, 640, 480, p=None, rectified=True)
    with pytest.raises(ImarkerError, match="focal lengths must be positive"):
        intrinsics_from_camera_info([0, 0, 320, 0, 0, 240, 0, 0, 1], [], 640, 480)
