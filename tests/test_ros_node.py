"""The ROS 2 node on localhost: simulated images + camera_info in, poses checked against ground truth.

Each test runs the node and a tester node in one private rclpy context (its own ROS_DOMAIN_ID,
discovery limited to localhost) with a single-threaded executor spun in short steps.
"""

from __future__ import annotations

import os
import time

import cv2
import numpy as np
import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

import rclpy  # noqa: E402
import scenes as S  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseArray, PoseStamped  # noqa: E402
from imarker_msgs.msg import MarkerDetectionArray  # noqa: E402
from imarker_msgs.srv import DetectMarkers  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from imarker.config import PipelineConfig, with_overrides  # noqa: E402
from imarker.pipeline import Pipeline  # noqa: E402
from imarker.ros.node import ImarkerNode  # noqa: E402
from imarker.rosmsg.params import NodeOptions  # noqa: E402
from imarker.types import Frame, ImarkerError  # noqa: E402

POS_TOL = 0.03  # fraction of the distance
ROT_TOL_DEG = 4.0


def _domain_id() -> int:
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    return 1 + (os.getpid() * 7 + int("".join(c for c in worker if c.isdigit()) or 0)) % 100


class Harness:
    """The node under test plus a tester node publishing inputs and recording outputs."""

    def __init__(self, ctx: rclpy.Context) -> None:
        self.ctx = ctx
        self.node: ImarkerNode | None = None
        self.tester = rclpy.create_node("tester", context=ctx)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.tester)
        self.received: dict[str, list] = {}
        self._pubs: dict[str, object] = {}
        self._subs: list = []

    def start(self, cfg: PipelineConfig, options: NodeOptions | None = None, overrides: dict | None = None) -> ImarkerNode:
        params = [Parameter(k, value=v) for k, v in (overrides or {}).items()]
        self.node = ImarkerNode(cfg, options or NodeOptions(), context=self.ctx, parameter_overrides=params)
        self.executor.add_node(self.node)
        return self.node

    def listen(self, topic: str, msg_type) -> list:
        out = self.received.setdefault(topic, [])
        self._subs.append(self.tester.create_subscription(msg_type, topic, out.append, 10))
        return out

    def publisher(self, topic: str, msg_type):
        if topic not in self._pubs:
            self._pubs[topic] = self.tester.create_publisher(msg_type, topic, 10)
        return self._pubs[topic]

    def spin_until(self, predicate, timeout: float = 5.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.02)
        return bool(predicate())

    def connect(self, timeout: float = 5.0) -> None:
        """Wait until every tester publisher and subscription is matched with the node."""
        ok = self.spin_until(
            lambda: all(p.get_subscription_count() > 0 for p in self._pubs.values())
            and all(s.get_publisher_count() > 0 for s in self._subs),
            timeout,
        )
        assert ok, "node and tester did not discover each other on localhost"

    def close(self) -> None:
        self.executor.shutdown()
        if self.node is not None:
            self.node.destroy_node()
        self.tester.destroy_node()


@pytest.fixture
def ros():
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=_domain_id())
    h = Harness(ctx)
    try:
        yield h
    finally:
        h.close()
        rclpy.shutdown(context=ctx)


def image_msg(img: np.ndarray, stamp: float, frame_id: str = "cam_optical", encoding: str | None = None) -> Image:
    msg = Image()
    sec, nsec = int(stamp), int(round((stamp - int(stamp)) * 1e9))
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
    msg.header.frame_id = frame_id
    if encoding == "rgb8":
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    msg.height, msg.width = img.shape[:2]
    msg.encoding = encoding or ("mono8" if img.ndim == 2 else "bgr8")
    msg.step = img.shape[1] * (1 if img.ndim == 2 else img.shape[2])
    msg.data = np.ascontiguousarray(img).tobytes()
    return msg


def info_msg(k=S.K, frame_id: str = "cam_optical", size: tuple[int, int] | None = None) -> CameraInfo:
    msg = CameraInfo()
    msg.header.frame_id = frame_id
    if size is not None:  # the same camera calibrated at another resolution
        k = k.scaled(*size)
    msg.width, msg.height = k.width, k.height
    msg.k = [float(v) for v in k.matrix.reshape(-1)]
    msg.d = [float(v) for v in k.distortion]
    msg.p = [float(v) for v in np.hstack([k.matrix, np.zeros((3, 1))]).reshape(-1)]
    msg.distortion_model = "plumb_bob"
    return msg


