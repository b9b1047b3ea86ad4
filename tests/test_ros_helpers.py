"""The ROS front end's pure helpers: image conversion, pairing, parameters, message builders (no rclpy)."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import yaml
from rosbags.typesys import Stores, get_typestore

from imarker.cli.ros import split_ros_args
from imarker.config import PipelineConfig, with_overrides
from imarker.geometry import rvec_to_quaternion
from imarker.pairing import TimestampPairer
from imarker.rosmsg import messages as m
from imarker.rosmsg.calibration import NodeCalibration, image_geometry
from imarker.rosmsg.convert import (
    compress_image,
    compressed_to_numpy,
    image_fields,
    image_to_numpy,
    seconds_to_stamp,
    stamp_to_seconds,
)
from imarker.rosmsg.params import (
    NodeOptions,
    apply_parameters,
    coerce_value,
    dump_ros_params,
    is_ros_params,
    load_params_file,
    parameter_specs,
    parse_ros_params,
    unknown_parameters,
)
from imarker.types import (
    CameraIntrinsics,
    Detection,
    FrameResult,
    ImarkerError,
    Pose,
    StageTimings,
)

RNG = np.random.default_rng(0)
BGR = RNG.integers(0, 256, (5, 7, 3), dtype=np.uint8)
GREY = RNG.integers(0, 256, (5, 7), dtype=np.uint8)


def msg(data: bytes, h, w, enc, step, big=0):
    return SimpleNamespace(data=data, height=h, width=w, encoding=enc, step=step, is_bigendian=big)


# --- convert ---------------------------------------------------------------------------------
@pytest.mark.parametrize("enc,make", [
    ("bgr8", lambda: BGR), ("rgb8", lambda: cv2.cvtColor(BGR, cv2.COLOR_BGR2RGB)),
    ("bgra8", lambda: cv2.cvtColor(BGR, cv2.COLOR_BGR2BGRA)), ("rgba8", lambda: cv2.cvtColor(BGR, cv2.COLOR_BGR2RGBA)),
])
def test_colour_encodings_decode_to_bgr(enc, make):
    raw = make()
    out = image_to_numpy(msg(raw.tobytes(), 5, 7, enc, 7 * raw.shape[2]))
    assert out.dtype == np.uint8 and np.array_equal(out, BGR)


def test_mono8_with_row_padding_and_mono16_both_endians():
    padded = np.zeros((5, 8), np.uint8)
    padded[:, :7] = GREY
    assert np.array_equal(image_to_numpy(msg(padded.tobytes(), 5, 7, "mono8", 8)), GREY)
    wide = GREY.astype(np.uint16) * 256 + 17
    assert np.array_equal(image_to_numpy(msg(wide.astype("<u2").tobytes(), 5, 7, "mono16", 14)), GREY)
    assert np.array_equal(image_to_numpy(msg(wide.astype(">u2").tobytes(), 5, 7, "mono16", 14, big=1)), GREY)


def test_yuv422_uyvy_and_yuyv_decode_like_opencv():
    yuv = RNG.integers(16, 236, (4, 6, 2), dtype=np.uint8)
    for enc, code in (("yuv422", cv2.COLOR_YUV2BGR_UYVY), ("yuyv", cv2.COLOR_YUV2BGR_YUY2)):
        out = image_to_numpy(msg(yuv.tobytes(), 4, 6, enc, 12))
        assert np.array_equal(out, cv2.cvtColor(yuv, code))


def test_unsupported_encoding_and_short_buffer_raise():
    with pytest.raises(ImarkerError, match="'32FC1' is not supported; use one of mono8"):
        image_to_numpy(msg(b"\0" * 140, 5, 7, "32FC1", 28))
    with pytest.raises(ImarkerError, match="does not match its header"):
        image_to_numpy(msg(b"\0" * 10, 5, 7, "bgr8", 21))
    assert image_to_numpy(msg(b"", 0, 0, "bgr8", 0)).shape == (0, 0, 3)  # legal, empty


def test_image_fields_round_trip_and_errors():
    for arr in (BGR, GREY):
        f = image_fields(arr)
        assert np.array_equal(image_to_numpy(SimpleNamespace(**f)), arr)
    assert image_fields(GREY)["encoding"] == "mono8" and image_fields(BGR)["step"] == 21
    with pytest.raises(ImarkerError, match="uint8"):
        image_fields(GREY.astype(np.float32))
    with pytest.raises(ImarkerError, match="does not fit"):
        image_fields(GREY, "bgr8")


def test_compressed_png_is_lossless_and_depth_is_refused():
    fmt, data = compress_image(BGR, "png")
    assert fmt == "bgr8; png compressed bgr8"
    assert np.array_equal(compressed_to_numpy(SimpleNamespace(format=fmt, data=data)), BGR)
    rgb_fmt, rgb = "rgb8; png compressed bgr8", cv2.imencode(".png", cv2.cvtColor(BGR, cv2.COLOR_BGR2RGB))[1].tobytes()
    assert np.array_equal(compressed_to_numpy(SimpleNamespace(format=rgb_fmt, data=rgb)), BGR)
    with pytest.raises(ImarkerError, match="depth image"):
        compressed_to_numpy(SimpleNamespace(format="16UC1; compressedDepth", data=data))
    with pytest.raises(ImarkerError, match="could not be decoded"):
        compressed_to_numpy(SimpleNamespace(format="jpeg", data=b"xx"))
    with pytest.raises(ImarkerError, match="'jpeg' or 'png'"):
        compress_image(BGR, "gif")


def test_stamps_and_quaternions_against_known_rotations():
    assert seconds_to_stamp(12.25) == (12, 250_000_000)
    assert stamp_to_seconds(SimpleNamespace(sec=3, nanosec=500_000_000)) == pytest.approx(3.5)
    assert rvec_to_quaternion(np.zeros(3)).tolist() == [0.0, 0.0, 0.0, 1.0]
    x, y, z, w = rvec_to_quaternion(np.array([0.0, 0.0, np.pi / 2]))
    assert (x, y, z, w) == pytest.approx((0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)))
    q = rvec_to_quaternion(np.array([np.pi, 0, 0]))
    assert tuple(q) == pytest.approx((1, 0, 0, 0), abs=1e-9)


# --- sync ------------------------------------------------------------------------------------
def test_pairer_pairs_closest_within_slop_and_drops_stale():
    p = TimestampPairer(slop_s=0.01, queue_size=3)
    assert p.push(0, 1.000, "L1") is None
    assert p.push(0, 1.100, "L2") is None
    assert p.push(1, 1.104, "R2") == ("L2", "R2")  # L1 can no longer pair: dropped
    assert p.pending() == (0, 0) and p.dropped == [1, 0]
    assert p.push(1, 2.0, "R3") is None
    assert p.push(0, 2.5, "L4") is None  # 0.5 s apart: no pair
    assert p.pending() == (1, 1)


def test_pairer_queue_is_bounded_and_validates():
    p = TimestampPairer(slop_s=0.001, queue_size=2)
    for i in range(5):
        p.push(0, float(i), i)
    assert p.pending() == (2, 0) and p.dropped == [3, 0]
    assert p.push(1, 4.0005, "R") == (4, "R")
    with pytest.raises(ImarkerError, match="slop_s must be > 0"):
        TimestampPairer(slop_s=0)
    with pytest.raises(ImarkerError, match="queue_size must be an integer >= 1"):
        TimestampPairer(queue_size=0)
    with pytest.raises(ImarkerError, match="side must be 0"):
        p.push(2, 0.0, None)


# --- params ----------------------------------------------------------------------------------
def test_every_config_leaf_has_a_ros_parameter_with_the_dotted_name():
    specs = {s.name: s for s in parameter_specs(PipelineConfig(), NodeOptions())}
    for name in ("mode", "marker.dictionary", "marker.size", "marker.ids", "marker.sizes", "marker.frames",
                 "reveal.masking.color", "reveal.thresholding.range", "postprocess.blur_kernel", "postprocess.roi",
                 "image_transport", "qos_profile", "image_is_rectified", "publish_tf", "camera_frame",
                 "sync.slop_s", "sync.queue_size"):
        assert name in specs, name
    assert specs["marker.size"].kind == "double" and specs["marker.ids"].kind == "integer_array"
    assert specs["camera"].value == "" and specs["reveal.thresholding.range"].value == []
    assert specs["image_transport"].read_only and not specs["marker.size"].read_only


def test_ros_encodings_round_trip_through_the_config():
    changes = {"marker.sizes": ["3:0.05", "7:0.1"], "marker.frames": ["3:dock"], "postprocess.roi": [10, 20, 5],
               "reveal.thresholding.range": [0, 90], "camera": "", "mode": "thresholding", "sync.slop_s": 0.05}
    cfg, opts = apply_parameters(PipelineConfig(), NodeOptions(), changes)
    assert cfg.marker.sizes == {3: 0.05, 7: 0.1} and cfg.marker.frames == {3: "dock"}
    assert cfg.postprocess.roi.shape == "circle" and cfg.postprocess.roi.radius == 5
    assert cfg.reveal.thresholding.range == (0, 90) and cfg.camera is None and opts.sync.slop_s == 0.05
    specs = {s.name: s.value for s in parameter_specs(cfg, opts)}
    assert specs["marker.sizes"] == ["3:0.05", "7:0.1"] and specs["postprocess.roi"] == [10, 20, 5]
    again, _ = apply_parameters(PipelineConfig(), NodeOptions(), {k: specs[k] for k in changes})
    assert again == cfg


@pytest.mark.parametrize("changes,match", [
    ({"marker.sizes": ["3=0.05"]}, '"id:value" strings'),
    ({"postprocess.roi": [1, 2]}, r"\[x, y, w, h\]"),
    ({"postprocess.blur_kernel": 4}, "odd"),
    ({"marker.sise": 0.1}, "unknown parameter 'marker.sise'; parameters in marker: marker.dictionary"),
    ({"qos_profile": "fast"}, "qos_profile"),
    ({"sync.slop_s": -1.0}, "slop_s"),
])
def test_bad_parameters_are_rejected_with_a_reason(changes, match):
    with pytest.raises(ImarkerError, match=match):
        apply_parameters(PipelineConfig(), NodeOptions(), changes)


def test_params_file_accepts_cli_yaml_and_ros_params(tmp_path):
    cli = tmp_path / "cli.yaml"
    cli.write_text(yaml.safe_dump({"mode": "temporal", "marker": {"size": 0.1, "sizes": {3: 0.05}}}))
    cfg, opts = load_params_file(cli)
    assert cfg.mode.value == "temporal" and cfg.marker.sizes == {3: 0.05} and opts == NodeOptions()
    ros = tmp_path / "ros.yaml"
    ros.write_text(yaml.safe_dump({"imarker": {"ros__parameters": {
        "mode": "thresholding", "publish_tf": False, "marker": {"size": 0.05, "sizes": ["4:0.2"]}, "sync": {"slop_s": 0.03}}}}))
    cfg, opts = load_params_file(ros)
    assert cfg.mode.value == "thresholding" and cfg.marker.size == 0.05 and cfg.marker.sizes == {4: 0.2}
    assert not opts.publish_tf and opts.sync.slop_s == 0.03
    with pytest.raises(ImarkerError, match=r"no section for node 'other' \(sections: imarker\)"):
        load_params_file(ros, node_name="other")
    with pytest.raises(ImarkerError, match="params file not found"):
        load_params_file(tmp_path / "missing.yaml")


# --- messages --------------------------------------------------------------------------------
def _detection(marker_id=7, z=0.5):
    pose = Pose(rvec=np.array([np.pi, 0, 0]), tvec=np.array([0.01, -0.02, z]), reprojection_error_px=0.1, ambiguity=0.0)
    return Detection(marker_id, np.zeros((4, 2), np.float32), "DICT_ARUCO_ORIGINAL", pose=pose)


def test_rosbags_factory_fills_unset_fields_and_serializes():
    ts = get_typestore(Stores.ROS2_KILTED)
    make = m.rosbags_factory(ts)
    cfg = with_overrides(PipelineConfig(), {"marker.sizes": {7: 0.1}, "marker.frames": {7: "dock"}})
    hdr = m.header(make, 4.5, "cam")
    arr = m.marker_array(make, hdr, [_detection(), Detection(9, np.zeros((4, 2), np.float32), "x")], cfg.marker)
    assert [(x.ns, x.id) for x in arr.markers] == [("", 0), ("imarker", 7), ("imarker/labels", 7)]  # unposed id 9 left out
    assert arr.markers[1].scale.x == 0.1 and arr.markers[1].mesh_resource == ""
    assert len(ts.serialize_cdr(arr, "visualization_msgs/msg/MarkerArray")) > 0
    (tf,) = m.transforms(make, hdr, [_detection()], cfg.marker)
    assert tf.child_frame_id == "dock" and tf.transform.rotation.x == pytest.approx(1.0)
    img = m.image_msg(make, hdr, GREY)
    assert img.data.dtype == np.uint8 and img.step == 7
    with pytest.raises(ImarkerError, match="has no field"):
        make("std_msgs/msg/Header", bogus=1)
    with pytest.raises(ImarkerError, match="not in the rosbags typestore"):
        make("nope_msgs/msg/Nope")
    with pytest.raises(ImarkerError, match="has no pose"):
        m.pose_stamped(make, hdr, Detection(1, np.zeros((4, 2), np.float32), "x"))


# --- issue 13: ranges, ROS params files, command line, geometry, typed detections ------------------
def test_numeric_parameters_carry_the_model_bounds():
    specs = {s.name: s for s in parameter_specs(PipelineConfig(), NodeOptions())}
    assert (specs["marker.size"].min, specs["marker.size"].max) == (0.0, 1000.0)  # gt=0: the model rejects 0 itself
    assert (specs["reveal.temporal.history"].min, specs["reveal.temporal.history"].max) == (2, 256)
    assert (specs["sync.queue_size"].min, specs["sync.queue_size"].max) == (1, 1000)
    assert specs["mode"].min is None and specs["marker.ids"].max is None


def test_integers_given_for_floats_are_accepted():
    specs = {s.name: s for s in parameter_specs(PipelineConfig(), NodeOptions())}
    assert coerce_value(specs["marker.size"], 1) == 1.0 and isinstance(coerce_value(specs["marker.size"], 1), float)
    assert coerce_value(specs["marker.size"], True) is True  # a bool is no number: rejected later
    assert coerce_value(specs["postprocess.blur_kernel"], 3) == 3
    cfg, opts = parse_ros_params({"/**": {"ros__parameters": {"marker": {"size": 1}, "sync": {"slop_s": 1}}}})
    assert cfg.marker.size == 1.0 and opts.sync.slop_s == 1.0


def test_ros_params_export_round_trips_config_and_node_options(tmp_path):
    cfg = with_overrides(PipelineConfig(), {"mode": "thresholding", "marker.size": 0.05, "marker.sizes": {3: 0.1},
                                            "reveal.thresholding.range": [0, 90], "postprocess.blur_kernel": 5})
    opts = NodeOptions(publish_tf=False, output_frame="base_link")
    text = dump_ros_params(cfg, opts)
    data = yaml.safe_load(text)
    assert is_ros_params(data) and data["/**"]["ros__parameters"]["marker"]["sizes"] == ["3:0.1"]
    assert "qos_profile" not in data["/**"]["ros__parameters"]  # read-only defaults are left out
    path = tmp_path / "exported.yaml"
    path.write_text(text)
    again, again_opts = load_params_file(path)
    assert again == cfg and again_opts == opts
    only_cfg = yaml.safe_load(dump_ros_params(cfg))["/**"]["ros__parameters"]
    assert "publish_tf" not in only_cfg and only_cfg["mode"] == "thresholding"


def test_ros_params_sections_follow_node_name_and_namespace():
    data = {"/**": {"ros__parameters": {"marker": {"size": 0.2}}},
            "/front/cam_markers": {"ros__parameters": {"mode": "printed"}}}
    cfg, _ = parse_ros_params(data, "cam_markers", "/front")
    assert cfg.marker.size == 0.2 and cfg.mode.value == "printed"
    cfg, _ = parse_ros_params(data, "imarker")
    assert cfg.mode.value == "masking"


@pytest.mark.parametrize("data,match", [
    ({"imarker": {"ros__parameters": {"marker": {"size": "big"}}}}, "params: .*marker.size"),
    ({"imarker": {"ros__parameters": {"marker": {"sise": 1}}}}, "unknown parameter 'marker.sise'"),
    ({"other": {"ros__parameters": {}}}, r"no section for node 'imarker' \(sections: other\)"),
    ({"imarker": {"ros__parameters": [1, 2]}}, "must be a mapping"),
    ({"mode": "masking"}, "not a ROS params file"),
])
def test_malformed_ros_params_are_refused_with_a_reason(data, match):
    with pytest.raises(ImarkerError, match=match):
        parse_ros_params(data)


def test_ros_args_give_params_files_to_imarker_and_the_rest_to_rcl():
    rcl, files, node, ns = split_ros_args(["-r", "__node:=front", "--params-file", "a.yaml", "-p", "marker.size:=1",
                                           "-r", "__ns:=/robot", "--params-file", "b.yaml"])
    assert rcl == ["-r", "__node:=front", "-p", "marker.size:=1", "-r", "__ns:=/robot"]
    assert files == ["a.yaml", "b.yaml"] and (node, ns) == ("front", "/robot")
    with pytest.raises(ImarkerError, match="--params-file needs a FILE"):
        split_ros_args(["--params-file"])


def test_malformed_params_file_gives_one_error_line_and_exit_2(tmp_path, capsys):
    from imarker.cli.main import main

    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    marker: {size: -1}\n")
    assert main(["ros", "--ros-args", "--params-file", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: params file") and "marker.size" in err[0]
    broken = tmp_path / "broken.yaml"
    broken.write_text("/**: {ros__parameters: [\n")
    assert main(["ros", "--ros-args", "--params-file", str(broken)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not valid YAML" in err[0]


def test_image_geometry_accepts_equal_and_binned_sizes_and_refuses_others():
    calib = CameraIntrinsics.from_fov(1024, 768, 60.0)
    assert image_geometry(calib, 1024, 768) == (calib, "")
    binned, note = image_geometry(calib, 256, 192)
    assert note.startswith("info: ") and "4x4 binning" in note
    assert binned.fx == pytest.approx(calib.fx / 4) and (binned.width, binned.height) == (256, 192)
    none, note = image_geometry(calib, 300, 200)
    assert none is None and note.startswith("error: ") and "300x200" in note and "1024x768" in note
    assert image_geometry(None, 10, 10) == (None, "")
    unknown = CameraIntrinsics(calib.matrix, np.zeros(5), 0, 0)
    assert image_geometry(unknown, 300, 200) == (unknown, "")


def test_node_calibration_prefers_calibrated_camera_info_over_the_file_and_fits_each_size_once():
    file = CameraIntrinsics.from_fov(1024, 768, 60.0)
    cal = NodeCalibration(file)
    assert cal.intrinsics is file and cal.info_key is None
    assert cal.fitted(1024, 768) == (file, "")
    half, note = cal.fitted(512, 384)
    assert note.startswith("info: ") and half.fx == pytest.approx(file.fx / 2)
    assert cal.fitted(512, 384) == (half, "")  # the binning note is said once per size and calibration
    assert cal.fitted(300, 200)[1].startswith("error: ") and cal.fitted(300, 200)[1].startswith("error: ")
    k = [800.0, 0, 320, 0, 800, 240, 0, 0, 1]
    p = [700.0, 0, 300, 0, 0, 700, 250, 0, 0, 0, 1, 0]
    assert cal.camera_info(k, [0.1, 0, 0, 0, 0], p, 640, 480, rectified=False) == "calibrated"
    assert cal.intrinsics.fx == 800.0 and cal.intrinsics.distortion[0] == pytest.approx(0.1)
    assert cal.camera_info(k, [0.1, 0, 0, 0, 0], p, 640, 480, rectified=False) == "unchanged"
    assert cal.camera_info(k, [0.1, 0, 0, 0, 0], p, 640, 480, rectified=True) == "calibrated"
    assert cal.intrinsics.fx == 700.0 and not np.any(cal.intrinsics.distortion)
    assert cal.camera_info([0.0] * 9, [], [0.0] * 12, 640, 480, rectified=False) == "uncalibrated"
    assert cal.intrinsics is file  # an uncalibrated camera_info falls back to the file's calibration
    with pytest.raises(ImarkerError):
        cal.camera_info([800.0, 0, 320, 0, -800, 240, 0, 0, 1], [], [0.0] * 12, 640, 480, rectified=False)
    assert cal.intrinsics is file
    cal.set_file(None)
    assert cal.intrinsics is None and cal.fitted(640, 480) == (None, "")


def test_error_log_counts_every_error_and_logs_each_text_and_warning_once():
    from imarker.rosmsg.diagnostics import DiagnosticsWindow, ErrorLog

    lines: list[tuple[str, str]] = []
    logger = SimpleNamespace(error=lambda t: lines.append(("error", t)), warning=lambda t: lines.append(("warning", t)))
    window = DiagnosticsWindow()
    log = ErrorLog(logger, window)
    for text in ("bad image", "bad image", "other"):
        log.error(text)
    log.warn_once("tf", "no tf")
    log.warn_once("tf", "no tf, again")
    assert window.errors == 3 and window.last_error == "other"
    assert [kind for kind, _ in lines] == ["error", "error", "warning"]
    assert lines[0][1].startswith("bad image (repeats are counted") and lines[2] == ("warning", "no tf")


def test_parameter_changes_refuse_switching_single_and_dual_vision_and_apply_apriltag_names():
    from imarker.rosmsg.params import apply_parameter_changes, apriltag_ros_specs, images_rectified

    cfg, opts = PipelineConfig(), NodeOptions()
    new_cfg, new_opts, tags = apply_parameter_changes(cfg, opts, {"marker.size": 0.2, "camera_frame": "cam"})
    assert new_cfg.marker.size == 0.2 and new_opts.camera_frame == "cam" and tags == {}
    with pytest.raises(ImarkerError, match="restart the node"):
        apply_parameter_changes(cfg, opts, {"mode": "spatial"})
    names = {s.name for s in apriltag_ros_specs(cfg)}
    assert "z_up" in names
    _, _, tags = apply_parameter_changes(cfg, opts, {"z_up": True}, names)
    assert tags == {"z_up": True}
    assert not images_rectified(cfg, opts) and images_rectified(cfg, NodeOptions(image_is_rectified=True))
    assert images_rectified(cfg, NodeOptions(image_input="rect"))
    assert not images_rectified(with_overrides(cfg, {"mode": "spatial"}), NodeOptions(image_input="rect"))


def test_marker_frame_pattern_names_the_dictionary_only_when_several_are_searched():
    assert m.marker_frame_pattern("imarker", ["DICT_4X4_50"]) == "imarker_{id}"
    assert m.marker_frame_pattern("imarker", ["DICT_4X4_50", "DICT_5X5_50"]) == "imarker_{dictionary}_{id}"
    assert m.marker_frame_pattern("apriltag_ros", ["DICT_APRILTAG_36H11"]) == "{family}:{id}"


def test_reexpress_poses_carries_posed_detections_into_the_parent_frame():
    from imarker.geometry import rvec_to_quaternion as to_q
    from imarker.rosmsg.convert import reexpress_poses

    corners = np.zeros((4, 2), np.float32)

    def at(marker_id: int, tvec: list[float]) -> Detection:
        pose = Pose(rvec=np.zeros(3), tvec=np.array(tvec), reprojection_error_px=0.1, ambiguity=0.0)
        return Detection(marker_id, corners, "x", pose=pose)

    posed, bare = at(1, [0.0, 0.0, 1.0]), Detection(2, corners, "x")
    q = to_q(np.array([0.0, 0.0, np.pi / 2]))  # the image frame turned 90 degrees about z, 1 m up x
    out = reexpress_poses([posed, bare], q, (1.0, 0.0, 0.0))
    assert out[1] is bare
    np.testing.assert_allclose(out[0].pose.tvec, [1.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(out[0].pose.rvec, [0.0, 0.0, np.pi / 2], atol=1e-12)
    moved = reexpress_poses([posed], q, (0.0, 0.0, 0.0))[0]
    np.testing.assert_allclose(moved.pose.tvec, [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(reexpress_poses([at(3, [1.0, 0.0, 0.0])], q, (0.0, 0.0, 0.0))[0].pose.tvec, [0.0, 1.0, 0.0], atol=1e-12)


def test_diagnostics_window_rates_levels_and_errors_over_its_period():
    from imarker.rosmsg.diagnostics import DiagnosticsWindow

    w = DiagnosticsWindow()
    s = w.summary(5.0, 1.0, 1.0, 0, 0, intrinsics=True, mode="masking")
    assert (s.level, s.message, s.values["rate_hz"]) == ("warn", "no images received", "0.00")
    for k in range(4):  # 4 frames in the last second, 2 markers each, stamped 10 ms before receipt
        w.frame(10.0 + 0.2 * k, 9.99 + 0.2 * k, 2, 3.0 + k, period_s=1.0)
    assert w.processing_ms == (3.0, 4.0, 5.0, 6.0)
    s = w.summary(10.7, 1.0, 1.0, 4, 0, intrinsics=True, mode="masking", clock="system")
    assert s.level == "ok" and s.values["rate_hz"] == "4.00" and s.values["detections_per_s"] == "8.00"
    assert float(s.values["latency_ms"]) == pytest.approx(10.0)
    assert s.values["processing_ms"] == "4.50" and s.values["frames_total"] == "4"
    assert w.processing_ms == ()  # a summary begins a new period
    assert list(s.values) == ["rate_hz", "latency_ms", "processing_ms", "detections_per_s", "frames_total",
                              "frames_dropped", "errors_total", "errors_in_period", "last_error", "mode", "stream_tracking", "intrinsics",
                             "clock"]
    assert w.summary(10.8, 1.0, 1.0, 4, 0, intrinsics=False).message == "no camera intrinsics: poses skipped"
    assert w.summary(10.9, 1.0, 0.005, 4, 0, intrinsics=True).message.startswith("image stamps are 0.0 s off")
    w.error("bad image")
    s = w.summary(10.95, 1.0, 1.0, 5, 0, intrinsics=True)
    assert (s.level, s.message, s.values["errors_in_period"], s.values["last_error"]) == ("error", "bad image", "1", "bad image")
    s = w.summary(11.0, 1.0, 1.0, 5, 0, intrinsics=True)  # a new period: the error is counted, not repeated
    assert (s.level, s.values["errors_total"], s.values["last_error"]) == ("ok", "1", "bad image")
    w.clear_error()
    assert w.last_error == "" and w.errors == 1
    assert w.summary(12.5, 1.0, 1.0, 5, 0, intrinsics=True).message == "no images received"  # the frames aged out
    with pytest.raises(ImarkerError, match="period_s must be > 0"):
        w.summary(13.0, 0.0, 1.0, 5, 0, intrinsics=True)


def test_detection_array_has_every_marker_and_poses_only_when_calibrated():
    from imarker.bundle import BundlePose

    ts = get_typestore(Stores.ROS2_KILTED)
    m.register_imarker_msgs(ts)
    make = m.rosbags_factory(ts)
    corners = np.array([[10, 20], [30, 20], [30, 40], [10, 40]], np.float32)
    posed = Detection(7, corners, "DICT_4X4_50", mirrored=True, pose=_detection().pose, hamming=1, margin=0.0)
    bare = Detection(9, corners + 100, "DICT_4X4_50", hamming=0, margin=0.75)
    cov = np.diag(np.arange(1.0, 7.0)) * 1e-6
    bundle = BundlePose("pad", "pad_frame", _detection(z=0.7).pose, (7, 9), (4,), cov, tracked=_detection(z=0.8).pose)
    result = FrameResult(0, "t", [posed, bare], StageTimings(), bundles=[bundle])
    cfg = with_overrides(PipelineConfig(), {"marker.sizes": {9: 0.2}})
    msg = m.detection_array(make, m.header(make, 1.0, "cam"), result, cfg.marker, "masking", True)
    assert [d.id for d in msg.detections] == [7, 9] and msg.calibrated and msg.mode == "masking"
    assert [len(d.pose) for d in msg.detections] == [1, 0] and msg.detections[0].mirrored
    assert (msg.detections[1].centre.x, msg.detections[1].centre.y) == (120.0, 130.0)
    assert msg.detections[1].size == 0.2 and msg.detections[0].size == cfg.marker.size
    assert msg.detections[0].pose[0].pose.position.z == pytest.approx(0.5)
    assert [(d.hamming, d.decision_margin) for d in msg.detections] == [(1, 0.0), (0, 0.75)]
    (b,) = msg.bundles
    assert (b.name, b.frame, list(b.members), list(b.rejected)) == ("pad", "pad_frame", [7, 9], [4])
    assert b.pose.pose.position.z == pytest.approx(0.7) and b.tracked_pose[0].pose.position.z == pytest.approx(0.8)
    assert np.asarray(b.covariance).reshape(6, 6) == pytest.approx(cov)
    raw = ts.serialize_cdr(msg, "imarker_msgs/msg/MarkerDetectionArray")
    back = ts.deserialize_cdr(raw, "imarker_msgs/msg/MarkerDetectionArray")
    assert back.bundles[0].name == "pad" and back.detections[1].decision_margin == pytest.approx(0.75)
    untracked = m.bundle_detection(make, BundlePose("pad", "pad_frame", _detection(z=0.7).pose, (7,)))
    assert len(untracked.tracked_pose) == 0 and np.isinf(untracked.covariance).all()
    uncalibrated = m.detection_array(make, m.header(make, 1.0, "cam"), result, cfg.marker, "masking", False)
    assert [len(d.pose) for d in uncalibrated.detections] == [0, 0] and len(uncalibrated.bundles) == 0


def test_shipped_ros_params_file_loads():
    from pathlib import Path

    cfg, opts = load_params_file(Path(__file__).resolve().parents[1] / "config" / "ros_params.yaml")
    assert cfg.marker.sizes == {3: 0.05} and cfg.marker.frames == {3: "dock_marker"} and opts.qos_profile == "auto"


def test_ros_layers_import_one_way():
    """rosmsg/ and pairing sit below sources/ and the front ends; ros/ imports no other front end."""
    import ast
    from pathlib import Path

    pkg = Path(__file__).resolve().parents[1] / "src" / "imarker"

    def imports(folder: str) -> set[str]:
        out: set[str] = set()
        for path in (pkg / folder).rglob("*.py") if (pkg / folder).is_dir() else [pkg / folder]:
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.ImportFrom):
                    out.add(("." * node.level) + (node.module or ""))
                elif isinstance(node, ast.Import):
                    out.update(a.name for a in node.names)
        return out

    def hits(mods: set[str], *names: str) -> set[str]:
        return {m for m in mods if any(m.lstrip(".").split(".")[0] == n or m.startswith(f"imarker.{n}") for n in names)}

    assert not hits(imports("rosmsg"), "ros", "sources", "cli", "gui", "rclpy")
    assert not hits(imports("pairing.py"), "ros", "sources", "cli", "gui", "rosmsg")
    assert not hits(imports("sources"), "ros", "cli", "gui")
    assert not hits(imports("ros"), "cli", "gui", "sources", "evaluation")


@pytest.mark.parametrize("release", ["point", "flat"])
def test_apriltag_array_fits_either_apriltag_msgs_release(release):
    from rosbags.typesys import get_types_from_msg

    ts = get_typestore(Stores.ROS2_KILTED)
    if release == "point":  # apriltag_msgs with its own 2-D Point
        types = get_types_from_msg("float64 x\nfloat64 y\n", "apriltag_msgs/msg/Point")
        det = ("string family\nint32 id\nint32 hamming\nfloat32 goodness\nfloat32 decision_margin\n"
               "apriltag_msgs/Point centre\napriltag_msgs/Point[4] corners\nfloat64[9] homography\n")
        fields = {"family": "string", "id": "int32", "hamming": "int32", "goodness": "float", "decision_margin": "float",
                  "centre": "apriltag_msgs/Point", "corners": "apriltag_msgs/Point[4]", "homography": "double[9]"}
    else:  # the release with flat arrays
        types = {}
        det = ("string family\nint32 id\nint32 hamming\nfloat32 goodness\nfloat32 decision_margin\n"
               "float64[2] centre\nfloat64[8] corners\nfloat64[9] homography\n")
        fields = {"family": "string", "id": "int32", "hamming": "int32", "goodness": "float", "decision_margin": "float",
                  "centre": "double[2]", "corners": "double[8]", "homography": "double[9]"}
    types.update(get_types_from_msg(det, "apriltag_msgs/msg/AprilTagDetection"))
    types.update(get_types_from_msg("std_msgs/Header header\napriltag_msgs/AprilTagDetection[] detections\n",
                                    "apriltag_msgs/msg/AprilTagDetectionArray"))
    ts.register(types)
    make = m.rosbags_factory(ts)
    corners = np.array([[10, 20], [30, 20], [30, 40], [10, 40]], np.float32)
    det = Detection(5, corners, "DICT_APRILTAG_36h11", hamming=2, margin=0.25)
    msg = m.apriltag_detection_array(make, m.header(make, 1.0, "cam"), [det], fields)
    (d,) = msg.detections
    assert d.id == 5 and d.family == "DICT_APRILTAG_36h11"
    assert d.hamming == 2 and d.decision_margin == pytest.approx(0.25) and d.goodness == 0.0
    if release == "point":
        assert (d.centre.x, d.centre.y) == (20.0, 30.0) and (d.corners[2].x, d.corners[2].y) == (30.0, 40.0)
    else:
        assert list(d.centre) == [20.0, 30.0] and list(d.corners)[4:6] == [30.0, 40.0]
    h = np.array(d.homography).reshape(3, 3)  # maps the unit square's (1, -1) corner to the third corner
    p = h @ np.array([1.0, -1.0, 1.0])
    assert p[:2] / p[2] == pytest.approx([30.0, 40.0])
    assert len(ts.serialize_cdr(msg, "apriltag_msgs/msg/AprilTagDetectionArray")) > 0


def test_bundle_pose_and_tf_messages_use_the_tracked_pose_and_the_bundle_frame():
    from imarker.bundle import BundlePose

    ts = get_typestore(Stores.ROS2_KILTED)
    make = m.rosbags_factory(ts)
    hdr = m.header(make, 1.0, "cam")
    raw = _detection(z=0.5).pose
    tracked = _detection(z=0.6).pose
    b = BundlePose("door 1", "door_frame", raw, (7, 8), tracked=tracked)
    msg = m.bundle_pose_stamped(make, hdr, b)
    assert msg.header.frame_id == "cam" and msg.pose.position.z == pytest.approx(0.6)
    assert m.bundle_pose_stamped(make, hdr, BundlePose("d", "d", raw, (7,))).pose.position.z == pytest.approx(0.5)
    (tf,) = m.bundle_transforms(make, hdr, [b])
    assert tf.child_frame_id == "door_frame" and tf.transform.translation.z == pytest.approx(0.6)
    assert len(ts.serialize_cdr(tf, "geometry_msgs/msg/TransformStamped")) > 0
    assert m.bundle_topic("door 1") == "~/bundle_door_1/pose" and m.bundle_transforms(make, hdr, []) == []


def test_launch_file_names_the_node_parameters_and_topics_it_remaps():
    """ros2 launch needs launch/launch_ros (no pip wheels: docs/ros.md); without them, check the file
    compiles and that what it sets and remaps are the node's own parameter and topic names."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    tree = ast.parse((root / "launch" / "imarker.launch.py").read_text(encoding="utf-8"))
    compile(tree, "imarker.launch.py", "exec")
    node = next(n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "Node")
    kw = {k.arg: k.value for k in node.keywords}
    assert ast.literal_eval(kw["executable"]) == "imarker-ros" and ast.literal_eval(kw["name"]) == "imarker"
    names = {s.name for s in parameter_specs(PipelineConfig(), NodeOptions())}
    (overrides,) = [d for d in kw["parameters"].elts if isinstance(d, ast.Dict)]
    assert {ast.literal_eval(k) for k in overrides.keys} <= names
    remapped = {ast.literal_eval(t.elts[0]) for t in kw["remappings"].elts}
    assert remapped == {f"{p}{t}" for p in ("", "left/", "right/") for t in ("image_raw", "camera_info")}
    defaults = {ast.literal_eval(c.args[0]): ast.literal_eval(next(k.value for k in c.keywords if k.arg == "default_value"))
                for c in ast.walk(tree) if isinstance(c, ast.Call) and getattr(c.func, "id", "") == "DeclareLaunchArgument"}
    load_params_file(root / defaults["params_file"])  # the default params file loads


