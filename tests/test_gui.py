"""The GUI's pure helpers, worker and server (no browser: see test_gui_browser.py)."""

from __future__ import annotations

import http.client
import json
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
from http_helpers import http_request

from imarker.cli.common import open_sources
from imarker.config import PipelineConfig, flatten_config
from imarker.gui import control_specs, hsv_range_from_pixels, mode_sections, safe_file_name
from imarker.gui.controls import path_keys
from imarker.gui.eyedropper import pixel_box
from imarker.gui.files import output_path
from imarker.reveal.masking import hsv_in_range
from imarker.types import ImarkerError, Mode

SIM = "sim:width=640,height=480,frames=2"


# ---- controls -----------------------------------------------------------------------------------
def test_control_specs_cover_every_config_leaf():
    keys = {s["key"] for s in control_specs()}
    assert set(flatten_config(PipelineConfig())) <= keys
    # the optional ROI group exposes its sub-fields too
    assert {"postprocess.roi", "postprocess.roi.x", "postprocess.roi.shape"} <= keys


def test_control_specs_carry_types_bounds_and_choices_from_the_model():
    specs = {s["key"]: s for s in control_specs()}
    assert specs["mode"]["kind"] == "enum" and specs["mode"]["choices"] == [m.value for m in Mode]
    tv = specs["postprocess.threshold_value"]
    assert (tv["kind"], tv["min"], tv["max"], tv["default"]) == ("int", 0, 255, 40)
    assert specs["postprocess.open_kernel"]["odd"] is True
    assert specs["postprocess.invert"]["kind"] == "bool"
    assert specs["reveal.masking.hsv_lower"]["kind"] == "hsv" and specs["reveal.masking.hsv_lower"]["nullable"]
    assert specs["reveal.thresholding.range"]["kind"] == "tuple"
    assert specs["marker.ids"]["kind"] == "json"
    assert specs["marker.size"]["exclusive_min"] == 0
    assert all(s["description"] for s in specs.values() if s["kind"] != "enum" or s["key"] != "postprocess.roi.shape")


def test_recognition_knobs_are_split_into_a_few_basic_and_the_advanced_rest():
    specs = [s for s in control_specs() if s["section"] == "recognition"]
    basic = {s["key"] for s in specs if s["level"] == "basic"}
    assert basic == {"recognition.candidates", "recognition.escalate", "recognition.corner_refinement", "recognition.min_side_px",
                     "recognition.decimate", "recognition.both_polarities", "recognition.reject_uniform"}
    assert all(s["level"] == "advanced" for s in specs if s["key"].startswith("recognition.edge_"))
    assert all(s["level"] == "basic" for s in control_specs() if not s["section"].startswith("recognition"))


def test_file_valued_keys_are_read_only_paths():
    assert set(path_keys()) == {"camera", "reveal.spatial.rig", "map.file"}


def test_mode_sections_show_only_the_mode_reveal_group():
    assert mode_sections("masking") == ["general", "marker", "reveal.masking", "postprocess", "recognition"]
    assert "reveal.thresholding" in mode_sections(Mode.THRESHOLDING)
    assert not any(s.startswith("reveal") for s in mode_sections("printed"))


def test_mode_sections_refuses_unknown_mode():
    with pytest.raises(ImarkerError, match="mode must be one of"):
        mode_sections("sonar")


# ---- eyedropper ---------------------------------------------------------------------------------
def _patch(bgr, shape=(40, 40), noise=4.0, seed=0):
    rng = np.random.default_rng(seed)
    img = np.empty((*shape, 3), np.float32)
    img[:] = bgr
    return np.clip(np.round(img + rng.normal(0, noise, img.shape)), 0, 255).astype(np.uint8)


