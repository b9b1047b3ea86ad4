"""Evaluation of recorded frames against motion-capture ground truth (TUM trajectory files).

A TUM file holds one pose per line, ``t tx ty tz qx qy qz qw`` (seconds, metres, unit quaternion
x-y-z-w), ``#`` comments allowed. It gives the pose of a tracked **body** in a reference frame.

Frames of reference (``T_a_b`` maps points of frame b into frame a):

- ``truth``: ``T_ref_markerbody`` per time stamp; the body is the rigid body the motion-capture
  system tracks on the marker (its landmarks).
- ``marker_to_body``: the fixed ``T_markerbody_marker`` from the marker frame (centre of the
  code, z out of the face, see :mod:`imarker.types`) to that body; identity by default.
- ``camera_truth`` (optional): ``T_ref_camerabody``, the camera's tracked body in the same
  reference frame, with the fixed ``camera_to_body`` = ``T_camerabody_camera`` (OpenCV camera
  frame). Without it the reference frame **is** the camera frame.

The marker's true pose in the camera is then
``T_cam_marker = inv(T_ref_camerabody @ T_camerabody_camera) @ T_ref_markerbody @ T_markerbody_marker``.

Example
-------
>>> traj = read_tum("optitrack_marker.txt")                       # doctest: +SKIP
>>> ev = evaluate_recorded(pipe.run(src), traj, intrinsics=src.intrinsics, marker_id=10)  # doctest: +SKIP
>>> ev.summary["detection_rate"]["rate"]                           # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import cv2
import numpy as np

from ..fileio import write_text
from ..geometry import matrix_to_rvec, quaternion_to_matrix, transform
from ..pose import marker_object_points
from ..types import CameraIntrinsics, FrameResult, ImarkerError
from .metrics import TruthMarker, detection_errors, match_detections, rate_estimate, summarize

__all__ = [
    "Trajectory",
    "read_tum",
    "write_tum",
    "pose_matrix",
    "parse_transform",
    "associate",
    "RecordedEvaluation",
    "evaluate_recorded",
]


@dataclass(frozen=True)
class Trajectory:
    """Time-stamped poses: ``times (N,)`` s, ``positions (N, 3)`` m, ``quaternions (N, 4)`` xyzw."""

    times: np.ndarray
    positions: np.ndarray
    quaternions: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.times, dtype=np.float64).reshape(-1)
        p = np.asarray(self.positions, dtype=np.float64).reshape(-1, 3)
        q = np.asarray(self.quaternions, dtype=np.float64).reshape(-1, 4)
        if not (t.shape[0] == p.shape[0] == q.shape[0]):
            raise ImarkerError(f"trajectory arrays differ in length: {t.shape[0]}, {p.shape[0]}, {q.shape[0]}")
        if t.size > 1 and np.any(np.diff(t) < 0):
            raise ImarkerError("trajectory time stamps must be non-decreasing; sort the TUM file by time")
        norms = np.linalg.norm(q, axis=1)
        if np.any(norms < 1e-9):
            raise ImarkerError("trajectory holds a zero quaternion; every pose needs a valid orientation")
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "positions", p)
        object.__setattr__(self, "quaternions", q / norms[:, None])

    def __len__(self) -> int:
        return int(self.times.shape[0])

    def matrix(self, i: int) -> np.ndarray:
        """``(4, 4)`` pose of entry ``i``."""
        return pose_matrix(self.positions[i], self.quaternions[i])


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM trajectory file (``t tx ty tz qx qy qz qw`` per line, ``#`` comments).

    Raises ImarkerError on a missing file or a malformed line (naming the line number).
    An existing file without poses gives an empty trajectory.
    """
    p = Path(path)
    if not p.is_file():
        raise ImarkerError(f"ground-truth file not found: {p}")
    rows: list[list[float]] = []
    for n, line in enumerate(p.read_text().splitlines(), start=1):
        text = line.split("#", 1)[0].replace(",", " ").strip()
        if not text:
            continue
        parts = text.split()
        if len(parts) != 8:
            raise ImarkerError(f"{p}:{n}: a TUM line needs 8 values 't tx ty tz qx qy qz qw', got {len(parts)}")
        try:
            rows.append([float(v) for v in parts])
        except ValueError:
            raise ImarkerError(f"{p}:{n}: not a number in {line.strip()!r}") from None
    a = np.asarray(rows, dtype=np.float64).reshape(-1, 8)
    try:
        return Trajectory(a[:, 0], a[:, 1:4], a[:, 4:8])
    except ImarkerError as exc:
        raise ImarkerError(f"{p}: {exc}") from None


def write_tum(path: str | Path, traj: Trajectory) -> None:
    """Write ``traj`` as a TUM file (the inverse of :func:`read_tum`)."""
    lines = ["# t tx ty tz qx qy qz qw"]
    for t, pos, q in zip(traj.times, traj.positions, traj.quaternions):
        lines.append(" ".join(f"{v:.9f}" for v in (t, *pos, *q)))
    write_text(path, "\n".join(lines) + "\n")


