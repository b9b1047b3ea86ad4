"""Marker maps (bundles): several markers with a known layout, posed together.

A :class:`MarkerMap` names a bundle, its frame, and for each member marker id its side length
and its pose in the bundle frame (``T_bundle_member``: member-frame points into the bundle
frame; member frames follow :mod:`imarker.types`: centre of the code, x right, y up, z out of
the face). :func:`estimate_bundle_poses` gives one :class:`BundlePose` per visible bundle from
every visible member's corners:

1. seeding: each visible member's two IPPE_SQUARE solutions give two candidate bundle poses;
   a candidate's support is the set of members it reprojects within ``seed_inlier_fraction`` of
   their side;
2. refinement: Levenberg-Marquardt on all supporting members' corners, from every candidate;
   the lowest-error refined pose wins, and the best one whose rotation differs by more than
   ``alternative_min_deg`` is kept as the alternative (the flip, with ``ambiguity`` the error
   ratio, as for single markers);
3. outlier rejection: after refinement, a member whose RMS error exceeds ``outlier_px`` is
   rejected (the worst first, then refine again) while at least ``min_members`` remain;
4. covariance: ``sigma^2 (J^T J)^-1`` of the 6 pose parameters (rvec rad, tvec m) with sigma^2
   the residual variance (``2N - 6`` degrees of freedom), never below the corner noise of the
   single-marker covariance (``marker.corner_noise_px``, :func:`imarker.pose.pose_covariances`),
   so a bundle seen through one member is no surer than that marker alone; a zero matrix is
   never returned for fewer than 4 points: the covariance is then infinite);
5. corner offset (``corner_offset``, 2+ members): the pose is refitted with one more unknown, a
   corner offset common to every member (px along each member's image diagonals). Corners that
   sit inside the outline by a common amount make every member look farther alike, a bias no
   averaging over members removes; the layout's spacing fixes the depth, the members' sizes then
   give the offset.

Layouts load from our YAML (:func:`load_maps`), apriltag_ros's ``tag_bundles`` parameter
(:func:`maps_from_apriltag_ros`) and OpenCV GridBoard / ChArUco definitions
(:func:`map_from_board`); :func:`calibrate_map` estimates a layout from frames in which several
members are seen together.

Example
-------
>>> m = map_from_board("grid:2x2:0.05:0.01:DICT_4X4_50")
>>> sorted(m.ids)
[0, 1, 2, 3]
>>> poses = estimate_bundle_poses(detections, [m], intrinsics)   # doctest: +SKIP
"""

from __future__ import annotations

import math
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import cv2
import numpy as np
import yaml

from .config import MapParams
from .fileio import load_yaml_file, write_text
from .geometry import (
    from_wxyz,
    matrix_to_quaternion,
    matrix_to_rvec,
    quaternion_to_matrix,
    rotation_angle_deg,
    to_wxyz,
    transform,
    transform_parts,
)
from .pose import estimate_pose, marker_object_points
from .types import CameraIntrinsics, Detection, ImarkerError, Pose

__all__ = [
    "MapMember",
    "MarkerMap",
    "BundlePose",
    "MapCalibration",
    "load_maps",
    "save_maps",
    "maps_from_dict",
    "maps_from_apriltag_ros",
    "map_from_board",
    "estimate_bundle_poses",
    "calibrate_map",
    "safe_name",
    "check_bundle_name",
]


#: longest bundle name (it names TUM files and ROS topics; ~250 characters stopped a TUM run with
#: ENAMETOOLONG and crashed the node with InvalidTopicNameException)
MAX_NAME = 100
#: most members of one bundle
MAX_MEMBERS = 4096
_MAX_SIZE_M = 1000.0  #: largest member side, m (as marker.size)
_MAX_OFFSET_M = 1e4  #: farthest member from its bundle's origin, m


def safe_name(name: str) -> str:
    """``name`` as file names and ROS topics carry it: characters other than letters, digits and
    ``_`` become ``_`` (``door/1`` -> ``door_1``)."""
    return re.sub(r"[^A-Za-z0-9_]", "_", str(name))


def check_bundle_name(name: Any) -> str:
    """``name`` if it can name a bundle: a non-empty string of at most :data:`MAX_NAME` characters."""
    if not isinstance(name, str) or not name.strip():
        raise ImarkerError(f"bundle name must be a non-empty string, got {name!r}")
    if len(name) > MAX_NAME:
        raise ImarkerError(f"bundle name must be at most {MAX_NAME} characters (it names files and ROS topics), "
                           f"got {len(name)}: {name[:40]!r}...")
    return name


def _vec3(value: Any, name: str) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ImarkerError(f"{name} must be 3 finite numbers, got {value!r}")
    return v


