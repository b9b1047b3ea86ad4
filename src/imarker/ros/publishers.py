"""The node's outputs: one frame's result to detections, poses, markers, TF, debug images; /diagnostics.

The messages themselves are built ROS-free by :mod:`imarker.rosmsg.messages`; this module owns
the rclpy publishers, the TF broadcaster (or a plain ``/tf`` publisher where only tf2_msgs
imports: the pip path) and the tf2 lookup behind ``output_frame``.
"""

from __future__ import annotations

from typing import Any

from ..config import MarkerParams, PipelineConfig
from ..drawing import DEBUG_VIEWS, debug_views
from ..rosmsg import messages as m
from ..rosmsg.convert import reexpress_poses
from ..rosmsg.diagnostics import DiagnosticsSummary, ErrorLog
from ..rosmsg.params import NodeOptions
from ..types import CameraIntrinsics, Frame, FrameResult, ImarkerError

__all__ = ["NodePublishers"]


class NodePublishers:
    """The publishers of ``node`` and what it publishes per frame and per diagnostics period.

    Parameters
    ----------
    node : rclpy.node.Node
        The node the publishers belong to.
    options : NodeOptions
        Start options: ``preset`` chooses the apriltag_msgs topic, ``output_frame`` needs tf2_ros.
    marker_ids : sequence of int
        ``marker.ids``: their ``~/marker_<id>/pose`` publishers are made at once.
    make : callable
        The message factory (:func:`imarker.rosmsg.messages.rclpy_factory`).
    log : ErrorLog
        Where errors and one-time warnings go.

    Raises
    ------
    ImarkerError
        When ``output_frame`` is set without tf2_ros, or ``preset`` apriltag_ros without apriltag_msgs.
    """

    def __init__(self, node: Any, options: NodeOptions, marker_ids: Any, make: m.Make, log: ErrorLog) -> None:
        self._node, self._make, self._log = node, make, log
        self._make_tf(options)
        self._make_topics(options)
        for marker_id in marker_ids:
            self._id_publisher(int(marker_id))

    @property
    def can_transform(self) -> bool:
        """tf2_ros imports: poses can be re-expressed in ``output_frame``."""
        return self._tf_buffer is not None

    def debug_wanted(self) -> dict[str, bool]:
        """Debug view name -> whether ``~/debug/<name>`` has a subscriber (only those are computed)."""
        return {name: pub.get_subscription_count() > 0 for name, pub in self.debug.items()}

    # --- making -----------------------------------------------------------------------------
    def _make_tf(self, options: NodeOptions) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        self._tf = self._tf_pub = self._tf_buffer = None
        try:
            import tf2_ros
        except ImportError:
            if options.output_frame:
                raise ImarkerError("output_frame needs tf2_ros (a full ROS 2 install; the pip wheels have none); "
                                   "leave it empty to publish in the image frame") from None
            try:  # the message alone (scripts/build_imarker_msgs.sh builds it for the pip wheels)
                from tf2_msgs.msg import TFMessage
            except ImportError:
                return
            # tf2_ros' broadcaster QoS (DynamicBroadcasterQoS): reliable, volatile, keep last 100
            self._tf_pub = self._node.create_publisher(TFMessage, "/tf", QoSProfile(
                depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                history=HistoryPolicy.KEEP_LAST))
            return
        self._tf = tf2_ros.TransformBroadcaster(self._node)
        self._tf_buffer = tf2_ros.Buffer()
        self._tf_listener = tf2_ros.TransformListener(self._tf_buffer, self._node)

    def _make_topics(self, options: NodeOptions) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray
        from imarker_msgs.msg import MarkerDetectionArray
        from sensor_msgs.msg import Image
        from visualization_msgs.msg import MarkerArray

        create = self._node.create_publisher
        self._pub_detections = create(MarkerDetectionArray, "~/detections", 10)
        self._pub_poses = create(PoseArray, "~/poses", 10)
        self._pub_markers = create(MarkerArray, "~/markers", 10)
        self.debug = {name: create(Image, f"~/debug/{name}", 2) for name in DEBUG_VIEWS}  #: ~/debug/<view>
        self._pub_diag = create(DiagnosticArray, "/diagnostics", 10)
        self._pub_id: dict[int, Any] = {}
        self._pub_bundle: dict[str, Any] = {}  #: ~/bundle_<name>/pose, made when the bundle is first seen
        try:
            from apriltag_msgs.msg import AprilTagDetectionArray
        except ImportError:
            self._pub_apriltag = None
        else:
            from apriltag_msgs.msg import AprilTagDetection

            self._apriltag_fields = AprilTagDetection.get_fields_and_field_types()
            topic = "detections" if options.preset == "apriltag_ros" else "~/detections/apriltag"
            self._pub_apriltag = create(AprilTagDetectionArray, topic, 10)
        if self._pub_apriltag is None and options.preset == "apriltag_ros":
            raise ImarkerError("preset apriltag_ros publishes apriltag_msgs, which is not installed; build it with "
                               "bash scripts/build_imarker_msgs.sh (pip wheels) or install ros-<distro>-apriltag-msgs")

    def _bundle_publisher(self, name: str) -> Any:
        pub = self._pub_bundle.get(name)
        if pub is None:
            from geometry_msgs.msg import PoseStamped

            pub = self._pub_bundle[name] = self._node.create_publisher(PoseStamped, m.bundle_topic(name), 10)
        return pub

    def _id_publisher(self, marker_id: int) -> Any:
        pub = self._pub_id.get(marker_id)
        if pub is None:
            from geometry_msgs.msg import PoseStamped

            pub = self._pub_id[marker_id] = self._node.create_publisher(PoseStamped, f"~/marker_{marker_id}/pose", 10)
        return pub

    # --- publishing -------------------------------------------------------------------------
    def publish_frame(self, hdr: Any, frame: Frame, result: FrameResult, intrinsics: CameraIntrinsics | None,
                      cfg: PipelineConfig, options: NodeOptions, debug: dict[str, bool]) -> None:
        """Every output of one frame, under ``hdr`` (the image's stamp and frame_id): detections
        (and apriltag_msgs), poses, markers, per-marker and bundle poses, TF, the ``debug`` views."""
        make = self._make
        marker = cfg.marker
        self._pub_detections.publish(m.detection_array(make, hdr, result, marker, cfg.mode.value, intrinsics is not None))
        if self._pub_apriltag is not None:
            self._pub_apriltag.publish(m.apriltag_detection_array(make, hdr, result.detections, self._apriltag_fields,
                                                                  apriltag_names=options.preset == "apriltag_ros"))
        self._publish_poses(hdr, result, marker, options, frame.source)
        views = debug_views(frame, result, [name for name, on in debug.items() if on], intrinsics,
                            sizes=marker.sizes, default_size=marker.size)
        for name, img in views.items():
            self.debug[name].publish(m.image_msg(make, hdr, img))

    def _publish_poses(self, hdr: Any, result: FrameResult, marker: MarkerParams, options: NodeOptions, topic: str) -> None:
        """~/poses, ~/markers, ~/marker_<id>/pose and /tf, in output_frame when it is set; bundle
        poses and their TF frames in the image frame."""
        make = self._make
        detections = result.detections
        image_hdr = hdr
        out_frame = options.output_frame
        if out_frame and out_frame != hdr.frame_id and any(d.pose is not None for d in detections):
            try:
                detections = self._to_output_frame(detections, hdr, out_frame)
            except ImarkerError as exc:
                self._log.error(f"{topic}: {exc}")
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
        if not options.publish_tf:
            return
        if self._tf is None and self._tf_pub is None:
            self._log.warn_once("tf", "publish_tf is set but neither tf2_ros nor tf2_msgs imports: /tf is not published; "
                                "build tf2_msgs with bash scripts/build_imarker_msgs.sh, or use a full ROS 2 install")
            return
        pattern = m.marker_frame_pattern(options.preset, marker.dictionaries)
        tfs = m.transforms(make, hdr, detections, marker, pattern) + m.bundle_transforms(make, image_hdr, result.bundles)
        if tfs and self._tf is not None:
            self._tf.sendTransform(tfs)
        elif tfs:
            self._tf_pub.publish(make("tf2_msgs/msg/TFMessage", transforms=tfs))

    def _to_output_frame(self, detections: list, hdr: Any, out_frame: str) -> list:
        """Poses re-expressed in ``out_frame`` through tf2 (image frame -> output frame at the stamp)."""
        from rclpy.time import Time

        try:
            tf = self._tf_buffer.lookup_transform(out_frame, hdr.frame_id, Time.from_msg(hdr.stamp))
        except Exception as exc:  # tf2 raises LookupException, ExtrapolationException, ...
            raise ImarkerError(f"no transform {hdr.frame_id} -> output_frame {out_frame} ({exc}); "
                               "poses not published in output_frame") from None
        q, t = tf.transform.rotation, tf.transform.translation
        return reexpress_poses(detections, (q.x, q.y, q.z, q.w), (t.x, t.y, t.z))

    def publish_diagnostics(self, summary: DiagnosticsSummary, name: str, hardware_id: str, stamp: Any) -> None:
        """One ``diagnostic_msgs/DiagnosticArray`` on /diagnostics holding ``summary`` as status ``name``."""
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        level = {"ok": DiagnosticStatus.OK, "warn": DiagnosticStatus.WARN, "error": DiagnosticStatus.ERROR}[summary.level]
        status = DiagnosticStatus(level=level, name=name, message=summary.message, hardware_id=hardware_id,
                                  values=[KeyValue(key=k, value=v) for k, v in summary.values.items()])
        self._pub_diag.publish(DiagnosticArray(header=self._make("std_msgs/msg/Header", stamp=stamp), status=[status]))
