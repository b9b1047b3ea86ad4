"""The node's output messages, built through a ``make(typename, **fields)`` factory.

One implementation serves the live node (rclpy message classes, :func:`rclpy_factory`) and the
ROS-free bag writer (rosbags dataclasses, :func:`rosbags_factory`), so a bag written offline holds
exactly what the node publishes. Only detections with a pose appear in poses, markers and TF; the
typed detections (``imarker_msgs/msg/MarkerDetectionArray``, :func:`detection_array`) carry every
marker, posed or not. :data:`IMARKER_MSGS` holds those types' definitions for rosbags.

Example
-------
>>> make = rclpy_factory()                                               # doctest: +SKIP
>>> msg = pose_array(make, header(make, 1.5, "camera"), result.detections)  # doctest: +SKIP
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..config import MarkerParams
from ..types import Detection, FrameResult, ImarkerError, Pose
from ..geometry import rvec_to_quaternion
from .convert import compress_image, image_fields, ros_pose_covariance, seconds_to_stamp

__all__ = [
    "Make",
    "rclpy_factory",
    "rosbags_factory",
    "child_frame",
    "marker_frame_pattern",
    "header",
    "pose_msg",
    "pose_array",
    "pose_stamped",
    "marker_array",
    "transforms",
    "bundle_topic",
    "bundle_pose_stamped",
    "bundle_transforms",
    "image_msg",
    "compressed_image_msg",
    "marker_detection",
    "bundle_detection",
    "detection_array",
    "apriltag_detection_array",
    "IMARKER_MSGS",
    "MSG_DIR",
    "register_imarker_msgs",
]

#: the interface package's message files: a source checkout's ``ros/imarker_msgs/msg``, else the
#: installed package's ``share/imarker_msgs/msg`` (scripts/build_imarker_msgs.sh)
MSG_DIR = next((d for d in (Path(__file__).resolve().parents[3] / "ros" / "imarker_msgs" / "msg",
                            Path(sys.prefix) / "share" / "imarker_msgs" / "msg") if d.is_dir()),
               Path(__file__).resolve().parents[3] / "ros" / "imarker_msgs" / "msg")

#: imarker_msgs message type -> its .msg file (for a rosbags typestore), dependencies first
IMARKER_MSGS = {f"imarker_msgs/msg/{name}": MSG_DIR / f"{name}.msg"
                for name in ("MarkerPose", "MarkerDetection", "BundleDetection", "MarkerDetectionArray")}

#: ``make("geometry_msgs/msg/Pose", position=..., orientation=...)`` -> a message
Make = Callable[..., Any]

# visualization_msgs/Marker constants (identical in every ROS 2 distribution)
CUBE, TEXT_VIEW_FACING, ADD, DELETEALL = 1, 9, 0, 3
TILE_THICKNESS = 0.05  #: cube depth as a fraction of the marker side (a flat tile on the marker face)


def rclpy_factory() -> Make:
    """A factory over the installed rclpy message packages (``sensor_msgs.msg.Image`` ...)."""
    cache: dict[str, Any] = {}

    def make(typename: str, **fields: Any) -> Any:
        cls = cache.get(typename)
        if cls is None:
            pkg, _, name = typename.split("/")
            cls = cache[typename] = getattr(importlib.import_module(f"{pkg}.msg"), name)
        return cls(**fields)

    return make


def rosbags_factory(typestore: Any) -> Make:
    """A factory over a rosbags typestore; fields not given get their zero value (as in rclpy)."""
    from rosbags.typesys.store import (
        Nodetype,  # rosbags is required by whoever passes a typestore
    )

    numeric = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8,
               "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
               "int64": np.int64, "uint64": np.uint64, "float32": np.float32, "float64": np.float64}

    def zero(desc: tuple) -> Any:
        kind, spec = desc
        if kind == Nodetype.NAME:
            return make(spec)
        if kind == Nodetype.BASE:
            base = spec[0]
            return "" if base in ("string", "wstring") else (False if base == "bool" else (0.0 if base.startswith("float") else 0))
        inner, count = spec
        if inner[0] == Nodetype.BASE and inner[1][0] in numeric:
            return np.zeros(count if kind == Nodetype.ARRAY else 0, dtype=numeric[inner[1][0]])
        return [zero(inner) for _ in range(count)] if kind == Nodetype.ARRAY else []

    def make(typename: str, **fields: Any) -> Any:
        if typename not in typestore.fielddefs:
            raise ImarkerError(f"message type {typename} is not in the rosbags typestore")
        _, defs = typestore.fielddefs[typename]
        values = {}
        for name, desc in defs:
            if name in fields:
                v = fields.pop(name)
                if isinstance(v, (bytes, bytearray)):
                    v = np.frombuffer(v, dtype=np.uint8)
                elif isinstance(v, (list, tuple)) and desc[0] in (Nodetype.ARRAY, Nodetype.SEQUENCE):
                    inner = desc[1][0]
                    if inner[0] == Nodetype.BASE and inner[1][0] in numeric:  # rosbags wants numpy for numbers
                        v = np.asarray(v, dtype=numeric[inner[1][0]])
                values[name] = v
            else:
                values[name] = zero(desc)
        if fields:
            raise ImarkerError(f"{typename} has no field(s) {', '.join(fields)}")
        return typestore.types[typename](**values)

    return make


def register_imarker_msgs(typestore: Any) -> None:
    """Add the imarker_msgs message types (from their .msg files) to a rosbags typestore.

    Raises
    ------
    ImarkerError
        When the message files are not found (neither a source checkout nor an installed package).
    """
    from rosbags.typesys import (
        get_types_from_msg,  # rosbags is required by whoever passes a typestore
    )

    types: dict[str, Any] = {}
    for name, path in IMARKER_MSGS.items():
        if not path.is_file():
            raise ImarkerError(f"imarker_msgs definition {path} not found; build imarker_msgs (docs/ros.md)")
        types.update(get_types_from_msg(path.read_text(encoding="utf-8"), name))
    typestore.register(types)


def child_frame(marker_id: int, marker: MarkerParams, pattern: str = "imarker_{id}", dictionary: str = "") -> str:
    """TF child frame of a marker: ``marker.frames[id]``, else ``pattern`` with ``{id}``, ``{family}``
    (apriltag_ros' family of ``dictionary``: the preset's ``{family}:{id}``, ``tag36h11:<id>``) and
    ``{dictionary}`` (its short name in lower case, other characters ``_``: ``imarker_{dictionary}_{id}``
    when several dictionaries are searched, ``imarker_4x4_50_3``)."""
    import re

    from ..dictionaries import dictionary_label
    from .params import apriltag_family

    label = re.sub(r"[^a-z0-9_]+", "_", dictionary_label(dictionary).lower()) if dictionary else ""
    return marker.frames.get(int(marker_id), pattern.format(id=int(marker_id), family=apriltag_family(dictionary), dictionary=label))


def marker_frame_pattern(preset: str, dictionaries: Sequence[str]) -> str:
    """The :func:`child_frame` pattern of a marker without ``marker.frames``: ``imarker_{id}``
    (``imarker_{dictionary}_{id}`` when several dictionaries are searched), or apriltag_ros'
    ``{family}:{id}`` under ``preset`` ``apriltag_ros``."""
    if preset == "apriltag_ros":
        return "{family}:{id}"
    return "imarker_{dictionary}_{id}" if len(dictionaries) > 1 else "imarker_{id}"


def header(make: Make, stamp_s: float, frame_id: str) -> Any:
    sec, nanosec = seconds_to_stamp(stamp_s)
    return make("std_msgs/msg/Header", stamp=make("builtin_interfaces/msg/Time", sec=sec, nanosec=nanosec), frame_id=frame_id)


def pose_msg(make: Make, pose: Pose) -> Any:
    """``geometry_msgs/Pose`` of the marker frame in the camera (image) frame."""
    t = np.asarray(pose.tvec, dtype=np.float64).reshape(3)
    qx, qy, qz, qw = rvec_to_quaternion(pose.rvec).tolist()
    return make(
        "geometry_msgs/msg/Pose",
        position=make("geometry_msgs/msg/Point", x=float(t[0]), y=float(t[1]), z=float(t[2])),
        orientation=make("geometry_msgs/msg/Quaternion", x=qx, y=qy, z=qz, w=qw),
    )


def _posed(detections: Sequence[Detection]) -> list[Detection]:
    return [d for d in detections if d.pose is not None]


def pose_array(make: Make, hdr: Any, detections: Sequence[Detection]) -> Any:
    return make("geometry_msgs/msg/PoseArray", header=hdr, poses=[pose_msg(make, d.pose) for d in _posed(detections)])


def pose_stamped(make: Make, hdr: Any, detection: Detection) -> Any:
    if detection.pose is None:
        raise ImarkerError(f"marker {detection.id} has no pose; camera intrinsics are needed")
    return make("geometry_msgs/msg/PoseStamped", header=hdr, pose=pose_msg(make, detection.pose))


def marker_array(make: Make, hdr: Any, detections: Sequence[Detection], marker: MarkerParams) -> Any:
    """A DELETEALL, then per posed marker a flat cube of its size and a text label with its id."""
    items = [make("visualization_msgs/msg/Marker", header=hdr, action=DELETEALL)]
    for d in _posed(detections):
        size = marker.size_of(d.id)
        pose = pose_msg(make, d.pose)
        items.append(make(
            "visualization_msgs/msg/Marker", header=hdr, ns="imarker", id=int(d.id), type=CUBE, action=ADD, pose=pose,
            scale=make("geometry_msgs/msg/Vector3", x=size, y=size, z=size * TILE_THICKNESS),
            color=make("std_msgs/msg/ColorRGBA", r=0.1, g=0.8, b=0.3, a=0.6),
        ))
        items.append(make(
            "visualization_msgs/msg/Marker", header=hdr, ns="imarker/labels", id=int(d.id), type=TEXT_VIEW_FACING,
            action=ADD, pose=pose_msg(make, d.pose), text=f"id {d.id}",
            scale=make("geometry_msgs/msg/Vector3", x=0.0, y=0.0, z=size / 2.0),
            color=make("std_msgs/msg/ColorRGBA", r=1.0, g=1.0, b=1.0, a=1.0),
        ))
    return make("visualization_msgs/msg/MarkerArray", markers=items)


def transforms(make: Make, hdr: Any, detections: Sequence[Detection], marker: MarkerParams,
               pattern: str = "imarker_{id}") -> list[Any]:
    """``geometry_msgs/TransformStamped`` per posed marker: parent = image frame, child = marker frame
    (:func:`child_frame` with ``pattern``)."""
    out = []
    for d in _posed(detections):
        t = np.asarray(d.pose.tvec, dtype=np.float64).reshape(3)
        qx, qy, qz, qw = rvec_to_quaternion(d.pose.rvec).tolist()
        out.append(make(
            "geometry_msgs/msg/TransformStamped", header=hdr, child_frame_id=child_frame(d.id, marker, pattern, d.dictionary),
            transform=make(
                "geometry_msgs/msg/Transform",
                translation=make("geometry_msgs/msg/Vector3", x=float(t[0]), y=float(t[1]), z=float(t[2])),
                rotation=make("geometry_msgs/msg/Quaternion", x=qx, y=qy, z=qz, w=qw),
            ),
        ))
    return out


def bundle_topic(name: str) -> str:
    """``~/bundle_<name>/pose`` with the name made a valid ROS name (other characters -> ``_``)."""
    import re

    return f"~/bundle_{re.sub(r'[^A-Za-z0-9_]', '_', str(name))}/pose"


def _bundle_pose(bundle: Any) -> Pose:
    return bundle.tracked if getattr(bundle, "tracked", None) is not None else bundle.pose


def bundle_pose_stamped(make: Make, hdr: Any, bundle: Any) -> Any:
    """``geometry_msgs/PoseStamped`` of a :class:`imarker.bundle.BundlePose` (the tracked pose
    when tracking is on) in the image frame ``hdr`` names."""
    return make("geometry_msgs/msg/PoseStamped", header=hdr, pose=pose_msg(make, _bundle_pose(bundle)))


def bundle_transforms(make: Make, hdr: Any, bundles: Sequence[Any]) -> list[Any]:
    """``geometry_msgs/TransformStamped`` per bundle: parent = image frame, child = the bundle's frame."""
    out = []
    for b in bundles:
        pose = _bundle_pose(b)
        t = np.asarray(pose.tvec, dtype=np.float64).reshape(3)
        qx, qy, qz, qw = rvec_to_quaternion(pose.rvec).tolist()
        out.append(make(
            "geometry_msgs/msg/TransformStamped", header=hdr, child_frame_id=str(b.frame),
            transform=make(
                "geometry_msgs/msg/Transform",
                translation=make("geometry_msgs/msg/Vector3", x=float(t[0]), y=float(t[1]), z=float(t[2])),
                rotation=make("geometry_msgs/msg/Quaternion", x=qx, y=qy, z=qz, w=qw),
            ),
        ))
    return out


