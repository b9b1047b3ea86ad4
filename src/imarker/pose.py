"""6DoF marker pose from corners with ``cv2.solvePnPGeneric`` and ``SOLVEPNP_IPPE_SQUARE``.

IPPE returns the two poses a planar square admits; the better one is reported with the ratio of
the two reprojection errors as ``ambiguity`` (near 1: the flip is as plausible, typical of small
or fronto-parallel markers), and the other is kept as the alternative.
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

from .types import CameraIntrinsics, Detection, ImarkerError, Pose

__all__ = ["marker_object_points", "estimate_pose", "estimate_poses"]

_BACK_TO_MARKER = np.diag([-1.0, 1.0, -1.0])


def marker_object_points(size: float) -> np.ndarray:
    """(4, 3) float64 corners of a square marker of side ``size`` metres in its own frame."""
    if not (isinstance(size, (int, float, np.floating)) and np.isfinite(size) and size > 0):
        raise ImarkerError(f"marker size must be a positive number of metres, got {size!r}")
    h = float(size) / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def estimate_pose(corners: np.ndarray, size: float, intrinsics: CameraIntrinsics, mirrored: bool = False) -> Pose:
    """Pose of a marker in the camera frame.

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
    if not isinstance(intrinsics, CameraIntrinsics):
        raise ImarkerError(f"intrinsics must be a CameraIntrinsics, got {type(intrinsics).__name__}")
    obj = _object_points(float(size)) if isinstance(size, (int, float, np.floating)) else marker_object_points(size)
    img = c[[1, 0, 3, 2]] if mirrored else c
    n, rvecs, tvecs, errs = cv2.solvePnPGeneric(
        obj, img.reshape(4, 1, 2), intrinsics.matrix, intrinsics.distortion, flags=cv2.SOLVEPNP_IPPE_SQUARE
    )
    if n < 1:
        raise ImarkerError("pose estimation found no solution for these corners")
    e = [float(v) for v in np.ravel(errs)]
    best = 0 if n < 2 or e[0] <= e[1] else 1  # IPPE gives at most two solutions
    rv = [r.reshape(3) for r in rvecs]
    tv = [t.reshape(3) for t in tvecs]
    if mirrored:
        for i in range(len(rv)):
            r, _ = cv2.Rodrigues(rv[i])
            rv[i] = cv2.Rodrigues(r @ _BACK_TO_MARKER)[0].reshape(3)
    e0 = e[best]
    if n > 1:
        other = 1 - best
        e1 = e[other]
        ambiguity = e0 / e1 if e1 > 1e-9 else 1.0
        alt_r, alt_t = rv[other], tv[other]
    else:
        ambiguity, alt_r, alt_t = 0.0, None, None
    return Pose(rv[best], tv[best], e0, float(min(1.0, ambiguity)), alt_r, alt_t)


@lru_cache(maxsize=64)
def _object_points(size: float) -> np.ndarray:
    """:func:`marker_object_points`, built once per size (read-only)."""
    obj = marker_object_points(size)
    obj.setflags(write=False)
    return obj


def estimate_poses(
    detections: list[Detection], intrinsics: CameraIntrinsics, sizes: dict[int, float] | None = None, default_size: float = 0.07
) -> list[Detection]:
    """The detections with their poses filled in (per-id sizes from ``sizes``)."""
    from dataclasses import replace

    sizes = sizes or {}
    return [
        replace(d, pose=estimate_pose(d.corners, float(sizes.get(d.id, default_size)), intrinsics, d.mirrored))
        for d in detections
    ]
