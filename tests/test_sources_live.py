"""Live sources through fakes at the driver boundary, and the real uvc path on a video file."""

from __future__ import annotations

import sys
import time

import cv2
import numpy as np
import pytest

from fake_drivers import FakeCapture, FakeCaptureFactory, fake_ids_peak, fake_pyrealsense2, recorded_frames
from imarker.sources import Source, open_source
from imarker.sources.capture import ThreadedCapture
from imarker.sources.ids import open_ids_source
from imarker.pairing import TimestampPairer
from imarker.sources.pair import PairSource, split_pair_uri
from imarker.sources.realsense import open_realsense_source
from imarker.sources.uvc import UvcSettings, UvcSource, VideoCaptureDevice, open_uvc_source
from imarker.types import Frame, ImarkerError


def _video(path, n=8, size=(64, 48)):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, size)
    assert w.isOpened()
    for i in range(n):
        img = np.full((size[1], size[0], 3), 20 * i, np.uint8)
        w.write(img)
    w.release()
    return path


# ---------------------------------------------------------------- uvc
def test_uvc_reads_a_video_file_through_the_real_videocapture_wrapper(tmp_path):
    path = _video(tmp_path / "clip.avi", n=8)
    src = open_uvc_source(str(path), {})
    assert isinstance(src, UvcSource) and not src.live  # files: no thread, no reconnect
    frames = list(src)
    src.close()
    assert len(frames) == 8
    assert frames[0].image.shape == (48, 64, 3)
    means = [f.image.mean() for f in frames]
    np.testing.assert_allclose(means, [20 * i for i in range(8)], atol=3)
    assert all(f.acquisition_ms > 0 for f in frames)
    assert frames[-1].timestamp > frames[0].timestamp


def test_uvc_uri_opens_a_video_file_as_gray(tmp_path):
    path = _video(tmp_path / "clip.avi", n=3)
    with open_source(f"uvc:{path},gray=1") as src:
        frames = list(src)
    assert [f.image.ndim for f in frames] == [2, 2, 2]


def test_uvc_applies_settings_fourcc_first():
    cap = FakeCapture(recorded_frames(3))
    src = open_uvc_source("/dev/video4,width=1024,height=768,fps=30,fourcc=MJPG,exposure=150,gain=4,threaded=0", {},
                          device_factory=FakeCaptureFactory([cap]))
    names = [n for n, _ in cap.sets]
    assert names.index("fourcc") < names.index("width")
    assert ("auto_exposure", 1.0) in cap.sets and ("exposure", 150.0) in cap.sets
    assert src.negotiated == {"width": 1024, "height": 768, "fps": 30.0, "fourcc": "MJPG"}
    assert src.live and src.name == "uvc:/dev/video4"
    src.close()
    assert cap.released


def test_uvc_warns_when_the_backend_refuses_a_control(caplog):
    cap = FakeCapture(recorded_frames(2), settable=("width", "height", "buffersize"))
    with caplog.at_level("WARNING"):
        UvcSource(UvcSettings(device=0, gain=3.0), device_factory=FakeCaptureFactory([cap])).close()
    assert "does not allow setting gain" in caplog.text


def test_uvc_strict_refuses_an_unhonoured_size():
    cap = FakeCapture(recorded_frames(2), honour=())
    with pytest.raises(ImarkerError, match="does not honour the requested settings: width=64"):
        open_uvc_source("0,width=1024,height=768,strict=1,threaded=0", {}, device_factory=FakeCaptureFactory([cap]))


def test_uvc_reconnects_after_an_unplug():
    frames = recorded_frames(6)
    first = FakeCapture(frames[:3])  # unplugged after 3 frames
    second = FakeCapture(frames[3:])
    factory = FakeCaptureFactory([first, FakeCapture([], opened=False), second])
    src = UvcSource(UvcSettings(device="/dev/video4", reconnect=2.0), device_factory=factory, reconnect_interval=0.01)
    got = []
    for f in src:
        got.append(f)
        if len(got) == 6:
            break
    src.close()
    assert src.reconnects == 1
    assert [f.index for f in got] == list(range(6))
    assert all(np.array_equal(a.image, b) for a, b in zip(got, frames))
    assert got[-1].meta["reconnects"] == 1