def pose_matrix(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``(4, 4)`` homogeneous transform from a translation and a quaternion ``(qx, qy, qz, qw)``."""
    return transform(quaternion_to_matrix(q), t)


def parse_transform(text: str | None, name: str = "transform") -> np.ndarray:
    """``"tx,ty,tz,qx,qy,qz,qw"`` (metres, quaternion) -> ``(4, 4)``; None or empty -> identity."""
    if text is None or not str(text).strip():
        return np.eye(4)
    parts = [p for p in str(text).replace(",", " ").split()]
    if len(parts) != 7:
        raise ImarkerError(f"{name} must be 7 numbers tx,ty,tz,qx,qy,qz,qw (metres, quaternion), got {text!r}")
    try:
        v = [float(p) for p in parts]
    except ValueError:
        raise ImarkerError(f"{name} must be numbers tx,ty,tz,qx,qy,qz,qw, got {text!r}") from None
    return pose_matrix(v[:3], v[3:])


def associate(frame_times: np.ndarray, truth_times: np.ndarray, max_dt: float) -> np.ndarray:
    """Index of the nearest truth sample for each frame time, ``-1`` when none is within ``max_dt`` s.

    Both time arrays in seconds on the same clock; ``truth_times`` non-decreasing.
    """
    if not max_dt > 0:
        raise ImarkerError(f"max_dt must be > 0 s, got {max_dt}")
    f = np.asarray(frame_times, dtype=np.float64).reshape(-1)
    t = np.asarray(truth_times, dtype=np.float64).reshape(-1)
    if t.size == 0 or f.size == 0:
        return np.full(f.shape, -1, dtype=np.int64)
    j = np.clip(np.searchsorted(t, f), 1, max(1, t.size - 1))
    if t.size == 1:
        best = np.zeros(f.shape, dtype=np.int64)
    else:
        left, right = j - 1, j
        best = np.where(np.abs(f - t[left]) <= np.abs(t[right] - f), left, right)
    ok = np.abs(t[best] - f) <= max_dt
    return np.where(ok, best, -1).astype(np.int64)


@dataclass
class RecordedEvaluation:
    """Per-frame rows and the summary of a recorded run."""

    rows: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)


def _truth_marker(t_cam_marker: np.ndarray, marker_id: int, size: float, intrinsics: CameraIntrinsics) -> TruthMarker:
    rvec = matrix_to_rvec(t_cam_marker[:3, :3])
    tvec = t_cam_marker[:3, 3].copy()
    pts, _ = cv2.projectPoints(marker_object_points(size), rvec, tvec, intrinsics.matrix, intrinsics.distortion)
    return TruthMarker(marker_id, pts.reshape(4, 2), rvec, tvec, size)


def evaluate_recorded(
    results: Iterable[FrameResult],
    truth: Trajectory,
    *,
    intrinsics: CameraIntrinsics,
    marker_id: int,
    marker_size: float,
    marker_to_body: np.ndarray | None = None,
    camera_truth: Trajectory | None = None,
    camera_to_body: np.ndarray | None = None,
    max_dt: float = 0.01,
    time_offset: float = 0.0,
) -> RecordedEvaluation:
    """Score pipeline results against motion-capture poses.

    Each result's ``timestamp + time_offset`` is associated with the nearest truth pose (and
    camera pose) within ``max_dt`` s; frames without truth are counted as ``no_truth`` and left
    out of the rates. The true marker is projected with ``intrinsics`` so that a detection of
    ``marker_id`` elsewhere in the image counts as a false positive (the paper's rule).

    Raises ImarkerError for a non-positive size or malformed transforms.
    """
    if not marker_size > 0:
        raise ImarkerError(f"marker_size must be > 0 m, got {marker_size}")
    if not isinstance(intrinsics, CameraIntrinsics):
        raise ImarkerError("intrinsics are needed to compare poses; pass --camera FILE (or a source that has them)")
    t_mb = np.eye(4) if marker_to_body is None else np.asarray(marker_to_body, dtype=np.float64)
    t_cb = np.eye(4) if camera_to_body is None else np.asarray(camera_to_body, dtype=np.float64)
    if t_mb.shape != (4, 4) or t_cb.shape != (4, 4):
        raise ImarkerError("marker_to_body and camera_to_body must be (4, 4) transforms")
    rows: list[dict[str, Any]] = []
    for res in results:
        ts = float(res.timestamp) + time_offset
        i = int(associate(np.array([ts]), truth.times, max_dt)[0])
        j = 0
        if camera_truth is not None and i >= 0:
            j = int(associate(np.array([ts]), camera_truth.times, max_dt)[0])
        row: dict[str, Any] = {"frame": int(res.index), "timestamp": ts, "truth_index": i, "skipped": res.skipped}
        if i < 0 or j < 0:
            row["status"] = "no_truth"
            rows.append(row)
            continue
        t_ref_marker = truth.matrix(i) @ t_mb
        t_ref_cam = np.eye(4) if camera_truth is None else camera_truth.matrix(j) @ t_cb
        t_cam_marker = np.linalg.inv(t_ref_cam) @ t_ref_marker
        if t_cam_marker[2, 3] <= 0:
            row["status"] = "behind_camera"
            rows.append(row)
            continue
        tm = _truth_marker(t_cam_marker, marker_id, marker_size, intrinsics)
        m = match_detections(res.detections, [tm])
        row.update(status="ok", detected=m.detected(marker_id), false_positives=len(m.false_positives))
        if m.matched:
            row.update(detection_errors(m.matched[0][0], tm))
        rows.append(row)
    ok = [r for r in rows if r["status"] == "ok"]
    summary = {
        "frames": len(rows),
        "with_truth": len(ok),
        "detection_rate": rate_estimate(sum(r["detected"] for r in ok), len(ok)).to_dict(),
        "false_positive_rate": rate_estimate(sum(r["false_positives"] > 0 for r in ok), len(ok)).to_dict(),
        "translation_error_mm": summarize(r.get("translation_error_mm") for r in ok),
        "rotation_error_deg": summarize(r.get("rotation_error_deg") for r in ok),
        "corner_rmse_px": summarize(r.get("corner_rmse_px") for r in ok),
    }
    return RecordedEvaluation(rows, summary)
