"""ROS bags as frame sources, without a ROS installation (through the ``rosbags`` library).

Reads ROS 2 bags (a folder with ``metadata.yaml``, or a single ``.mcap`` / ``.db3`` file) and
ROS 1 ``.bag`` files. ``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage`` topics are
decoded with :mod:`imarker.rosmsg.convert`; a ``camera_info`` topic beside the image topic gives the
source's intrinsics. Two comma-separated topics make a dual-vision pair, matched by approximate
time (``slop_s``).

Example
-------
>>> src = open_source("run1.mcap", topic="/camera/image_raw")          # doctest: +SKIP
>>> pair = open_source("rig.mcap", topic="/left/image_raw,/right/image_raw")  # doctest: +SKIP
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any, Iterator

from ..camera import intrinsics_from_camera_info
from ..types import Frame, ImarkerError
from .base import Source, missing_extra

__all__ = ["IMAGE_TYPES", "BagSource", "open_bag_source"]

log = logging.getLogger("imarker")

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
_INFO_TYPE = "sensor_msgs/msg/CameraInfo"


def _any_reader(path: Path):
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise missing_extra("rosbags", "bags", "reading ROS bags") from None
    try:
        return AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
    except Exception as exc:  # rosbags raises its own hierarchy per storage format
        raise ImarkerError(f"cannot open ROS bag {path}: {exc}") from None


class BagSource(Source):
    """Frames of one image topic (or a pair of topics) of a ROS bag.

    Parameters
    ----------
    path : path
        Bag folder, ``.mcap``, ``.db3`` or ROS 1 ``.bag`` file.
    topic : str, optional
        Image topic; ``"A,B"`` for a dual-vision pair (first, second view). Optional when the bag
        has exactly one image topic.
    slop_s : float
        Pair matching: largest stamp difference of the two views, seconds.

    Raises
    ------
    ImarkerError
        If the bag cannot be read or the topic is missing or not an image topic (the message
        lists the bag's image topics).
    """

    kind = "bag"

    def __init__(self, path: str | Path, topic: str | None = None, slop_s: float = 0.02) -> None:
        self.path = Path(path)
        super().__init__(str(self.path))
        self._reader = _any_reader(self.path)
        try:
            self._reader.open()
        except Exception as exc:
            raise ImarkerError(f"cannot open ROS bag {self.path}: {exc}") from None
        images = {c.topic: c for c in self._reader.connections if c.msgtype in IMAGE_TYPES}
        listing = ", ".join(sorted(images)) or "none"
        if topic is None:
            if len(images) != 1:
                self._reader.close()
                raise ImarkerError(f"bag {self.path} has {len(images)} image topics; choose one with --topic (image topics: {listing})")
            topic = next(iter(images))
            log.info("reading image topic %s of %s", topic, self.path)
        self.topics = [t.strip() for t in str(topic).split(",") if t.strip()]
        if not 1 <= len(self.topics) <= 2 or any(t not in images for t in self.topics):
            self._reader.close()
            raise ImarkerError(f"topic {topic!r} is not an image topic of bag {self.path}; image topics: {listing}")
        self.is_pair = len(self.topics) == 2
        self.slop_s = float(slop_s)
        self._connections = [images[t] for t in self.topics]
        self.intrinsics = self._camera_info(self.topics[0])

    def _camera_info(self, image_topic: str):
        ns = image_topic.rstrip("/").rsplit("/", 1)[0]
        if ns.endswith("/image_raw") or ns.endswith("/image_rect"):  # .../image_raw/compressed
            ns = ns.rsplit("/", 1)[0]
        infos = [c for c in self._reader.connections if c.msgtype == _INFO_TYPE and c.topic == f"{ns}/camera_info"]
        if not infos:  # rosbags reads every topic when given no connections
            return None
        for conn, _, raw in self._reader.messages(connections=infos):
            msg = self._reader.deserialize(raw, conn.msgtype)
            k, d = (msg.k, msg.d) if hasattr(msg, "k") else (msg.K, msg.D)  # ROS 1 spells them K, D
            if any(k):
                return intrinsics_from_camera_info(k, d, msg.width, msg.height)
        return None

    @property
    def length(self) -> int:
        return int(self._connections[0].msgcount)

    def _decode(self, conn, raw: bytes):
        from ..rosmsg.convert import compressed_to_numpy, image_to_numpy, stamp_to_seconds

        msg = self._reader.deserialize(raw, conn.msgtype)
        image = compressed_to_numpy(msg) if conn.msgtype.endswith("CompressedImage") else image_to_numpy(msg)
        return msg.header, stamp_to_seconds(msg.header.stamp), image

    def _frames(self) -> Iterator[Frame]:
        from ..pairing import TimestampPairer

        pairer = TimestampPairer(self.slop_s, queue_size=30) if self.is_pair else None
        index = 0
        t0 = time.perf_counter()
        for conn, log_ns, raw in self._reader.messages(connections=self._connections):
            header, stamp, image = self._decode(conn, raw)
            stamp = stamp or log_ns * 1e-9  # drivers that leave the stamp at zero
            meta = {"frame_id": header.frame_id, "topic": conn.topic, "log_time_ns": int(log_ns)}
            second = None
            if pairer is not None:
                pair = pairer.push(self.topics.index(conn.topic), stamp, (image, stamp, meta))
                if pair is None:
                    continue
                (image, stamp, meta), (second, _, _) = pair
            yield Frame(image, index=index, timestamp=stamp, source=f"{self.path}:{meta['topic']}",
                        acquisition_ms=(time.perf_counter() - t0) * 1000.0, second=second, meta=meta)
            index += 1
            t0 = time.perf_counter()

    def close(self) -> None:
        if not self._closed:
            self._reader.close()
        super().close()


def open_bag_source(path: str | Path, options: dict[str, Any]) -> BagSource:
    """Open a ROS bag; options: ``topic`` (``"A"`` or ``"A,B"`` for a pair) and ``slop_s``."""
    unknown = set(options) - {"topic", "slop_s"}
    if unknown:
        raise ImarkerError(f"unknown ROS bag option(s) {', '.join(sorted(unknown))}; valid: topic, slop_s")
    return BagSource(path, options.get("topic"), float(options.get("slop_s", 0.02)))
