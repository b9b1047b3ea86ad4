"""The ROS node's guards: it survives any message, and its file parameters are fixed at start.

A probe sends each bad message the hardening audit found (an odd-width yuv422 image, a 69-byte
PNG claiming 60000x60000 px on the compressed topic, a 1 KB RLE8 BMP claiming 20000x20000, the
odd-width image to ``~/detect``) and then a good frame: the node must pose the good frame, count
every dropped frame in /diagnostics, log each distinct error once, and still be running.
"""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("imarker_msgs")

import scenes as S  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseArray  # noqa: E402
from imarker_msgs.srv import DetectMarkers  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import CameraInfo, CompressedImage, Image  # noqa: E402
import test_ros_node as _node_tests  # noqa: E402
from test_ros_node import assert_pose_matches, cfg_for, image_msg, info_msg, send_single  # noqa: E402

from imarker.rosmsg.params import READ_ONLY, NodeOptions  # noqa: E402
from imarker.types import ImarkerError  # noqa: E402


ros = _node_tests.ros  # the node + tester harness fixture


def png_bomb(w: int = 60000, h: int = 60000) -> bytes:
    def chunk(t: bytes, d: bytes) -> bytes:
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"")) + chunk(b"IEND", b""))


def bmp_bomb(w: int = 20000, h: int = 20000) -> bytes:
    """An RLE8 BMP of ~1 KB whose pixels OpenCV would allocate in full (1.6 GB at 20000x20000)."""
    palette, data = b"\0\0\0\0" * 256, b"\x00\x01"
    offset = 14 + 40 + len(palette)
    head = b"BM" + struct.pack("<IHHI", offset + len(data), 0, 0, offset)
    dib = struct.pack("<IiiHHIIiiII", 40, w, h, 1, 8, 1, len(data), 2835, 2835, 256, 0)
    return head + dib + palette + data


def gif_bomb(w: int = 60000, h: int = 60000) -> bytes:
    return b"GIF89a" + struct.pack("<HHBBB", w, h, 0, 0, 0) + b",\0\0\0\0\1\0\1\0\0\2\2D\1\0;"


def tiff_bomb(w: int = 60000, h: int = 60000) -> bytes:
    entries = [(256, 4, 1, w), (257, 4, 1, h), (258, 3, 1, 8), (259, 3, 1, 1), (262, 3, 1, 1), (273, 4, 1, 8),
               (277, 3, 1, 1), (278, 4, 1, h), (279, 4, 1, 1)]
    ifd = struct.pack("<H", len(entries)) + b"".join(struct.pack("<HHII", *e) for e in entries) + b"\0\0\0\0"
    return b"II*\0" + struct.pack("<I", 8) + ifd


def jpeg_bomb(w: int = 60000, h: int = 60000) -> bytes:
    sof = b"\xff\xc0\x00\x11\x08" + struct.pack(">HH", h, w) + b"\x03\x01\x22\x00\x02\x11\x01\x03\x11\x01"
    return b"\xff\xd8" + sof + b"\xff\xd9"


def raw(encoding: str, h: int, w: int, step: int, nbytes: int, stamp: float) -> Image:
    msg = image_msg(np.zeros((1, 1), np.uint8), stamp)
    msg.encoding, msg.height, msg.width, msg.step = encoding, h, w, step
    msg.data = bytes(nbytes)
    return msg


def bad_raw_images() -> list[Image]:
    """Every raw image the audit found or that its checks imply: each must be dropped, none may stop the node."""
    img, _ = S.masking_scene(distance=0.45, angle=25, roll=-15, seed=1)
    lying = image_msg(img, 2.0)
    lying.height, lying.width, lying.step = 60000, 60000, 180000  # a header claiming 3.6 GP over 1 MB of data
    return [odd_yuv422(1.0), odd_yuv422(1.5), lying,
            raw("yuyv", 8, 33, 66, 8 * 66, 3.0),          # odd-width YUY2
            raw("foo", 8, 8, 8, 64, 4.0),                 # unknown encoding
            raw("bgr8", 8, 8, 10, 80, 5.0),               # step below the row
            raw("bgr8", 64, 64, 192, 100, 6.0),           # data too short
            raw("mono16", 8, 8, 16, 127, 7.0),            # odd byte count
            raw("bayer_rggb8", 1, 1, 1, 1, 8.0),          # a 1x1 Bayer image
            raw("mono8", 1, 1, 1, 1, 9.0),                # too small to process
            raw("bgr8", 0, 0, 0, 0, 10.0),                # empty
            raw("bgra8", 2**20, 2**20, 2**22, 16, 11.0)]  # 1 TP claimed


def odd_yuv422(stamp: float) -> Image:
    msg = image_msg(np.zeros((8, 33), np.uint8), stamp)
    msg.encoding, msg.width, msg.step = "yuv422", 33, 66
    msg.data = bytes(8 * 66)
    return msg