@dataclass(frozen=True)
class MapMember:
    """One marker of a bundle: id, side length (m) and pose in the bundle frame."""

    id: int
    size: float
    rvec: np.ndarray  #: (3,) member -> bundle rotation, Rodrigues
    tvec: np.ndarray  #: (3,) member centre in the bundle frame, m

    def __post_init__(self) -> None:
        if isinstance(self.id, bool) or not isinstance(self.id, (int, np.integer)) or not 0 <= self.id < 2**31:
            raise ImarkerError(f"member id must be an integer in 0-{2**31 - 1}, got {str(self.id)[:40]}")
        if isinstance(self.size, bool) or not (isinstance(self.size, (int, float, np.floating)) and 0 < self.size <= _MAX_SIZE_M):
            raise ImarkerError(f"member {self.id}: size must be a positive number of metres, at most {_MAX_SIZE_M:g}, got {self.size!r}")
        object.__setattr__(self, "id", int(self.id))
        object.__setattr__(self, "size", float(self.size))
        object.__setattr__(self, "rvec", _vec3(self.rvec, f"member {self.id} rvec"))
        object.__setattr__(self, "tvec", _vec3(self.tvec, f"member {self.id} tvec"))
        if np.any(np.abs(self.tvec) > _MAX_OFFSET_M):
            raise ImarkerError(f"member {self.id}: its position must be within {_MAX_OFFSET_M:g} m of the bundle origin, "
                               f"got {self.tvec.tolist()}")
        t = transform(self.rvec, self.tvec)
        object.__setattr__(self, "_t", t)
        object.__setattr__(self, "_corners", marker_object_points(self.size) @ t[:3, :3].T + t[:3, 3])

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) ``T_bundle_member``."""
        return self._t.copy()  # type: ignore[attr-defined]

    def corners(self) -> np.ndarray:
        """(4, 3) corners in the bundle frame, in the marker's corner order."""
        return self._corners.copy()  # type: ignore[attr-defined]

    def to_dict(self) -> dict[str, Any]:
        qw, qx, qy, qz = to_wxyz(matrix_to_quaternion(self.matrix[:3, :3]))
        x, y, z = (float(v) for v in self.tvec)
        return {"id": self.id, "size": self.size, "x": x, "y": y, "z": z, "qw": qw, "qx": qx, "qy": qy, "qz": qz}


@dataclass(frozen=True)
class MarkerMap:
    """A bundle: its name, TF frame and members (ids unique)."""

    name: str
    members: tuple[MapMember, ...]
    frame: str = ""  #: TF frame of the bundle; "" = the name

    def __post_init__(self) -> None:
        check_bundle_name(self.name)
        members = tuple(self.members)
        if not members:
            raise ImarkerError(f"bundle {self.name!r} has no members; list at least one under 'layout'")
        if len(members) > MAX_MEMBERS:
            raise ImarkerError(f"bundle {self.name!r} has {len(members)} members; at most {MAX_MEMBERS}")
        counts = Counter(m.id for m in members)  # O(n): 100k ids took 110 s with list.count
        dup = sorted(i for i, n in counts.items() if n > 1)
        if dup:
            raise ImarkerError(f"bundle {self.name!r}: member ids must be unique, repeated: {dup}")
        object.__setattr__(self, "members", members)
        if not self.frame:
            object.__setattr__(self, "frame", self.name)

    @property
    def ids(self) -> list[int]:
        return [m.id for m in self.members]

    def member(self, marker_id: int) -> MapMember:
        for m in self.members:
            if m.id == marker_id:
                return m
        raise ImarkerError(f"bundle {self.name!r} has no member {marker_id}; members: {self.ids}")

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "frame": self.frame, "layout": [m.to_dict() for m in self.members]}


def _member_from_entry(entry: Any, bundle: str, default_size: float | None) -> MapMember:
    if not isinstance(entry, Mapping):
        raise ImarkerError(f"bundle {bundle!r}: each layout entry must be a mapping with id, size, x, y, z, qw, qx, qy, qz")
    known = {"id", "size", "x", "y", "z", "qw", "qx", "qy", "qz"}
    extra = sorted(set(entry) - known)
    if extra:
        raise ImarkerError(f"bundle {bundle!r}: unknown layout keys {extra}; valid keys: {sorted(known)}")
    if "id" not in entry:
        raise ImarkerError(f"bundle {bundle!r}: a layout entry has no 'id'")
    size = entry.get("size", default_size)
    if size is None:
        raise ImarkerError(f"bundle {bundle!r}: member {entry['id']} has no 'size' (metres)")
    values = [size, *(entry.get(k, 0.0) for k in ("qw", "qx", "qy", "qz", "x", "y", "z"))]
    if any(isinstance(v, bool) for v in values):  # YAML true is not 1 m
        raise ImarkerError(f"bundle {bundle!r}: member {entry['id']}: size and pose must be numbers, not true/false")
    try:
        r = quaternion_to_matrix(from_wxyz(float(entry.get("qw", 1.0)), float(entry.get("qx", 0.0)),
                                           float(entry.get("qy", 0.0)), float(entry.get("qz", 0.0))))
        t = [float(entry.get(k, 0.0)) for k in ("x", "y", "z")]
        size_f = float(size)
    except (TypeError, ValueError, OverflowError):
        raise ImarkerError(f"bundle {bundle!r}: member {entry['id']} has a non-numeric or out-of-range pose or size") from None
    return MapMember(entry["id"], size_f, matrix_to_rvec(r), np.array(t))


