"""Reading and writing camera intrinsics: OpenCV FileStorage (YAML/XML) and ROS ``camera_info`` YAML.

The format is detected from the content, so ``--camera`` accepts either. Both writers produce
files that load back to identical intrinsics.
"""

from __future__ import annotations

import logging

from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import yaml

from .fileio import load_yaml_file, write_text
from .types import CameraIntrinsics, ImarkerError

__all__ = ["load_intrinsics", "save_intrinsics", "intrinsics_from_camera_info", "fit_intrinsics", "IntrinsicsFit"]


#: Largest image side a camera file may declare, px (OpenCV's remap limit, SHRT_MAX).
_MAX_SIDE = 32767


def _image_side(name: str, value: object) -> int:
    """An image_width/height entry as an int in 0-32767 (0 = unknown); ImarkerError otherwise."""
    if isinstance(value, bool) or value is None:
        raise ImarkerError(f"camera {name} must be an integer number of px, got {value!r}")
    try:
        f = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ImarkerError(f"camera {name} must be an integer number of px, got {value!r}") from None
    if not (np.isfinite(f) and f == int(f) and 0 <= f <= _MAX_SIDE):
        raise ImarkerError(f"camera {name} must be an integer in 0-{_MAX_SIDE} px, got {value!r}")
    return int(f)


def fit_intrinsics(intrinsics: CameraIntrinsics, width: int, height: int) -> tuple[CameraIntrinsics, str]:
    """The intrinsics valid for a ``width`` x ``height`` image, and a note saying what was done.

    The one calibration-vs-image-size check of the CLI, the library, the GUI and the ROS node.
    Equal sizes (or a calibration of unknown size, 0x0) give ``(intrinsics, "")``; an image that
    is an exact integer binning of the calibrated size gives the scaled intrinsics and a note.

    Raises
    ------
    ImarkerError
        For any other size: a pose from a calibration of another resolution would be wrong.

    Example
    -------
    >>> k, note = fit_intrinsics(CameraIntrinsics.from_fov(1024, 768, 60.0), 512, 384)
    >>> note
    'image 512x384 is a 2x2 binning of the calibrated 1024x768: camera matrix scaled'
    """
    if not isinstance(intrinsics, CameraIntrinsics):
        raise ImarkerError(f"intrinsics must be a CameraIntrinsics, got {type(intrinsics).__name__}")
    cw, ch = intrinsics.width, intrinsics.height
    if cw <= 0 or ch <= 0 or (cw, ch) == (width, height):
        return intrinsics, ""
    bx, by = cw // max(width, 1), ch // max(height, 1)
    if bx >= 1 and by >= 1 and bx * width == cw and by * height == ch:
        return intrinsics.scaled(width, height), (
            f"image {width}x{height} is a {bx}x{by} binning of the calibrated {cw}x{ch}: camera matrix scaled")
    raise ImarkerError(
        f"image is {width}x{height} but the camera calibration is {cw}x{ch} (not an exact binning); "
        "poses would be wrong: calibrate at this resolution, or check the camera file or camera_info")