def test_apriltag_ros_params_file_loads_under_the_preset_and_is_refused_without_it(tmp_path):
    from imarker.rosmsg.params import NodeOptions, load_params_file

    f = tmp_path / "tags_36h11.yaml"  # the shape of apriltag_ros' cfg/tags_36h11.yaml
    f.write_text(yaml.safe_dump({"/**": {"ros__parameters": {
        "image_transport": "raw", "family": "36h11", "size": 0.173, "max_hamming": 0, "qos_profile": "default",
        "detector": {"threads": 1, "decimate": 2.0, "blur": 0.0, "refine": True, "sharpening": 0.25, "debug": False},
        "pose_estimation_method": "pnp", "tag": {"ids": [9, 14], "frames": ["base", "object"], "sizes": [0.162, 0.162]},
    }}}))
    cfg, opts = load_params_file(f, base=(PipelineConfig(), NodeOptions(preset="apriltag_ros")))
    assert cfg.marker.dictionary == "DICT_APRILTAG_36H11" and cfg.marker.size == 0.173
    assert cfg.marker.frames == {9: "base", 14: "object"} and cfg.marker.sizes == {9: 0.162, 14: 0.162}
    assert list(cfg.marker.ids) == [9, 14]  # apriltag_ros reports only the tags it names
    assert cfg.recognition.decimate == 2.0 and opts.qos_profile == "default" and opts.preset == "apriltag_ros"
    with pytest.raises(ImarkerError, match="unknown parameter '.*'; apriltag_ros' parameter names need -p preset:=apriltag_ros"):
        load_params_file(f)
    bad = tmp_path / "z_down.yaml"
    bad.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"preset": "apriltag_ros", "z_up": False}}}))
    with pytest.raises(ImarkerError, match="z_up must be true"):
        load_params_file(bad)


def test_old_parameter_names_are_refused_naming_the_new_ones():
    cfg, opts = PipelineConfig(), NodeOptions()
    with pytest.raises(ImarkerError, match="^recognition.upscale is now recognition.escalate$"):
        apply_parameters(cfg, opts, {"recognition.upscale": "off"})
    with pytest.raises(ImarkerError, match="'subpix' is now 'edges'"):
        apply_parameters(cfg, opts, {"recognition.corner_refinement": "subpix"})
    known = [s.name for s in parameter_specs(cfg, opts)]
    assert unknown_parameters(["recognition.retry.max_crops"], known) == (
        "recognition.retry.max_crops is now recognition.escalation.max_crops")
    doc = {"/**": {"ros__parameters": {"recognition": {"retry": {"max_crops": 2}}}}}
    with pytest.raises(ImarkerError, match="recognition.retry.max_crops is now recognition.escalation.max_crops"):
        parse_ros_params(doc)