def compressed(data: bytes, stamp: float, fmt: str = "bgr8; png compressed bgr8") -> CompressedImage:
    msg = CompressedImage()
    msg.header.stamp.sec = int(stamp)
    msg.header.frame_id = "cam_optical"
    msg.format, msg.data = fmt, data
    return msg


def _diag(diag: list) -> dict:
    return {kv.key: kv.value for kv in diag[-1].status[0].values} if diag else {}


def test_node_survives_every_bad_raw_image_and_service_request_then_poses_a_good_frame(ros, capfd):
    img, truth = S.masking_scene(distance=0.45, angle=25, roll=-15, seed=1)
    node = ros.start(cfg_for("masking"), overrides={"diagnostics_period_s": 0.2})
    diag = ros.listen("/diagnostics", DiagnosticArray)
    pub = ros.publisher("image_raw", Image)
    ros.publisher("camera_info", CameraInfo)
    ros.connect()
    bad = bad_raw_images()
    for k, msg in enumerate(bad):
        pub.publish(msg)
        assert ros.spin_until(lambda k=k: node.dropped == k + 1), f"bad image {k} ({msg.encoding}) was not dropped"
    client = ros.tester.create_client(DetectMarkers, "/imarker/detect")
    assert ros.spin_until(client.service_is_ready, 10.0)
    for k, msg in enumerate(bad):
        future = client.call_async(DetectMarkers.Request(image=msg))
        assert ros.spin_until(future.done, 10.0)
        assert not future.result().success and future.result().message, k
    (out,) = send_single(ros, [img])
    assert_pose_matches(out.poses[0], truth)
    future = client.call_async(DetectMarkers.Request(image=image_msg(img, 50.0)))
    assert ros.spin_until(future.done, 10.0) and future.result().success
    assert ros.spin_until(lambda: _diag(diag).get("frames_dropped") == str(len(bad)), 3.0), _diag(diag)
    err = capfd.readouterr().err
    assert err.count("a yuv422 (YUV 4:2:2) image needs an even width") == 1  # two identical errors: logged once, counted twice
    assert "Traceback" not in err


def test_node_survives_compressed_bombs_and_garbage_then_poses_a_good_frame(ros, capfd):
    img, truth = S.masking_scene(distance=0.45, angle=25, roll=-15, seed=1)
    node = ros.start(cfg_for("masking"), NodeOptions(image_transport="compressed"))
    pub = ros.publisher("image_raw/compressed", CompressedImage)
    pub_info = ros.publisher("camera_info", CameraInfo)
    poses = ros.listen("/imarker/poses", PoseArray)
    ros.connect()
    pub_info.publish(info_msg())
    assert ros.spin_until(lambda: node.intrinsics is not None)
    rng = np.random.default_rng(0)
    bad = [png_bomb(), bmp_bomb(), gif_bomb(), tiff_bomb(), jpeg_bomb(), rng.integers(0, 256, 500, dtype=np.uint8).tobytes(),
           b"", png_bomb()[:40], cv2.imencode(".png", img)[1].tobytes()[:300],
           cv2.imencode(".png", np.zeros((1, 1), np.uint8))[1].tobytes()]
    assert len(png_bomb()) < 100
    for k, data in enumerate(bad):
        pub.publish(compressed(data, 1.0 + k))
        assert ros.spin_until(lambda k=k: node.dropped == k + 1), f"bad message {k} was not dropped"
    ok, png = cv2.imencode(".png", img)
    pub.publish(compressed(png.tobytes(), 20.0))
    assert ros.spin_until(lambda: len(poses) >= 1, 10.0), "the good frame was not posed"
    assert_pose_matches(poses[-1].poses[0], truth)
    err = capfd.readouterr().err
    assert "claims 60000x60000" in err and "claims 20000x20000" in err and "Traceback" not in err


@pytest.mark.parametrize("name", sorted({"camera", "map.file", "reveal.spatial.rig"}))
def test_file_parameters_are_read_only_at_run_time(ros, tmp_path, name):
    assert name in READ_ONLY
    node = ros.start(cfg_for("masking"))
    secret = tmp_path / "credentials.yaml"
    secret.write_text("password: hunter2\n")
    for value in ("/nonexistent", str(secret)):
        (result,) = node.set_parameters([Parameter(name, value=value)])
        assert not result.successful and "read-only" in result.reason.lower()
    assert node.config.map.file is None and node.config.camera is None
    assert node.config.reveal.spatial.rig is None


def test_file_parameters_match_the_gui_read_only_keys():
    from imarker.gui.controls import path_keys

    assert set(path_keys()) <= READ_ONLY


@pytest.mark.parametrize("period", [1e-6, 0.0, 1e9])
def test_diagnostics_period_is_bounded(ros, period):
    with pytest.raises(ImarkerError, match="diagnostics_period_s"):
        ros.start(cfg_for("masking"), overrides={"diagnostics_period_s": period})
