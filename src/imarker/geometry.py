"""Rotations in one place: Rodrigues vectors, matrices, quaternions and 4x4 transforms.

Conventions (stated once): a rotation vector ``rvec`` (3,) is OpenCV's Rodrigues vector (axis
times angle, radians); a quaternion is ``(x, y, z, w)`` (ROS's ``geometry_msgs/Quaternion`` and
the TUM trajectory order), unit length, with ``w >= 0`` when this module makes one (the same
rotation as ``-q``); a transform ``T`` (4, 4) maps points of the child frame into the parent
frame, ``p_parent = R @ p_child + t``. File formats that store ``(w, x, y, z)`` (marker-map
layouts) go through :func:`to_wxyz` and :func:`from_wxyz`, nowhere else.

Example
-------
>>> q = rvec_to_quaternion([0.0, 0.0, np.pi / 2])      # a quarter turn about z
>>> np.round(q, 4).tolist()
[0.0, 0.0, 0.7071, 0.7071]
>>> np.allclose(quaternion_to_matrix(q) @ [1, 0, 0], [0, 1, 0])
True
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .types import ImarkerError

__all__ = [
    "rvec_to_matrix",
    "matrix_to_rvec",
    "rvec_to_quaternion",
    "quaternion_to_rvec",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "to_wxyz",
    "from_wxyz",
    "transform",
    "transform_parts",
    "rotation_angle_deg",
]


def _vector(v, n: int, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (n,):
        raise ImarkerError(f"{name} must be {n} numbers, got {a.shape[0]}")
    return a


def _rotation(r) -> np.ndarray:
    m = np.asarray(r, dtype=np.float64)
    if m.shape != (3, 3):
        raise ImarkerError(f"a rotation matrix is (3, 3), got {m.shape}")
    return m


def rvec_to_matrix(rvec) -> np.ndarray:
    """(3, 3) rotation matrix of a Rodrigues vector (``cv2.Rodrigues``)."""
    return cv2.Rodrigues(_vector(rvec, 3, "rvec"))[0]


def matrix_to_rvec(r) -> np.ndarray:
    """(3,) Rodrigues vector of a rotation matrix (``cv2.Rodrigues``; angle in [0, pi])."""
    return cv2.Rodrigues(_rotation(r))[0].reshape(3)


def rvec_to_quaternion(rvec) -> np.ndarray:
    """Unit quaternion ``(x, y, z, w)`` with ``w >= 0`` of a Rodrigues vector, float64 (4,)."""
    r = _vector(rvec, 3, "rvec")
    angle = float(np.linalg.norm(r))
    if angle < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    q = np.concatenate([r / angle * math.sin(angle / 2.0), [math.cos(angle / 2.0)]])
    return q if q[3] >= 0 else -q


def quaternion_to_matrix(q) -> np.ndarray:
    """(3, 3) rotation matrix of a quaternion ``(x, y, z, w)`` (normalised first).

    Raises ImarkerError for a zero or non-finite quaternion."""
    a = np.asarray(q, dtype=np.float64).reshape(-1)
    if a.shape != (4,):
        raise ImarkerError(f"a quaternion has 4 values (qx, qy, qz, qw), got {a.shape[0]}")
    n = float(np.linalg.norm(a))
    if not math.isfinite(n) or n < 1e-12:
        raise ImarkerError(f"a zero quaternion (or a non-finite one) is not a rotation: (qx, qy, qz, qw) = {tuple(a.tolist())}")
    x, y, z, w = a / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quaternion(r) -> np.ndarray:
    """Unit quaternion ``(x, y, z, w)`` with ``w >= 0`` of a rotation matrix (through its Rodrigues
    vector, as OpenCV orthonormalises it)."""
    return rvec_to_quaternion(matrix_to_rvec(r))


def quaternion_to_rvec(q) -> np.ndarray:
    """(3,) Rodrigues vector of a quaternion ``(x, y, z, w)``."""
    return matrix_to_rvec(quaternion_to_matrix(q))


def to_wxyz(q) -> tuple[float, float, float, float]:
    """``(w, x, y, z)`` of a quaternion ``(x, y, z, w)``: for file formats in that order only."""
    x, y, z, w = (float(v) for v in _vector(q, 4, "quaternion"))
    return w, x, y, z


def from_wxyz(w: float, x: float, y: float, z: float) -> np.ndarray:
    """The quaternion ``(x, y, z, w)`` of a file format's ``(w, x, y, z)``."""
    return np.array([x, y, z, w], dtype=np.float64)


def transform(rotation, t) -> np.ndarray:
    """(4, 4) transform of a rotation (a (3,) Rodrigues vector or a (3, 3) matrix) and a
    translation ``t`` (3,)."""
    m = np.eye(4)
    rot = np.asarray(rotation, dtype=np.float64)
    m[:3, :3] = _rotation(rot) if rot.shape == (3, 3) else rvec_to_matrix(rot)
    m[:3, 3] = _vector(t, 3, "translation")
    return m


def transform_parts(t) -> tuple[np.ndarray, np.ndarray]:
    """``(rvec, tvec)`` of a (4, 4) transform (a copy of its translation)."""
    m = np.asarray(t, dtype=np.float64)
    if m.shape != (4, 4):
        raise ImarkerError(f"a transform is (4, 4), got shape {m.shape}")
    return matrix_to_rvec(m[:3, :3]), m[:3, 3].copy()


def rotation_angle_deg(r_a, r_b) -> float:
    """Angle of the rotation between two (3, 3) rotation matrices, degrees."""
    c = (np.trace(np.asarray(r_a).T @ np.asarray(r_b)) - 1.0) / 2.0
    return float(math.degrees(math.acos(max(-1.0, min(1.0, c)))))
