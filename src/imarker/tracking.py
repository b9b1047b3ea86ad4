"""Pose over time: flip rejection and a constant-velocity filter, per marker id and per bundle.

A planar target seen nearly face-on admits two poses (IPPE's pair, ``Pose.alternative_*``) that
fit the corners almost equally (``ambiguity`` near 1). :func:`select_solution` decides with a
noise model instead of a tuned angle: noise alone gives a face-on square of side ``L`` px with
``s`` px of random corner error a pair about ``4 sqrt(s / L)`` rad apart (mirrored tilts of
``2 sqrt(s / L)``: :func:`frontal_separation_deg`). So:

- a pair closer than ``frontal_margin`` times that is face-on within noise in one frame: their mean
  (face-on) is used, unless the track's branch evidence (:class:`PoseTracker`: over the frames inside the
  frontal test, how much better one tilt direction fits than the other, against the better fit's own residual) reaches
  ``evidence_ratio``, and then that direction's solution is used (a still 5 deg tilt);
- otherwise, when ``ambiguity >= ambiguity_threshold``, the prediction overrules the better fit
  only when it is nearer the alternative by more than that separation (a face-on prediction, as
  after merged frames, is equally near both mirror solutions and must not pick one).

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
from dataclasses import dataclass, field, replace
from typing import Any, Hashable, Sequence

import cv2
import numpy as np

from .config import TrackingParams
from .geometry import matrix_to_rvec, rvec_to_matrix
from .types import Detection, ImarkerError, Pose

__all__ = [
    "select_solution", "PoseTracker", "TrackState", "mean_rotation", "frontal_separation_deg", "image_side_px", "branch_tilt",
]


def _rot(rvec: np.ndarray) -> np.ndarray:
    return rvec_to_matrix(rvec)


def _rvec(r: np.ndarray) -> np.ndarray:
    return matrix_to_rvec(r)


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


def frontal_separation_deg(side_px: float, corner_noise_px: float) -> float:
    """Separation of the IPPE pair that corner noise alone gives a face-on square, deg.

    A face-on square of side ``side_px`` whose corners carry ``corner_noise_px`` of random error
    looks foreshortened by about ``corner_noise_px / side_px``; a tilt ``t`` foreshortens by
    ``t^2 / 2``, so noise alone fits tilts of about ``2 sqrt(corner_noise_px / side_px)`` rad, one
    per IPPE solution, mirrored: the pair is ``4 sqrt(corner_noise_px / side_px)`` rad apart.
    Monte Carlo (IPPE_SQUARE, sides 30-240 px, noise 0.1-0.5 px): the median separation is 0.92x
    this value, the 90th percentile 1.23x.
    """
    if not (math.isfinite(side_px) and side_px > 0):
        raise ImarkerError(f"side_px must be a positive number of pixels, got {side_px!r}")
    if not (math.isfinite(corner_noise_px) and corner_noise_px >= 0):
        raise ImarkerError(f"corner_noise_px must be a non-negative number of pixels, got {corner_noise_px!r}")
    return math.degrees(4.0 * math.sqrt(corner_noise_px / side_px))


def image_side_px(points: np.ndarray) -> float:
    """Square root of the area of the convex hull of image points (N, 2): a square's side, px."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 2)
    if pts.shape[0] < 3 or not np.all(np.isfinite(pts)):
        raise ImarkerError(f"points must be at least 3 finite (x, y) image points, got shape {np.asarray(points).shape}")
    return math.sqrt(abs(cv2.contourArea(cv2.convexHull(pts.reshape(-1, 1, 2)))))


def branch_tilt(pose: Pose) -> np.ndarray:
    """Rotation vector (rad) from the mean of ``pose``'s IPPE pair to its better solution.

    The alternative's is about the negative: the sign of its dot product with a fixed axis names
    the branch (tilt direction) from frame to frame.
    """
    if not isinstance(pose, Pose) or pose.alternative_rvec is None:
        raise ImarkerError("pose must be an imarker.types.Pose with an alternative solution (alternative_rvec)")
    r_best, r_alt = _rot(pose.rvec), _rot(pose.alternative_rvec)
    return _rvec(r_best @ mean_rotation([r_best, r_alt]).T)