def test_eyedropper_range_covers_the_patch_and_excludes_dark_cells():
    board = _patch((80, 110, 40))  # teal-green board, BGR
    lower, upper = hsv_range_from_pixels(board, (0, 0, 39, 39))
    hsv = cv2.cvtColor(board, cv2.COLOR_BGR2HSV)
    inside = hsv_in_range(hsv, lower, upper)
    assert (inside > 0).mean() > 0.99
    dark = cv2.cvtColor(_patch((20, 28, 12), seed=1), cv2.COLOR_BGR2HSV)  # polarizer-blocked CSR cells
    assert (hsv_in_range(dark, lower, upper) > 0).mean() < 0.01


def test_eyedropper_point_uses_the_neighbourhood_and_opencv_hue_scale():
    img = np.zeros((20, 20, 3), np.uint8)
    img[:] = (255, 0, 0)  # pure blue: OpenCV hue 120
    lower, upper = hsv_range_from_pixels(img, (10, 10), hue_margin=5)
    assert lower[0] == 115 and upper[0] == 125
    assert upper[1] == 255 and upper[2] == 255


def test_eyedropper_red_patch_gives_a_wrapping_range():
    img = np.zeros((10, 20, 3), np.uint8)
    img[:, :10] = cv2.cvtColor(np.uint8([[[176, 200, 200]]]), cv2.COLOR_HSV2BGR)
    img[:, 10:] = cv2.cvtColor(np.uint8([[[3, 200, 200]]]), cv2.COLOR_HSV2BGR)
    lower, upper = hsv_range_from_pixels(img, (0, 0, 19, 9), hue_margin=4)
    assert lower[0] > upper[0]  # wraps around 0
    assert 150 <= lower[0] <= 176 and 3 <= upper[0] <= 25
    assert (hsv_in_range(cv2.cvtColor(img, cv2.COLOR_BGR2HSV), lower, upper) > 0).all()


def test_eyedropper_grey_patch_gets_full_hue_range():
    lower, upper = hsv_range_from_pixels(_patch((128, 128, 128)), (20, 20))
    assert lower[0] == 0 and upper[0] == 179


def test_eyedropper_refuses_grey_frames_and_bad_regions():
    with pytest.raises(ImarkerError, match=r"colour \(H, W, 3\) BGR image for the eyedropper"):
        hsv_range_from_pixels(np.zeros((10, 10), np.uint8), (5, 5))
    img = _patch((10, 200, 10))
    with pytest.raises(ImarkerError, match="outside"):
        hsv_range_from_pixels(img, (500, 500))
    with pytest.raises(ImarkerError, match="point"):
        hsv_range_from_pixels(img, (1, 2, 3))
    with pytest.raises(ImarkerError, match="spread"):
        hsv_range_from_pixels(img, (5, 5), spread=-1)


def test_eyedropper_ignores_a_few_stray_pixels_in_the_box():
    board = _patch((80, 110, 40))
    board[:, :1] = (20, 28, 12)  # one column of dark CSR cells caught at the box's edge
    lower, upper = hsv_range_from_pixels(board, (0, 0, 39, 39))
    assert lower[2] > 60  # the dark cells (V ~ 28) stay out of the range


def test_pixel_box_clips_and_orders_corners():
    assert pixel_box((100, 200), (150, 90, 10, 10)) == (10, 10, 151, 91)
    assert pixel_box((100, 200), (0, 0), radius=2) == (0, 0, 3, 3)


# ---- file names ---------------------------------------------------------------------------------
def test_safe_file_name_sanitizes_characters():
    assert safe_file_name("my marker#1", ".yaml") == "my_marker_1.yaml"
    assert safe_file_name("a.yaml", ".yaml") == "a.yaml"


@pytest.mark.parametrize("bad", ["../x", "a/b", "a\\b", ".hidden", "", "..", "x\0y"])
def test_safe_file_name_refuses_traversal(bad):
    with pytest.raises(ImarkerError, match="name"):
        safe_file_name(bad)


def test_output_path_stays_in_the_folder(tmp_path):
    assert output_path(tmp_path, "snap", ".png") == (tmp_path / "snap.png").resolve()
    with pytest.raises(ImarkerError, match="plain file name"):
        output_path(tmp_path, "../../etc/passwd")


