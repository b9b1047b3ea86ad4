"""ROS bags without ROS: simulated bags written with rosbags, read by `imarker detect`, results read back."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

import scenes as S
from imarker.bagio import BagResultWriter
from imarker.cli.main import main
from imarker.config import PipelineConfig
from imarker.rosmsg.convert import compress_image, image_fields
from imarker.rosmsg.messages import rosbags_factory
from imarker.sources import open_source
from imarker.types import Frame, FrameResult, ImarkerError, StageTimings

TS2 = get_typestore(Stores.ROS2_KILTED)
TS1 = get_typestore(Stores.ROS1_NOETIC)


def _time(ts, t: float):
    return ts.types["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int(round((t % 1) * 1e9)))


def _header(ts, t: float, frame_id="cam_optical"):
    fields = {"stamp": _time(ts, t), "frame_id": frame_id}
    if ts is TS1:
        fields["seq"] = 0
    return ts.types["std_msgs/msg/Header"](**fields)


def _image(ts, img: np.ndarray, t: float):
    f = image_fields(img)
    f["data"] = np.frombuffer(f["data"], np.uint8)
    return ts.types["sensor_msgs/msg/Image"](header=_header(ts, t), **f)


def _compressed(ts, img: np.ndarray, t: float):
    fmt, data = compress_image(img, "png")
    return ts.types["sensor_msgs/msg/CompressedImage"](header=_header(ts, t), format=fmt, data=np.frombuffer(data, np.uint8))


def _camera_info_ros2(k=S.K):
    make = rosbags_factory(TS2)
    return make("sensor_msgs/msg/CameraInfo", header=_header(TS2, 0.0), width=k.width, height=k.height,
                distortion_model="plumb_bob", k=k.matrix.reshape(-1).astype(np.float64), d=k.distortion.astype(np.float64))


def scene_frames(n=3):
    out = []
    for i in range(n):
        img, truth = S.masking_scene(distance=0.4 + 0.05 * i, angle=15 * i, seed=i)
        out.append((img, truth, 10.0 + i / 10))
    return out


def write_ros2_bag(path: Path, frames, storage=StoragePlugin.MCAP, compressed=False, extra_topic=False) -> None:
    with Writer(path, version=9, storage_plugin=storage) as w:
        img_type = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
        topic = "/camera/image_raw/compressed" if compressed else "/camera/image_raw"
        ci = w.add_connection(topic, img_type, typestore=TS2)
        cc = w.add_connection("/camera/camera_info", "sensor_msgs/msg/CameraInfo", typestore=TS2)
        ce = w.add_connection("/other/image", "sensor_msgs/msg/Image", typestore=TS2) if extra_topic else None
        w.write(cc, 9_000_000_000, TS2.serialize_cdr(_camera_info_ros2(), "sensor_msgs/msg/CameraInfo"))
        for img, _, t in frames:
            msg = _compressed(TS2, img, t) if compressed else _image(TS2, img, t)
            w.write(ci, int(t * 1e9), TS2.serialize_cdr(msg, img_type))
            if ce is not None:
                w.write(ce, int(t * 1e9), TS2.serialize_cdr(_image(TS2, img, t), "sensor_msgs/msg/Image"))


def read_bag(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([path], default_typestore=TS2) as r:
        for conn, _, raw in r.messages():
            out.setdefault(conn.topic, []).append(r.deserialize(raw, conn.msgtype))
    return out


def test_bag_round_trip_detect_writes_node_topics_matching_ground_truth(tmp_path, capsys):
    frames = scene_frames(3)
    write_ros2_bag(tmp_path / "in", frames)
    out = tmp_path / "results.mcap"
    code = main(["detect", str(tmp_path / "in" / "in.mcap"), "--topic", "/camera/image_raw", "--mode", "masking",
                 "--write-bag", str(out), "--json", "--set", "marker.ids=[7]"])
    assert code == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [len(line["markers"]) for line in lines] == [1, 1, 1]
    assert out.is_file()  # one MCAP file, no metadata folder
    topics = read_bag(out)
    assert set(topics) >= {"/imarker/poses", "/imarker/markers", "/imarker/marker_7/pose", "/tf",
                           "/imarker/debug/detections/compressed"}
    for msg, (_, truth, t) in zip(topics["/imarker/poses"], frames):
        assert msg.header.frame_id == "cam_optical"
        assert msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 == pytest.approx(t, abs=1e-6)
        p = msg.poses[0].position
        assert np.linalg.norm(np.array([p.x, p.y, p.z]) - truth.tvec) < 0.03 * np.linalg.norm(truth.tvec)
    tf = topics["/tf"][0].transforms[0]
    assert tf.child_frame_id == "imarker_7" and tf.header.frame_id == "cam_optical"
    labels = [mk.text for mk in topics["/imarker/markers"][0].markers if mk.ns == "imarker/labels"]
    assert labels == ["id 7"]
    jpeg = topics["/imarker/debug/detections/compressed"][0]
    assert cv2.imdecode(jpeg.data, cv2.IMREAD_COLOR).shape == (S.H, S.W, 3)
    # the node's typed detections (imarker_msgs), readable from the bag's own message definitions
    for msg, (_, truth, _) in zip(topics["/imarker/detections"], frames):
        assert msg.header.frame_id == "cam_optical" and msg.mode == "masking" and msg.calibrated
        (d,) = msg.detections
        assert d.id == truth.id and len(d.pose) == 1
        assert S.corner_error(np.array([[c.x, c.y] for c in d.corners]), truth.corners) < 1.5


def test_bag_folder_db3_and_compressed_images_read_with_intrinsics(tmp_path):
    frames = scene_frames(2)
    write_ros2_bag(tmp_path / "db", frames, storage=StoragePlugin.SQLITE3)
    write_ros2_bag(tmp_path / "cmp", frames, compressed=True)
    with open_source(str(tmp_path / "db")) as src:  # one image topic: no --topic needed
        got = list(src)
        assert src.length == 2 and np.allclose(src.intrinsics.matrix, S.K.matrix)
    assert np.array_equal(got[0].image, frames[0][0]) and got[1].timestamp == pytest.approx(10.1)
    assert got[0].meta["frame_id"] == "cam_optical" and got[0].source.endswith(":/camera/image_raw")
    with open_source(str(tmp_path / "cmp" / "cmp.mcap"), topic="/camera/image_raw/compressed") as src:
        cmp = list(src)
        assert src.intrinsics is not None
    assert np.array_equal(cmp[1].image, frames[1][0])  # PNG is lossless


def test_ros1_bag_is_read(tmp_path):
    frames = scene_frames(2)
    path = tmp_path / "old.bag"
    with Writer1(path) as w:
        c = w.add_connection("/cam/image", "sensor_msgs/msg/Image", typestore=TS1)
        for img, _, t in frames:
            w.write(c, int(t * 1e9), TS1.serialize_ros1(_image(TS1, img, t), "sensor_msgs/msg/Image"))
    with open_source(str(path), topic="/cam/image") as src:
        got = list(src)
    assert len(got) == 2 and np.array_equal(got[1].image, frames[1][0])


def test_bag_topic_pair_gives_dual_vision_frames(tmp_path):
    first, second, truth, _ = S.dual_pair(distance=0.45, angle=20)
    path = tmp_path / "rig"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        cl = w.add_connection("/left/image_raw", "sensor_msgs/msg/Image", typestore=TS2)
        cr = w.add_connection("/right/image_raw", "sensor_msgs/msg/Image", typestore=TS2)
        for i in range(2):
            w.write(cl, 10 * i + 1, TS2.serialize_cdr(_image(TS2, first, 5.0 + i), "sensor_msgs/msg/Image"))
            w.write(cr, 10 * i + 2, TS2.serialize_cdr(_image(TS2, second, 5.004 + i), "sensor_msgs/msg/Image"))
    with open_source(str(path), topic="/left/image_raw,/right/image_raw") as src:
        assert src.is_pair
        pairs = list(src)
    assert len(pairs) == 2 and np.array_equal(pairs[0].second, second) and pairs[0].timestamp == pytest.approx(5.0)


def test_bag_errors_list_the_image_topics(tmp_path):
    write_ros2_bag(tmp_path / "two", scene_frames(1), extra_topic=True)
    with pytest.raises(ImarkerError, match=r"2 image topics; choose one with --topic \(image topics: /camera/image_raw, /other/image\)"):
        open_source(str(tmp_path / "two"))
    with pytest.raises(ImarkerError, match="'/nope' is not an image topic.*image topics: /camera/image_raw"):
        open_source(str(tmp_path / "two"), topic="/nope")
    with pytest.raises(ImarkerError, match="is not an image topic"):
        open_source(str(tmp_path / "two"), topic="/camera/camera_info")
    with pytest.raises(ImarkerError, match="unknown ROS bag option"):
        open_source(str(tmp_path / "two"), topic="/camera/image_raw", fps=3)
    (tmp_path / "junk.mcap").write_bytes(b"not a bag")
    with pytest.raises(ImarkerError, match="cannot open ROS bag"):
        open_source(str(tmp_path / "junk.mcap"))


def test_result_writer_without_bag_input_uses_frame_timestamp_and_refuses_existing_path(tmp_path):
    img, truth = S.masking_scene()
    from imarker.pipeline import Pipeline

    cfg = PipelineConfig()
    result = Pipeline(cfg, intrinsics=S.K).process(Frame(img, timestamp=3.5))
    with BagResultWriter(tmp_path / "dir_bag", frame_id="cam0", images=False) as writer:
        writer.write(Frame(img, timestamp=3.5), result, cfg)
        writer.write(Frame(img, timestamp=3.6), FrameResult(1, "x", [], StageTimings()), cfg)  # empty is legal
    assert (tmp_path / "dir_bag" / "metadata.yaml").is_file()
    topics = read_bag(tmp_path / "dir_bag")
    assert [len(p.poses) for p in topics["/imarker/poses"]] == [1, 0]
    assert topics["/imarker/poses"][0].header.frame_id == "cam0" and topics["/imarker/poses"][0].header.stamp.sec == 3
    assert "/imarker/debug/detections/compressed" not in topics
    with pytest.raises(ImarkerError, match="exists; remove it"):
        BagResultWriter(tmp_path / "dir_bag")
