"""The node's output messages, built through a ``make(typename, **fields)`` factory.

One implementation serves the live node (rclpy message classes, :func:`rclpy_factory`) and the
ROS-free bag writer (rosbags dataclasses, :func:`rosbags_factory`), so a bag written offline holds
exactly what the node publishes. Only detections with a pose appear in poses, markers and TF.

Example
-------
>>> make = rclpy_factory()                                               # doctest: +SKIP
>>> msg = pose_array(make, header(make, 1.5, "camera"), result.detections)  # doctest: +SKIP
"""

from __future__ import annotations

import importlib
from typing import Any, Callable, Sequence

import numpy as np

from ..config import MarkerParams
from ..types import Detection, ImarkerError, Pose
from .convert import compress_image, image_fields, rvec_to_quaternion, seconds_to_stamp

__all__ = [
    "Make",
    "rclpy_factory",
    "rosbags_factory",
    "child_frame",
    "header",
    "pose_msg",
    "pose_array",
    "pose_stamped",
    "marker_array",
    "transforms",
    "image_msg",
    "compressed_image_msg",
]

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
    from rosbags.typesys.store import Nodetype  # rosbags is required by whoever passes a typestore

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
                values[name] = v
            else:
                values[name] = zero(desc)
        if fields:
            raise ImarkerError(f"{typename} has no field(s) {', '.join(fields)}")
        return typestore.types[typename](**values)

    return make


def child_frame(marker_id: int, marker: MarkerParams) -> str:
    """TF child frame of a marker: ``marker.frames[id]`` or ``imarker_<id>``."""
    return marker.frames.get(int(marker_id), f"imarker_{int(marker_id)}")


def header(make: Make, stamp_s: float, frame_id: str) -> Any:
    sec, nanosec = seconds_to_stamp(stamp_s)
    return make("std_msgs/msg/Header", stamp=make("builtin_interfaces/msg/Time", sec=sec, nanosec=nanosec), frame_id=frame_id)


def pose_msg(make: Make, pose: Pose) -> Any:
    """``geometry_msgs/Pose`` of the marker frame in the camera (image) frame."""
    t = np.asarray(pose.tvec, dtype=np.float64).reshape(3)
    qx, qy, qz, qw = rvec_to_quaternion(pose.rvec)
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


def transforms(make: Make, hdr: Any, detections: Sequence[Detection], marker: MarkerParams) -> list[Any]:
    """``geometry_msgs/TransformStamped`` per posed marker: parent = image frame, child = marker frame."""
    out = []
    for d in _posed(detections):
        t = np.asarray(d.pose.tvec, dtype=np.float64).reshape(3)
        qx, qy, qz, qw = rvec_to_quaternion(d.pose.rvec)
        out.append(make(
            "geometry_msgs/msg/TransformStamped", header=hdr, child_frame_id=child_frame(d.id, marker),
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
