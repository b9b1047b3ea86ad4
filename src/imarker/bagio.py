"""Writing detection results as a ROS 2 bag (MCAP) that opens in Foxglove, RViz or ``ros2 bag play``.

No ROS installation is needed (the ``rosbags`` library serializes the messages). The topics and
messages are exactly the node's (:mod:`imarker.rosmsg.messages`): ``/imarker/detections``
(imarker_msgs/MarkerDetectionArray), ``/imarker/poses``, ``/imarker/markers``,
``/imarker/marker_<id>/pose`` for ``marker.ids``, ``/tf`` and the annotated image
``/imarker/debug/detections/compressed``. Stamps and frame ids come from the input messages when
the frames were read from a bag (``Frame.meta``), else from ``Frame.timestamp`` and ``frame_id``.

Example
-------
>>> with BagResultWriter("out.mcap") as writer:                 # doctest: +SKIP
...     for frame in source:
...         writer.write(frame, pipeline.process(frame), pipeline.config)
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from .config import PipelineConfig
from .drawing import debug_views
from .fileio import check_output_file
from .rosmsg import messages as m
from .sources.base import missing_extra
from .types import Frame, FrameResult, ImarkerError

__all__ = ["BagResultWriter", "OUTPUT_NAMESPACE"]

OUTPUT_NAMESPACE = "/imarker"


class BagResultWriter:
    """Writes each frame's results to a ROS 2 bag.

    Parameters
    ----------
    path : path
        ``*.mcap``: one MCAP file; anything else: a ROS 2 bag folder (MCAP storage).
    frame_id : str
        Parent frame when the input carried none (frames not read from a bag).
    images : bool
        Also write the annotated image (JPEG) per frame.

    Raises
    ------
    ImarkerError
        If ``path`` exists or ``rosbags`` is missing.
    """

    def __init__(self, path: str | Path, frame_id: str = "camera", images: bool = True) -> None:
        try:
            from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
            from rosbags.typesys import Stores, get_typestore
        except ImportError:
            raise missing_extra("rosbags", "bags", "writing ROS bags") from None
        self.path = Path(path)
        check_output_file(self.path, "--write-bag", overwrite=False)
        self.frame_id = frame_id
        self.images = images
        self._single = self.path.suffix.lower() == ".mcap"
        # The bag is written in a hidden folder next to the target and renamed into place on
        # close, so the final name only ever holds a finished bag (same file system: atomic).
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", dir=self.path.parent))
        except OSError as exc:
            raise ImarkerError(f"--write-bag {self.path}: cannot create files there: {exc.strerror or exc}") from None
        bag_dir = self._tmp / self.path.stem
        self._bag_dir = bag_dir
        self._typestore = get_typestore(Stores.ROS2_KILTED)
        m.register_imarker_msgs(self._typestore)
        self._make = m.rosbags_factory(self._typestore)
        self._writer_error = WriterError
        self._writer = Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP)
        try:
            self._writer.open()
        except (WriterError, OSError) as exc:
            shutil.rmtree(self._tmp, ignore_errors=True)
            raise ImarkerError(f"--write-bag {self.path}: cannot open the bag: {exc}") from None
        self._connections: dict[str, Any] = {}
        self.count = 0

    def _put(self, topic: str, msgtype: str, msg: Any, log_ns: int) -> None:
        conn = self._connections.get(topic)
        if conn is None:
            conn = self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self._typestore)
        self._writer.write(conn, log_ns, self._typestore.serialize_cdr(msg, msgtype))

    def write(self, frame: Frame, result: FrameResult, config: PipelineConfig, calibrated: bool | None = None) -> None:
        """Write the node's output messages for one processed frame (``calibrated``: intrinsics were known)."""
        make = self._make
        frame_id = frame.meta.get("frame_id") or self.frame_id
        hdr = m.header(make, frame.timestamp, frame_id)
        log_ns = int(frame.meta.get("log_time_ns") or round(frame.timestamp * 1e9))
        ns = OUTPUT_NAMESPACE
        if calibrated is None:  # not told: a frame with a posed marker was calibrated
            calibrated = any(d.pose is not None for d in result.detections)
        self._put(f"{ns}/detections", "imarker_msgs/msg/MarkerDetectionArray",
                  m.detection_array(make, hdr, result, config.marker, config.mode.value, calibrated), log_ns)
        self._put(f"{ns}/poses", "geometry_msgs/msg/PoseArray", m.pose_array(make, hdr, result.detections), log_ns)
        self._put(f"{ns}/markers", "visualization_msgs/msg/MarkerArray",
                  m.marker_array(make, hdr, result.detections, config.marker), log_ns)
        wanted = set(config.marker.ids)
        for d in result.detections:
            if d.id in wanted and d.pose is not None:
                self._put(f"{ns}/marker_{d.id}/pose", "geometry_msgs/msg/PoseStamped", m.pose_stamped(make, hdr, d), log_ns)
        tfs = m.transforms(make, hdr, result.detections, config.marker)
        if tfs:
            self._put("/tf", "tf2_msgs/msg/TFMessage", make("tf2_msgs/msg/TFMessage", transforms=tfs), log_ns)
        if self.images:
            annotated = debug_views(frame, result, ("detections",), sizes=config.marker.sizes,
                                    default_size=config.marker.size)["detections"]
            self._put(f"{ns}/debug/detections/compressed", "sensor_msgs/msg/CompressedImage",
                      m.compressed_image_msg(make, hdr, annotated), log_ns)
        self.count += 1

    def close(self) -> None:
        """Finish the bag (and move the single MCAP file into place); safe to call twice."""
        if self._writer is None:
            return
        try:
            try:
                self._writer.close()
            except (self._writer_error, OSError) as exc:  # a full disk surfaces here
                raise ImarkerError(f"--write-bag {self.path}: the bag could not be finished: {exc}") from None
            finally:
                self._writer = None
            try:
                if self._single:
                    os.replace(next(self._bag_dir.glob("*.mcap")), self.path)
                else:
                    os.rename(self._bag_dir, self.path)
            except (OSError, StopIteration) as exc:
                raise ImarkerError(f"--write-bag {self.path}: cannot move the bag into place: {exc}") from None
        finally:
            shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self) -> "BagResultWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
