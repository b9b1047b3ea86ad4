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

from ..camera import intrinsics_from_camera_info, load_intrinsics
from ..config import PipelineConfig, resolve_tracking
from ..drawing import DEBUG_VIEWS
from ..pipeline import Pipeline
from ..warmup import prepare
from ..rosmsg import messages as m
from ..rosmsg.calibration import NodeCalibration, image_geometry
from ..rosmsg.convert import image_to_numpy, stamp_to_seconds
from ..rosmsg.diagnostics import DiagnosticsWindow, ErrorLog
from ..rosmsg.params import NodeOptions, apply_parameter_changes, images_rectified
from ..types import CameraIntrinsics, Frame, FrameResult, ImarkerError
from .inputs import ImageInputs
from .parameters import coerce_parameters, declare_parameters
from .publishers import NodePublishers

try:
    import rclpy
    from rcl_interfaces.msg import SetParametersResult
    from rclpy.node import Node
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


class ImarkerNode(Node):
    """The detection node. ``config``/``options`` are the start values; ROS overrides win.

    An adapter: parameters are declared by :mod:`imarker.ros.parameters`, images arrive through
    :class:`imarker.ros.inputs.ImageInputs`, each becomes a :class:`imarker.types.Frame` for
    :meth:`imarker.pipeline.Pipeline.process`, and :class:`imarker.ros.publishers.NodePublishers`
    publishes the result.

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
        self._make = m.rclpy_factory()
        self._diagnostics = DiagnosticsWindow()
        self._log = ErrorLog(self.get_logger(), self._diagnostics)
        try:
            self._cfg, self._opts, self._tag_params = declare_parameters(
                self, config or PipelineConfig(), options or NodeOptions())
            self._resolved_from: PipelineConfig | None = None
            self._pipe = Pipeline(self._config_for(True))
            self._service_pipe = Pipeline(self._config_for(False))
            #: the calibration poses use: camera_info's, else the camera parameter's file
            self.calibration = NodeCalibration(self._pipe.intrinsics)
            self._camera_file = self._cfg.camera
            #: the node's publishers (detections, poses, markers, TF, ``debug`` images, /diagnostics)
            self.outputs = NodePublishers(self, self._opts, self._cfg.marker.ids, self._make, self._log)
        except ImarkerError:
            self.destroy_node()
            raise
        self.frames = 0  #: images processed (frames_total on /diagnostics)
        # the kernels before the subscriptions: a first run compiles them (about a minute) here, not
        # in the first image's callback
        compile_s = prepare(announce=self.get_logger().info)
        #: the image and camera_info subscriptions
        self.inputs = ImageInputs(self, self._cfg, self._opts, self.calibration, self._on_frame, self._log)
        self._srv = self.create_service(_imarker_msgs_srv().DetectMarkers, "~/detect", self._on_detect)
        self.add_pre_set_parameters_callback(
            lambda params: coerce_parameters(params, self._cfg, self._opts, bool(self._tag_params)))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._diag_timer = self.create_timer(self._opts.diagnostics_period_s, self._publish_diagnostics)
        self.get_logger().info(
            f"mode {self._cfg.mode.value}, dictionary {self._cfg.marker.dictionary}, marker size {self._cfg.marker.size} m, "
            f"{self.tracking}; "
            f"listening on {', '.join(s.topic_name for s in self.inputs.image_subscriptions)} "
            f"(qos_profile {self._opts.qos_profile})" + (f"; kernels compiled or loaded in {compile_s:.0f} s" if compile_s >= 1.0 else "")
        )

    # --- parameters -------------------------------------------------------------------------
    def _on_set_parameters(self, params: list) -> "SetParametersResult":
        changes = {p.name: p.value for p in params}
        try:
            cfg, opts, tags = apply_parameter_changes(self._cfg, self._opts, changes, self._tag_params)
            calib_file = self.calibration.file
            if cfg.camera != self._camera_file:
                calib_file = load_intrinsics(cfg.camera) if cfg.camera else None  # a bad file is rejected with its reason
            if opts.output_frame and not self.outputs.can_transform:
                raise ImarkerError("output_frame needs tf2_ros (a full ROS 2 install); leave it empty to use the image frame")
        except ImarkerError as exc:
            self.get_logger().warning(f"rejected parameter change {sorted(changes)}: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        self.inputs.update(cfg, opts)
        self.calibration.set_file(calib_file)
        self._camera_file = cfg.camera
        self._tag_params.update(tags)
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
        return self.calibration.intrinsics

    @property
    def dropped(self) -> int:
        """Frames dropped because their message or their processing failed."""
        return self.inputs.dropped

    @property
    def diagnostics(self) -> DiagnosticsWindow:
        """What /diagnostics reports: recent frames, their processing times, errors."""
        return self._diagnostics

    @property
    def errors(self) -> int:
        """Errors counted since the node started (reported on /diagnostics)."""
        return self._diagnostics.errors

    @property
    def last_error(self) -> str:
        """The last error, cleared by a frame processed without one."""
        return self._diagnostics.last_error

    def image_topic(self, prefix: str = "", name: str = "image_raw") -> str:
        """A subscribed image topic: ``image_raw`` (or ``image_rect``) remapped, plus ``/compressed``
        as image_transport derives it."""
        return self.inputs.image_topic(prefix, name)

    # --- frames -----------------------------------------------------------------------------
    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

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

    def _on_frame(self, in_header: Any, image: np.ndarray, second: np.ndarray | None, topic: str,
                  decode_ms: float, t0: float) -> None:
        """One decoded image (pair) from :class:`ImageInputs`: processed and published."""
        debug = self.outputs.debug_wanted()
        intrinsics, note = self.calibration.fitted(image.shape[1], image.shape[0])
        if note.startswith("info: "):
            self.get_logger().info(f"{topic}: {note[6:]}")  # said once per size and calibration
        geometry_error = f"{topic}: {note[7:]}" if note.startswith("error: ") else ""
        stamp = stamp_to_seconds(in_header.stamp)
        frame = Frame(image, index=self.frames, timestamp=stamp, source=topic, acquisition_ms=decode_ms, second=second)
        self.frames += 1
        result = self._run(self._pipe, frame, intrinsics, debug["revealed"] or debug["detector_input"])
        if geometry_error:
            self._log.error(geometry_error)
        frame_id = in_header.frame_id
        if not frame_id:
            frame_id = self._opts.camera_frame
            self._log.warn_once("frame_id", f"{topic}: image header has no frame_id; using camera_frame '{frame_id}'")
        hdr = self._make("std_msgs/msg/Header", stamp=in_header.stamp, frame_id=frame_id)
        self.outputs.publish_frame(hdr, frame, result, intrinsics, self._cfg, self._opts, debug)
        if not geometry_error:
            self._diagnostics.clear_error()  # a frame processed without error clears it
        self._diagnostics.frame(self._now_s(), stamp, len(result.detections), (time.perf_counter() - t0) * 1000.0,
                                self._opts.diagnostics_period_s)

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
                                                    rectified=images_rectified(self._cfg, self._opts))
            intrinsics, note = image_geometry(calib, image.shape[1], image.shape[0])
            frame = Frame(image, index=0, timestamp=stamp_to_seconds(request.image.header.stamp), source="~/detect")
            result = self._run(self._service_pipe, frame, intrinsics, False)
        except ImarkerError as exc:
            response.success, response.message = False, str(exc)
            return response
        except Exception as exc:  # noqa: BLE001 - a bad request (cv2.error, ...) is refused, the node goes on
            self._log.error(f"~/detect: internal error {type(exc).__name__}: {' '.join(str(exc).split())[:300]}")
            response.success, response.message = False, f"internal error {type(exc).__name__}: {exc}"
            return response
        response.detections = m.detection_array(make, hdr, result, self._cfg.marker, self._cfg.mode.value,
                                                 intrinsics is not None)
        response.success = True
        response.message = note[7:] if note.startswith("error: ") else f"{len(result.detections)} marker(s)"
        return response

    # --- diagnostics ------------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        self._config_for(True)  # the note of the parameters in effect
        summary = self._diagnostics.summary(
            self._now_s(), self._opts.diagnostics_period_s, self._opts.stale_stamp_s, self.frames, self.dropped,
            self.intrinsics is not None, self._cfg.mode.value,
            "sim (/clock)" if self.get_parameter("use_sim_time").value else "system", self.tracking)
        self.outputs.publish_diagnostics(summary, f"{self.get_name()}: marker detection", self._opts.camera_frame,
                                         self.get_clock().now().to_msg())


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