def _numbers(name: str, values: object) -> np.ndarray:
    """A list of finite numbers as a float64 vector; ImarkerError naming ``name`` otherwise."""
    if isinstance(values, (str, bytes, dict)) or values is None:
        raise ImarkerError(f"camera_info {name} must be a list of numbers, got {values!r:.60}")
    try:
        arr = np.asarray(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ImarkerError(f"camera_info {name} must be a list of numbers, got {values!r:.60}") from None
    if arr.dtype == object or not np.all(np.isfinite(arr)):
        raise ImarkerError(f"camera_info {name} must hold finite numbers (no NaN or inf), got {values!r:.60}")
    if arr.size and np.abs(arr).max() > 1e9:  # focal lengths are < 1e6 px even for long lenses
        raise ImarkerError(f"camera_info {name} holds values beyond 1e9, got {values!r:.60}")
    return arr


def _read_opencv(path: Path) -> CameraIntrinsics:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        if not fs.isOpened():
            raise ImarkerError(f"cannot read camera file {path}")
        k_node = fs.getNode("camera_matrix")
        if k_node.empty():
            k_node = fs.getNode("K")
        if k_node.empty():
            raise ImarkerError(
                f"camera file {path} has no camera_matrix; expected OpenCV keys camera_matrix and "
                "distortion_coefficients, or a ROS camera_info YAML"
            )
        k = k_node.mat()
        d_node = fs.getNode("distortion_coefficients")
        if d_node.empty():
            d_node = fs.getNode("D")
        d = d_node.mat() if not d_node.empty() else np.zeros(5)
        if d is None:
            d = np.zeros(5)
        w = fs.getNode("image_width")
        h = fs.getNode("image_height")
        width = _image_side("image_width", w.real()) if not w.empty() else 0
        height = _image_side("image_height", h.real()) if not h.empty() else 0
    finally:
        fs.release()
    if k is None:
        raise ImarkerError(f"camera file {path}: camera_matrix is not a matrix")
    return CameraIntrinsics(np.asarray(k, dtype=np.float64), np.asarray(d, dtype=np.float64).reshape(-1), width, height)


def intrinsics_from_camera_info(
    k: list[float] | np.ndarray,
    d: list[float] | np.ndarray,
    width: int,
    height: int,
    p: list[float] | np.ndarray | None = None,
    rectified: bool = False,
) -> CameraIntrinsics:
    """Intrinsics from ROS camera_info fields (K row-major 9, D, P row-major 12).

    With ``rectified`` the projection matrix P gives the camera matrix and distortion is zero,
    as image_proc's rectified images require.
    """
    width, height = _image_side("image_width", width), _image_side("image_height", height)
    if rectified:
        pm = _numbers("P", p) if p is not None else np.zeros(0)
        if pm.size != 12:
            raise ImarkerError("rectified images need a 12-element projection matrix P in camera_info")
        return CameraIntrinsics(pm.reshape(3, 4)[:, :3].copy(), np.zeros(5), width, height)
    km = _numbers("K", k)
    if km.size != 9:
        raise ImarkerError(f"camera_info K must have 9 elements, got {km.size}")
    dv = _numbers("D", d)
    if dv.size == 0:
        dv = np.zeros(5)
    return CameraIntrinsics(km.reshape(3, 3), dv, width, height)


def _read_ros(path: Path, data: dict) -> CameraIntrinsics:
    try:
        k = data["camera_matrix"]["data"]
        d = (data.get("distortion_coefficients") or {}).get("data", [])
        width = data.get("image_width", 0)
        height = data.get("image_height", 0)
    except (KeyError, TypeError, AttributeError) as exc:
        raise ImarkerError(f"camera file {path} is not a valid ROS camera_info YAML (missing {exc})") from None
    try:
        return intrinsics_from_camera_info(k, d, width, height)
    except ImarkerError as exc:
        raise ImarkerError(f"camera file {path}: {exc}") from None


def load_intrinsics(path: str | Path) -> CameraIntrinsics:
    """Load intrinsics from an OpenCV FileStorage YAML/XML or a ROS camera_info YAML.

    Raises
    ------
    ImarkerError
        If the file is missing or unreadable, or holds NaN or a non-positive focal length.
    """
    p = Path(path)
    if not p.is_file():
        raise ImarkerError(f"camera file not found: {p}; create one with imarker calibrate camera")
    try:
        text = p.read_bytes().decode("utf-8", errors="replace")  # only to tell OpenCV's format from ROS's
    except OSError as exc:
        raise ImarkerError(f"camera file {p} cannot be read: {exc.strerror or exc}") from None
    head = text.lstrip()[:64]
    if p.suffix.lower() == ".xml" or head.startswith("%YAML") or head.startswith("<?xml") or "!!opencv-matrix" in text:
        try:
            return _read_opencv(p)
        except (cv2.error, SystemError) as exc:  # a garbled file makes FileStorage raise SystemError
            raise ImarkerError(f"camera file {p} could not be parsed: {exc.msg if hasattr(exc, 'msg') else exc}") from None
    data = load_yaml_file(p, "camera file")
    if not isinstance(data, dict):
        raise ImarkerError(f"camera file {p} holds no camera calibration")
    if isinstance(data.get("camera_matrix"), dict):
        return _read_ros(p, data)
    raise ImarkerError(
        f"camera file {p} is neither OpenCV FileStorage nor ROS camera_info; "
        "expected a camera_matrix entry"
    )


def save_intrinsics(
    intrinsics: CameraIntrinsics,
    path: str | Path,
    fmt: Literal["opencv", "ros"] = "opencv",
    camera_name: str = "camera",
    reprojection_error: float | None = None,
) -> Path:
    """Write ``intrinsics`` as OpenCV FileStorage YAML (``fmt="opencv"``) or ROS camera_info YAML."""
    p = Path(path)
    if fmt == "opencv":
        # written in memory, then atomically: a crash never leaves a half-written file
        kind = ".xml" if p.suffix.lower() == ".xml" else ".yaml"
        fs = cv2.FileStorage(kind, cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
        fs.write("image_width", int(intrinsics.width))
        fs.write("image_height", int(intrinsics.height))
        fs.write("camera_matrix", intrinsics.matrix)
        fs.write("distortion_coefficients", intrinsics.distortion.reshape(1, -1))
        if reprojection_error is not None:
            fs.write("avg_reprojection_error", float(reprojection_error))
        return write_text(p, fs.releaseAndGetString())
    if fmt == "ros":
        d = intrinsics.distortion.reshape(-1)
        model = "rational_polynomial" if d.size == 8 else "plumb_bob"
        k = intrinsics.matrix
        proj = np.hstack([k, np.zeros((3, 1))])
        data = {
            "image_width": int(intrinsics.width),
            "image_height": int(intrinsics.height),
            "camera_name": camera_name,
            "camera_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in k.reshape(-1)]},
            "distortion_model": model,
            "distortion_coefficients": {"rows": 1, "cols": int(d.size), "data": [float(v) for v in d]},
            "rectification_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in np.eye(3).reshape(-1)]},
            "projection_matrix": {"rows": 3, "cols": 4, "data": [float(v) for v in proj.reshape(-1)]},
        }
        return write_text(p, yaml.safe_dump(data, sort_keys=False))
    raise ImarkerError(f"fmt must be 'opencv' or 'ros', got {fmt!r}")


class IntrinsicsFit:
    """:func:`fit_intrinsics` for a stream: the fit of the last intrinsics and image size kept,
    its note logged once (an exact binning is scaled and said; any other size raises)."""

    def __init__(self) -> None:
        self._last: tuple | None = None  # ((id of the intrinsics, w, h), the intrinsics fitted)

    def __call__(self, intrinsics: CameraIntrinsics | None, width: int, height: int) -> CameraIntrinsics | None:
        if intrinsics is None:
            return None
        key = (id(intrinsics), width, height)
        if self._last is None or self._last[0] != key:
            fitted, note = fit_intrinsics(intrinsics, width, height)
            self._last = (key, fitted)
            if note:
                logging.getLogger("imarker").warning(note)
        return self._last[1]