def maps_from_dict(data: Any) -> list[MarkerMap]:
    """Bundles from a parsed YAML document.

    Accepted shapes: ``{"bundles": [...]}`` (ours), ``{"tag_bundles": [...]}`` (apriltag_ros),
    or a single bundle ``{"name": ..., "layout": [...]}``. Each bundle has ``name``, optional
    ``frame``, and ``layout``: entries ``{id, size, x, y, z, qw, qx, qy, qz}`` (metres; the
    member's pose in the bundle frame; the quaternion defaults to identity).
    """
    if isinstance(data, Mapping) and "tag_bundles" in data:
        return maps_from_apriltag_ros(data["tag_bundles"])
    if isinstance(data, Mapping) and "bundles" in data:
        items = data["bundles"]
    elif isinstance(data, Mapping) and "layout" in data:
        items = [data]
    else:
        raise ImarkerError("a marker-map file needs a 'bundles' list (or apriltag_ros 'tag_bundles', or one bundle with 'layout')")
    if not isinstance(items, list):
        raise ImarkerError("'bundles' must be a list of bundles with name, frame and layout")
    out = []
    for b in items:
        if not isinstance(b, Mapping) or "name" not in b or "layout" not in b:
            raise ImarkerError("each bundle needs 'name' and 'layout' (a list of members with id, size, x, y, z, qw, qx, qy, qz)")
        extra = sorted(set(b) - {"name", "frame", "layout", "size"})
        if extra:
            raise ImarkerError(f"bundle {b['name']!r}: unknown keys {extra}; valid keys: frame, layout, name, size")
        layout = b["layout"]
        if not isinstance(layout, list):
            raise ImarkerError(f"bundle {b['name']!r}: 'layout' must be a list of members")
        members = tuple(_member_from_entry(e, str(b["name"]), b.get("size")) for e in layout)
        out.append(MarkerMap(b["name"], members, str(b.get("frame", "") or "")))
    names = [m.name for m in out]
    if len(set(names)) != len(names):
        raise ImarkerError(f"bundle names must be unique, got {names}")
    safe: dict[str, str] = {}
    for name in names:  # door/1 and door_1 would share a trajectory file and a ROS topic
        other = safe.setdefault(safe_name(name), name)
        if other != name:
            raise ImarkerError(f"bundles {other!r} and {name!r} have the same file and topic name "
                               f"{safe_name(name)!r}; rename one (letters, digits and _ are kept, the rest become _)")
    return out


def maps_from_apriltag_ros(tag_bundles: Any) -> list[MarkerMap]:
    """Bundles from apriltag_ros's ``tag_bundles`` parameter (a list of ``{name, layout}``).

    apriltag_ros's tag frame matches ours (x right, y up, z out of the tag), so layout poses
    carry over unchanged.
    """
    if not isinstance(tag_bundles, list):
        raise ImarkerError("tag_bundles must be a list of {name, layout: [{id, size, x, y, z, qw, qx, qy, qz}]}")
    return maps_from_dict({"bundles": [dict(b) if isinstance(b, Mapping) else b for b in tag_bundles]})


def load_maps(path: str | Path) -> list[MarkerMap]:
    """Bundles from a YAML file (ours or apriltag_ros ``tag_bundles``; see :func:`maps_from_dict`).

    Raises ImarkerError naming the file when it is missing or malformed.
    """
    p = Path(path)
    if not p.is_file():
        raise ImarkerError(f"marker-map file {p} not found; write one (docs/maps.md) or use imarker calibrate bundle")
    data = load_yaml_file(p, "marker-map file")
    if isinstance(data, Mapping) and "/**" in data:  # a ROS 2 parameter file
        section = data["/**"]
        if not isinstance(section, Mapping) or not isinstance(section.get("ros__parameters", {}), Mapping):
            raise ImarkerError(f"marker-map file {p}: '/**' must hold ros__parameters with tag_bundles")
        data = section.get("ros__parameters", {})
    try:
        return maps_from_dict(data)
    except ImarkerError as exc:
        raise ImarkerError(f"marker-map file {p}: {exc}") from None


def save_maps(path: str | Path, maps: Sequence[MarkerMap]) -> None:
    """Write bundles as YAML that :func:`load_maps` reads back (atomically: whole or not at all)."""
    write_text(path, yaml.safe_dump({"bundles": [m.to_dict() for m in maps]}, sort_keys=False))


def _member_from_corners(marker_id: int, corners3d: np.ndarray) -> MapMember:
    c = np.asarray(corners3d, dtype=np.float64).reshape(4, 3)
    x = c[1] - c[0]
    y = c[0] - c[3]
    size = float((np.linalg.norm(x) + np.linalg.norm(y)) / 2.0)
    x /= np.linalg.norm(x)
    y -= x * (x @ y)
    y /= np.linalg.norm(y)
    r = np.stack([x, y, np.cross(x, y)], axis=1)
    return MapMember(int(marker_id), size, matrix_to_rvec(r), c.mean(axis=0))