def assert_pose_matches(pose, truth) -> None:
    t = np.array([pose.position.x, pose.position.y, pose.position.z])
    dist = np.linalg.norm(truth.tvec)
    assert np.linalg.norm(t - truth.tvec) < POS_TOL * dist, (t, truth.tvec)
    q = np.array([pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w])
    r_found = cv2.Rodrigues(_quat_to_matrix(q))[0]
    r_rel = cv2.Rodrigues(cv2.Rodrigues(r_found)[0].T @ cv2.Rodrigues(np.asarray(truth.rvec, float))[0])[0]
    assert np.degrees(np.linalg.norm(r_rel)) < ROT_TOL_DEG


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def cfg_for(mode: str, **over) -> PipelineConfig:
    return with_overrides(PipelineConfig(), {"mode": mode, **over})


def send_single(ros: Harness, images: list[np.ndarray], encoding: str | None = None, stamp0: float = 100.0,
                info: CameraInfo | None = None, expect: int | None = None) -> list[PoseArray]:
    poses = ros.received.get("/imarker/poses") or ros.listen("/imarker/poses", PoseArray)
    pub_img = ros.publisher("image_raw", Image)
    pub_info = ros.publisher("camera_info", CameraInfo)
    ros.connect()
    pub_info.publish(info or info_msg())
    assert ros.spin_until(lambda: ros.node.intrinsics is not None), "camera_info not received"
    start = len(poses)
    for i, img in enumerate(images):
        pub_img.publish(image_msg(img, stamp0 + i / 30.0, encoding=encoding))
        assert ros.spin_until(lambda: len(poses) >= start + i + 1), f"no PoseArray for image {i}"
    return poses[start:]


@pytest.mark.parametrize("encoding", ["bgr8", "rgb8"])
def test_masking_node_publishes_ground_truth_pose_with_input_header(ros, encoding):
    img, truth = S.masking_scene(distance=0.45, angle=25, roll=-15, seed=1)
    ros.start(cfg_for("masking"))
    markers = ros.listen("/imarker/markers", MarkerArray)
    (out,) = send_single(ros, [img], encoding=encoding, stamp0=12.25)
    assert out.header.frame_id == "cam_optical"
    assert (out.header.stamp.sec, out.header.stamp.nanosec) == (12, 250_000_000)
    assert len(out.poses) == 1
    assert_pose_matches(out.poses[0], truth)
    assert ros.spin_until(lambda: len(markers) >= 1)
    cubes = [mk for mk in markers[-1].markers if mk.ns == "imarker"]
    labels = [mk for mk in markers[-1].markers if mk.ns == "imarker/labels"]
    assert [c.id for c in cubes] == [truth.id] and cubes[0].scale.x == pytest.approx(truth.size)
    assert labels[0].text == f"id {truth.id}"
    assert markers[-1].markers[0].action == 3  # DELETEALL clears last frame's markers


def test_thresholding_node_on_mono8_and_per_id_pose_topic(ros):
    img, truth = S.uv_scene(distance=0.45, angle=20, seed=2)
    ros.start(cfg_for("thresholding", **{"marker.ids": [truth.id]}))
    per_id = ros.listen(f"/imarker/marker_{truth.id}/pose", PoseStamped)
    (out,) = send_single(ros, [img])
    assert_pose_matches(out.poses[0], truth)
    assert ros.spin_until(lambda: len(per_id) == 1)
    assert per_id[0].header.frame_id == "cam_optical"
    assert_pose_matches(per_id[0].pose, truth)


def test_temporal_node_pairs_consecutive_frames_of_one_stream(ros):
    frames, truth = S.temporal_frames(n=5, distance=0.45, angle=25, seed=3)
    ros.start(cfg_for("temporal"))
    outs = send_single(ros, frames)
    assert len(outs) == 5 and outs[0].poses == []  # the first frame has no predecessor
    found = [o for o in outs[1:] if o.poses]
    assert len(found) >= 3
    for o in found:
        assert_pose_matches(o.poses[0], truth)


