"""6DoF marker pose from corners: IPPE for squares (OpenCV's ``SOLVEPNP_IPPE_SQUARE``), every
marker of a frame in one compiled pass (:func:`square_poses`).

IPPE returns the two poses a planar square admits; the better one is reported with the ratio of
the two reprojection errors as ``ambiguity`` (near 1: the flip is as plausible, typical of small
or fronto-parallel markers), and the other is kept as the alternative. The poses equal
``cv2.solvePnPGeneric(..., flags=cv2.SOLVEPNP_IPPE_SQUARE)``'s to 1e-8; one call per marker and
its conversions cost ~40 us, the compiled pass ~10 us for a frame's markers.

Each pose can carry its covariance (:func:`pose_covariances`): corner noise of ``sigma`` px per
coordinate carried through the IPPE solution's Jacobian with respect to the 8 corner coordinates,
``sigma^2 J J^T`` over (rvec, tvec).
"""

from __future__ import annotations

import math
from functools import partial

import cv2
import numpy as np

from .types import CameraIntrinsics, Detection, ImarkerError, Pose

__all__ = ["marker_object_points", "estimate_pose", "estimate_poses", "square_poses", "pose_covariances", "rotation_matrices",
           "rotation_vector_jacobian"]

_BACK_TO_MARKER = np.diag([-1.0, 1.0, -1.0])


def marker_object_points(size: float) -> np.ndarray:
    """(4, 3) float64 corners of a square marker of side ``size`` metres in its own frame."""
    if not (isinstance(size, (int, float, np.floating)) and np.isfinite(size) and size > 0):
        raise ImarkerError(f"marker size must be a positive number of metres, got {size!r}")
    h = float(size) / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def estimate_pose(corners: np.ndarray, size: float, intrinsics: CameraIntrinsics, mirrored: bool = False) -> Pose:
    """Pose of a marker in the camera frame (:func:`square_poses` of one marker).

    Parameters
    ----------
    corners : (4, 2) float
        Image corners in the marker's own order (clockwise from top-left for a normal marker).
    size : float
        Marker side length, metres.
    intrinsics : CameraIntrinsics
    mirrored : bool
        The marker is seen from behind (mirror image); its z axis then points away from the camera.

    Raises
    ------
    ImarkerError
        On malformed corners, a non-positive size, or when PnP finds no solution.
    """
    c = np.asarray(corners, dtype=np.float64)
    # one reduction for the finiteness check: a sum is finite only when every corner is
    if c.shape != (4, 2) or not math.isfinite(float(c.sum())):
        raise ImarkerError(f"corners must be a finite (4, 2) array, got shape {c.shape}")
    marker_object_points(size)  # the size's own check and error
    return square_poses(c[None], [float(size)], intrinsics, [bool(mirrored)])[0]


def square_poses(corners: np.ndarray, sizes, intrinsics: CameraIntrinsics, mirrored=None) -> list[Pose]:
    """Poses of K square markers in the camera frame, in one compiled pass.

    IPPE for squares (the planar pose method of OpenCV's ``SOLVEPNP_IPPE_SQUARE``, closed form,
    both solutions; :func:`imarker.kernels.ippe_square`): the corners are undistorted with
    ``cv2.undistortPoints`` (one call for every marker), the two poses of each square solved,
    and their RMS reprojection errors measured in pixels (with the lens distortion, through
    ``cv2.projectPoints``, when the intrinsics have any). The same rotations and translations as
    ``cv2.solvePnPGeneric`` with ``SOLVEPNP_IPPE_SQUARE`` to 1e-8 (tests/test_pose.py), without its
    per-marker call and conversions.

    Parameters
    ----------
    corners : (K, 4, 2) float
        Each marker's image corners in its own order (clockwise from top-left for a normal marker).
    sizes : (K,) float
        Side lengths, metres.
    intrinsics : CameraIntrinsics
    mirrored : (K,) bool or None
        Markers seen from behind (mirror images); their z axes point away from the camera.

    Raises
    ------
    ImarkerError
        On malformed corners or sizes, or when a quad is degenerate (no pose).
    """
    poses = _solve_squares(*_checked(corners, sizes, intrinsics, mirrored))
    bad = [k for k, p in enumerate(poses) if p is None]
    if bad:
        raise ImarkerError(f"pose estimation found no solution for the corners of marker {bad[0]} (a degenerate quad)")
    return poses  # type: ignore[return-value]


