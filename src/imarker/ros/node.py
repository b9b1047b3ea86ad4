"""The ``imarker`` ROS 2 node: images + camera_info in, poses, markers, TF, debug images out.

It follows apriltag_ros and aruco_opencv: relative, remappable topic names, sensor-data QoS for
images, parameters that mirror the library configuration (:mod:`imarker.ros.params`) and can be
changed at run time. The node is an adapter: each image becomes an :class:`imarker.types.Frame`
and goes through :meth:`imarker.pipeline.Pipeline.process`.

Topics (``~`` is the node name, ``imarker`` by default):

=============================  ==================================  ===================================
subscribed                     type                                when
=============================  ==================================  ===================================
``image_raw``                  sensor_msgs/Image                   single-stream modes, raw transport
``image_raw/compressed``       sensor_msgs/CompressedImage         ``image_transport:=compressed``
``camera_info``                sensor_msgs/CameraInfo              single-stream modes
``left/image_raw``, ``right/image_raw`` (``/compressed``)  Image   ``mode:=spatial`` (approximate-time pairs)
``left/camera_info``, ``right/camera_info``                CameraInfo  ``mode:=spatial`` (left gives the pose)
=============================  ==================================  ===================================

Published: ``~/poses`` (PoseArray), ``~/markers`` (MarkerArray), ``~/marker_<id>/pose``
(PoseStamped, for ``marker.ids``), ``~/debug/raw|mask|revealed|detections`` (Image, only computed
while subscribed), ``/diagnostics`` and ``/tf`` (when ``tf2_ros`` imports). Every output carries
the input image's stamp and frame_id.

Run with ``imarker ros [flags] [--ros-args ...]`` or ``imarker-ros``; requires
``pip install 'imarker[ros]'``.
"""

from __future__ import annotations

import statistics
import sys
import time
from typing import Any

import numpy as np

from ..camera import intrinsics_from_camera_info
from ..config import PipelineConfig
from ..drawing import DEBUG_VIEWS, debug_views
from ..pipeline import Pipeline
from ..types import Frame, ImarkerError
from . import messages as m
from .convert import compressed_to_numpy, image_to_numpy, stamp_to_seconds
from .params import NodeOptions, RosParameter, apply_parameters, parameter_specs
from .sync import ApproximateTimePairer

try:
    import rclpy
    from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, qos_profile_sensor_data, qos_profile_system_default
except ImportError as _exc:  # pragma: no cover - exercised only without the extra
    _RCLPY_ERROR: ImportError | None = _exc
    Node = object  # type: ignore[misc,assignment]
else:
    _RCLPY_ERROR = None

__all__ = ["ImarkerNode", "run_node", "main", "DEBUG_TOPICS"]

#: debug image topics under ``~/debug/``: raw input, reveal output, detector input, annotated
DEBUG_TOPICS = DEBUG_VIEWS



def require_rclpy() -> None:
    """Raise the install hint when rclpy is missing."""
    if _RCLPY_ERROR is not None:
        raise ImarkerError(
            f"the ROS 2 node needs rclpy ({_RCLPY_ERROR}); install with pip install 'imarker[ros]' "
            "or source a ROS 2 installation"
        )