def test_spatial_node_pairs_left_right_by_approximate_time(ros):
    first, second, truth, _ = S.dual_pair(distance=0.45, angle=20, seed=4)
    ros.start(cfg_for("spatial"), NodeOptions(sync={"slop_s": 0.01, "queue_size": 5}))
    poses = ros.listen("/imarker/poses", PoseArray)
    pubs = {name: ros.publisher(name, t) for name, t in [("left/image_raw", Image), ("right/image_raw", Image),
                                                         ("left/camera_info", CameraInfo), ("right/camera_info", CameraInfo)]}
    ros.connect()
    pubs["left/camera_info"].publish(info_msg())
    pubs["right/camera_info"].publish(info_msg())
    assert ros.spin_until(lambda: ros.node.intrinsics is not None)
    pubs["right/image_raw"].publish(image_msg(second, 50.003))  # 3 ms apart: one pair
    ros.spin_until(lambda: False, timeout=0.2)
    pubs["left/image_raw"].publish(image_msg(first, 50.0))
    assert ros.spin_until(lambda: len(poses) == 1, timeout=20.0)  # spatial alignment is slow on a loaded machine
    assert poses[0].header.stamp.sec == 50
    assert_pose_matches(poses[0].poses[0], truth)
    pubs["left/image_raw"].publish(image_msg(first, 51.0))  # no partner within slop: nothing
    pubs["right/image_raw"].publish(image_msg(second, 51.5))
    ros.spin_until(lambda: False, timeout=0.3)
    assert len(poses) == 1


def test_parameter_change_takes_effect_on_next_frame_and_bad_value_is_rejected(ros):
    img, truth = S.masking_scene(distance=0.45, angle=10, seed=5)
    node = ros.start(cfg_for("masking"))
    (before,) = send_single(ros, [img])
    res = node.set_parameters([Parameter("marker.size", value=2 * truth.size)])
    assert res[0].successful
    (after,) = send_single(ros, [img], stamp0=200.0)
    assert after.poses[0].position.z == pytest.approx(2 * before.poses[0].position.z, rel=0.01)
    bad = node.set_parameters([Parameter("postprocess.blur_kernel", value=4)])
    assert not bad[0].successful and "odd" in bad[0].reason
    bad = node.set_parameters([Parameter("reveal.masking.color", value="plaid")])
    assert not bad[0].successful and "valid presets" in bad[0].reason
    bad = node.set_parameters([Parameter("mode", value="spatial")])
    assert not bad[0].successful and "restart" in bad[0].reason
    assert node.get_parameter("postprocess.blur_kernel").value == 0
    assert node.config.postprocess.blur_kernel == 0 and node.config.marker.size == 2 * truth.size


def test_unsupported_encoding_is_logged_and_node_keeps_running(ros):
    img, truth = S.masking_scene(distance=0.45, seed=6)
    node = ros.start(cfg_for("masking"))
    diag = ros.listen("/diagnostics", DiagnosticArray)
    _poses = ros.listen("/imarker/poses", PoseArray)  # a subscriber, as a consumer of the node would be
    pub = ros.publisher("image_raw", Image)
    ros.publisher("camera_info", CameraInfo)
    ros.connect()
    bad = image_msg(img, 1.0)
    bad.encoding = "32FC1"
    pub.publish(bad)
    assert ros.spin_until(lambda: node.errors == 1)
    assert "32FC1" in node.last_error and "not supported" in node.last_error
    (ok,) = send_single(ros, [img], stamp0=2.0)
    assert len(ok.poses) == 1
    assert ros.spin_until(lambda: any(kv.key == "errors_total" and kv.value == "1"
                                      for d in diag for s in d.status for kv in s.values), timeout=3.0)