def image_msg(make: Make, hdr: Any, image: np.ndarray) -> Any:
    return make("sensor_msgs/msg/Image", header=hdr, **image_fields(image))


def compressed_image_msg(make: Make, hdr: Any, image: np.ndarray, fmt: str = "jpeg") -> Any:
    form, data = compress_image(image, fmt)
    return make("sensor_msgs/msg/CompressedImage", header=hdr, format=form, data=data)


def _point(make: Make, x: float, y: float) -> Any:
    return make("geometry_msgs/msg/Point", x=float(x), y=float(y), z=0.0)


def marker_detection(make: Make, detection: Detection, marker: MarkerParams, with_pose: bool = True) -> Any:
    """``imarker_msgs/MarkerDetection`` of one marker; ``pose`` is empty without a pose (or ``with_pose=False``)."""
    corners = np.asarray(detection.corners, dtype=np.float64).reshape(4, 2)
    poses = [_marker_pose(make, detection.pose)] if with_pose and detection.pose is not None else []
    cx, cy = corners.mean(axis=0)
    return make(
        "imarker_msgs/msg/MarkerDetection", id=int(detection.id), dictionary=str(detection.dictionary),
        corners=[_point(make, x, y) for x, y in corners], centre=_point(make, cx, cy),
        mirrored=bool(detection.mirrored), inverted=bool(detection.inverted),
        hamming=int(detection.hamming), decision_margin=float(detection.margin),
        size=float(marker.size_of(detection.id)), pose=poses,
    )