_BOARD_SPEC = "grid:XxY:MARKER_M:SEPARATION_M:DICT[:FIRST_ID] or charuco:SXxSY:SQUARE_M:MARKER_M:DICT"


def map_from_board(spec: str, name: str = "", frame: str = "") -> MarkerMap:
    """A bundle from an OpenCV board definition, in the board's own frame (as OpenCV poses it).

    ``spec``: ``grid:XxY:MARKER_M:SEPARATION_M:DICT[:FIRST_ID]`` (``cv2.aruco.GridBoard``) or
    ``charuco:SXxSY:SQUARE_M:MARKER_M:DICT`` (``cv2.aruco.CharucoBoard``).
    """
    from .dictionaries import get_dictionary

    parts = [p.strip() for p in str(spec).split(":")]
    kind = parts[0].lower()
    try:
        if kind == "grid" and len(parts) in (5, 6):
            nx, ny = (int(v) for v in parts[1].lower().split("x"))
            length, sep = float(parts[2]), float(parts[3])
            first = int(parts[5]) if len(parts) == 6 else 0
        elif kind == "charuco" and len(parts) == 5:
            nx, ny = (int(v) for v in parts[1].lower().split("x"))
            square, length = float(parts[2]), float(parts[3])
        else:
            raise ValueError
    except ValueError:
        raise ImarkerError(f"board {spec!r} is not understood; use {_BOARD_SPEC}") from None
    if nx < 1 or ny < 1 or length <= 0:
        raise ImarkerError(f"board {spec!r}: counts must be >= 1 and sizes > 0")
    d = get_dictionary(parts[4])
    if kind == "grid":
        if sep < 0:
            raise ImarkerError(f"board {spec!r}: separation must be >= 0 m")
        ids = np.arange(first, first + nx * ny, dtype=np.int32)
        if ids[-1] >= d.bytesList.shape[0]:
            raise ImarkerError(f"board {spec!r} needs ids up to {ids[-1]}, more than {parts[4]} has")
        board = cv2.aruco.GridBoard((nx, ny), length, sep, d, ids)
    else:
        if not 0 < length < square:
            raise ImarkerError(f"board {spec!r}: the marker must be smaller than the square")
        board = cv2.aruco.CharucoBoard((nx, ny), square, length, d)
    obj = board.getObjPoints()
    bids = np.asarray(board.getIds()).reshape(-1)
    members = tuple(_member_from_corners(int(i), np.asarray(o)) for i, o in zip(bids, obj))
    return MarkerMap(name or f"{kind}_{parts[1]}", members, frame)


# ------------------------------------------------------------------------------------ the pose
@dataclass(frozen=True)
class BundlePose:
    """Pose of one bundle in the camera frame (``T_cam_bundle``; ``pose`` as for a marker).

    ``members`` are the ids used, ``rejected`` the visible members left out as outliers,
    ``covariance`` (6, 6) over (rx, ry, rz, tx, ty, tz) in rad^2 / m^2 (inf when fewer than 4
    points), ``tracked`` the tracked pose when tracking is on.
    """

    name: str
    frame: str
    pose: Pose
    members: tuple[int, ...]
    rejected: tuple[int, ...] = ()
    covariance: np.ndarray = field(default_factory=lambda: np.full((6, 6), np.inf))
    tracked: Pose | None = None

    def to_dict(self) -> dict[str, Any]:
        cov = np.asarray(self.covariance, dtype=np.float64)
        d: dict[str, Any] = {
            "name": self.name,
            "frame": self.frame,
            "pose": self.pose.to_dict(),
            "members": [int(i) for i in self.members],
            "rejected": [int(i) for i in self.rejected],
            "covariance": None if not np.all(np.isfinite(cov)) else cov.tolist(),
        }
        if self.tracked is not None:
            d["tracked_pose"] = self.tracked.to_dict()
        return d


