"""Pose over time: flip rejection and a constant-velocity filter, per marker id and per bundle.

A planar target seen nearly face-on admits two poses (IPPE's pair, ``Pose.alternative_*``) that
fit the corners almost equally (``ambiguity`` near 1). Frame by frame the better-fitting one is a
coin toss; over time the previous pose tells them apart. :func:`select_solution` picks, when
``ambiguity >= ambiguity_threshold``:

- the solution nearer the predicted rotation, when the two are more than ``merge_deg`` apart
  (a real flip: one is wrong by twice the tilt);
- their mean, when they are closer than ``merge_deg``: the frontal case, where noise tilts the
  estimated normal one way and its IPPE mirror the other way by the same angle, so the mean is
  the better estimate and neither single solution is.

:class:`PoseTracker` then runs an alpha-beta (constant-velocity) filter on position and rotation,
restarting a track on a jump (innovation above ``jump_m`` / ``jump_deg``) or after ``max_gap_s``
without a measurement. Outputs keep the raw pose and add the tracked one.

Example
-------
>>> tracker = PoseTracker(TrackingParams(enabled=True))
>>> dets, bundles = tracker.track(result.detections, result.bundles, result.timestamp)  # doctest: +SKIP
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Hashable, Sequence

import cv2
import numpy as np

from .config import TrackingParams
from .types import Detection, ImarkerError, Pose

__all__ = ["select_solution", "PoseTracker", "TrackState", "mean_rotation"]


def _rot(rvec: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3))[0]


def _rvec(r: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(r, dtype=np.float64))[0].reshape(3)


def _angle_deg(r_a: np.ndarray, r_b: np.ndarray) -> float:
    c = (np.trace(r_a.T @ r_b) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def mean_rotation(rotations: Sequence[np.ndarray]) -> np.ndarray:
    """Chordal mean of (3, 3) rotation matrices (the rotation nearest their sum)."""
    if len(rotations) == 0:
        raise ImarkerError("mean_rotation needs at least one rotation")
    u, _, vt = np.linalg.svd(sum(np.asarray(r, dtype=np.float64) for r in rotations))
    r = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = u @ vt
    return r


def select_solution(pose: Pose, predicted_rotation: np.ndarray | None, params: TrackingParams) -> tuple[Pose, str]:
    """The IPPE solution to use for ``pose`` given the predicted rotation (None: no history).

    Returns ``(pose, how)`` with ``how`` one of ``"best"`` (the better-fitting solution),
    ``"alternative"`` (the other one, nearer the prediction) or ``"merged"`` (their mean).
    The returned pose keeps the other solution as its alternative.
    """
    if not isinstance(pose, Pose):
        raise ImarkerError(f"pose must be an imarker.types.Pose, got {type(pose).__name__}")
    if predicted_rotation is not None and np.asarray(predicted_rotation).shape != (3, 3):
        raise ImarkerError(f"predicted_rotation must be a (3, 3) rotation matrix, got shape {np.asarray(predicted_rotation).shape}")
    if pose.alternative_rvec is None or pose.ambiguity < params.ambiguity_threshold:
        return pose, "best"
    r_best, r_alt = _rot(pose.rvec), _rot(pose.alternative_rvec)
    r_mid = mean_rotation([r_best, r_alt])
    t_mid = (np.asarray(pose.tvec) + np.asarray(pose.alternative_tvec)) / 2.0
    merged = Pose(_rvec(r_mid), t_mid, pose.reprojection_error_px, pose.ambiguity, pose.rvec, pose.tvec)
    if _angle_deg(r_best, r_alt) < params.merge_deg:
        return merged, "merged"
    if predicted_rotation is None:
        return pose, "best"
    pr = np.asarray(predicted_rotation, dtype=np.float64)
    alt_err = pose.reprojection_error_px / pose.ambiguity if pose.ambiguity > 0 else pose.reprojection_error_px
    alternative = Pose(np.asarray(pose.alternative_rvec), np.asarray(pose.alternative_tvec), float(alt_err), pose.ambiguity,
                       pose.rvec, pose.tvec)
    # the prediction decides between the two solutions and their mean (still facing the camera)
    options = [(_angle_deg(r_best, pr), 0, pose, "best"), (_angle_deg(r_alt, pr), 1, alternative, "alternative"),
               (_angle_deg(r_mid, pr) + params.merge_penalty * _angle_deg(r_best, r_alt), 2, merged, "merged")]
    _, _, chosen, how = min(options, key=lambda o: (o[0], o[1]))
    return chosen, how


@dataclass
class TrackState:
    """One track: filtered pose, velocities (m/s, rad/s in the camera frame), last update time."""

    rotation: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    timestamp: float
    updates: int = 1

    def predict(self, timestamp: float) -> tuple[np.ndarray, np.ndarray]:
        dt = max(0.0, timestamp - self.timestamp)
        r = _rot(self.angular_velocity * dt) @ self.rotation
        return r, self.position + self.velocity * dt


class PoseTracker:
    """Tracks poses keyed by marker id / bundle name; holds :class:`TrackingParams` and state.

    ``update`` takes one raw pose and returns the tracked one; ``track`` does it for a frame's
    detections and bundle poses. Call ``reset`` when the stream restarts.
    """

    def __init__(self, params: TrackingParams | None = None) -> None:
        params = params or TrackingParams(enabled=True)
        if not isinstance(params, TrackingParams):
            raise ImarkerError(f"params must be a TrackingParams, got {type(params).__name__}")
        self.params = params
        self._tracks: dict[Hashable, TrackState] = {}
        #: per key: how the last measurement was chosen (best, alternative, merged) and resets
        self.last_choice: dict[Hashable, str] = {}
        self.resets = 0

    def reset(self) -> None:
        self._tracks.clear()
        self.last_choice.clear()

    def update(self, key: Hashable, pose: Pose, timestamp: float) -> Pose:
        """Tracked pose of ``key`` after the raw measurement ``pose`` at ``timestamp`` (s)."""
        if not isinstance(pose, Pose):
            raise ImarkerError(f"pose must be an imarker.types.Pose, got {type(pose).__name__}")
        if not math.isfinite(timestamp):
            raise ImarkerError(f"timestamp must be a finite number of seconds, got {timestamp!r}")
        p = self.params
        st = self._tracks.get(key)
        if st is not None and (timestamp - st.timestamp > p.max_gap_s or timestamp < st.timestamp):
            st = None
        pred = st.predict(timestamp) if st is not None else None
        chosen, how = select_solution(pose, None if pred is None else pred[0], p)
        self.last_choice[key] = how
        r_z, t_z = _rot(chosen.rvec), np.asarray(chosen.tvec, dtype=np.float64)
        if st is not None and pred is not None:
            dr = _rvec(r_z @ pred[0].T)
            dp = t_z - pred[1]
            if np.linalg.norm(dp) > p.jump_m or math.degrees(np.linalg.norm(dr)) > p.jump_deg:
                self.resets += 1
                st = None
        if st is None or not p.filter:
            self._tracks[key] = TrackState(r_z, t_z, np.zeros(3), np.zeros(3), float(timestamp))
            return chosen
        assert pred is not None
        dt = timestamp - st.timestamp
        st.rotation = _rot(p.alpha * dr) @ pred[0]
        st.position = pred[1] + p.alpha * dp
        if dt > 0:
            st.velocity = st.velocity + (p.beta / dt) * dp
            st.angular_velocity = st.angular_velocity + (p.beta / dt) * dr
        st.timestamp = float(timestamp)
        st.updates += 1
        return Pose(_rvec(st.rotation), st.position.copy(), chosen.reprojection_error_px, chosen.ambiguity,
                    chosen.alternative_rvec, chosen.alternative_tvec)

    def track(self, detections: Sequence[Detection], bundles: Sequence[Any], timestamp: float) -> tuple[list[Detection], list[Any]]:
        """Detections with ``tracked_pose`` and bundle poses with ``tracked`` filled in.

        Detections without a pose pass unchanged; an id seen twice in one frame is not tracked
        (which of the two continues the track is unknown).
        """
        counts: dict[int, int] = {}
        for d in detections:
            counts[d.id] = counts.get(d.id, 0) + 1
        dets = [
            replace(d, tracked_pose=self.update(("marker", d.id), d.pose, timestamp)) if d.pose is not None and counts[d.id] == 1 else d
            for d in detections
        ]
        bps = [replace(b, tracked=self.update(("bundle", b.name), b.pose, timestamp)) for b in bundles]
        return dets, bps