def _marker_pose(make: Make, pose: Pose, covariance: np.ndarray | None = None) -> Any:
    """``imarker_msgs/MarkerPose``; ``covariance`` (over rvec, tvec) defaults to the pose's own, and
    goes out in ``geometry_msgs/PoseWithCovariance``'s layout (:func:`ros_pose_covariance`)."""
    cov = pose.covariance if covariance is None else covariance
    return make("imarker_msgs/msg/MarkerPose", pose=pose_msg(make, pose), reprojection_error_px=float(pose.reprojection_error_px),
                ambiguity=float(pose.ambiguity), covariance=ros_pose_covariance(cov, pose.rvec))


def bundle_detection(make: Make, bundle: Any) -> Any:
    """``imarker_msgs/BundleDetection`` of a :class:`imarker.bundle.BundlePose`: name, frame, members used
    and rejected, the raw pose, the tracked pose when tracking is on, and the covariance (row-major)."""
    cov = np.asarray(bundle.covariance, dtype=np.float64).reshape(36)
    return make(
        "imarker_msgs/msg/BundleDetection", name=str(bundle.name), frame=str(bundle.frame),
        members=[int(i) for i in bundle.members], rejected=[int(i) for i in bundle.rejected],
        pose=_marker_pose(make, bundle.pose, bundle.covariance),
        tracked_pose=[_marker_pose(make, bundle.tracked)] if getattr(bundle, "tracked", None) is not None else [],
        covariance=[float(v) for v in cov],
    )