def select_solution(
    pose: Pose, predicted_rotation: np.ndarray | None, params: TrackingParams, side_px: float | None = None,
    branch: np.ndarray | None = None,
) -> tuple[Pose, str]:
    """The IPPE solution to use for ``pose`` given the predicted rotation (None: no history).

    ``side_px`` is the target's size in the image (:func:`image_side_px` of its corners); with it,
    a pair closer than ``params.frontal_margin`` x :func:`frontal_separation_deg` is what noise
    gives a face-on target and their mean is returned. Without it (size unknown) there is no
    frontal test and the prediction alone decides between the two solutions. ``branch`` (a 3-vector,
    from the tracker's evidence): within the frontal test, the solution whose :func:`branch_tilt`
    points along it is returned instead of the mean.

    Returns ``(pose, how)`` with ``how`` one of ``"best"`` (the better-fitting solution),
    ``"alternative"`` (the other one, nearer the prediction), ``"merged"`` (their mean) or
    ``"evidence"`` (within the frontal test, the solution on ``branch``).
    The returned pose keeps the other solution as its alternative.
    """
    if not isinstance(pose, Pose):
        raise ImarkerError(f"pose must be an imarker.types.Pose, got {type(pose).__name__}")
    if predicted_rotation is not None and np.asarray(predicted_rotation).shape != (3, 3):
        raise ImarkerError(f"predicted_rotation must be a (3, 3) rotation matrix, got shape {np.asarray(predicted_rotation).shape}")
    if side_px is not None and not (isinstance(side_px, (int, float, np.floating)) and math.isfinite(side_px) and side_px > 0):
        raise ImarkerError(f"side_px must be a positive number of pixels or None, got {side_px!r}")
    if branch is not None and (np.asarray(branch).shape != (3,) or not np.all(np.isfinite(branch))):
        raise ImarkerError(f"branch must be a finite 3-vector or None, got {branch!r}")
    if pose.alternative_rvec is None:
        return pose, "best"
    r_best, r_alt = _rot(pose.rvec), _rot(pose.alternative_rvec)
    separation = _angle_deg(r_best, r_alt)
    noise_deg = 0.0 if side_px is None else params.frontal_margin * frontal_separation_deg(float(side_px), params.corner_noise_px)
    if separation < noise_deg:
        # the pair is what noise gives a face-on target: the tilt's direction is not measured,
        # their mean (face-on) is the estimate, whatever the fit ratio or the prediction
        r_mid = mean_rotation([r_best, r_alt])
        if branch is not None:
            if float(_rvec(r_best @ r_mid.T) @ np.asarray(branch, dtype=np.float64)) >= 0:
                return pose, "evidence"
            return _swap(pose), "evidence"
        t_mid = (np.asarray(pose.tvec) + np.asarray(pose.alternative_tvec)) / 2.0
        return Pose(_rvec(r_mid), t_mid, pose.reprojection_error_px, pose.ambiguity, pose.rvec, pose.tvec), "merged"
    if predicted_rotation is None or pose.ambiguity < params.ambiguity_threshold:
        return pose, "best"
    # a real tilt: the prediction overrules the better fit only when it is nearer the alternative
    # by more than noise moves a solution (a face-on prediction, e.g. after merged frames, is as
    # near both mirror solutions and decides nothing)
    pr = np.asarray(predicted_rotation, dtype=np.float64)
    if _angle_deg(r_alt, pr) + noise_deg < _angle_deg(r_best, pr):
        return _swap(pose), "alternative"
    return pose, "best"


def _swap(pose: Pose) -> Pose:
    """``pose`` with its two IPPE solutions exchanged."""
    alt_err = pose.reprojection_error_px / pose.ambiguity if pose.ambiguity > 0 else pose.reprojection_error_px
    return Pose(np.asarray(pose.alternative_rvec), np.asarray(pose.alternative_tvec), float(alt_err), pose.ambiguity,
                pose.rvec, pose.tvec)


