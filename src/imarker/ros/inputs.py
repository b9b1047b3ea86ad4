"""The node's inputs: image (raw or compressed) and camera_info subscriptions, decoding, left/right pairing.

``qos_profile:=auto`` subscribes reliable and follows a best-effort publisher (a ``sensor_data``
camera driver) the first time rclpy reports the incompatibility. Each image is decoded
(:mod:`imarker.rosmsg.convert`), paired by stamp in dual vision (:class:`imarker.pairing.TimestampPairer`)
and handed to the node's frame callback; a message that fails in any way is dropped and counted.
camera_info updates the node's :class:`imarker.rosmsg.calibration.NodeCalibration`.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from ..config import PipelineConfig
from ..pairing import TimestampPairer
from ..rosmsg.calibration import NodeCalibration
from ..rosmsg.convert import compressed_to_numpy, image_to_numpy, stamp_to_seconds
from ..rosmsg.diagnostics import ErrorLog
from ..rosmsg.params import NodeOptions, images_rectified
from ..types import ImarkerError

__all__ = ["ImageInputs", "FrameCallback"]

#: ``on_frame(header, image, second, topic, decode_ms, t0)``: one decoded image (and its right
#: partner in dual vision, else None), its message header, topic, decoding time and ``perf_counter`` at receipt
FrameCallback = Callable[[Any, np.ndarray, "np.ndarray | None", str, float, float], None]


def qos_profile(name: str) -> Any:
    """The rclpy QoS of a ``qos_profile`` value (``auto`` starts as ``reliable``)."""
    from rclpy.qos import (
        DurabilityPolicy,
        HistoryPolicy,
        QoSProfile,
        ReliabilityPolicy,
        qos_profile_sensor_data,
        qos_profile_system_default,
    )

    if name == "sensor_data":
        return qos_profile_sensor_data
    if name == "system_default":
        return qos_profile_system_default
    if name == "reliable":
        return QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                          history=HistoryPolicy.KEEP_LAST)
    return QoSProfile(depth=10)


class ImageInputs:
    """The image and camera_info subscriptions of ``node``.

    Parameters
    ----------
    node : rclpy.node.Node
        The node the subscriptions belong to.
    cfg, options : PipelineConfig, NodeOptions
        Start values (mode: one stream or a left/right pair; transport, topic, QoS, sync);
        :meth:`update` passes accepted parameter changes.
    calibration : NodeCalibration
        Updated from camera_info (the first, left, view's).
    on_frame : FrameCallback
        Called with each decoded image (pair).
    log : ErrorLog
        Where errors and one-time warnings go.
    """

    def __init__(self, node: Any, cfg: PipelineConfig, options: NodeOptions, calibration: NodeCalibration,
                 on_frame: FrameCallback, log: ErrorLog) -> None:
        self._node, self._calibration, self._on_frame, self._log = node, calibration, on_frame, log
        self._cfg, self._opts = cfg, options
        self._pairer = TimestampPairer(options.sync.slop_s, options.sync.queue_size)
        self.dropped = 0  #: frames dropped because their message or their processing failed
        self.image_subscriptions: list = []
        self.info_subscriptions: list = []
        self.best_effort = options.qos_profile == "sensor_data"  #: subscribed best effort
        self._subscribe(qos_profile("reliable" if options.qos_profile == "auto" else options.qos_profile))

    def update(self, cfg: PipelineConfig, options: NodeOptions) -> None:
        """Accepted parameter changes (a new sync pairs afresh)."""
        if options.sync != self._opts.sync:
            self._pairer = TimestampPairer(options.sync.slop_s, options.sync.queue_size)
        self._cfg, self._opts = cfg, options

    @property
    def rectified(self) -> bool:
        """Images are rectified (camera_info P, no distortion): image_rect, or image_is_rectified."""
        return images_rectified(self._cfg, self._opts)

    def image_topic(self, prefix: str = "", name: str = "image_raw") -> str:
        """A subscribed image topic: ``image_raw`` (or ``image_rect``) remapped, plus ``/compressed``
        as image_transport derives it."""
        base = self._node.resolve_topic_name(f"{prefix}{name}")
        return base + "/compressed" if self._opts.image_transport == "compressed" else base

    # --- subscriptions ----------------------------------------------------------------------
    def _subscribe(self, qos: Any) -> None:
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image

        node = self._node
        for sub in self.image_subscriptions + self.info_subscriptions:
            node.destroy_subscription(sub)
        msg_type = CompressedImage if self._opts.image_transport == "compressed" else Image
        prefixes = ("left/", "right/") if self._cfg.mode.needs_pair else ("",)
        self.image_subscriptions, self.info_subscriptions = [], []
        name = "image_raw" if self._cfg.mode.needs_pair else self._opts.image_topic
        for side, prefix in enumerate(prefixes):
            image_topic = self.image_topic(prefix, name)
            self.image_subscriptions.append(node.create_subscription(
                msg_type, image_topic, lambda msg, s=side: self._on_image(msg, s), qos,
                event_callbacks=self._events(image_topic)))
            info_topic = f"{prefix}camera_info"
            self.info_subscriptions.append(node.create_subscription(
                CameraInfo, info_topic, lambda msg, s=side: self._on_camera_info(msg, s), qos,
                event_callbacks=self._events(info_topic)))

    def _events(self, topic: str) -> Any:
        from rclpy.event_handler import SubscriptionEventCallbacks

        return SubscriptionEventCallbacks(incompatible_qos=lambda info: self._on_incompatible_qos(topic, info))

    def _on_incompatible_qos(self, topic: str, info: Any) -> None:
        policy = getattr(info.last_policy_kind, "name", str(info.last_policy_kind)).replace("RMW_QOS_POLICY_", "").lower()
        if self._opts.qos_profile == "auto" and not self.best_effort and policy == "reliability":
            # a best-effort publisher (a sensor_data camera driver): follow it, after this callback returns
            self.best_effort = True
            self._node.get_logger().info(f"{topic}: the publisher is best effort; qos_profile auto subscribes best effort "
                                         "(full-size frames may then drop, see docs/ros.md)")
            self._resubscribe = self._node.create_timer(0.0, self._switch_to_best_effort)
            return
        self._log.error(f"{topic}: a publisher's QoS is incompatible with qos_profile={self._opts.qos_profile} "
                        f"({policy}); use -p qos_profile:=auto, or sensor_data for a best-effort publisher")

    def _switch_to_best_effort(self) -> None:
        self._node.destroy_timer(self._resubscribe)
        self._subscribe(qos_profile("sensor_data"))

    # --- callbacks --------------------------------------------------------------------------
    def _on_camera_info(self, msg: Any, side: int) -> None:
        if side != 0:  # the pose lives in the first (left, transmitted) view
            return
        rectified = self.rectified
        topic = self.info_subscriptions[0].topic_name
        try:
            state = self._calibration.camera_info(msg.k, msg.d, msg.p, msg.width, msg.height, rectified)
        except ImarkerError as exc:
            self._log.error(f"{topic}: {exc}; poses are skipped")
            return
        if state == "uncalibrated":
            self._log.warn_once("zero_k", f"{topic}: {'P' if rectified else 'K'} is all zeros (uncalibrated camera): "
                                "poses are skipped until a calibrated camera_info arrives")

    def _on_image(self, msg: Any, side: int) -> None:
        """An image callback that survives any message: a frame that fails in any way is dropped,
        counted in /diagnostics (frames_dropped, errors_total) and logged once per distinct error."""
        topic = self.image_subscriptions[side].topic_name
        try:
            self._handle_image(msg, side, topic)
        except ImarkerError as exc:
            self._drop(f"{topic}: {exc}")
        except Exception as exc:  # noqa: BLE001 - one bad message (cv2.error, ...) must not stop the node
            self._drop(f"{topic}: internal error {type(exc).__name__}: {' '.join(str(exc).split())[:300]}")

    def _drop(self, text: str) -> None:
        self.dropped += 1
        self._log.error(text)

    def _handle_image(self, msg: Any, side: int, topic: str) -> None:
        t0 = time.perf_counter()
        image = compressed_to_numpy(msg) if self._opts.image_transport == "compressed" else image_to_numpy(msg)
        decode_ms = (time.perf_counter() - t0) * 1000.0
        if not self._cfg.mode.needs_pair:
            self._on_frame(msg.header, image, None, topic, decode_ms, t0)
            return
        pair = self._pairer.push(side, stamp_to_seconds(msg.header.stamp), (msg.header, image, topic, decode_ms))
        if pair is not None:
            (hdr, left, topic, ms), (_, right, _, ms2) = pair
            self._on_frame(hdr, left, right, topic, ms + ms2, t0)