def test_empty_frame_id_falls_back_to_camera_frame_and_zero_k_skips_pose(ros):
    img, _ = S.masking_scene(distance=0.45, seed=7)
    node = ros.start(cfg_for("masking"), overrides={"camera_frame": "fallback_cam"})
    poses = ros.listen("/imarker/poses", PoseArray)
    pub_img, pub_info = ros.publisher("image_raw", Image), ros.publisher("camera_info", CameraInfo)
    ros.connect()
    zero = info_msg()
    zero.k = [0.0] * 9
    pub_info.publish(zero)
    ros.spin_until(lambda: node.calibration.info_key is not None)
    pub_img.publish(image_msg(img, 3.0, frame_id=""))
    assert ros.spin_until(lambda: len(poses) == 1)
    assert poses[0].header.frame_id == "fallback_cam"
    assert poses[0].poses == [] and node.intrinsics is None


def test_debug_images_are_published_only_to_subscribers(ros):
    img, _ = S.masking_scene(distance=0.45, seed=8)
    ros.start(cfg_for("masking"))
    mask = ros.listen("/imarker/debug/revealed", Image)
    annotated = ros.listen("/imarker/debug/detections", Image)
    send_single(ros, [img])
    assert ros.spin_until(lambda: mask and annotated)
    assert (mask[0].encoding, mask[0].height, mask[0].width) == ("mono8", S.H, S.W)
    assert annotated[0].encoding == "bgr8" and annotated[0].header.frame_id == "cam_optical"
    assert ros.node.outputs.debug["raw"].get_subscription_count() == 0


def test_wrongly_typed_parameter_override_fails_start(ros):
    with pytest.raises(ImarkerError, match="marker.size"):
        ros.start(cfg_for("masking"), overrides={"marker.size": "big"})