# ---- worker + server ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def server(tmp_path_factory):
    pytest.importorskip("aiohttp")
    from imarker.gui.server import GuiServer
    from imarker.gui.worker import LiveSession

    out = tmp_path_factory.mktemp("gui-out")
    session = LiveSession(lambda mode: open_sources([SIM], mode), PipelineConfig(), max_fps=20)
    srv = GuiServer(session, port=0, out_dir=out).start()
    deadline = time.time() + 30
    while session.packet is None or session.packet.meta.get("frame") is None:
        assert time.time() < deadline, "no frame from the worker"
        time.sleep(0.05)
    yield srv
    srv.stop()


def _request(srv, method, path, body=None, headers=None):
    status, data, _ = http_request(srv.port, method, path, body, headers, timeout=30)
    return status, data


def test_worker_loops_a_finite_source_and_detects(server):
    seen = set()
    deadline = time.time() + 20
    while len(seen) < 2 or 0 not in seen:
        assert time.time() < deadline
        meta = server.session.current()
        if meta and meta.get("frame") is not None:
            seen.add(meta["frame"])
        time.sleep(0.02)
    meta = server.session.current()
    ids = {m["id"] for m in meta["markers"]}
    assert ids <= {10, 11, 12, 13} and len(ids) >= 3
    assert set(meta["timings_ms"]) >= {"acquisition", "preprocessing", "processing", "postprocessing", "recognition", "total"}
    assert meta["tracking"] == "stream tracking on (auto: sim: sequence)"  # the sim: source is a sequence


def test_worker_encodes_only_watched_views(server):
    server.session.set_views(["revealed"])
    time.sleep(0.3)
    assert set(server.session.packet.jpegs) <= {"revealed"}
    server.session.set_views([])
    time.sleep(0.3)
    assert server.session.packet.jpegs == {}


def test_schema_endpoint_lists_controls(server):
    status, data = _request(server, "GET", "/api/schema")
    assert status == 200
    assert {c["key"] for c in data["controls"]} == {s["key"] for s in control_specs()}
    assert data["views"] == ["raw", "revealed", "detector_input", "detections"]


def test_set_refuses_invalid_values_with_the_reason(server):
    status, data = _request(server, "POST", "/api/set", {"changes": {"postprocess.open_kernel": 4}})
    assert status == 400 and "odd" in data["error"]
    status, data = _request(server, "POST", "/api/set", {"changes": {"postprocess.nope": 1}})
    assert status == 400 and "unknown config key" in data["error"]
    status, data = _request(server, "POST", "/api/set", {"changes": {"recognition.upscale": "off"}})
    assert status == 400 and data["error"] == "recognition.upscale is now recognition.escalate"
    status, data = _request(server, "POST", "/api/set", {"changes": {"camera": "/etc/passwd"}})
    assert status == 400 and "command line" in data["error"]
    status, data = _request(server, "POST", "/api/set", {"changes": {"mode": "spatial"}})
    assert status == 400 and "two views" in data["error"]
    assert server.session.config.mode is Mode.MASKING


def test_reset_endpoint_puts_defaults_back_and_state_names_the_sources_camera(server):
    _request(server, "POST", "/api/set", {"changes": {"postprocess.blur_kernel": 3, "recognition.edge_points": 9}})
    status, data = _request(server, "POST", "/api/reset", {"section": "recognition"})
    assert status == 200 and data["flat"]["recognition.edge_points"] == 14 and data["flat"]["postprocess.blur_kernel"] == 3
    status, data = _request(server, "POST", "/api/reset", {})
    assert status == 200 and data["flat"]["postprocess.blur_kernel"] == 0 and data["flat"]["mode"] == "masking"
    status, data = _request(server, "POST", "/api/reset", {"section": "camera"})
    assert status == 400 and "section must be one of" in data["error"]
    assert data.get("flat") is None and server.session.config == PipelineConfig()
    assert _request(server, "GET", "/api/state")[1]["intrinsics"] == f"the source's own ({SIM}, 640x480)"