def test_uvc_gives_up_when_the_camera_does_not_come_back():
    factory = FakeCaptureFactory([FakeCapture(recorded_frames(1))])
    src = UvcSource(UvcSettings(device=2, reconnect=0.05), device_factory=factory, reconnect_interval=0.01)
    with pytest.raises(ImarkerError, match="was lost and did not come back within 0 s"):
        list(src)


def test_uvc_errors_name_the_problem():
    with pytest.raises(ImarkerError, match="cannot open camera uvc:7"):
        open_uvc_source("7", {}, device_factory=FakeCaptureFactory([]))
    with pytest.raises(ImarkerError, match="unknown uvc option 'widht'"):
        open_uvc_source("0,widht=640", {}, device_factory=FakeCaptureFactory([]))
    with pytest.raises(ImarkerError, match="fourcc must be four characters"):
        UvcSettings(fourcc="MJPEG")
    with pytest.raises(ImarkerError, match="does not apply to uvc"):
        open_uvc_source("0", {"topic": "/image"}, device_factory=FakeCaptureFactory([]))


def test_video_capture_device_is_the_only_cv2_boundary(tmp_path):
    path = _video(tmp_path / "c.avi", n=2)
    dev = VideoCaptureDevice(str(path), cv2.CAP_ANY)
    assert dev.is_opened() and dev.get("width") == 64
    assert dev.read() is not None and dev.read() is not None and dev.read() is None
    dev.release()


# ---------------------------------------------------------------- threaded capture
class _SlowSource(Source):
    live = True

    def __init__(self, n, period_s=0.0):
        super().__init__("slow")
        self.n, self.period_s = n, period_s

    def _frames(self):
        for i in range(self.n):
            time.sleep(self.period_s)
            yield Frame(np.zeros((4, 4), np.uint8), index=i, timestamp=float(i), acquisition_ms=2.5)


def test_threaded_capture_drops_oldest_and_keeps_acquisition_time():
    cap = ThreadedCapture(_SlowSource(30), queue_size=2)
    cap.start()
    deadline = time.monotonic() + 5
    while cap.stats.captured < 30 and time.monotonic() < deadline:
        time.sleep(0.005)
    frames = list(cap)
    cap.close()
    assert cap.stats.captured == 30
    assert cap.stats.dropped == 30 - len(frames) and cap.stats.dropped >= 27
    assert frames[-1].index == 29  # the newest frames survive
    assert all(f.acquisition_ms == 2.5 for f in frames)


def test_threaded_capture_drop_newest_keeps_first_frames():
    cap = ThreadedCapture(_SlowSource(10), queue_size=3, drop="newest").start()
    while cap.stats.captured < 10:
        time.sleep(0.005)
    frames = list(cap)
    cap.close()
    assert [f.index for f in frames][:3] == [0, 1, 2]


def test_threaded_capture_reraises_source_errors():
    class Broken(Source):
        def _frames(self):
            yield Frame(np.zeros((2, 2), np.uint8))
            raise ImarkerError("camera exploded")

    with pytest.raises(ImarkerError, match="camera exploded"):
        list(ThreadedCapture(Broken("b"), queue_size=4))
    with pytest.raises(ImarkerError, match="queue_size must be >= 1"):
        ThreadedCapture(Broken("b"), queue_size=0)
    with pytest.raises(ImarkerError, match="drop must be"):
        ThreadedCapture(Broken("b"), drop="middle")


def test_threaded_capture_never_blocks_a_fast_camera_behind_a_slow_consumer():
    cap = ThreadedCapture(_SlowSource(20, period_s=0.002), queue_size=1)
    t0 = time.monotonic()
    for _ in cap:
        time.sleep(0.02)  # a slow pipeline frame
        if cap.stats.captured == 20:
            break
    cap.close()
    assert cap.stats.captured == 20
    assert time.monotonic() - t0 < 0.35  # 20 consumer frames would take 0.4 s


# ---------------------------------------------------------------- pairs
def _f(t, i=0):
    return Frame(np.zeros((4, 4), np.uint8), index=i, timestamp=t)


