"""The ``imarker`` ROS 2 node: images + camera_info in, detections, poses, markers, TF, debug images out.

It follows apriltag_ros and aruco_opencv: relative, remappable topic names, parameters that
mirror the library configuration (:mod:`imarker.rosmsg.params`) and can be changed at run time.
The node is an adapter: each image becomes an :class:`imarker.types.Frame` and goes through
:meth:`imarker.pipeline.Pipeline.process`; messages are built by :mod:`imarker.rosmsg.messages`.

Topics (``~`` is the node name, ``imarker`` by default):

=============================  ==================================  ===================================
subscribed                     type                                when
=============================  ==================================  ===================================
``image_raw``                  sensor_msgs/Image                   single-stream modes, raw transport
``image_rect``                 sensor_msgs/Image                   instead of ``image_raw``: ``image_input:=rect``
                                                                   or ``preset:=apriltag_ros`` (P, no distortion)
``<image_raw>/compressed``     sensor_msgs/CompressedImage         ``image_transport:=compressed`` (follows
                                                                   the remapped image topic)
``camera_info``                sensor_msgs/CameraInfo              single-stream modes
``left/image_raw``, ``right/image_raw`` (``/compressed``)  Image   ``mode:=spatial`` (approximate-time pairs)
``left/camera_info``, ``right/camera_info``                CameraInfo  ``mode:=spatial`` (left gives the pose)
=============================  ==================================  ===================================

Published: ``~/detections`` (imarker_msgs/MarkerDetectionArray, every frame, with or without
calibration: per marker id, corners, pose, hamming and decision margin; per bundle its pose),
``~/poses`` (PoseArray), ``~/markers`` (MarkerArray), ``~/bundle_<name>/pose`` (one
PoseStamped per bundle of ``map.file``, image frame, tracked pose with tracking on), ``~/marker_<id>/pose``
(PoseStamped, for ``marker.ids``), ``~/detections/apriltag`` (apriltag_msgs, when installed;
``detections`` under ``preset:=apriltag_ros``),
``~/debug/raw|revealed|detector_input|detections`` (Image, only computed while subscribed), ``/diagnostics``
and ``/tf`` (through ``tf2_ros``, or as plain ``tf2_msgs/TFMessage`` where only that imports: the
pip path). Service ``~/detect`` (imarker_msgs/DetectMarkers): one image in, its detections out.
Every output carries the input image's stamp and frame_id.

Run with ``imarker ros [flags] [--ros-args ...]`` or ``imarker-ros``; requires
``pip install 'imarker[ros]'`` and the imarker_msgs package (``docs/ros.md``).
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any

import numpy as np

from ..camera import fit_intrinsics, intrinsics_from_camera_info, load_intrinsics
from ..config import PipelineConfig, resolve_tracking, with_overrides
from ..drawing import DEBUG_VIEWS, debug_views
from ..geometry import quaternion_to_matrix, transform, transform_parts
from ..pairing import TimestampPairer
from ..pipeline import Pipeline
from ..rosmsg import messages as m
from ..rosmsg.diagnostics import DiagnosticsWindow
from ..rosmsg.convert import compressed_to_numpy, image_to_numpy, stamp_to_seconds
from ..rosmsg.params import (
    APRILTAG_ROS_NO_EFFECT,
    NodeOptions,
    RosParameter,
    apply_parameters,
    apriltag_ros_overrides,
    apriltag_ros_specs,
    coerce_value,
    parameter_specs,
    unknown_parameters,
)
from ..types import CameraIntrinsics, Frame, FrameResult, ImarkerError

try:
    import rclpy
    from rcl_interfaces.msg import (
        FloatingPointRange,
        IntegerRange,
        ParameterDescriptor,
        SetParametersResult,
    )
    from rclpy.event_handler import SubscriptionEventCallbacks
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import (
        DurabilityPolicy,
        HistoryPolicy,
        QoSProfile,
        ReliabilityPolicy,
        qos_profile_sensor_data,
        qos_profile_system_default,
    )
except ImportError as _exc:  # pragma: no cover - exercised only without the extra
    _RCLPY_ERROR: ImportError | None = _exc
    Node = object  # type: ignore[misc,assignment]
else:
    _RCLPY_ERROR = None

try:
    import imarker_msgs.msg as _imarker_msgs  # noqa: F401  (built by scripts/build_imarker_msgs.sh)
except ImportError as _exc:
    _MSGS_ERROR: ImportError | None = _exc
else:
    _MSGS_ERROR = None

__all__ = ["ImarkerNode", "run_node", "DEBUG_TOPICS", "image_geometry"]

#: debug image topics under ``~/debug/``: raw input, reveal output, detector input, annotated
DEBUG_TOPICS = DEBUG_VIEWS


def require_rclpy() -> None:
    """Raise the install hint when rclpy is missing."""
    if _RCLPY_ERROR is not None:
        raise ImarkerError(
            f"the ROS 2 node needs rclpy ({_RCLPY_ERROR}); install with pip install 'imarker[ros]' "
            "or source a ROS 2 installation"
        )


def require_imarker_msgs() -> None:
    """Raise the build hint when the imarker_msgs interface package is missing."""
    if _MSGS_ERROR is not None:
        raise ImarkerError(
            f"the ROS 2 node publishes imarker_msgs, which is not installed ({_MSGS_ERROR}); build it with "
            "bash scripts/build_imarker_msgs.sh (pip wheels) or colcon build --base-paths ros (ROS 2 install)"
        )


def _qos(name: str):
    if name == "sensor_data":
        return qos_profile_sensor_data
    if name == "system_default":
        return qos_profile_system_default
    if name == "reliable":
        return QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                          history=HistoryPolicy.KEEP_LAST)
    return QoSProfile(depth=10)


def image_geometry(calib: CameraIntrinsics | None, width: int, height: int) -> tuple[CameraIntrinsics | None, str]:
    """The intrinsics valid for a ``width`` x ``height`` image, and a note.

    :func:`imarker.camera.fit_intrinsics` (the check the CLI, library and GUI make) as the node
    needs it: ``(calib, "")`` when the sizes match (or the calibrated size is unknown), the scaled
    intrinsics and an ``"info: ..."`` note for an exact integer binning, and ``(None, "error: ...")``
    for any other size (no pose is published; ids and corners are).
    """
    if calib is None:
        return None, ""
    try:
        fitted, note = fit_intrinsics(calib, width, height)
    except ImarkerError as exc:
        return None, f"error: {exc}; no pose is published until they match"
    return fitted, (f"info: {note}" if note else "")


class ImarkerNode(Node):
    """The detection node. ``config``/``options`` are the start values; ROS overrides win.

    Parameters
    ----------
    config : PipelineConfig
        Start configuration (``--config`` / flags); ``--ros-args -p`` and params files override it.
    options : NodeOptions
        Node-only options (transport, QoS, TF, sync).
    node_name : str
        Default node name (remappable with ``-r __node:=NAME``).
    kwargs
        Passed to ``rclpy.node.Node`` (``context``, ``cli_args``, ``parameter_overrides``, ...).

    Raises
    ------
    ImarkerError
        When a parameter override has the wrong type or an invalid value, or imarker_msgs is missing.
    """

    def __init__(self, config: PipelineConfig | None = None, options: NodeOptions | None = None,
                 node_name: str = "imarker", **kwargs: Any) -> None:
        require_rclpy()
        require_imarker_msgs()
        super().__init__(node_name, **kwargs)
        try:
            self._declare(config or PipelineConfig(), options or NodeOptions())
            self._resolved_from: PipelineConfig | None = None
            self._pipe = Pipeline(self._config_for(True))
            self._service_pipe = Pipeline(self._config_for(False))
            self._make_tf()
        except ImarkerError:
            self.destroy_node()
            raise
        self._make = m.rclpy_factory()
        self._pairer = TimestampPairer(self._opts.sync.slop_s, self._opts.sync.queue_size)
        self._info_key: tuple | None = None
        self._calib_info: CameraIntrinsics | None = None  # from camera_info
        self._calib_file: CameraIntrinsics | None = self._pipe.intrinsics  # from the camera parameter
        self._camera_file = self._cfg.camera
        self._geometry: dict[tuple, tuple[CameraIntrinsics | None, str]] = {}
        self._warned: set[str] = set()
        self._logged_errors: set[str] = set()
        self._index = 0
        self.dropped = 0  #: frames dropped because their message or their processing failed
        self._diagnostics = DiagnosticsWindow()
        self._make_publishers()
        self._make_subscriptions()
        self._srv = self.create_service(_imarker_msgs_srv().DetectMarkers, "~/detect", self._on_detect)
        self.add_pre_set_parameters_callback(self._coerce_parameters)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._diag_timer = self.create_timer(self._opts.diagnostics_period_s, self._publish_diagnostics)
        self.get_logger().info(
            f"mode {self._cfg.mode.value}, dictionary {self._cfg.marker.dictionary}, marker size {self._cfg.marker.size} m, "
            f"{self.tracking}; "
            f"listening on {', '.join(s.topic_name for s in self._image_subs)} (qos_profile {self._opts.qos_profile})"
        )

    # --- parameters -------------------------------------------------------------------------
    def _declare(self, cfg: PipelineConfig, opts: NodeOptions) -> None:
        values: dict[str, Any] = {}
        for spec in parameter_specs(cfg, opts):
            values[spec.name] = self._declare_one(spec)
        self._cfg, self._opts = apply_parameters(cfg, opts, values)
        self._tag_params: dict[str, Any] = {}
        if self._opts.preset == "apriltag_ros":
            self._declare_apriltag_ros()
        unknown = unknown_parameters(self._parameter_overrides, set(values) | set(self._tag_params))
        if unknown:
            raise ImarkerError(unknown)

    def _declare_apriltag_ros(self) -> None:
        """apriltag_ros' names (family, size, tag.*, z_up, detector.*) beside imarker's: the given
        ones set marker.* (and recognition.decimate); printed mode unless a mode was given
        (apriltag_ros detects printed tags)."""
        for spec in apriltag_ros_specs(self._cfg):
            self._tag_params[spec.name] = self._declare_one(spec)
        over = apriltag_ros_overrides({k: v for k, v in self._tag_params.items() if k in self._parameter_overrides})
        if "mode" not in self._parameter_overrides and self._cfg.mode is PipelineConfig().mode:
            over["mode"] = "printed"
        self._cfg = with_overrides(self._cfg, over)
        self.get_logger().info(
            "preset apriltag_ros: " + ", ".join(name for name, _, _ in APRILTAG_ROS_NO_EFFECT)
            + " are accepted and have no effect in imarker (docs/ros.md, Coming from apriltag_ros)")

    def _descriptor(self, spec: RosParameter) -> "ParameterDescriptor":
        desc = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
        if spec.kind == "double" and (spec.min is not None or spec.max is not None):
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(spec.min if spec.min is not None else -sys.float_info.max),
                to_value=float(spec.max if spec.max is not None else sys.float_info.max), step=0.0)]
        elif spec.kind == "integer" and (spec.min is not None or spec.max is not None):
            desc.integer_range = [IntegerRange(
                from_value=int(spec.min if spec.min is not None else -(2**63)),
                to_value=int(spec.max if spec.max is not None else 2**63 - 1), step=1)]
        return desc

    def _declare_one(self, spec: RosParameter) -> Any:
        ptype = Parameter.Type[spec.kind.upper()]
        desc = self._descriptor(spec)
        override = self._parameter_overrides.get(spec.name)
        if override is not None:  # -p marker.size:=1 arrives as an integer: accept it for a double
            value = coerce_value(spec, override.value)
            if value is not override.value:
                self._parameter_overrides[spec.name] = Parameter(spec.name, ptype, value)
        try:
            if isinstance(spec.value, list) and not spec.value:
                # rclpy cannot infer the type of an empty list: declare by type, then set it
                param = self.declare_parameter(spec.name, ptype, desc)
                if param.type_ is Parameter.Type.NOT_SET:
                    self.set_parameters([Parameter(spec.name, ptype, [])])
                    return []
                return param.value
            return self.declare_parameter(spec.name, spec.value, desc).value
        except rclpy.exceptions.InvalidParameterValueException:
            given = self._parameter_overrides[spec.name].value if spec.name in self._parameter_overrides else spec.value
            raise ImarkerError(f"parameter {spec.name} must be a {spec.kind.replace('_', ' ')} in "
                               f"[{'-inf' if spec.min is None else spec.min}, {'inf' if spec.max is None else spec.max}], "
                               f"got {given!r}") from None
        except rclpy.exceptions.InvalidParameterTypeException as exc:
            raise ImarkerError(f"parameter {spec.name} must be a {spec.kind.replace('_', ' ')} ({exc})") from None

    def _coerce_parameters(self, params: list) -> list:
        """Pre-set callback: integers set for floating-point parameters become floats."""
        specs = {s.name: s for s in parameter_specs(self._cfg, self._opts)}
        if self._tag_params:
            specs.update((s.name, s) for s in apriltag_ros_specs(self._cfg))
        out = []
        for p in params:
            spec = specs.get(p.name)
            value = coerce_value(spec, p.value) if spec is not None else p.value
            out.append(p if value is p.value else Parameter(p.name, Parameter.Type[spec.kind.upper()], value))
        return out

    def _on_set_parameters(self, params: list) -> "SetParametersResult":
        changes = {p.name: p.value for p in params}
        tags = {k: v for k, v in changes.items() if k in self._tag_params}
        try:
            cfg, opts = apply_parameters(self._cfg, self._opts, {k: v for k, v in changes.items() if k not in tags})
            if tags:  # the live ones (z_up, detector.*; family, size and tag.* are read-only)
                cfg = with_overrides(cfg, apriltag_ros_overrides(tags))
            if cfg.mode.needs_pair != self._cfg.mode.needs_pair:
                raise ImarkerError(
                    f"mode {cfg.mode.value} needs {'left/right' if cfg.mode.needs_pair else 'single'} image "
                    "subscriptions; restart the node to switch between single and dual vision"
                )
            calib_file = self._calib_file
            if cfg.camera != self._camera_file:
                calib_file = load_intrinsics(cfg.camera) if cfg.camera else None  # a bad file is rejected with its reason
            if opts.output_frame and self._tf_buffer is None:
                raise ImarkerError("output_frame needs tf2_ros (a full ROS 2 install); leave it empty to use the image frame")
        except ImarkerError as exc:
            self.get_logger().warning(f"rejected parameter change {sorted(changes)}: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        if opts.sync != self._opts.sync:
            self._pairer = TimestampPairer(opts.sync.slop_s, opts.sync.queue_size)
        self._calib_file, self._camera_file = calib_file, cfg.camera
        self._tag_params.update(tags)
        self._geometry.clear()
        self._cfg, self._opts = cfg, opts  # the pipeline picks it up before the next frame
        return SetParametersResult(successful=True)

    @property
    def config(self) -> PipelineConfig:
        """The configuration the next frame is processed with."""
        return self._cfg

    @property
    def options(self) -> NodeOptions:
        return self._opts

    @property
    def intrinsics(self) -> CameraIntrinsics | None:
        """Calibration used for poses: camera_info (or the ``camera`` file); None = no pose.

        Checked against each image's size before use (:func:`image_geometry`).
        """
        return self._calib_info if self._calib_info is not None else self._calib_file

    @property
    def errors(self) -> int:
        """Errors counted since the node started (reported on /diagnostics)."""
        return self._diagnostics.errors

    @property
    def last_error(self) -> str:
        """The last error, cleared by a frame processed without one."""
        return self._diagnostics.last_error

    # --- topics -----------------------------------------------------------------------------
    def _make_tf(self) -> None:
        self._tf_pub = None
        try:
            import tf2_ros
        except ImportError:
            self._tf = self._tf_buffer = None
            if self._opts.output_frame:
                raise ImarkerError("output_frame needs tf2_ros (a full ROS 2 install; the pip wheels have none); "
                                   "leave it empty to publish in the image frame") from None
            try:  # the message alone (scripts/build_imarker_msgs.sh builds it for the pip wheels)
                from tf2_msgs.msg import TFMessage
            except ImportError:
                return
            # tf2_ros' broadcaster QoS (DynamicBroadcasterQoS): reliable, volatile, keep last 100
            self._tf_pub = self.create_publisher(TFMessage, "/tf", QoSProfile(
                depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                history=HistoryPolicy.KEEP_LAST))
            return
        self._tf = tf2_ros.TransformBroadcaster(self)
        self._tf_buffer = tf2_ros.Buffer()
        self._tf_listener = tf2_ros.TransformListener(self._tf_buffer, self)

    def _make_publishers(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray
        from imarker_msgs.msg import MarkerDetectionArray
        from sensor_msgs.msg import Image
        from visualization_msgs.msg import MarkerArray

        self._pub_detections = self.create_publisher(MarkerDetectionArray, "~/detections", 10)
        self._pub_poses = self.create_publisher(PoseArray, "~/poses", 10)
        self._pub_markers = self.create_publisher(MarkerArray, "~/markers", 10)
        self._pub_debug = {name: self.create_publisher(Image, f"~/debug/{name}", 2) for name in DEBUG_TOPICS}
        self._pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._pub_id: dict[int, Any] = {}
        self._pub_bundle: dict[str, Any] = {}  #: ~/bundle_<name>/pose, made when the bundle is first seen
        try:
            from apriltag_msgs.msg import AprilTagDetectionArray
        except ImportError:
            self._pub_apriltag = None
        else:
            from apriltag_msgs.msg import AprilTagDetection

            self._apriltag_fields = AprilTagDetection.get_fields_and_field_types()
            topic = "detections" if self._opts.preset == "apriltag_ros" else "~/detections/apriltag"
            self._pub_apriltag = self.create_publisher(AprilTagDetectionArray, topic, 10)
        if self._pub_apriltag is None and self._opts.preset == "apriltag_ros":
            raise ImarkerError("preset apriltag_ros publishes apriltag_msgs, which is not installed; build it with "
                               "bash scripts/build_imarker_msgs.sh (pip wheels) or install ros-<distro>-apriltag-msgs")

    def _bundle_publisher(self, name: str):
        pub = self._pub_bundle.get(name)
        if pub is None:
            from geometry_msgs.msg import PoseStamped

            pub = self._pub_bundle[name] = self.create_publisher(PoseStamped, m.bundle_topic(name), 10)
        return pub

    def _id_publisher(self, marker_id: int):
        pub = self._pub_id.get(marker_id)
        if pub is None:
            from geometry_msgs.msg import PoseStamped

            pub = self._pub_id[marker_id] = self.create_publisher(PoseStamped, f"~/marker_{marker_id}/pose", 10)
        return pub

    def image_topic(self, prefix: str = "", name: str = "image_raw") -> str:
        """A subscribed image topic: ``image_raw`` (or ``image_rect``) remapped, plus ``/compressed``
        as image_transport derives it."""
        base = self.resolve_topic_name(f"{prefix}{name}")
        return base + "/compressed" if self._opts.image_transport == "compressed" else base

    @property
    def _rectified(self) -> bool:
        """Images are rectified (camera_info P, no distortion): image_rect, or image_is_rectified."""
        return self._opts.image_is_rectified or (not self._cfg.mode.needs_pair and self._opts.image_topic == "image_rect")

    @property
    def _frame_pattern(self) -> str:
        """TF child frame of a marker without marker.frames: ``imarker_{id}`` (``imarker_<dictionary>_{id}``
        when several dictionaries are searched), or apriltag_ros' ``tag36h11:{id}`` (the detection's family)."""
        if self._opts.preset == "apriltag_ros":
            return "{family}:{id}"
        return "imarker_{dictionary}_{id}" if len(self._cfg.marker.dictionaries) > 1 else "imarker_{id}"

    def _make_subscriptions(self) -> None:
        self._image_subs: list = []
        self._info_subs: list = []
        self._best_effort = self._opts.qos_profile == "sensor_data"
        self._subscribe(_qos("reliable" if self._opts.qos_profile == "auto" else self._opts.qos_profile))
        for name in self._cfg.marker.ids:
            self._id_publisher(int(name))

    def _subscribe(self, qos: Any) -> None:
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image

        for sub in self._image_subs + self._info_subs:
            self.destroy_subscription(sub)
        msg_type = CompressedImage if self._opts.image_transport == "compressed" else Image
        prefixes = ("left/", "right/") if self._cfg.mode.needs_pair else ("",)
        self._image_subs, self._info_subs = [], []
        name = "image_raw" if self._cfg.mode.needs_pair else self._opts.image_topic
        for side, prefix in enumerate(prefixes):
            image_topic = self.image_topic(prefix, name)
            self._image_subs.append(self.create_subscription(
                msg_type, image_topic, lambda msg, s=side: self._on_image(msg, s), qos,
                event_callbacks=self._events(image_topic)))
            info_topic = f"{prefix}camera_info"
            self._info_subs.append(self.create_subscription(
                CameraInfo, info_topic, lambda msg, s=side: self._on_camera_info(msg, s), qos,
                event_callbacks=self._events(info_topic)))

    def _events(self, topic: str) -> "SubscriptionEventCallbacks":
        return SubscriptionEventCallbacks(incompatible_qos=lambda info: self._on_incompatible_qos(topic, info))

    # --- errors -----------------------------------------------------------------------------
    def _report(self, text: str) -> None:
        """Count an error for /diagnostics and log it the first time this kind of error occurs."""
        self._diagnostics.error(text)
        if text not in self._logged_errors:
            self._logged_errors.add(text)
            self.get_logger().error(text + " (repeats are counted in /diagnostics, not logged)")

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().warning(text)

    def _on_incompatible_qos(self, topic: str, info: Any) -> None:
        policy = getattr(info.last_policy_kind, "name", str(info.last_policy_kind)).replace("RMW_QOS_POLICY_", "").lower()
        if self._opts.qos_profile == "auto" and not self._best_effort and policy == "reliability":
            # a best-effort publisher (a sensor_data camera driver): follow it, after this callback returns
            self._best_effort = True
            self.get_logger().info(f"{topic}: the publisher is best effort; qos_profile auto subscribes best effort "
                                   "(full-size frames may then drop, see docs/ros.md)")
            self._resubscribe = self.create_timer(0.0, self._switch_to_best_effort)
            return
        self._report(f"{topic}: a publisher's QoS is incompatible with qos_profile={self._opts.qos_profile} "
                     f"({policy}); use -p qos_profile:=auto, or sensor_data for a best-effort publisher")

    def _switch_to_best_effort(self) -> None:
        self.destroy_timer(self._resubscribe)
        self._subscribe(_qos("sensor_data"))

    # --- callbacks --------------------------------------------------------------------------
    def _on_camera_info(self, msg: Any, side: int) -> None:
        if side != 0:  # the pose lives in the first (left, transmitted) view
            return
        key = (tuple(msg.k), tuple(msg.d), tuple(msg.p), int(msg.width), int(msg.height), self._rectified)
        if key == self._info_key:
            return
        self._info_key = key
        self._geometry.clear()
        rectified = self._rectified
        source = msg.p if rectified else msg.k
        if not np.any(np.asarray(source, dtype=np.float64)):
            self._warn_once("zero_k", f"{self._info_subs[0].topic_name}: {'P' if rectified else 'K'} "
                            "is all zeros (uncalibrated camera): poses are skipped until a calibrated camera_info arrives")
            self._calib_info = None
            return
        try:
            self._calib_info = intrinsics_from_camera_info(
                msg.k, msg.d, msg.width, msg.height, p=msg.p, rectified=rectified)
        except ImarkerError as exc:
            self._calib_info = None
            self._report(f"{self._info_subs[0].topic_name}: {exc}; poses are skipped")

    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_image(self, msg: Any, side: int) -> None:
        """An image callback that survives any message: a frame that fails in any way is dropped,
        counted in /diagnostics (frames_dropped, errors_total) and logged once per distinct error."""
        topic = self._image_subs[side].topic_name
        try:
            self._handle_image(msg, side, topic)
        except ImarkerError as exc:
            self._drop(f"{topic}: {exc}")
        except Exception as exc:  # noqa: BLE001 - one bad message (cv2.error, ...) must not stop the node
            self._drop(f"{topic}: internal error {type(exc).__name__}: {' '.join(str(exc).split())[:300]}")

    def _drop(self, text: str) -> None:
        self.dropped += 1
        self._report(text)

    def _handle_image(self, msg: Any, side: int, topic: str) -> None:
        received = self._now_s()
        t0 = time.perf_counter()
        image = compressed_to_numpy(msg) if self._opts.image_transport == "compressed" else image_to_numpy(msg)
        decode_ms = (time.perf_counter() - t0) * 1000.0
        if not self._cfg.mode.needs_pair:
            self._process(msg.header, image, None, topic, decode_ms, received, t0)
            return
        pair = self._pairer.push(side, stamp_to_seconds(msg.header.stamp), (msg.header, image, topic, decode_ms))
        if pair is not None:
            (hdr, left, topic, ms), (_, right, _, ms2) = pair
            self._process(hdr, left, right, topic, ms + ms2, received, t0)

    def _intrinsics_for(self, image: np.ndarray, topic: str) -> tuple[CameraIntrinsics | None, str]:
        calib = self.intrinsics
        h, w = image.shape[:2]
        key = (id(calib), w, h)
        if key not in self._geometry:
            self._geometry[key] = image_geometry(calib, w, h)
            intr, note = self._geometry[key]
            if note.startswith("info: "):
                self.get_logger().info(f"{topic}: {note[6:]}")  # said once per size and calibration
        intr, note = self._geometry[key]
        return intr, (f"{topic}: {note[7:]}" if note.startswith("error: ") else "")

    def _config_for(self, topic: bool) -> PipelineConfig:
        """The configuration of the image topics' pipeline (``stream.tracking: auto`` on: a topic is
        a stream) or of the detect service's (auto off: one image at a time)."""
        if self._resolved_from is not self._cfg:
            self._topic_cfg, self.tracking = resolve_tracking(self._cfg, True, "ROS topic")
            self._single_cfg, _ = resolve_tracking(self._cfg, False, "detect service")
            self._resolved_from = self._cfg
        return self._topic_cfg if topic else self._single_cfg

    def _run(self, pipe: Pipeline, frame: Frame, intrinsics: CameraIntrinsics | None, keep: bool) -> FrameResult:
        cfg = self._config_for(pipe is self._pipe)
        if pipe.config is not cfg:
            pipe.update(cfg)
        return pipe.process(frame, intrinsics=intrinsics, keep_images=keep)

    def _process(self, in_header: Any, image: np.ndarray, second: np.ndarray | None, topic: str,
                 decode_ms: float, received: float, t0: float) -> None:
        debug = {name: self._pub_debug[name].get_subscription_count() > 0 for name in DEBUG_TOPICS}
        intrinsics, geometry_error = self._intrinsics_for(image, topic)
        stamp = stamp_to_seconds(in_header.stamp)
        frame = Frame(image, index=self._index, timestamp=stamp, source=topic, acquisition_ms=decode_ms, second=second)
        self._index += 1
        result = self._run(self._pipe, frame, intrinsics, debug["revealed"] or debug["detector_input"])
        if geometry_error:
            self._report(geometry_error)
        frame_id = in_header.frame_id
        if not frame_id:
            frame_id = self._opts.camera_frame
            self._warn_once("frame_id", f"{topic}: image header has no frame_id; using camera_frame '{frame_id}'")
        make = self._make
        hdr = make("std_msgs/msg/Header", stamp=in_header.stamp, frame_id=frame_id)
        marker = self._cfg.marker
        self._pub_detections.publish(
            m.detection_array(make, hdr, result, marker, self._cfg.mode.value, intrinsics is not None))
        if self._pub_apriltag is not None:
            self._pub_apriltag.publish(m.apriltag_detection_array(make, hdr, result.detections, self._apriltag_fields,
                                                                  apriltag_names=self._opts.preset == "apriltag_ros"))
        self._publish_poses(hdr, result, marker, topic)
        self._publish_debug(debug, hdr, frame, result, intrinsics)
        if not geometry_error:
            self._diagnostics.clear_error()  # a frame processed without error clears it
        self._diagnostics.frame(self._now_s(), stamp, len(result.detections), (time.perf_counter() - t0) * 1000.0,
                                self._opts.diagnostics_period_s)

    def _publish_poses(self, hdr: Any, result: FrameResult, marker: Any, topic: str) -> None:
        """~/poses, ~/markers, ~/marker_<id>/pose and /tf, in output_frame when it is set; bundle
        poses and their TF frames in the image frame."""
        make = self._make
        detections = result.detections
        image_hdr = hdr
        out_frame = self._opts.output_frame
        if out_frame and out_frame != hdr.frame_id and any(d.pose is not None for d in detections):
            try:
                detections = self._to_output_frame(detections, hdr)
            except ImarkerError as exc:
                self._report(f"{topic}: {exc}")
                detections = [d for d in detections if d.pose is None]
        if out_frame:
            hdr = make("std_msgs/msg/Header", stamp=hdr.stamp, frame_id=out_frame)
        self._pub_poses.publish(m.pose_array(make, hdr, detections))
        self._pub_markers.publish(m.marker_array(make, hdr, detections, marker))
        wanted = set(marker.ids)
        for d in detections:
            if d.id in wanted and d.pose is not None:
                self._id_publisher(d.id).publish(m.pose_stamped(make, hdr, d))
        for b in result.bundles:  # bundles: in the image frame (TF resolves output_frame)
            self._bundle_publisher(b.name).publish(m.bundle_pose_stamped(make, image_hdr, b))
        if self._opts.publish_tf:
            if self._tf is not None or self._tf_pub is not None:
                tfs = (m.transforms(make, hdr, detections, marker, self._frame_pattern)
                       + m.bundle_transforms(make, image_hdr, result.bundles))
                if tfs and self._tf is not None:
                    self._tf.sendTransform(tfs)
                elif tfs:
                    self._tf_pub.publish(make("tf2_msgs/msg/TFMessage", transforms=tfs))
            else:
                self._warn_once("tf", "publish_tf is set but neither tf2_ros nor tf2_msgs imports: /tf is not published; "
                                "build tf2_msgs with bash scripts/build_imarker_msgs.sh, or use a full ROS 2 install")

    def _to_output_frame(self, detections: list, hdr: Any) -> list:
        """Poses re-expressed in output_frame through tf2 (image frame -> output frame at the stamp)."""
        from dataclasses import replace

        from rclpy.time import Time

        try:
            tf = self._tf_buffer.lookup_transform(self._opts.output_frame, hdr.frame_id, Time.from_msg(hdr.stamp))
        except Exception as exc:  # tf2 raises LookupException, ExtrapolationException, ...
            raise ImarkerError(f"no transform {hdr.frame_id} -> output_frame {self._opts.output_frame} ({exc}); "
                               "poses not published in output_frame") from None
        q, t = tf.transform.rotation, tf.transform.translation
        out_from_image = transform(quaternion_to_matrix((q.x, q.y, q.z, q.w)), (t.x, t.y, t.z))
        out = []
        for d in detections:
            if d.pose is None:
                out.append(d)
                continue
            rvec, tvec = transform_parts(out_from_image @ transform(d.pose.rvec, d.pose.tvec))
            out.append(replace(d, pose=replace(d.pose, rvec=rvec, tvec=tvec)))
        return out

    def _publish_debug(self, wanted: dict[str, bool], hdr: Any, frame: Frame, result, intrinsics) -> None:
        views = debug_views(frame, result, [name for name, on in wanted.items() if on], intrinsics,
                            sizes=self._cfg.marker.sizes, default_size=self._cfg.marker.size)
        for name, img in views.items():
            self._pub_debug[name].publish(m.image_msg(self._make, hdr, img))

    # --- service ----------------------------------------------------------------------------
    def _on_detect(self, request: Any, response: Any) -> Any:
        """``~/detect``: the detections of one image with the current parameters (no streaming state)."""
        make = self._make
        hdr = make("std_msgs/msg/Header", stamp=request.image.header.stamp,
                   frame_id=request.image.header.frame_id or self._opts.camera_frame)
        response.detections = make("imarker_msgs/msg/MarkerDetectionArray", header=hdr, mode=self._cfg.mode.value)
        try:
            if self._cfg.mode.needs_pair or self._cfg.mode.value == "temporal":
                need = "a left/right pair" if self._cfg.mode.needs_pair else "consecutive frames"
                raise ImarkerError(f"mode {self._cfg.mode.value} needs a stream ({need}); the detect service takes "
                                   "one image: use masking, thresholding or printed")
            image = image_to_numpy(request.image)
            info = request.camera_info
            calib = self.intrinsics
            if np.any(np.asarray(info.k, dtype=np.float64)):
                calib = intrinsics_from_camera_info(info.k, info.d, info.width, info.height, p=info.p,
                                                    rectified=self._rectified)
            intrinsics, note = image_geometry(calib, image.shape[1], image.shape[0])
            frame = Frame(image, index=0, timestamp=stamp_to_seconds(request.image.header.stamp), source="~/detect")
            result = self._run(self._service_pipe, frame, intrinsics, False)
        except ImarkerError as exc:
            response.success, response.message = False, str(exc)
            return response
        except Exception as exc:  # noqa: BLE001 - a bad request (cv2.error, ...) is refused, the node goes on
            self._report(f"~/detect: internal error {type(exc).__name__}: {' '.join(str(exc).split())[:300]}")
            response.success, response.message = False, f"internal error {type(exc).__name__}: {exc}"
            return response
        response.detections = m.detection_array(make, hdr, result, self._cfg.marker, self._cfg.mode.value,
                                                 intrinsics is not None)
        response.success = True
        response.message = note[7:] if note.startswith("error: ") else f"{len(result.detections)} marker(s)"
        return response

    # --- diagnostics ------------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        self._config_for(True)  # the note of the parameters in effect
        summary = self._diagnostics.summary(
            self._now_s(), self._opts.diagnostics_period_s, self._opts.stale_stamp_s, self._index, self.dropped,
            self.intrinsics is not None, self._cfg.mode.value,
            "sim (/clock)" if self.get_parameter("use_sim_time").value else "system", self.tracking)
        level = {"ok": DiagnosticStatus.OK, "warn": DiagnosticStatus.WARN, "error": DiagnosticStatus.ERROR}[summary.level]
        status = DiagnosticStatus(level=level, name=f"{self.get_name()}: marker detection", message=summary.message,
                                  hardware_id=self._opts.camera_frame,
                                  values=[KeyValue(key=k, value=v) for k, v in summary.values.items()])
        self._pub_diag.publish(DiagnosticArray(header=self._make("std_msgs/msg/Header", stamp=self.get_clock().now().to_msg()),
                                               status=[status]))


