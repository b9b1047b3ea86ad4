"""A first run says why it waits: the kernels are compiled (or loaded) before the first frame,
and a preparation that takes longer than a couple of seconds is announced, in the CLI, the GUI
worker and the ROS node alike."""

from __future__ import annotations

import time

import cv2
import pytest

import imarker.kernels
import scenes as S
from imarker.cli.main import main
from imarker.recognition import detector
from imarker.recognition.detector import COMPILE_NOTICE, prepare
from imarker.types import ImarkerError


@pytest.fixture
def slow_kernels(monkeypatch):
    """The kernels' preparation as slow as a first run's compile (0.4 s here)."""
    calls = []

    def slow() -> float:
        calls.append(time.perf_counter())
        time.sleep(0.4)
        return 0.4

    monkeypatch.setattr(imarker.kernels, "prepare", slow)
    return calls


def test_a_slow_preparation_is_announced_once_while_it_runs(slow_kernels):
    notices = []
    took = prepare(announce=lambda m: notices.append((m, time.perf_counter())), after_s=0.05)
    assert took >= 0.4
    assert [m for m, _ in notices] == [COMPILE_NOTICE]
    assert notices[0][1] - slow_kernels[0] < 0.35  # said while compiling, not after


def test_a_quick_preparation_is_not_announced():
    prepare()  # the kernels loaded (or compiled) once in this process
    notices = []
    prepare(announce=notices.append, after_s=30.0)
    time.sleep(0.05)
    assert notices == []


def test_the_announcement_delay_must_not_be_negative():
    with pytest.raises(ImarkerError, match="after_s must be >= 0"):
        prepare(announce=print, after_s=-1.0)


def test_detect_prints_the_notice_on_stderr_before_the_first_frame(slow_kernels, monkeypatch, tmp_path, capsys):
    img, _ = S.masking_scene()
    path = tmp_path / "masking.png"
    cv2.imwrite(str(path), img)
    order = []
    real_prepare = detector.prepare
    monkeypatch.setattr("imarker.cli.detect.prepare",
                        lambda announce: real_prepare(announce=lambda m: (order.append("notice"), announce(m)), after_s=0.05))
    real_process = __import__("imarker.pipeline", fromlist=["Pipeline"]).Pipeline.process

    def process(self, *a, **k):
        order.append("frame")
        return real_process(self, *a, **k)

    monkeypatch.setattr("imarker.pipeline.Pipeline.process", process)
    assert main(["detect", "--mode", "masking", str(path)]) == 0
    err = capsys.readouterr().err
    assert f"note: {COMPILE_NOTICE}" in err
    assert order[:2] == ["notice", "frame"]


def test_the_gui_worker_prepares_the_kernels_before_its_first_frame(monkeypatch):
    from imarker.cli.common import open_sources
    from imarker.config import PipelineConfig
    from imarker.gui.worker import LiveSession

    order = []
    monkeypatch.setattr("imarker.gui.worker.prepare", lambda announce: order.append("prepare") or 0.0)
    session = LiveSession(lambda mode: open_sources(["sim:width=640,height=480,frames=2"], mode), PipelineConfig(), max_fps=100.0)
    real = session._process
    monkeypatch.setattr(session, "_process", lambda frame: (order.append("frame"), real(frame)))
    session.start()
    try:
        end = time.monotonic() + 20.0
        while "frame" not in order and time.monotonic() < end:
            time.sleep(0.02)
    finally:
        session.stop()
    assert order[:2] == ["prepare", "frame"]