#: corner step of the IPPE Jacobian's forward differences, px (the solution is smooth in the
#: corners; 1e-3 px keeps truncation and round-off both below 1e-6 of the derivative)
_JACOBIAN_STEP_PX = 1e-3


def pose_covariances(corners: np.ndarray, sizes, intrinsics: CameraIntrinsics, poses: list[Pose],
                     sigma_px: float, mirrored=None) -> np.ndarray:
    """(K, 6, 6) covariances of K marker poses over (rvec, tvec), rad^2 and m^2.

    The corners are taken as independent with standard deviation ``sigma_px`` per coordinate; the
    covariance is ``sigma^2 J J^T`` with ``J`` the (6, 8) Jacobian of the reported IPPE solution
    (the same one :func:`square_poses` returns, lens distortion included) with respect to the
    corners, by forward differences from the unmoved quad's solution: all markers' 9 quads in one compiled pass. A first-
    order prediction: tests/test_pose.py checks it against the spread of poses over simulated
    corner noise. Markers whose perturbed quads have no solution get infinite covariances.

    Parameters
    ----------
    corners : (K, 4, 2) float
    sizes : (K,) float, metres
    intrinsics : CameraIntrinsics
    poses : list of K Pose
        The poses of these corners (:func:`square_poses`).
    sigma_px : float
        Corner noise, px (>= 0).
    mirrored : (K,) bool or None

    Raises
    ------
    ImarkerError
        On malformed inputs (as :func:`square_poses`) or a negative ``sigma_px``.
    """
    c, half, intr, mir = _checked(corners, sizes, intrinsics, mirrored)
    if not (isinstance(sigma_px, (int, float)) and math.isfinite(sigma_px) and sigma_px >= 0):
        raise ImarkerError(f"sigma_px must be a finite number of px >= 0, got {sigma_px!r}")
    if len(poses) != len(c):
        raise ImarkerError(f"poses must give one pose per marker: {len(poses)} for {len(c)} markers")
    k_n = len(c)
    if k_n == 0:
        return np.zeros((0, 6, 6))
    h = _JACOBIAN_STEP_PX
    # the quads as they are, then each of the 8 coordinates moved by h (forward differences from
    # the unmoved quad's own solution: 9 solves a marker)
    steps = np.zeros((9, 4, 2))
    for i in range(8):
        steps[1 + i].flat[i] = h
    moved = (c[:, None] + steps[None]).reshape(-1, 4, 2)  # (K * 9, 4, 2)
    rvecs, tvecs, ok = _raw_solutions(moved, np.repeat(half, 9), intr, np.repeat(mir, 9))
    from .kernels import pose_covariances as covariances

    # per solution the branch nearer the reported rotation, its turn through SO(3)'s left Jacobian
    return covariances(rvecs, tvecs, ok, np.stack([np.asarray(p.rvec, np.float64).reshape(3) for p in poses]), h, float(sigma_px))