def test_timestamp_matcher_pairs_within_skew_and_counts_drops():
    m = TimestampPairer(0.005, queue_size=8)
    out = []
    firsts = [0.000, 0.033, 0.066, 0.100]
    seconds = [0.002, 0.050, 0.067, 0.101]  # 0.050 is 17 ms off: dropped, and 0.033 with it
    for a, b in zip(firsts, seconds):
        for side, t in ((0, a), (1, b)):
            pair = m.push(side, t, _f(t))
            if pair is not None:
                out.append(pair)
    assert [(round(a.timestamp, 3), round(b.timestamp, 3)) for a, b in out] == [(0.0, 0.002), (0.066, 0.067), (0.1, 0.101)]
    assert m.dropped == [1, 1] and m.matched == 3
    with pytest.raises(ImarkerError, match="slop_s must be > 0"):
        TimestampPairer(0)


class _Stamped(Source):
    live = True

    def __init__(self, name, stamps, value):
        super().__init__(name)
        self.stamps, self.value = stamps, value

    def _frames(self):
        for i, t in enumerate(self.stamps):
            yield Frame(np.full((4, 4), self.value, np.uint8), index=i, timestamp=t, acquisition_ms=1.0)


def test_live_pair_source_matches_by_timestamp():
    a = _Stamped("a", [i / 30 for i in range(10)], 10)
    b = _Stamped("b", [i / 30 + 0.003 for i in range(10) if i != 4], 20)
    pair = PairSource(a, b, max_skew_ms=5, queue_size=32)
    assert pair.sync == "timestamp" and pair.length is None
    frames = list(pair)
    pair.close()
    assert len(frames) == 9
    assert all(f.second is not None and f.second[0, 0] == 20 and f.image[0, 0] == 10 for f in frames)
    assert all(abs(f.meta["pair_skew_ms"] - 3.0) < 1e-6 for f in frames)
    assert pair.dropped[0] == 1


def test_pair_uri_plus_syntax_and_legacy_comma(tmp_path):
    assert split_pair_uri("uvc:0,width=640+uvc:1,width=640+max_skew_ms=5") == ("uvc:0,width=640", "uvc:1,width=640", "max_skew_ms=5")
    assert split_pair_uri("uvc:0,uvc:1") == ("uvc:0", "uvc:1", "")
    with pytest.raises(ImarkerError, match="separated by '\\+'"):
        split_pair_uri("uvc:0,width=640,uvc:1")
    a, b = _video(tmp_path / "a.avi", 4), _video(tmp_path / "b.avi", 5)
    with open_source(f"pair:{a}+{b}") as src:
        frames = list(src)
    assert src.is_pair and src.sync == "index" and len(frames) == 4
    with open_source(f"pair:{a}+{b}+sync=timestamp,max_skew_ms=3") as src:
        assert len(list(src)) == 4  # the same video clock on both sides
    with pytest.raises(ImarkerError, match="unknown pair option 'skew'"):
        open_source(f"pair:{a}+{b}+skew=3")


# ---------------------------------------------------------------- realsense
def test_realsense_source_reads_frames_and_intrinsics_from_the_device():
    frames = recorded_frames(4, shape=(48, 64, 3))
    rs = fake_pyrealsense2(frames)
    src = open_realsense_source("123456789,width=64,height=48,fps=30,exposure=120,threaded=0", {}, rs=rs)
    assert src.intrinsics is not None
    assert (src.intrinsics.fx, src.intrinsics.fy, src.intrinsics.width) == (600.0, 601.0, 64)
    np.testing.assert_allclose(src.intrinsics.distortion, [0.1, -0.05, 0, 0, 0])
    got = list(src.__iter__().__next__() for _ in range(1))
    assert np.array_equal(got[0].image, frames[0]) and got[0].meta["device_frame"] == 100
    src.close()
    assert rs.state.device == "123456789" and rs.state.stopped
    assert rs.state.streams[0] == ("stream.color", 64, 48, "format.bgr8", 30)
    assert rs.state.options[("color", "option.exposure")] == 120.0
    assert rs.state.options[("color", "option.enable_auto_exposure")] == 0.0


def test_realsense_infrared_stream_turns_the_emitter_off_and_is_threaded():
    frames = recorded_frames(3, shape=(48, 64))
    rs = fake_pyrealsense2(frames)
    src = open_realsense_source(",stream=infrared", {}, rs=rs)
    assert isinstance(src, ThreadedCapture)
    with pytest.raises(ImarkerError, match="no frame within 5000 ms"):
        list(src)
    src.close()
    assert rs.state.streams[0] == ("stream.infrared", 1, 1280, 720, "format.y8", 30)
    assert rs.state.options[("depth", "option.emitter_enabled")] == 0.0


