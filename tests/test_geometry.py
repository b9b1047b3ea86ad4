"""imarker.geometry: the one home of rotation vectors, matrices, quaternions and transforms."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from imarker.geometry import (
    from_wxyz,
    matrix_to_quaternion,
    matrix_to_rvec,
    quaternion_to_matrix,
    quaternion_to_rvec,
    rotation_angle_deg,
    rvec_to_matrix,
    rvec_to_quaternion,
    to_wxyz,
    transform,
    transform_parts,
)
from imarker.types import ImarkerError


def _rvecs(n: int = 50) -> np.ndarray:
    rng = np.random.default_rng(3)
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return axes * rng.uniform(0.0, np.pi * 0.999, size=(n, 1))


def test_quaternions_are_xyzw_with_w_non_negative_against_known_rotations():
    np.testing.assert_allclose(rvec_to_quaternion([0, 0, np.pi / 2]), [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    np.testing.assert_allclose(rvec_to_quaternion(np.zeros(3)), [0, 0, 0, 1])
    np.testing.assert_allclose(rvec_to_quaternion([np.pi, 0, 0]), [1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix([0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]) @ [1, 0, 0], [0, 1, 0],
                               atol=1e-12)
    for rv in _rvecs():
        q = rvec_to_quaternion(rv)
        assert q[3] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)


def test_every_conversion_round_trips_and_matches_opencv():
    for rv in _rvecs():
        r = cv2.Rodrigues(rv)[0]
        np.testing.assert_allclose(rvec_to_matrix(rv), r, atol=1e-12)
        np.testing.assert_allclose(matrix_to_rvec(r), rv, atol=1e-9)
        q = matrix_to_quaternion(r)
        np.testing.assert_allclose(quaternion_to_matrix(q), r, atol=1e-9)
        np.testing.assert_allclose(quaternion_to_matrix(-q), r, atol=1e-9)  # -q is the same rotation
        np.testing.assert_allclose(quaternion_to_rvec(q), rv, atol=1e-9)
        np.testing.assert_allclose(quaternion_to_matrix(3.0 * q), r, atol=1e-9)  # normalised first
        np.testing.assert_allclose(from_wxyz(*to_wxyz(q)), q)
        assert to_wxyz(q)[0] == q[3]


def test_transforms_compose_as_parent_from_child_and_split_back():
    rv, t = np.array([0.1, -0.4, 0.3]), np.array([0.2, 0.0, 1.5])
    m = transform(rv, t)
    np.testing.assert_allclose(m @ [0, 0, 0, 1], [*t, 1])
    np.testing.assert_allclose(transform(rvec_to_matrix(rv), t), m)
    got_r, got_t = transform_parts(m)
    np.testing.assert_allclose(got_r, rv, atol=1e-12)
    np.testing.assert_allclose(got_t, t)
    assert rotation_angle_deg(np.eye(3), rvec_to_matrix([0, 0, np.radians(30)])) == pytest.approx(30.0)


def test_bad_shapes_and_zero_quaternions_name_the_problem():
    with pytest.raises(ImarkerError, match="a quaternion has 4 values"):
        quaternion_to_matrix([0, 0, 1])
    with pytest.raises(ImarkerError, match="a zero quaternion"):
        quaternion_to_matrix([0, 0, 0, 0])
    with pytest.raises(ImarkerError, match="rvec must be 3 numbers"):
        rvec_to_quaternion([1, 2])
    with pytest.raises(ImarkerError, match=r"a rotation matrix is \(3, 3\)"):
        matrix_to_rvec(np.eye(4))
    with pytest.raises(ImarkerError, match=r"a transform is \(4, 4\)"):
        transform_parts(np.eye(3))
