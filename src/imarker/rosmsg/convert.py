"""Conversions between ROS image messages and numpy arrays (a small cv_bridge), stamps and rotations.

Works on any object with the message's fields (rclpy messages, rosbags dataclasses), so the node
and the offline bag tools share it. Images come out in the library's convention
(:mod:`imarker.types`): ``(H, W, 3) uint8`` BGR or ``(H, W) uint8`` grey.

Example
-------
>>> import numpy as np
>>> fields = image_fields(np.zeros((2, 3), np.uint8))
>>> fields["encoding"], fields["step"]
('mono8', 3)
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, Sequence

import cv2
import numpy as np

from ..fileio import MAX_IMAGE_PIXELS, decode_image
from ..geometry import quaternion_to_matrix, transform, transform_parts
from ..types import Detection, ImarkerError

__all__ = [
    "IMAGE_ENCODINGS",
    "image_to_numpy",
    "compressed_to_numpy",
    "image_fields",
    "compress_image",
    "stamp_to_seconds",
    "seconds_to_stamp",
    "ros_pose_covariance",
    "reexpress_poses",
]

# encoding -> (channels, dtype, cv2 conversion to BGR/grey or None)
_ENCODINGS: dict[str, tuple[int, type, int | None]] = {
    "mono8": (1, np.uint8, None),
    "8uc1": (1, np.uint8, None),
    "mono16": (1, np.uint16, None),
    "16uc1": (1, np.uint16, None),
    "bgr8": (3, np.uint8, None),
    "8uc3": (3, np.uint8, None),
    "rgb8": (3, np.uint8, cv2.COLOR_RGB2BGR),
    "bgra8": (4, np.uint8, cv2.COLOR_BGRA2BGR),
    "8uc4": (4, np.uint8, cv2.COLOR_BGRA2BGR),
    "rgba8": (4, np.uint8, cv2.COLOR_RGBA2BGR),
    "bgr16": (3, np.uint16, None),
    "rgb16": (3, np.uint16, cv2.COLOR_RGB2BGR),
    "yuv422": (2, np.uint8, cv2.COLOR_YUV2BGR_UYVY),  # ROS "yuv422" is UYVY byte order
    "uyvy": (2, np.uint8, cv2.COLOR_YUV2BGR_UYVY),
    "yuv422_yuy2": (2, np.uint8, cv2.COLOR_YUV2BGR_YUY2),
    "yuyv": (2, np.uint8, cv2.COLOR_YUV2BGR_YUY2),
    "bayer_rggb8": (1, np.uint8, cv2.COLOR_BayerRG2BGR),
    "bayer_bggr8": (1, np.uint8, cv2.COLOR_BayerBG2BGR),
    "bayer_gbrg8": (1, np.uint8, cv2.COLOR_BayerGB2BGR),
    "bayer_grbg8": (1, np.uint8, cv2.COLOR_BayerGR2BGR),
}

#: encodings :func:`image_to_numpy` accepts (lower case; ROS names are case-insensitive here)
IMAGE_ENCODINGS = tuple(_ENCODINGS)


def image_to_numpy(msg: Any) -> np.ndarray:
    """Decode a ``sensor_msgs/Image`` into ``(H, W, 3) uint8`` BGR or ``(H, W) uint8`` grey.

    16-bit images keep their high byte (as :func:`imarker.sources.files.read_image` does); colour
    orders, alpha, YUV 4:2:2 and Bayer patterns are converted to BGR. Row padding (``step``) and
    big-endian 16-bit data are honoured.

    Raises
    ------
    ImarkerError
        On an unsupported encoding (the message lists the supported ones) or a data buffer that
        does not match ``height``, ``width`` and ``step``.
    """
    encoding = str(msg.encoding).strip().lower()
    if encoding not in _ENCODINGS:
        raise ImarkerError(
            f"image encoding {msg.encoding!r} is not supported; use one of {', '.join(IMAGE_ENCODINGS)} "
            "(or republish with image_transport/image_proc)"
        )
    channels, dtype, conversion = _ENCODINGS[encoding]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    itemsize = np.dtype(dtype).itemsize
    row = w * channels * itemsize
    buf = np.frombuffer(msg.data, dtype=np.uint8) if not isinstance(msg.data, np.ndarray) else msg.data.view(np.uint8)
    if h == 0 or w == 0:
        return np.zeros((h, w, 3) if channels > 1 else (h, w), np.uint8)
    if h * w > MAX_IMAGE_PIXELS:
        raise ImarkerError(f"image of {w}x{h} px is larger than the {MAX_IMAGE_PIXELS // 2**20} MP imarker processes")
    if channels == 2 and w % 2:
        raise ImarkerError(f"a {msg.encoding} (YUV 4:2:2) image needs an even width, got width={w}")
    if step < row or buf.size < step * (h - 1) + row:
        raise ImarkerError(
            f"image data does not match its header: {buf.size} bytes for height={h}, width={w}, "
            f"step={step}, encoding={msg.encoding} (needs step >= {row} and {step * h} bytes)"
        )
    if buf.size < step * h:  # last row without padding
        buf = np.concatenate([buf, np.zeros(step * h - buf.size, np.uint8)])
    rows = buf[: step * h].reshape(h, step)[:, :row]
    order = ">" if int(getattr(msg, "is_bigendian", 0)) else "<"
    img = np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(order) if itemsize > 1 else dtype)
    img = img.reshape((h, w) if channels == 1 else (h, w, channels))
    if itemsize > 1:
        img = (img.astype(np.uint16) >> 8).astype(np.uint8)
    if conversion is not None:
        try:
            img = cv2.cvtColor(img, conversion)
        except cv2.error as exc:
            raise ImarkerError(f"a {msg.encoding} image of {w}x{h} px cannot be converted to BGR "
                               f"({' '.join(str(exc.err).split())})") from None
    return img


def compressed_to_numpy(msg: Any) -> np.ndarray:
    """Decode a ``sensor_msgs/CompressedImage`` (JPEG, PNG, ...) into BGR or grey uint8.

    Raises
    ------
    ImarkerError
        For ``compressedDepth`` images, undecodable data, or a header claiming more than
        :data:`imarker.fileio.MAX_IMAGE_PIXELS` (checked before decoding).
    """
    fmt = str(getattr(msg, "format", ""))
    if "compresseddepth" in fmt.lower():
        raise ImarkerError(f"compressed image format {fmt!r} is a depth image; subscribe to a colour or grey image")
    buf = np.frombuffer(msg.data, dtype=np.uint8) if not isinstance(msg.data, np.ndarray) else msg.data.view(np.uint8)
    img = decode_image(buf, f"compressed image ({fmt or 'unknown format'}, {buf.size} bytes)")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    # "rgb8; jpeg compressed bgr8" is image_transport's way of saying the pixels were swapped first
    if fmt.lower().startswith("rgb8") and img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    return img


def image_fields(image: np.ndarray, encoding: str | None = None) -> dict[str, Any]:
    """The ``sensor_msgs/Image`` fields (without header) for a uint8 array.

    ``encoding`` defaults to ``mono8`` for ``(H, W)`` and ``bgr8`` for ``(H, W, 3)``; ``data`` is
    ``bytes``.

    Raises
    ------
    ImarkerError
        For a non-uint8 array or a shape that does not match ``encoding``.
    """
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise ImarkerError(f"image must be uint8, got {arr.dtype}")
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    default = {2: "mono8"}.get(arr.ndim) or {3: "bgr8", 4: "bgra8"}.get(arr.shape[2] if arr.ndim == 3 else 0)
    if default is None:
        raise ImarkerError(f"image must be (H, W) or (H, W, 3|4), got shape {arr.shape}")
    encoding = encoding or default
    channels, dtype, _ = _ENCODINGS.get(encoding.lower(), (0, None, None))
    if dtype is not np.uint8 or channels != (1 if arr.ndim == 2 else arr.shape[2]):
        raise ImarkerError(f"encoding {encoding!r} does not fit a uint8 image of shape {arr.shape}")
    arr = np.ascontiguousarray(arr)
    h, w = arr.shape[:2]
    return {
        "height": int(h),
        "width": int(w),
        "encoding": encoding,
        "is_bigendian": 0,
        "step": int(w * channels),
        "data": arr.tobytes(),
    }


def compress_image(image: np.ndarray, fmt: str = "jpeg", quality: int = 90) -> tuple[str, bytes]:
    """Encode a BGR/grey uint8 image for ``sensor_msgs/CompressedImage``: returns (format, data)."""
    fmt = fmt.lower()
    if fmt not in ("jpeg", "png"):
        raise ImarkerError(f"compressed format must be 'jpeg' or 'png', got {fmt!r}")
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if fmt == "jpeg" else []
    ok, data = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", np.asarray(image), params)
    if not ok:
        raise ImarkerError(f"image of shape {np.asarray(image).shape} could not be encoded as {fmt}")
    kind = "mono8" if np.asarray(image).ndim == 2 else "bgr8"
    return f"{kind}; {fmt} compressed {kind}", data.tobytes()


def stamp_to_seconds(stamp: Any) -> float:
    """``builtin_interfaces/Time`` -> seconds."""
    return int(stamp.sec) + int(stamp.nanosec) * 1e-9


def seconds_to_stamp(t: float) -> tuple[int, int]:
    """Seconds -> ``(sec, nanosec)`` with ``0 <= nanosec < 1e9``."""
    ns = int(round(float(t) * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000


def ros_pose_covariance(covariance: np.ndarray | None, rvec: np.ndarray) -> list[float]:
    """A (6, 6) covariance over OpenCV's (rvec, tvec) as ``geometry_msgs/PoseWithCovariance``'s
    36 row-major numbers: (x, y, z, then rotation about the parent frame's x, y, z), m^2 and rad^2.

    The rotation rows are the rotation vector's perturbation carried to small rotations of the
    parent frame (``R(r + dr) = exp([J dr]x) R(r)``, :func:`imarker.pose.rotation_vector_jacobian`); every element
    is infinite when ``covariance`` is None or not finite (not estimated).
    """
    if covariance is None or not np.all(np.isfinite(covariance)):
        return [math.inf] * 36
    from ..pose import rotation_vector_jacobian

    jac = rotation_vector_jacobian(rvec)
    a = np.zeros((6, 6))
    a[:3, 3:] = np.eye(3)  # position <- tvec
    a[3:, :3] = jac  # rotation about the parent axes <- rvec
    return [float(v) for v in (a @ np.asarray(covariance, np.float64) @ a.T).reshape(36)]


def reexpress_poses(detections: Sequence[Detection], rotation_xyzw: Sequence[float],
                    translation: Sequence[float]) -> list[Detection]:
    """``detections`` with their poses carried into another frame: ``rotation_xyzw`` (a unit
    quaternion, x y z w) and ``translation`` (m) place the image frame in that frame, as a
    ``geometry_msgs/Transform`` from tf2 does. Detections without a pose are kept as they are."""
    out_from_image = transform(quaternion_to_matrix(tuple(rotation_xyzw)), tuple(translation))
    out = []
    for d in detections:
        if d.pose is None:
            out.append(d)
            continue
        rvec, tvec = transform_parts(out_from_image @ transform(d.pose.rvec, d.pose.tvec))
        out.append(replace(d, pose=replace(d.pose, rvec=rvec, tvec=tvec)))
    return out