def detection_array(make: Make, hdr: Any, result: FrameResult, marker: MarkerParams, mode: str, calibrated: bool) -> Any:
    """``imarker_msgs/MarkerDetectionArray`` of one processed frame: every detection, posed or not, and
    every bundle posed in it (none when uncalibrated)."""
    return make(
        "imarker_msgs/msg/MarkerDetectionArray", header=hdr, mode=str(mode), calibrated=bool(calibrated),
        skipped=str(result.skipped or ""),
        detections=[marker_detection(make, d, marker, calibrated) for d in result.detections],
        bundles=[bundle_detection(make, b) for b in result.bundles] if calibrated else [],
    )


def _homography(corners: np.ndarray) -> list[float]:
    """Homography from the unit square [-1, 1]^2 (AprilTag's convention) to the corners, row-major."""
    import cv2

    src = np.array([[-1, 1], [1, 1], [1, -1], [-1, -1]], dtype=np.float64)
    h = cv2.getPerspectiveTransform(src.astype(np.float32), np.asarray(corners, np.float32).reshape(4, 2))
    return [float(v) for v in h.reshape(9)]


def apriltag_detection_array(make: Make, hdr: Any, detections: Sequence[Detection],
                             fields: Mapping[str, str] | None = None, family: str | None = None,
                             apriltag_names: bool = False) -> Any:
    """apriltag_ros' ``apriltag_msgs/AprilTagDetectionArray``, so its consumers work unchanged.

    ``fields`` is ``AprilTagDetection``'s field -> type map (rclpy's ``get_fields_and_field_types()``);
    apriltag_msgs releases differ (``centre``/``corners`` as ``apriltag_msgs/Point`` or as
    ``double[2]``/``double[8]``; ``goodness`` only in some), so only the fields it has are filled.
    ``family`` is each detection's dictionary name unless given, apriltag_ros' name of it with
    ``apriltag_names`` (the apriltag_ros preset: ``tag36h11``, per detection when several
    dictionaries are searched);
    ``hamming`` and ``decision_margin`` are the detection's ``hamming`` and ``margin``
    (:func:`imarker.recognition.decode_confidence`; the margin is 0..1, apriltag's is in grey levels;
    -1 = not measured); ``goodness`` is 0 (not computed).
    """
    fields = dict(fields or {"family": "string", "id": "int32", "hamming": "int32", "goodness": "float",
                             "decision_margin": "float", "centre": "apriltag_msgs/Point",
                             "corners": "apriltag_msgs/Point[4]", "homography": "double[9]"})

    def points(xy: np.ndarray, kind: str) -> Any:
        if kind.startswith("double") or kind.startswith("float"):  # flat x1, y1, x2, y2, ...
            return [float(v) for v in np.asarray(xy, np.float64).reshape(-1)]
        pkg, _, name = kind.split("[")[0].rpartition("/")
        cls = f"{pkg}/msg/{name}"
        pts = [make(cls, x=float(x), y=float(y)) for x, y in np.asarray(xy, np.float64).reshape(-1, 2)]
        return pts if "[" in kind else pts[0]

    from .params import apriltag_family

    items = []
    for d in detections:
        corners = np.asarray(d.corners, dtype=np.float64).reshape(4, 2)
        name = family or (apriltag_family(d.dictionary) if apriltag_names else d.dictionary)
        values = {"family": str(name), "id": int(d.id), "hamming": int(d.hamming), "goodness": 0.0,
                  "decision_margin": float(d.margin),
                  "centre": points(corners.mean(axis=0), fields.get("centre", "double[2]")),
                  "corners": points(corners, fields.get("corners", "double[8]")), "homography": _homography(corners)}
        items.append(make("apriltag_msgs/msg/AprilTagDetection", **{k: v for k, v in values.items() if k in fields}))
    return make("apriltag_msgs/msg/AprilTagDetectionArray", header=hdr, detections=items)