class _stderr_held:
    """Hold what C code writes to file descriptor 2 inside the block; replay it unless ``discard``."""

    def __enter__(self) -> "_stderr_held":
        import tempfile

        self.discard = False
        sys.stderr.flush()
        self._file = tempfile.TemporaryFile()
        self._saved = os.dup(2)
        os.dup2(self._file.fileno(), 2)
        return self

    def __exit__(self, *exc: Any) -> None:
        os.dup2(self._saved, 2)
        os.close(self._saved)
        self._file.seek(0)
        text = self._file.read()
        self._file.close()
        if text and not self.discard:
            os.write(2, text)


def _imarker_msgs_srv():
    import imarker_msgs.srv

    return imarker_msgs.srv


def run_node(config: PipelineConfig, options: NodeOptions, ros_args: list[str], node_name: str = "imarker") -> int:
    """Initialise rclpy with ``ros_args`` (``--ros-args ...``), spin the node until shutdown.

    Raises
    ------
    ImarkerError
        When rcl rejects the ROS arguments or the node cannot start.
    """
    require_rclpy()
    require_imarker_msgs()
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    with _stderr_held() as held:  # rcl logs its own line before raising: keep the CLI's one error line
        try:
            # Python's own handlers: Ctrl-C is a KeyboardInterrupt (exit 130), SIGTERM the CLI's
            # SystemExit(143), as for every other command (rclpy's handler made both exit 0)
            rclpy.init(args=[sys.argv[0], *ros_args], signal_handler_options=SignalHandlerOptions.NO)
        except Exception as exc:  # rclpy raises RCLError (not importable by a stable name) for bad arguments
            held.discard = True
            reason = str(exc).splitlines()[0].split(". Error:")[0].split(", at /")[0]
            raise ImarkerError(f"ROS arguments {' '.join(ros_args)!r} were rejected: {reason}") from None
    node = None
    try:
        node = ImarkerNode(config, options, node_name=node_name)
        rclpy.spin(node)
    except KeyboardInterrupt:
        return 130
    except ExternalShutdownException:
        pass
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