def test_set_applies_a_valid_value(server):
    status, data = _request(server, "POST", "/api/set", {"changes": {"postprocess.blur_kernel": 3}})
    assert status == 200 and data["flat"]["postprocess.blur_kernel"] == 3
    assert server.session.config.postprocess.blur_kernel == 3
    _request(server, "POST", "/api/set", {"changes": {"postprocess.blur_kernel": 0}})


def test_foreign_host_and_origin_are_refused(server):
    status, data = _request(server, "GET", "/api/state", headers={"Host": "evil.example:80"})
    assert status == 403 and "Host" in data["error"]
    status, data = _request(server, "GET", "/api/state", headers={"Origin": "http://evil.example"})
    assert status == 403 and "Origin" in data["error"]
    local = f"localhost:{server.port}"
    status, _ = _request(server, "GET", "/api/state", headers={"Origin": f"http://{local}", "Host": local})
    assert status == 200


def test_path_traversal_is_refused(server):
    for path in ("/static/..%2F..%2Fpipeline.py", "/static/%2e%2e%2fserver.py", "/static/../server.py", "/static/server.py"):
        status, _ = _request(server, "GET", path)
        assert status in (403, 404), path
    status, data = _request(server, "POST", "/api/export", {"name": "../../escaped"})
    assert status == 400 and "plain file name" in data["error"]
    status, data = _request(server, "POST", "/api/snapshot", {"name": "/tmp/x"})
    assert status == 400
    assert not (server.out_dir.parent / "escaped.yaml").exists()
    status, data = _request(server, "POST", "/api/config", "camera: /etc/shadow\n", {"Content-Type": "text/yaml"})
    assert status == 400 and "command line" in data["error"]


def test_snapshot_writes_all_views_and_json(server):
    status, data = _request(server, "POST", "/api/snapshot", {"name": "snap 1"})
    assert status == 200
    views = ("raw", "revealed", "detector_input", "detections")
    assert sorted(data["files"]) == sorted(f"snap_1_{v}.png" for v in views) + ["snap_1.json"] or \
        set(data["files"]) == {f"snap_1_{v}.png" for v in views} | {"snap_1.json"}
    doc = json.loads((server.out_dir / "snap_1.json").read_text())
    assert doc["config"]["mode"] == "masking" and "markers" in doc
    assert cv2.imread(str(server.out_dir / "snap_1_raw.png")).shape == (480, 640, 3)


def test_export_and_load_round_trip(server):
    _request(server, "POST", "/api/set", {"changes": {"postprocess.close_kernel": 5}})
    status, data = _request(server, "POST", "/api/export", {"name": "roundtrip"})
    assert status == 200 and data["file"] == "roundtrip.yaml"
    text = (server.out_dir / "roundtrip.yaml").read_text()
    _request(server, "POST", "/api/set", {"changes": {"postprocess.close_kernel": 0}})
    status, data = _request(server, "POST", "/api/config", text, {"Content-Type": "text/yaml"})
    assert status == 200 and data["flat"]["postprocess.close_kernel"] == 5
    # the ROS params file written beside it loads too (and is what imarker-ros --params-file reads)
    ros_text = (server.out_dir / "roundtrip.ros.yaml").read_text()
    assert "ros__parameters" in ros_text
    _request(server, "POST", "/api/set", {"changes": {"postprocess.close_kernel": 0}})
    status, data = _request(server, "POST", "/api/config", ros_text, {"Content-Type": "text/yaml"})
    assert status == 200 and data["flat"]["postprocess.close_kernel"] == 5
    status, data = _request(server, "POST", "/api/export", {"name": "roundtrip", "format": "ros"})
    assert status == 200 and data["file"] == "roundtrip.ros.yaml" and data["yaml"] == ros_text
    status, data = _request(server, "POST", "/api/config", "/**: {ros__parameters: {marker: {size: -1}}}\n",
                            {"Content-Type": "text/yaml"})
    assert status == 400 and "marker.size" in data["error"]
    status, data = _request(server, "POST", "/api/config", "postprocess: {open_kernel: 2}\n", {"Content-Type": "text/yaml"})
    assert status == 400 and "odd" in data["error"]
    _request(server, "POST", "/api/set", {"changes": {"postprocess.close_kernel": 0}})