def _qos(name: str):
    if name == "sensor_data":
        return qos_profile_sensor_data
    if name == "system_default":
        return qos_profile_system_default
    return QoSProfile(depth=10)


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
        When a parameter override has the wrong type or an invalid value.
    """

    def __init__(self, config: PipelineConfig | None = None, options: NodeOptions | None = None,
                 node_name: str = "imarker", **kwargs: Any) -> None:
        require_rclpy()
        super().__init__(node_name, **kwargs)
        try:
            self._declare(config or PipelineConfig(), options or NodeOptions())
            self._pipe = Pipeline(self._cfg)
        except ImarkerError:
            self.destroy_node()
            raise
        self._make = m.rclpy_factory()
        self._pairer = ApproximateTimePairer(self._opts.sync.slop_s, self._opts.sync.queue_size)
        self._info_key: tuple | None = None
        self._warned: set[str] = set()
        self._index = 0
        self.errors = 0
        self.last_error = ""
        self._window: list[tuple[float, float, int]] = []  # (receive wall time, latency ms, detections)
        self._process_ms: list[float] = []
        self._make_publishers()
        self._make_subscriptions()
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._diag_timer = self.create_timer(self._opts.diagnostics_period_s, self._publish_diagnostics)
        self.get_logger().info(
            f"mode {self._cfg.mode.value}, dictionary {self._cfg.marker.dictionary}, marker size {self._cfg.marker.size} m; "
            f"listening on {', '.join(s.topic_name for s in self._image_subs)}"
        )

    # --- parameters -------------------------------------------------------------------------
    def _declare(self, cfg: PipelineConfig, opts: NodeOptions) -> None:
        values: dict[str, Any] = {}
        for spec in parameter_specs(cfg, opts):
            values[spec.name] = self._declare_one(spec)
        self._cfg, self._opts = apply_parameters(cfg, opts, values)

    def _declare_one(self, spec: RosParameter) -> Any:
        ptype = Parameter.Type[spec.kind.upper()]
        desc = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
        try:
            if isinstance(spec.value, list) and not spec.value:
                # rclpy cannot infer the type of an empty list: declare by type, then set it
                param = self.declare_parameter(spec.name, ptype, desc)
                if param.type_ is Parameter.Type.NOT_SET:
                    self.set_parameters([Parameter(spec.name, ptype, [])])
                    return []
                return param.value
            return self.declare_parameter(spec.name, spec.value, desc).value
        except (rclpy.exceptions.InvalidParameterTypeException, rclpy.exceptions.InvalidParameterValueException) as exc:
            raise ImarkerError(f"parameter {spec.name} must be a {spec.kind.replace('_', ' ')} ({exc})") from None

    def _on_set_parameters(self, params: list) -> "SetParametersResult":
        changes = {p.name: p.value for p in params}
        try:
            cfg, opts = apply_parameters(self._cfg, self._opts, changes)
            if cfg.mode.needs_pair != self._cfg.mode.needs_pair:
                raise ImarkerError(
                    f"mode {cfg.mode.value} needs {'left/right' if cfg.mode.needs_pair else 'single'} image "
                    "subscriptions; restart the node to switch between single and dual vision"
                )
            if cfg.camera and cfg.camera != self._cfg.camera:
                from ..camera import load_intrinsics

                load_intrinsics(cfg.camera)  # validate now, so a bad file is rejected with its reason
        except ImarkerError as exc:
            self.get_logger().warning(f"rejected parameter change {sorted(changes)}: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        if opts.sync != self._opts.sync:
            self._pairer = ApproximateTimePairer(opts.sync.slop_s, opts.sync.queue_size)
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
    def intrinsics(self):
        """Camera model used for poses: from camera_info (or the ``camera`` file); None = no pose."""
        return self._pipe.intrinsics

    # --- topics -----------------------------------------------------------------------------
    def _make_publishers(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray
        from sensor_msgs.msg import Image
        from visualization_msgs.msg import MarkerArray

        self._pub_poses = self.create_publisher(PoseArray, "~/poses", 10)
        self._pub_markers = self.create_publisher(MarkerArray, "~/markers", 10)
        self._pub_debug = {name: self.create_publisher(Image, f"~/debug/{name}", 2) for name in DEBUG_TOPICS}
        self._pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._pub_id: dict[int, Any] = {}
        try:
            from tf2_ros import TransformBroadcaster
        except ImportError:
            self._tf = None
        else:
            self._tf = TransformBroadcaster(self)

    def _id_publisher(self, marker_id: int):
        pub = self._pub_id.get(marker_id)
        if pub is None:
            from geometry_msgs.msg import PoseStamped

            pub = self._pub_id[marker_id] = self.create_publisher(PoseStamped, f"~/marker_{marker_id}/pose", 10)
        return pub

    def _make_subscriptions(self) -> None:
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image

        qos = _qos(self._opts.qos_profile)
        compressed = self._opts.image_transport == "compressed"
        msg_type, suffix = (CompressedImage, "/compressed") if compressed else (Image, "")
        prefixes = ("left/", "right/") if self._cfg.mode.needs_pair else ("",)
        self._image_subs = []
        self._info_subs = []
        for side, prefix in enumerate(prefixes):
            topic = f"{prefix}image_raw{suffix}"
            self._image_subs.append(self.create_subscription(
                msg_type, topic, lambda msg, s=side: self._on_image(msg, s), qos))
            self._info_subs.append(self.create_subscription(
                CameraInfo, f"{prefix}camera_info", lambda msg, s=side: self._on_camera_info(msg, s), qos))
        for name in self._cfg.marker.ids:
            self._id_publisher(int(name))

    # --- callbacks --------------------------------------------------------------------------
    def _report(self, text: str) -> None:
        self.errors += 1
        self.last_error = text
        self.get_logger().error(text, throttle_duration_sec=5.0)

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().warning(text)

    def _on_camera_info(self, msg: Any, side: int) -> None:
        if side != 0:  # the pose lives in the first (left, transmitted) view
            return
        key = (tuple(msg.k), tuple(msg.d), tuple(msg.p), int(msg.width), int(msg.height), self._opts.image_is_rectified)
        if key == self._info_key:
            return
        self._info_key = key
        source = msg.p if self._opts.image_is_rectified else msg.k
        if not np.any(np.asarray(source, dtype=np.float64)):
            self._warn_once("zero_k", f"{self._info_subs[0].topic_name}: {'P' if self._opts.image_is_rectified else 'K'} "
                            "is all zeros (uncalibrated camera): poses are skipped until a calibrated camera_info arrives")
            self._pipe.intrinsics = None
            return
        try:
            self._pipe.intrinsics = intrinsics_from_camera_info(
                msg.k, msg.d, msg.width, msg.height, p=msg.p, rectified=self._opts.image_is_rectified)
        except ImarkerError as exc:
            self._pipe.intrinsics = None
            self._report(f"{self._info_subs[0].topic_name}: {exc}; poses are skipped")

    def _on_image(self, msg: Any, side: int) -> None:
        received = time.time()
        t0 = time.perf_counter()
        topic = self._image_subs[side].topic_name
        try:
            image = compressed_to_numpy(msg) if self._opts.image_transport == "compressed" else image_to_numpy(msg)
        except ImarkerError as exc:
            self._report(f"{topic}: {exc}")
            return
        decode_ms = (time.perf_counter() - t0) * 1000.0
        if not self._cfg.mode.needs_pair:
            self._process(msg.header, image, None, topic, decode_ms, received)
            return
        pair = self._pairer.push(side, stamp_to_seconds(msg.header.stamp), (msg.header, image, topic, decode_ms))
        if pair is not None:
            (hdr, left, topic, ms), (_, right, _, ms2) = pair
            self._process(hdr, left, right, topic, ms + ms2, received)

    def _process(self, in_header: Any, image: np.ndarray, second: np.ndarray | None, topic: str,
                 decode_ms: float, received: float) -> None:
        if self._pipe.config is not self._cfg:
            self._pipe.update(self._cfg)
        debug = {name: self._pub_debug[name].get_subscription_count() > 0 for name in DEBUG_TOPICS}
        self._pipe.keep_images = debug["revealed"] or debug["detector_input"]
        stamp = stamp_to_seconds(in_header.stamp)
        frame = Frame(image, index=self._index, timestamp=stamp, source=topic, acquisition_ms=decode_ms, second=second)
        self._index += 1
        try:
            result = self._pipe.process(frame)
        except ImarkerError as exc:
            self._report(f"{topic}: {exc}")
            return
        frame_id = in_header.frame_id
        if not frame_id:
            frame_id = self._opts.camera_frame
            self._warn_once("frame_id", f"{topic}: image header has no frame_id; using camera_frame '{frame_id}'")
        make = self._make
        hdr = make("std_msgs/msg/Header", stamp=in_header.stamp, frame_id=frame_id)
        marker = self._cfg.marker
        self._pub_poses.publish(m.pose_array(make, hdr, result.detections))
        self._pub_markers.publish(m.marker_array(make, hdr, result.detections, marker))
        wanted = set(marker.ids)
        for d in result.detections:
            if d.id in wanted and d.pose is not None:
                self._id_publisher(d.id).publish(m.pose_stamped(make, hdr, d))
        if self._opts.publish_tf:
            if self._tf is not None:
                tfs = m.transforms(make, hdr, result.detections, marker)
                if tfs:
                    self._tf.sendTransform(tfs)
            else:
                self._warn_once("tf", "publish_tf is set but tf2_ros is not importable (pip wheels have none): "
                                "/tf is not published; use ~/poses or a full ROS 2 install")
        self._publish_debug(debug, hdr, frame, result)
        now = time.time()
        latency_ms = (now - stamp) * 1000.0
        self._window.append((now, latency_ms, len(result.detections)))
        self._process_ms.append((now - received) * 1000.0)

    def _publish_debug(self, wanted: dict[str, bool], hdr: Any, frame: Frame, result) -> None:
        views = debug_views(frame, result, [name for name, on in wanted.items() if on], self._pipe.intrinsics,
                            sizes=self._cfg.marker.sizes, default_size=self._cfg.marker.size)
        for name, img in views.items():
            self._pub_debug[name].publish(m.image_msg(self._make, hdr, img))

    def _publish_diagnostics(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        period = self._opts.diagnostics_period_s
        now = time.time()
        window = [w for w in self._window if now - w[0] <= period]
        self._window = window
        proc, self._process_ms = self._process_ms, []
        rate = len(window) / period
        values = {
            "rate_hz": f"{rate:.2f}",
            "latency_ms": f"{statistics.median(w[1] for w in window):.2f}" if window else "n/a",
            "processing_ms": f"{statistics.median(proc):.2f}" if proc else "n/a",
            "detections_per_s": f"{sum(w[2] for w in window) / period:.2f}",
            "frames_total": str(self._index),
            "errors_total": str(self.errors),
            "last_error": self.last_error,
            "mode": self._cfg.mode.value,
            "intrinsics": "yes" if self._pipe.intrinsics is not None else "no (poses skipped)",
        }
        level, message = DiagnosticStatus.OK, "ok"
        if not window:
            level, message = DiagnosticStatus.WARN, "no images received"
        elif self._pipe.intrinsics is None:
            level, message = DiagnosticStatus.WARN, "no camera intrinsics: poses skipped"
        status = DiagnosticStatus(level=level, name=f"{self.get_name()}: marker detection", message=message,
                                  hardware_id=self._opts.camera_frame,
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        self._pub_diag.publish(DiagnosticArray(header=self._make("std_msgs/msg/Header", stamp=self.get_clock().now().to_msg()),
                                               status=[status]))


def run_node(config: PipelineConfig, options: NodeOptions, ros_args: list[str], node_name: str = "imarker") -> int:
    """Initialise rclpy with ``ros_args`` (``--ros-args ...``), spin the node until shutdown."""
    require_rclpy()
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=[sys.argv[0], *ros_args])
    node = None
    try:
        node = ImarkerNode(config, options, node_name=node_name)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


def main(argv: list[str] | None = None) -> int:
    """Console script ``imarker-ros``: the same flags as ``imarker ros``."""
    from ..cli.main import main as cli_main

    argv = list(sys.argv[1:] if argv is None else argv)
    return cli_main(["ros", *argv])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