def test_console_script_loads_exported_gui_params_through_ros_args_params_file(ros, tmp_path):
    """imarker-ros as a subprocess: the GUI's ROS export via --ros-args --params-file, remaps, and a
    -p override that wins over the file."""
    import signal
    import subprocess
    import sys

    from imarker.rosmsg.params import dump_ros_params

    # what the GUI's export writes beside its YAML (NAME.ros.yaml), loaded the way ros2 launch passes it
    params = tmp_path / "exported.ros.yaml"
    params.write_text(dump_ros_params(cfg_for("printed", **{"marker.size": 0.05, "reveal.thresholding.range": None})))
    cmd = [sys.executable, "-c", "import sys; from imarker.cli.ros import main; sys.exit(main())"]  # the console script
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros.ctx.get_domain_id()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.Popen(cmd + ["--ros-args", "-r", "__node:=sub_imarker", "--params-file", str(params),
                                   "-r", "image_raw:=/cam/image", "-p", "marker.size:=0.14"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        img, truth = S.printed_scene(distance=0.45, angle=20, seed=9)
        poses = ros.listen("/sub_imarker/poses", PoseArray)
        pub_img, pub_info = ros.publisher("/cam/image", Image), ros.publisher("camera_info", CameraInfo)
        ros.connect(timeout=20.0)
        # the subprocess needs a few seconds to import rclpy and start (longer on a loaded machine)
        end = time.monotonic() + 40.0
        while not any(p.poses for p in poses) and time.monotonic() < end and proc.poll() is None:
            pub_info.publish(info_msg())  # camera_info and image race in the node: repeat
            ros.spin_until(lambda: False, timeout=0.1)
            pub_img.publish(image_msg(img, 7.0))
            ros.spin_until(lambda: any(p.poses for p in poses), timeout=0.5)
        found = [p for p in poses if p.poses]
        if not found:
            proc.send_signal(signal.SIGINT)
            out, _ = proc.communicate(timeout=10)
            pytest.fail(f"no pose from the subprocess node (exit {proc.returncode}); its output:\n{out}")
        assert found[0].poses[0].position.z == pytest.approx(2 * truth.tvec[2], rel=0.03)  # 0.14 m = 2 x 0.07 m
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        # (on a fresh install the node may still be compiling a kernel, 15-25 s, and Ctrl-C waits for it)
        out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, out  # Ctrl-C, as for every other command
    assert "mode printed" in out and "/cam/image" in out


def test_ros_command_line_errors_exit_2(capsys, tmp_path):
    from imarker.cli.main import main

    cfg = tmp_path / "c.yaml"
    cfg.write_text("mode: printed\n")
    assert main(["ros", "--config", str(cfg), "--params-file", str(cfg)]) == 2
    assert "either --config or --params-file" in capsys.readouterr().err
    assert main(["ros", "--params-file", str(tmp_path / "missing.yaml")]) == 2
    assert "params file not found" in capsys.readouterr().err


# --- typed detections, geometry, parameters, transport, diagnostics, service (issue 13) ------------
def _diag_values(diag: list) -> list[dict]:
    return [dict({kv.key: kv.value for kv in st.values}, level=int.from_bytes(st.level, "little") if isinstance(st.level, bytes)
                 else int(st.level), message=st.message) for d in diag for st in d.status]


def test_detections_message_carries_ids_corners_and_poses_and_is_published_uncalibrated(ros):
    img, truth = S.masking_scene(distance=0.45, angle=25, roll=-15, seed=11)
    ros.start(cfg_for("masking"))
    dets = ros.listen("/imarker/detections", MarkerDetectionArray)
    send_single(ros, [img], stamp0=20.5)
    assert ros.spin_until(lambda: len(dets) >= 1)
    msg = dets[-1]
    assert msg.header.frame_id == "cam_optical" and (msg.header.stamp.sec, msg.header.stamp.nanosec) == (20, 500_000_000)
    assert msg.calibrated and msg.mode == "masking" and msg.skipped == ""
    (d,) = msg.detections
    (direct,) = Pipeline(cfg_for("masking"), intrinsics=S.K).process(Frame(img)).detections  # what the library says
    assert d.id == truth.id == direct.id and d.dictionary == "DICT_ARUCO_ORIGINAL"
    assert (d.mirrored, d.inverted) == (direct.mirrored, direct.inverted)
    corners = np.array([[c.x, c.y] for c in d.corners])
    assert S.corner_error(corners, truth.corners) < 1.5
    assert (d.centre.x, d.centre.y) == pytest.approx(tuple(truth.corners.mean(axis=0)), abs=1.5)
    assert d.size == pytest.approx(truth.size)
    (pose,) = d.pose
    assert_pose_matches(pose.pose, truth)
    assert 0 <= pose.reprojection_error_px < 1.0 and 0 <= pose.ambiguity <= 1.0
    # an uncalibrated camera: the same message, ids and corners, no pose
    zero = info_msg()
    zero.k = [0.0] * 9
    ros.publisher("camera_info", CameraInfo).publish(zero)
    assert ros.spin_until(lambda: ros.node.intrinsics is None)
    n = len(dets)
    ros.publisher("image_raw", Image).publish(image_msg(img, 21.0))
    assert ros.spin_until(lambda: len(dets) > n)
    assert not dets[-1].calibrated and [x.id for x in dets[-1].detections] == [truth.id]
    assert list(dets[-1].detections[0].pose) == []


def test_camera_info_size_mismatch_refuses_pose_and_exact_binning_scales_k(ros):
    img, truth = S.masking_scene(distance=0.45, angle=20, seed=12)
    node = ros.start(cfg_for("masking"))
    dets = ros.listen("/imarker/detections", MarkerDetectionArray)
    diag = ros.listen("/diagnostics", DiagnosticArray)
    # camera_info for 4x the image size (1024x768 calibration, 256x192-style binning): K scaled, pose right
    (out,) = send_single(ros, [img], info=info_msg(size=(4 * S.W, 4 * S.H)))
    assert_pose_matches(out.poses[0], truth)
    assert node.errors == 0
    # camera_info for a size that is no binning of the image: error, detections without pose
    pub_info = ros.publisher("camera_info", CameraInfo)
    pub_info.publish(info_msg(size=(S.W + 160, S.H + 120)))
    assert ros.spin_until(lambda: node.intrinsics is not None and node.intrinsics.width == S.W + 160)
    n = len(dets)
    ros.publisher("image_raw", Image).publish(image_msg(img, 31.0))
    assert ros.spin_until(lambda: len(dets) > n)
    assert [d.id for d in dets[-1].detections] == [truth.id] and list(dets[-1].detections[0].pose) == []
    assert not dets[-1].calibrated
    assert node.errors == 1 and "800x600" in node.last_error and "640x480" in node.last_error
    assert ros.spin_until(lambda: any(v["level"] == 2 and "800x600" in v["message"] for v in _diag_values(diag)), 3.0)


def test_parameter_descriptors_carry_ranges_read_only_and_accept_integers_for_floats(ros):
    node = ros.start(cfg_for("masking"), overrides={"marker.size": 1})  # -p marker.size:=1 is an integer
    assert node.config.marker.size == 1.0 and node.get_parameter("marker.size").value == 1.0
    size = node.describe_parameter("marker.size")
    assert size.floating_point_range[0].from_value == 0.0 and not size.read_only
    history = node.describe_parameter("reveal.temporal.history")
    assert (history.integer_range[0].from_value, history.integer_range[0].to_value) == (2, 256)
    assert node.describe_parameter("qos_profile").read_only
    assert node.set_parameters([Parameter("marker.size", value=2)])[0].successful  # ros2 param set ... 2
    assert node.config.marker.size == 2.0
    assert not node.set_parameters([Parameter("reveal.temporal.history", value=1)])[0].successful  # below the range


def test_negative_marker_size_override_is_refused_with_the_parameter_name(ros):
    with pytest.raises(ImarkerError, match=r"marker.size must be a double in \[0.0, 1000.0\], got -1"):
        ros.start(cfg_for("masking"), overrides={"marker.size": -1})


def test_compressed_transport_follows_the_remapped_image_topic(ros):
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CompressedImage

    from imarker.rosmsg.convert import compress_image

    img, truth = S.masking_scene(distance=0.45, seed=13)
    node = ImarkerNode(cfg_for("masking"), NodeOptions(image_transport="compressed"), context=ros.ctx,
                       cli_args=["--ros-args", "-r", "image_raw:=/cam/image_raw", "-r", "camera_info:=/cam/camera_info"])
    ros.node = node
    ros.executor.add_node(node)
    assert [s.topic_name for s in node.inputs.image_subscriptions] == ["/cam/image_raw/compressed"]
    dets = ros.listen("/imarker/detections", MarkerDetectionArray)
    # a best-effort publisher (sensor_data, as many drivers): qos_profile auto follows it
    pub = ros.tester.create_publisher(CompressedImage, "/cam/image_raw/compressed", qos_profile_sensor_data)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0 and dets is not None, 10.0)
    fmt, data = compress_image(img, "png")
    msg = CompressedImage(format=fmt, data=data)
    msg.header.frame_id = "cam"
    assert ros.spin_until(lambda: (pub.publish(msg), len(dets) > 0)[1], 10.0)
    assert [d.id for d in dets[-1].detections] == [truth.id] and node.inputs.best_effort


def test_bag_time_latency_uses_the_node_clock(ros):
    from rosgraph_msgs.msg import Clock

    img, _ = S.masking_scene(distance=0.45, seed=14)
    node = ros.start(cfg_for("masking"), overrides={"use_sim_time": True, "diagnostics_period_s": 0.5})
    diag = ros.listen("/diagnostics", DiagnosticArray)
    clock = ros.publisher("/clock", Clock)
    ros.connect()

    def tick(t: float) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = int(t), int(round((t % 1) * 1e9))
        clock.publish(msg)

    tick(1000.0)
    assert ros.spin_until(lambda: node.get_clock().now().nanoseconds > 0)
    pub_img = ros.publisher("image_raw", Image)
    ros.publisher("camera_info", CameraInfo).publish(info_msg())
    ros.connect()
    pub_img.publish(image_msg(img, 999.95))  # a bag frame stamped 50 ms before the played clock
    assert ros.spin_until(lambda: node.frames == 1)
    for i in range(1, 12):  # the diagnostics timer runs on the sim clock
        tick(1000.0 + 0.1 * i)
        ros.spin_until(lambda: False, timeout=0.05)
    values = [v for v in _diag_values(diag) if v["latency_ms"] != "n/a"]
    assert values, _diag_values(diag)
    assert 0.0 <= float(values[0]["latency_ms"]) < 200.0
    assert values[0]["clock"] == "sim (/clock)"


def test_diagnostics_level_follows_errors_last_error_clears_and_distinct_errors_log_once(ros, capfd):
    img, _ = S.masking_scene(distance=0.45, seed=15)
    node = ros.start(cfg_for("masking"), overrides={"diagnostics_period_s": 0.3})
    diag = ros.listen("/diagnostics", DiagnosticArray)
    pub = ros.publisher("image_raw", Image)
    ros.publisher("camera_info", CameraInfo)
    ros.connect()
    for encoding in ("32FC1", "32FC1", "64FC1"):
        bad = image_msg(img, 1.0)
        bad.encoding = encoding
        pub.publish(bad)
    assert ros.spin_until(lambda: node.errors == 3)
    assert ros.spin_until(lambda: any(v["level"] == 2 and "64FC1" in v["message"] for v in _diag_values(diag)), 3.0)
    send_single(ros, [img], stamp0=time.time())  # a live camera's stamp (a stale one would warn)
    assert node.last_error == ""
    n = len(diag)
    assert ros.spin_until(lambda: len(diag) > n, 3.0)
    last = _diag_values(diag)[n]  # the first report after a good frame
    assert (last["level"], last["last_error"], last["errors_total"]) == (0, "", "3"), last
    assert last["stream_tracking"] == "stream tracking on (auto: ROS topic)"  # a topic is a stream
    err = capfd.readouterr().err
    assert err.count("'32FC1' is not supported") == 1 and err.count("'64FC1' is not supported") == 1


def test_detect_service_answers_with_detections_and_refuses_a_bad_image(ros):
    img, truth = S.masking_scene(distance=0.45, angle=15, seed=16)
    ros.start(cfg_for("masking"))
    client = ros.tester.create_client(DetectMarkers, "/imarker/detect")
    assert ros.spin_until(client.service_is_ready, 10.0)
    req = DetectMarkers.Request(image=image_msg(img, 5.0), camera_info=info_msg())
    future = client.call_async(req)
    assert ros.spin_until(future.done, 10.0)
    res = future.result()
    assert res.success, res.message
    assert res.detections.header.frame_id == "cam_optical" and res.detections.calibrated
    (d,) = res.detections.detections
    assert d.id == truth.id
    assert_pose_matches(d.pose[0].pose, truth)
    bad = image_msg(img, 6.0)
    bad.encoding = "32FC1"
    future = client.call_async(DetectMarkers.Request(image=bad))
    assert ros.spin_until(future.done, 10.0)
    assert not future.result().success and "32FC1" in future.result().message


def test_bad_ros_arguments_and_out_of_range_override_give_one_error_line(capfd, monkeypatch):
    from imarker.cli.main import main

    monkeypatch.setenv("ROS_DOMAIN_ID", str(_domain_id()))
    assert main(["ros", "--ros-args", "-p", "marker.size"]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ROS arguments") and "-p marker.size" in err[0], err
    assert main(["ros", "--ros-args", "-p", "marker.size:=-1"]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert err == ["error: parameter marker.size must be a double in [0.0, 1000.0], got -1.0"], err


def test_node_publishes_one_pose_per_bundle_of_the_map(ros, tmp_path):
    """map.file with a one-member bundle: ~/bundle_<name>/pose carries the member's true pose."""
    import yaml

    img, truth = S.masking_scene(distance=0.45, angle=25, roll=-15, seed=1)
    layout = tmp_path / "map.yaml"
    layout.write_text(yaml.safe_dump({"bundles": [{"name": "pad", "frame": "pad_frame",
                                                   "layout": [{"id": int(truth.id), "size": float(truth.size)}]}]}))
    ros.start(cfg_for("masking", **{"map.file": str(layout), "marker.size": float(truth.size)}))
    send_single(ros, [img])  # the first bundle seen creates its publisher
    got = ros.listen("/imarker/bundle_pad/pose", PoseStamped)
    assert ros.spin_until(lambda: ros._subs[-1].get_publisher_count() > 0, 10.0), "no ~/bundle_pad/pose publisher"
    ros.publisher("image_raw", Image).publish(image_msg(img, 101.0))
    assert ros.spin_until(lambda: len(got) >= 1, 10.0)
    assert got[0].header.frame_id == "cam_optical"
    assert_pose_matches(got[0].pose, truth)


def test_detections_message_carries_decode_confidence_and_the_bundle_pose(ros, tmp_path):
    """A simulated 4-member plane bundle: every marker with its id, corners, pose, hamming 0 and a high
    margin; the bundle with its members and its true pose in the same message."""
    from types import SimpleNamespace

    import yaml

    from imarker.sim import render_frame
    from imarker.sim.scene import bundle_layout, bundle_pose_of, make_bundle_scene

    kw = dict(markers=4, size=0.05, spacing=1.6)
    scene = make_bundle_scene("plane", setup="printed", width=320, height=240, distance=0.45, angle=15, **kw)
    img, ft = render_frame(scene, rng=2)
    layout = dict(bundle_layout("plane", **kw), name="pad", frame="pad_frame")
    (tmp_path / "map.yaml").write_text(yaml.safe_dump({"bundles": [layout]}))
    t_bundle = bundle_pose_of(scene, layout)
    ros.start(cfg_for("printed", **{"map.file": str(tmp_path / "map.yaml"), "marker.size": 0.05}))
    dets = ros.listen("/imarker/detections", MarkerDetectionArray)
    send_single(ros, [img], info=info_msg(scene.camera.intrinsics()))
    assert ros.spin_until(lambda: len(dets) >= 1, 10.0)
    msg = dets[-1]
    truth = {t.id: t for t in ft.markers}
    assert sorted(d.id for d in msg.detections) == sorted(truth) == sorted(e["id"] for e in layout["layout"])
    for d in msg.detections:
        assert d.hamming == 0 and 0.5 < d.decision_margin <= 1.0, (d.id, d.hamming, d.decision_margin)
        assert S.corner_error(np.array([[c.x, c.y] for c in d.corners]), truth[d.id].corners) < 1.0
        assert_pose_matches(d.pose[0].pose, truth[d.id])
    (b,) = msg.bundles
    assert (b.name, b.frame, sorted(b.members), list(b.rejected)) == ("pad", "pad_frame", sorted(truth), [])
    assert_pose_matches(b.pose.pose, SimpleNamespace(tvec=t_bundle[:3, 3], rvec=cv2.Rodrigues(t_bundle[:3, :3])[0].reshape(3)))
    assert 0 <= b.pose.reprojection_error_px < 1.0 and len(b.tracked_pose) == 0
    cov = np.asarray(b.covariance).reshape(6, 6)
    assert np.all(np.isfinite(cov)) and np.all(np.diag(cov) > 0)


# --- first contact (issue 25) ------------------------------------------------------------------------
def test_unknown_p_parameter_is_refused_like_an_unknown_params_file_key(ros):
    with pytest.raises(ImarkerError, match=r"unknown parameter 'marker.sise'; did you mean marker.size"):
        ros.start(cfg_for("masking"), overrides={"marker.sise": 0.05})
    with pytest.raises(ImarkerError, match=r"unknown parameter 'family'; apriltag_ros' parameter names need -p preset:=apriltag_ros"):
        ros.start(cfg_for("masking"), overrides={"family": "36h11"})


def test_unknown_p_parameter_exits_2_with_one_error_line(capfd, monkeypatch):
    from imarker.cli.main import main

    monkeypatch.setenv("ROS_DOMAIN_ID", str(_domain_id()))
    assert main(["ros", "--ros-args", "-p", "marker.sise:=0.05"]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown parameter 'marker.sise'" in err[0], err


def test_the_node_prepares_the_kernels_before_it_subscribes_and_logs_the_time(ros, monkeypatch):
    """A first run compiles the kernels in the constructor (its notice on the node's log), not in
    the first image's callback; the start line says how long it took."""
    order = []

    def slow_prepare(announce):
        order.append("prepare")
        announce("compiling")
        return 2.0

    import imarker.ros.node as node_module

    real_inputs = node_module.ImageInputs
    monkeypatch.setattr(node_module, "prepare", slow_prepare)
    monkeypatch.setattr(node_module, "ImageInputs", lambda *a, **k: (order.append("subscriptions"), real_inputs(*a, **k))[1])
    logged = []
    monkeypatch.setattr("rclpy.impl.rcutils_logger.RcutilsLogger.info", lambda self, msg, *a, **k: logged.append(msg))
    node = ros.start(cfg_for("masking"))
    assert order == ["prepare", "subscriptions"] and node.inputs.image_subscriptions
    assert "compiling" in logged
    assert any("kernels compiled or loaded in 2 s" in m for m in logged)