def test_eyedropper_endpoint_sets_the_masking_range(server):
    meta = server.session.current()
    status, data = _request(server, "POST", "/api/eyedropper", {"region": [305, 170, 333, 215], "seq": meta["seq"]})
    assert status == 200
    lower, upper = data["flat"]["reveal.masking.hsv_lower"], data["flat"]["reveal.masking.hsv_upper"]
    _request(server, "POST", "/api/snapshot", {"name": "eyedropper"})
    raw = cv2.imread(str(server.out_dir / "eyedropper_raw.png"))
    board_hue = np.median(cv2.cvtColor(raw[170:216, 305:334], cv2.COLOR_BGR2HSV)[..., 0])
    assert 60 <= board_hue <= 100  # teal, OpenCV hue scale (degrees / 2)
    assert lower[0] < board_hue < upper[0] and upper[0] - lower[0] < 40
    status, data = _request(server, "POST", "/api/eyedropper", {"region": [9999, 9999]})
    assert status == 400 and "outside" in data["error"]
    _request(server, "POST", "/api/set", {"changes": {"reveal.masking.hsv_lower": None, "reveal.masking.hsv_upper": None}})


def test_pause_and_step(server):
    status, data = _request(server, "POST", "/api/pause", {"paused": True})
    assert status == 200 and data["paused"] is True
    time.sleep(0.2)
    seq = server.session.packet.seq
    time.sleep(0.3)
    assert server.session.packet.seq == seq
    _request(server, "POST", "/api/step", {})
    deadline = time.time() + 5
    while server.session.packet.seq == seq:
        assert time.time() < deadline
        time.sleep(0.02)
    _request(server, "POST", "/api/pause", {"paused": False})


def test_live_session_validates_parameters():
    from imarker.gui.worker import LiveSession

    with pytest.raises(ImarkerError, match="max_fps"):
        LiveSession(lambda mode: open_sources([SIM], mode), PipelineConfig(), max_fps=0)
    with pytest.raises(ImarkerError, match="jpeg_quality"):
        LiveSession(lambda mode: open_sources([SIM], mode), PipelineConfig(), jpeg_quality=0)


def test_allowed_hosts_for_loopback_and_specific_bind():
    from imarker.gui.server import allowed_hosts

    assert allowed_hosts("127.0.0.1", 80) >= {"127.0.0.1:80", "localhost:80", "[::1]:80"}
    assert allowed_hosts("192.168.1.5", 80) == {"192.168.1.5:80"}


def test_cli_prints_the_url_first(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "imarker", "gui", SIM, "--port", "0", "--out-dir", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        line = proc.stdout.readline().strip()
        assert line.startswith("http://127.0.0.1:") and line.endswith("/")
        port = int(line.rsplit(":", 1)[1].strip("/"))
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        conn.request("GET", "/")
        assert conn.getresponse().status == 200
    finally:
        proc.terminate()
        # (on a fresh install the first frame compiles the kernels, 15-25 s, and SIGTERM waits for
        # that by design: imarker.kernels._jit)
        proc.wait(60)


def test_cli_warns_when_exposed_and_refuses_bad_port(tmp_path):
    from imarker.cli.main import main

    assert main(["gui", SIM, "--port", "70000"]) == 2
    proc = subprocess.Popen(
        [sys.executable, "-m", "imarker", "gui", SIM, "--port", "0", "--host", "0.0.0.0", "--out-dir", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        assert proc.stdout.readline().startswith("http://")
        assert "warning" in proc.stderr.readline()
    finally:
        proc.terminate()
        # (on a fresh install the first frame compiles the kernels, 15-25 s, and SIGTERM waits for
        # that by design: imarker.kernels._jit)
        proc.wait(60)