@dataclass
class BranchEvidence:
    """Running evidence between the two tilt directions of a track's IPPE pairs.

    ``num``: exponentially weighted sum over frames of the better solution's tilt direction (unit
    :func:`branch_tilt`) times how much worse the other fits (difference of squared reprojection
    errors, px^2): a 3-vector pointing along the tilt the frames agree on, averaging out where
    noise picks directions at random; ``den``: the same sum of the better fit's squared error, px^2;
    ``frames``: measurements taken.
    """

    num: np.ndarray = field(default_factory=lambda: np.zeros(3))
    den: float = 0.0
    frames: int = 0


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
        self.evidence: dict[Hashable, BranchEvidence] = {}
        self.resets = 0

    def reset(self) -> None:
        self._tracks.clear()
        self.last_choice.clear()
        self.evidence.clear()

    def _branch(self, key: Hashable, pose: Pose, side_px: float | None) -> np.ndarray | None:
        """Update ``key``'s branch evidence with ``pose``; the branch axis when it is significant.

        Only frames inside the frontal test count: one outside (a tilt one frame measures) starts
        the evidence again, so a marker swinging through face-on arrives there with none.
        """
        p = self.params
        if pose.alternative_rvec is None or not (0 < pose.ambiguity <= 1):
            return None
        if side_px is None or _angle_deg(_rot(pose.rvec), _rot(pose.alternative_rvec)) >= (
            p.frontal_margin * frontal_separation_deg(float(side_px), p.corner_noise_px)
        ):
            self.evidence.pop(key, None)
            return None
        v = branch_tilt(pose)
        nv = float(np.linalg.norm(v))
        if nv == 0:
            return None
        ev = self.evidence.setdefault(key, BranchEvidence())
        e0 = pose.reprojection_error_px
        e1 = e0 / pose.ambiguity
        decay = math.exp(-1.0 / p.evidence_frames)
        ev.num = decay * ev.num + (v / nv) * (e1 * e1 - e0 * e0)
        ev.den = decay * ev.den + e0 * e0
        ev.frames += 1
        strength = float(np.linalg.norm(ev.num))
        if ev.frames < p.evidence_min_frames or strength == 0 or strength < p.evidence_ratio * ev.den:
            return None
        return ev.num.copy()

    def update(self, key: Hashable, pose: Pose, timestamp: float, side_px: float | None = None) -> Pose:
        """Tracked pose of ``key`` after the raw measurement ``pose`` at ``timestamp`` (s);
        ``side_px`` as for :func:`select_solution`."""
        if not isinstance(pose, Pose):
            raise ImarkerError(f"pose must be an imarker.types.Pose, got {type(pose).__name__}")
        if not math.isfinite(timestamp):
            raise ImarkerError(f"timestamp must be a finite number of seconds, got {timestamp!r}")
        p = self.params
        st = self._tracks.get(key)
        if st is not None and (timestamp - st.timestamp > p.max_gap_s or timestamp < st.timestamp):
            st = None
        if st is None:
            self.evidence.pop(key, None)
        pred = st.predict(timestamp) if st is not None else None
        chosen, how = select_solution(pose, None if pred is None else pred[0], p, side_px, self._branch(key, pose, side_px))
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
        corners = {d.id: np.asarray(d.corners, dtype=np.float64).reshape(-1, 2) for d in detections if counts[d.id] == 1}

        def side(ids: Sequence[int]) -> float | None:  # the target's size in the image; None when degenerate
            pts = [corners[i] for i in ids if i in corners]
            s = image_side_px(np.concatenate(pts)) if pts else 0.0
            return s if s > 0 else None

        dets = [
            replace(d, tracked_pose=self.update(("marker", d.id), d.pose, timestamp, side([d.id])))
            if d.pose is not None and counts[d.id] == 1 else d
            for d in detections
        ]
        bps = [replace(b, tracked=self.update(("bundle", b.name), b.pose, timestamp, side(b.members))) for b in bundles]
        return dets, bps