def rotation_matrices(rvecs: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of (N, 3) Rodrigues vectors (``cv2.Rodrigues`` for many at once)."""
    r = np.asarray(rvecs, np.float64).reshape(-1, 3)
    angle = np.linalg.norm(r, axis=1)
    axis = r / np.where(angle > 1e-12, angle, 1.0)[:, None]
    skew = np.zeros((len(r), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    skew -= skew.transpose(0, 2, 1)
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * skew + (1 - c) * (skew @ skew)


def rotation_vector_jacobian(rvec: np.ndarray) -> np.ndarray:
    """(3, 3) ``J`` with ``R(r + dr) = exp([J dr]x) R(r)`` to first order: how a change of the
    Rodrigues vector ``r`` turns the rotation about the fixed (parent) axes (SO(3)'s left Jacobian)."""
    from .kernels import left_jacobian

    return left_jacobian(rvec)


def _raw_solutions(c: np.ndarray, half: np.ndarray, intrinsics: CameraIntrinsics, mir: np.ndarray):
    """Both IPPE solutions of validated quads (rvecs, tvecs (K, 2, 3), ok (K,)), unordered."""
    from .kernels import ippe_square

    kmat, dist = intrinsics.matrix, intrinsics.distortion
    distorted = _distorted(dist)
    normalized = cv2.undistortPoints(c.reshape(-1, 1, 2), kmat, dist if distorted else None).reshape(len(c), 4, 2)
    rvecs, tvecs, _, ok = ippe_square(normalized, c, half, kmat, mir)
    return rvecs, tvecs, ok


def _checked(corners, sizes, intrinsics, mirrored) -> tuple[np.ndarray, np.ndarray, CameraIntrinsics, np.ndarray]:
    """:func:`square_poses`' inputs as (K, 4, 2) corners, (K,) half sides, intrinsics and (K,)
    mirrored flags, or the error that names the one that is wrong."""
    c = np.asarray(corners, dtype=np.float64)
    if c.ndim != 3 or c.shape[1:] != (4, 2) or not math.isfinite(float(c.sum())):
        raise ImarkerError(f"corners must be a finite (K, 4, 2) array, got shape {c.shape}")
    if not isinstance(intrinsics, CameraIntrinsics):
        raise ImarkerError(f"intrinsics must be a CameraIntrinsics, got {type(intrinsics).__name__}")
    k_n = len(c)
    half = 0.5 * np.asarray(sizes, dtype=np.float64).reshape(-1)
    if half.shape != (k_n,) or (k_n and not (math.isfinite(float(half.sum())) and float(half.min()) > 0)):
        raise ImarkerError(f"sizes must be {k_n} positive side lengths in metres, got {np.asarray(sizes).reshape(-1).tolist()}")
    mir = np.zeros(k_n, bool) if mirrored is None else np.asarray(mirrored, bool).reshape(-1)
    if mir.shape != (k_n,):
        raise ImarkerError(f"mirrored must give one flag per marker: {mir.size} for {k_n} markers")
    return c, half, intrinsics, mir


def _solve_squares(c: np.ndarray, half: np.ndarray, intrinsics: CameraIntrinsics, mir: np.ndarray,
                   covariances: _CovarianceBatch | None = None) -> list[Pose | None]:
    """:func:`square_poses` of validated arrays; None where a quad is degenerate (no pose); with
    ``covariances`` each pose's covariance is that batch's, computed when first read."""
    k_n = len(c)
    if k_n == 0:
        return []
    from .kernels import ippe_square

    kmat, dist = intrinsics.matrix, intrinsics.distortion
    distorted = _distorted(dist)
    normalized = cv2.undistortPoints(c.reshape(-1, 1, 2), kmat, dist if distorted else None).reshape(k_n, 4, 2)
    rvecs, tvecs, errs, ok = ippe_square(normalized, c, half, kmat, mir)
    if distorted:  # the reprojection errors through the lens model, as OpenCV measures them
        for k in np.flatnonzero(ok):
            obj = marker_object_points(2.0 * half[k])
            img = c[k][[1, 0, 3, 2]] if mir[k] else c[k]
            for j in range(2):
                r = rvecs[k, j]
                if mir[k]:  # the errors belong to the pose before the turn to the marker's back
                    r = cv2.Rodrigues(cv2.Rodrigues(r)[0] @ _BACK_TO_MARKER)[0].reshape(3)
                proj, _ = cv2.projectPoints(obj, r, tvecs[k, j], kmat, dist)
                errs[k, j] = math.sqrt(float(((proj.reshape(4, 2) - img) ** 2).sum()) / 8.0)
            if errs[k, 1] < errs[k, 0]:
                rvecs[k] = rvecs[k, ::-1].copy()
                tvecs[k] = tvecs[k, ::-1].copy()
                errs[k] = errs[k, ::-1].copy()
    out: list[Pose | None] = []
    # (plain floats and bools: numpy scalar conversions cost more than the arithmetic here)
    for k, (good, (e0, e1)) in enumerate(zip(ok.tolist(), errs.tolist())):
        if not good:
            out.append(None)
            continue
        ambiguity = e0 / e1 if e1 > 1e-9 else 1.0
        cov = None if covariances is None else partial(covariances.covariance, k)
        out.append(Pose(rvecs[k, 0], tvecs[k, 0], e0, min(1.0, ambiguity), rvecs[k, 1], tvecs[k, 1], cov))
    return out


def _distorted(dist: np.ndarray | None) -> bool:
    """Whether the lens model has a nonzero coefficient (a list comparison: a few coefficients)."""
    return dist is not None and any(v != 0 for v in np.asarray(dist).ravel().tolist())


class _CovarianceBatch:
    """The pose covariances of one frame's markers, computed together (:func:`pose_covariances`)
    when the first of them is read: on a tracked stream they are ~40 % of a frame's pose step,
    and most frames' covariances are never read."""

    def __init__(self, checked: tuple, sigma_px: float) -> None:
        self._checked = checked  # (K, 4, 2) corners, (K,) half sides, intrinsics, (K,) mirrored
        self._sigma = sigma_px
        self.poses: list[Pose | None] = []  # the K poses (None: degenerate), set once solved
        self._covs: dict[int, np.ndarray] | None = None

    def covariance(self, k: int) -> np.ndarray:
        """The covariance of marker ``k`` (of the K), all of them computed on the first call."""
        covs = self._covs
        if covs is None:
            c, half, intr, mir = self._checked
            good = [j for j, p in enumerate(self.poses) if p is not None]
            got = pose_covariances(c[good], 2.0 * half[good], intr, [self.poses[j] for j in good], self._sigma, mir[good])
            covs = self._covs = dict(zip(good, got))
        return covs[k]


def estimate_poses(
    detections: list[Detection], intrinsics: CameraIntrinsics, sizes: dict[int, float] | None = None, default_size: float = 0.07,
    corner_noise_px: float = 0.0,
) -> list[Detection]:
    """The detections with their poses filled in (per-id sizes from ``sizes``), every marker in one
    compiled pass (:func:`square_poses`). A degenerate quad keeps ``pose`` None; the others get
    theirs (one bad quad in a stream's frame does not cost the frame its poses). With
    ``corner_noise_px`` > 0 each pose carries its covariance (:func:`pose_covariances`), computed
    for all the frame's markers when the first is read (``Pose.covariance``)."""
    sizes = sizes or {}
    if not detections:
        return []
    args = _checked(np.stack([np.asarray(d.corners, np.float64) for d in detections]),
                    [float(sizes.get(d.id, default_size)) for d in detections], intrinsics,
                    [d.mirrored for d in detections])
    batch = _CovarianceBatch(args, float(corner_noise_px)) if corner_noise_px > 0 else None
    poses = _solve_squares(*args, batch)
    if batch is not None:
        batch.poses = poses
    # (each Detection built with its fields in order: dataclasses.replace takes twice as long)
    return [Detection(d.id, d.corners, d.dictionary, d.mirrored, d.inverted, p, d.tracked_pose, d.hamming, d.margin)
            for d, p in zip(detections, poses)]