def _project(obj: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    pts, _ = cv2.projectPoints(obj.reshape(-1, 1, 3), rvec, tvec, intr.matrix, intr.distortion)
    return pts.reshape(-1, 2)


def _member_errors(t_cam_bundle: np.ndarray, seen: list[tuple[MapMember, np.ndarray]], intr: CameraIntrinsics) -> np.ndarray:
    """RMS reprojection error per member (inf for a member behind the camera), px."""
    obj = np.concatenate([m.corners() for m, _ in seen])
    img = np.concatenate([c for _, c in seen])
    z = (obj @ t_cam_bundle[:3, :3].T + t_cam_bundle[:3, 3])[:, 2].reshape(-1, 4)
    rvec, tvec = transform_parts(t_cam_bundle)
    sq = np.sum((_project(obj, rvec, tvec, intr) - img) ** 2, axis=1).reshape(-1, 4)
    return np.where(z.min(axis=1) > 0, np.sqrt(sq.mean(axis=1)), np.inf)


def _refine(t0: np.ndarray, seen: list[tuple[MapMember, np.ndarray]], use: np.ndarray, intr: CameraIntrinsics) -> tuple[np.ndarray, float]:
    obj = np.concatenate([seen[k][0].corners() for k in np.flatnonzero(use)])
    img = np.concatenate([seen[k][1] for k in np.flatnonzero(use)])
    rvec, tvec = transform_parts(t0)
    rvec, tvec = cv2.solvePnPRefineLM(obj.reshape(-1, 1, 3), img.reshape(-1, 1, 2), intr.matrix, intr.distortion,
                                      rvec.reshape(3, 1).copy(), tvec.reshape(3, 1).copy())
    rvec, tvec = rvec.reshape(3), tvec.reshape(3)
    err = float(np.sqrt(np.mean(np.sum((_project(obj, rvec, tvec, intr) - img) ** 2, axis=1))))
    return transform(rvec, tvec), err


def _covariance(t: np.ndarray, seen: list[tuple[MapMember, np.ndarray]], use: np.ndarray, intr: CameraIntrinsics,
                noise_px: float = 0.0) -> np.ndarray:
    obj = np.concatenate([seen[k][0].corners() for k in np.flatnonzero(use)])
    img = np.concatenate([seen[k][1] for k in np.flatnonzero(use)])
    n = 2 * len(obj)
    if n <= 6:
        return np.full((6, 6), np.inf)
    rvec, tvec = transform_parts(t)
    pts, jac = cv2.projectPoints(obj.reshape(-1, 1, 3), rvec, tvec, intr.matrix, intr.distortion)
    j = jac[:, :6]
    res = pts.reshape(-1, 2) - img
    sigma2 = max(float(np.sum(res**2) / (n - 6)), noise_px**2)  # the corner noise is the floor
    jtj = j.T @ j
    if np.linalg.cond(jtj) > 1e15:
        return np.full((6, 6), np.inf)
    return sigma2 * np.linalg.inv(jtj)


def _refine_offset(
    t0: np.ndarray, seen: list[tuple[MapMember, np.ndarray]], use: np.ndarray, intr: CameraIntrinsics, iterations: int,
    noise_px: float = 0.0,
) -> tuple[np.ndarray, float, float, np.ndarray] | None:
    """Gauss-Newton over the pose and one corner offset common to every used member (px, along
    each member's image diagonals, + = outward): ``(T, rms error, offset, 6x6 covariance)``, or
    None when the offset cannot be told from the depth (ill-conditioned)."""
    obj = np.concatenate([seen[k][0].corners() for k in np.flatnonzero(use)])
    img = np.concatenate([seen[k][1] for k in np.flatnonzero(use)])
    rvec, tvec = transform_parts(t0)
    x = np.concatenate([rvec, tvec, [0.0]])

    def model(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pts, jac = cv2.projectPoints(obj.reshape(-1, 1, 3), x[:3], x[3:6], intr.matrix, intr.distortion)
        pts = pts.reshape(-1, 4, 2)
        out = pts - pts.mean(axis=1, keepdims=True)
        out /= np.maximum(np.linalg.norm(out, axis=2, keepdims=True), 1e-9)
        j = np.concatenate([jac[:, :6], out.reshape(-1, 1)], axis=1)
        return (pts + x[6] * out).reshape(-1, 2), j

    pred, j = model(x)
    cost = float(np.sum((img - pred) ** 2))
    for _ in range(iterations):
        jtj = j.T @ j
        if np.linalg.cond(jtj) > 1e12:
            return None
        step = np.linalg.solve(jtj, j.T @ (img - pred).reshape(-1))
        x_new = x + step
        pred_new, j_new = model(x_new)
        cost_new = float(np.sum((img - pred_new) ** 2))
        if cost_new > cost:
            break
        x, pred, j, done = x_new, pred_new, j_new, cost - cost_new < 1e-10 * max(cost, 1e-12)
        cost = cost_new
        if done:
            break
    n = img.size
    jtj = j.T @ j
    if n <= 7 or np.linalg.cond(jtj) > 1e12:
        return None
    cov = max(cost / (n - 7), noise_px**2) * np.linalg.inv(jtj)
    return transform(x[:3], x[3:6]), math.sqrt(cost / len(img)), float(x[6]), cov[:6, :6]


def _final_pose(
    t: np.ndarray, err: float, seen: list[tuple[MapMember, np.ndarray]], use: np.ndarray, intr: CameraIntrinsics, params: MapParams,
    noise_px: float = 0.0,
) -> tuple[np.ndarray, float, np.ndarray]:
    """The refined pose, its error and covariance; with ``params.corner_offset`` and 2+ members,
    refit with a common corner offset: corners inside (or outside) the outline by a common amount
    bias every member's depth alike, and the layout's spacing tells depth from member size (one
    member alone cannot separate them)."""
    if params.corner_offset and use.sum() >= 2:
        fitted = _refine_offset(t, seen, use, intr, params.corner_offset_iterations, noise_px)
        if fitted is not None and abs(fitted[2]) <= params.corner_offset_max_px:
            return fitted[0], fitted[1], fitted[3]
    return t, err, _covariance(t, seen, use, intr, noise_px)


def _pose_one(mmap: MarkerMap, seen: list[tuple[MapMember, np.ndarray]], intr: CameraIntrinsics, params: MapParams,
              noise_px: float = 0.0) -> BundlePose | None:
    side_px = np.array([float(np.linalg.norm(img - img[[1, 2, 3, 0]], axis=1).mean()) for _, img in seen])
    # 1. seeds: both IPPE solutions of every visible member, as bundle poses, with their support
    seeds: list[tuple[np.ndarray, np.ndarray, float]] = []  # (T_cam_bundle, support, median error)
    for m, img in seen:
        p = estimate_pose(img, m.size, intr)
        inv_member = np.linalg.inv(m.matrix)
        for rv, tv in ((p.rvec, p.tvec), (p.alternative_rvec, p.alternative_tvec)):
            if rv is not None:
                t = transform(rv, tv) @ inv_member
                e = _member_errors(t, seen, intr)
                seeds.append((t, e < params.seed_inlier_fraction * side_px, float(np.median(e))))
    best_n = max(int(s.sum()) for _, s, _ in seeds)
    if best_n < params.min_members:
        return None
    # 2. refine one seed per distinct rotation (seeds of different members agree on the right
    # pose): the best-supported ones first, lowest error first
    seeds.sort(key=lambda x: (-int(x[1].sum()), x[2]))
    refined: list[tuple[float, np.ndarray, np.ndarray]] = []
    for t, sup, _ in seeds:
        if sup.sum() < best_n:
            break
        if any(rotation_angle_deg(t[:3, :3], r[1][:3, :3]) < params.alternative_min_deg for r in refined):
            continue
        tr, err = _refine(t, seen, sup, intr)
        refined.append((err, tr, sup))
        if len(refined) >= 2:
            break
    refined.sort(key=lambda x: x[0])
    err, t_best, use = refined[0]
    # 3. outliers: re-admit agreeing members, reject the worst disagreeing one until stable
    for _ in range(len(seen) + 1):
        e = _member_errors(t_best, seen, intr)
        new_use = e < params.outlier_px
        if new_use.sum() < params.min_members:
            new_use = use.copy()
            worst = np.flatnonzero(new_use)[np.argmax(e[new_use])]
            if new_use.sum() > params.min_members and e[worst] > params.outlier_px:
                new_use[worst] = False
        if np.array_equal(new_use, use) or new_use.sum() == 0:
            break
        use = new_use
        t_best, err = _refine(t_best, seen, use, intr)
    if use.sum() < params.min_members:
        return None
    # the alternative (flip): the best other distinct seed, refined on the members used
    alt_t, alt_err = None, None
    for _, tr, sup in refined[1:]:
        if np.array_equal(sup, use) and rotation_angle_deg(tr[:3, :3], t_best[:3, :3]) > params.alternative_min_deg:
            alt_t, alt_err = tr, _refine(tr, seen, use, intr)[1]
    for t, _, _ in seeds if alt_t is None else []:
        if rotation_angle_deg(t[:3, :3], t_best[:3, :3]) <= params.alternative_min_deg:
            continue
        tr, e2 = _refine(t, seen, use, intr)
        if rotation_angle_deg(tr[:3, :3], t_best[:3, :3]) > params.alternative_min_deg:
            alt_t, alt_err = tr, e2
            break
    if alt_t is not None and alt_err is not None:
        ambiguity = min(1.0, err / alt_err) if alt_err > 1e-9 else 1.0
        arv, atv = transform_parts(alt_t)
    else:
        ambiguity, arv, atv = 0.0, None, None
    t_best, err, covariance = _final_pose(t_best, err, seen, use, intr, params, noise_px)
    rvec, tvec = transform_parts(t_best)
    pose = Pose(rvec, tvec, float(err), float(ambiguity), arv, atv)
    ids = [m.id for m, _ in seen]
    return BundlePose(
        mmap.name,
        mmap.frame,
        pose,
        tuple(i for i, u in zip(ids, use) if u),
        tuple(i for i, u in zip(ids, use) if not u),
        covariance,
    )


def estimate_bundle_poses(
    detections: Iterable[Detection], maps: Sequence[MarkerMap], intrinsics: CameraIntrinsics, params: MapParams | None = None,
    corner_noise_px: float = 0.0,
) -> list[BundlePose]:
    """One pose per bundle with at least ``params.min_members`` agreeing visible members.

    Detections of ids outside every map, mirrored detections and ids detected twice in one frame
    (ambiguous) are ignored. Returns an empty list when no bundle is visible.

    Raises
    ------
    ImarkerError
        For intrinsics that are not a CameraIntrinsics or maps that are not MarkerMaps.
    """
    params = params or MapParams()
    if not isinstance(intrinsics, CameraIntrinsics):
        raise ImarkerError(f"intrinsics must be a CameraIntrinsics, got {type(intrinsics).__name__}; pass --camera FILE")
    if isinstance(maps, MarkerMap) or not all(isinstance(m, MarkerMap) for m in maps):
        raise ImarkerError("maps must be a list of MarkerMap (load_maps(path) returns one)")
    dets = [d for d in detections if not d.mirrored]
    counts: dict[int, int] = {}
    for d in dets:
        counts[d.id] = counts.get(d.id, 0) + 1
    by_id = {d.id: np.asarray(d.corners, dtype=np.float64).reshape(4, 2) for d in dets if counts[d.id] == 1}
    out = []
    for mmap in maps:
        seen = [(m, by_id[m.id]) for m in mmap.members if m.id in by_id]
        if len(seen) < params.min_members:
            continue
        bp = _pose_one(mmap, seen, intrinsics, params, corner_noise_px)
        if bp is not None:
            out.append(bp)
    return out


# ------------------------------------------------------------------------------ calibration
@dataclass(frozen=True)
class MapCalibration:
    """An estimated layout and how well it explains the frames it came from."""

    map: MarkerMap
    residual_px: float  #: RMS reprojection error over every used corner, px
    frames_used: int
    observations: dict[int, int]  #: member id -> frames it was seen in

    def to_dict(self) -> dict[str, Any]:
        return {"map": self.map.to_dict(), "residual_px": self.residual_px, "frames_used": self.frames_used,
                "observations": {str(k): v for k, v in self.observations.items()}}


def _average_transform(ts: list[np.ndarray]) -> np.ndarray:
    """Chordal mean of rotations (SVD projection) and mean of translations."""
    r = sum(t[:3, :3] for t in ts)
    u, _, vt = np.linalg.svd(r)
    rm = u @ vt
    if np.linalg.det(rm) < 0:
        u[:, -1] *= -1
        rm = u @ vt
    out = np.eye(4)
    out[:3, :3] = rm
    out[:3, 3] = np.mean([t[:3, 3] for t in ts], axis=0)
    return out


def _refine_member(t_bm: np.ndarray, views: list[tuple[np.ndarray, np.ndarray]], size: float, intr: CameraIntrinsics,
                   steps: int = 5) -> np.ndarray:
    """Gauss-Newton on one member's pose in the bundle frame over every frame that sees it
    (frame poses fixed): the multi-view counterpart of a single-marker refinement."""
    obj = marker_object_points(size)
    t_cbs = np.stack([v[0] for v in views])
    imgs = np.concatenate([v[1] for v in views])

    def residual(t: np.ndarray) -> np.ndarray:
        pts_b = obj @ t[:3, :3].T + t[:3, 3]  # member corners in the bundle frame
        pts_c = np.einsum("fij,nj->fni", t_cbs[:, :3, :3], pts_b) + t_cbs[:, None, :3, 3]
        return (_project(pts_c.reshape(-1, 3), np.zeros(3), np.zeros(3), intr) - imgs).reshape(-1)

    def compose(t: np.ndarray, delta: np.ndarray) -> np.ndarray:
        return t @ transform(delta[:3], delta[3:])

    t = t_bm.copy()
    eps = 1e-6
    for _ in range(steps):
        r0 = residual(t)
        jac = np.empty((r0.size, 6))
        for k in range(6):
            d = np.zeros(6)
            d[k] = eps
            jac[:, k] = (residual(compose(t, d)) - r0) / eps
        step, *_ = np.linalg.lstsq(jac, -r0, rcond=None)
        t_new = compose(t, step)
        if np.sum(residual(t_new) ** 2) >= np.sum(r0**2):
            break
        t = t_new
        if np.linalg.norm(step) < 1e-9:
            break
    return t


def _map_observations(frames: Iterable[Sequence[Detection]], want: set[int] | None) -> list[dict[int, np.ndarray]]:
    """Per frame, the corners of the wanted members seen once (not mirrored); frames with two or more."""
    obs: list[dict[int, np.ndarray]] = []
    for dets in frames:
        counts: dict[int, int] = {}
        for d in dets:
            counts[d.id] = counts.get(d.id, 0) + 1
        seen = {d.id: np.asarray(d.corners, dtype=np.float64).reshape(4, 2) for d in dets
                if counts[d.id] == 1 and not d.mirrored and (want is None or d.id in want)}
        if len(seen) >= 2:
            obs.append(seen)
    return obs


def _relative_poses(single: list[dict[int, Pose]], i: int, layout: dict[int, np.ndarray]) -> list[tuple[float, np.ndarray]]:
    """(ambiguity, bundle-frame pose of ``i``) from each frame that sees ``i`` with a placed member."""
    rel = []
    for o in single:
        anchors = [a for a in o if a in layout] if i in o else []
        if anchors:
            a = min(anchors, key=lambda a: o[a].ambiguity)
            pa, pi = o[a], o[i]
            t_cam_a = transform(pa.rvec, pa.tvec)
            t_cam_i = transform(pi.rvec, pi.tvec)
            rel.append((max(pa.ambiguity, pi.ambiguity), layout[a] @ np.linalg.inv(t_cam_a) @ t_cam_i))
    return rel


def _initial_layout(single: list[dict[int, Pose]], ref: int, members: list[int]) -> dict[int, np.ndarray]:
    """Members' poses in the reference member's frame, spread outward from ``ref``."""
    layout: dict[int, np.ndarray] = {ref: np.eye(4)}
    for _ in range(len(members)):
        grown = False
        for i in members:
            if i in layout:
                continue
            rel = _relative_poses(single, i, layout)
            if rel:
                rel.sort(key=lambda x: x[0])
                keep = [t for amb, t in rel[: max(1, (len(rel) + 1) // 2)]]  # the less ambiguous half
                layout[i] = _average_transform(keep)
                grown = True
        if not grown:
            break
    return layout


def calibrate_map(
    frames: Iterable[Sequence[Detection]],
    intrinsics: CameraIntrinsics,
    sizes: Mapping[int, float],
    *,
    name: str = "bundle",
    frame: str = "",
    reference_id: int | None = None,
    ids: Sequence[int] | None = None,
    iterations: int = 10,
) -> MapCalibration:
    """Estimate a bundle layout from frames in which several members are seen together.

    The reference member (``reference_id``, default: the member seen most often) defines the
    bundle frame. Each other member's pose relative to it is averaged over the frames where both
    are seen (the less ambiguous half of the single-marker poses), then every frame's bundle pose
    and the layout are refined in turn (``iterations`` rounds: each frame's bundle pose by
    Levenberg-Marquardt on all its members, then each member's pose by Gauss-Newton over every
    frame that sees it), which minimises the total reprojection error block by block.

    Parameters
    ----------
    frames : iterable of detection lists (one per frame)
    intrinsics : CameraIntrinsics
    sizes : member id -> side length (m); ids missing here use ``sizes[-1]`` when given.
    ids : the member ids to map; default every id seen with another one.

    Raises
    ------
    ImarkerError
        When no frame shows two members together, or a member cannot be linked to the reference.
    """
    if not isinstance(intrinsics, CameraIntrinsics):
        raise ImarkerError("calibrate_map needs camera intrinsics: pass --camera FILE")
    want = None if ids is None else {int(i) for i in ids}

    def size_of(i: int) -> float:
        if i in sizes:
            return float(sizes[i])
        if -1 in sizes:
            return float(sizes[-1])
        raise ImarkerError(f"no size for marker {i}; give --marker-size or per-id sizes")

    obs = _map_observations(frames, want)
    if not obs:
        raise ImarkerError("no frame shows two or more map members together; record frames where several markers are visible")
    count: dict[int, int] = {}
    for o in obs:
        for i in o:
            count[i] = count.get(i, 0) + 1
    ref = max(count, key=lambda i: (count[i], -i)) if reference_id is None else int(reference_id)
    if ref not in count:
        raise ImarkerError(f"reference marker {ref} is never seen together with another member")
    # initial layout: relative poses from single-marker IPPE poses, spread outward from ref
    single = [{i: estimate_pose(c, size_of(i), intrinsics) for i, c in o.items()} for o in obs]
    layout = _initial_layout(single, ref, list(count))
    missing = sorted(set(count) - set(layout))
    if missing:
        raise ImarkerError(f"members {missing} are never seen together with the rest of the bundle")

    def make_map() -> MarkerMap:
        members = tuple(MapMember(i, size_of(i), *transform_parts(layout[i])) for i in sorted(layout))
        return MarkerMap(name, members, frame)

    loose = MapParams(outlier_px=1e6, seed_inlier_fraction=1.0)
    frame_poses: list[np.ndarray | None] = [None] * len(obs)
    for _ in range(max(1, iterations)):
        mmap = make_map()
        for f, o in enumerate(obs):
            seen = [(m, o[m.id]) for m in mmap.members if m.id in o]
            prev = frame_poses[f]
            if prev is None:  # first round: seeded; then refined from the previous round
                bp = _pose_one(mmap, seen, intrinsics, loose)
                frame_poses[f] = None if bp is None else transform(bp.pose.rvec, bp.pose.tvec)
            else:
                frame_poses[f] = _refine(prev, seen, np.ones(len(seen), bool), intrinsics)[0]
        for i in layout:
            if i == ref:
                continue
            views = [(t_cb, o[i]) for o, t_cb in zip(obs, frame_poses) if t_cb is not None and i in o]
            if views:
                layout[i] = _refine_member(layout[i], views, size_of(i), intrinsics)
    mmap = make_map()
    sq, n = 0.0, 0
    for o, t_cb in zip(obs, frame_poses):
        seen = [(m, o[m.id]) for m in mmap.members if m.id in o]
        if t_cb is None:
            continue
        t_cb = _refine(t_cb, seen, np.ones(len(seen), bool), intrinsics)[0]
        e = _member_errors(t_cb, seen, intrinsics)
        sq += float(np.sum(e**2)) * 4
        n += 4 * len(seen)
    return MapCalibration(mmap, float(math.sqrt(sq / n)) if n else float("inf"), len(obs), {i: count[i] for i in sorted(count)})