def test_realsense_errors():
    rs = fake_pyrealsense2(recorded_frames(1), fail_start=True)
    with pytest.raises(ImarkerError, match="cannot start RealSense color 640x480@60"):
        open_realsense_source(",width=640,height=480,fps=60", {}, rs=rs)
    with pytest.raises(ImarkerError, match="stream must be 'color' or 'infrared'"):
        open_realsense_source(",stream=depth", {}, rs=rs)


def test_missing_drivers_give_the_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    monkeypatch.setitem(sys.modules, "ids_peak", None)
    with pytest.raises(ImarkerError, match=r"install with pip install 'imarker\[realsense\]'"):
        open_source("realsense:")
    with pytest.raises(ImarkerError, match=r"install with pip install 'imarker\[ids\]'"):
        open_source("ids:4104000001")


# ---------------------------------------------------------------- ids
def test_ids_source_configures_roi_exposure_and_slave_trigger():
    frames = recorded_frames(3, shape=(48, 64, 3))
    drv = fake_ids_peak(frames)
    src = open_ids_source("4104000001,exposure=8000,gain=2,width=640,height=480,offset_x=16,pixel_format=BayerRG8,"
                          "trigger=slave,threaded=0", {}, driver=drv)
    got = []
    with pytest.raises(ImarkerError, match="no frame within 5000 ms.*trigger line wired"):
        for f in src:
            got.append(f)
    src.close()
    n = drv.state.nodes
    assert (n["Width"], n["Height"], n["OffsetX"], n["ExposureTime"], n["Gain"]) == (640, 480, 16, 8000.0, 2.0)
    assert (n["TriggerMode"], n["TriggerSource"], n["TriggerActivation"]) == ("On", "Line0", "RisingEdge")
    assert n["PixelFormat"] == "BayerRG8" and n["TLParamsLocked"] == 0
    assert [f.meta["device_frame"] for f in got] == [7, 8, 9]
    assert np.array_equal(got[1].image, frames[1])
    assert drv.state.initialized == 1 and drv.state.closed == 1 and drv.state.revoked == 3


def test_ids_master_drives_the_output_line_and_mono_is_gray():
    drv = fake_ids_peak(recorded_frames(2, shape=(8, 8, 3)))
    src = open_ids_source(",trigger=master,fps=30,pixel_format=Mono8,threaded=0", {}, driver=drv)
    it = iter(src)
    f = next(it)
    src.close()
    n = drv.state.nodes
    assert (n["LineSelector"], n["LineMode"], n["LineSource"], n["TriggerMode"]) == ("Line1", "Output", "ExposureActive", "Off")
    assert n["AcquisitionFrameRate"] == 30.0 and f.image.ndim == 2


def test_ids_errors_name_the_fix():
    drv = fake_ids_peak(recorded_frames(1), serials=("1", "2"))
    with pytest.raises(ImarkerError, match=r"no IDS camera with serial 9 \(connected: 1, 2\)"):
        open_ids_source("9", {}, driver=drv)
    with pytest.raises(ImarkerError, match="in use by another program"):
        open_ids_source("", {}, driver=fake_ids_peak(recorded_frames(1), openable=False))
    with pytest.raises(ImarkerError, match="width=650 is not allowed by this camera: range 16..2048 in steps of 8"):
        open_ids_source(",width=650", {}, driver=fake_ids_peak(recorded_frames(1)))
    with pytest.raises(ImarkerError, match="trigger must be off, master, slave or software"):
        open_ids_source(",trigger=hardware", {}, driver=drv)
    assert drv.state.initialized == drv.state.closed  # the library is released after every failure


def test_ids_hardware_pair_through_pair_source():
    d1 = fake_ids_peak(recorded_frames(5, shape=(8, 8, 3), seed=1), serials=("M",))
    d2 = fake_ids_peak(recorded_frames(5, shape=(8, 8, 3), seed=2), serials=("S",))
    a = open_ids_source("M,trigger=master,threaded=0", {}, driver=d1)
    b = open_ids_source("S,trigger=slave,threaded=0", {}, driver=d2)
    pair = PairSource(a, b, max_skew_ms=200)
    got = []
    with pytest.raises(ImarkerError, match="no frame within"):
        for f in pair:
            got.append(f)
    pair.close()
    assert len(got) >= 4 and all(f.second is not None for f in got)
