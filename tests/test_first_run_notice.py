"""A first run says why it waits: the kernels are compiled (or loaded) before the first frame,
and a preparation that takes longer than a couple of seconds is announced, in the CLI, the GUI
worker and the ROS node alike."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import cv2
import pytest

import scenes as S
from imarker.cli.main import main
from imarker import warmup
from imarker.warmup import COMPILE_NOTICE, prepare
from imarker.types import ImarkerError


@pytest.fixture
def groups(monkeypatch, tmp_path):
    """The two kernel groups and the helper's command as fakes: the first group as slow as a
    first run's compile (0.6 s here), the helper writing a file after 0.3 s."""
    calls = []
    done = tmp_path / "helper-done"

    def first() -> None:
        calls.append(("first", time.perf_counter()))
        time.sleep(0.6)

    def second() -> None:
        calls.append(("second", done.exists()))

    monkeypatch.setattr(warmup, "FIRST", first)
    monkeypatch.setattr(warmup, "SECOND", second)
    monkeypatch.setattr(warmup, "HELPER", [sys.executable, "-c", f"import time; time.sleep(0.3); open({str(done)!r}, 'w').close()"])
    return calls, done


def test_a_slow_first_run_is_announced_and_the_second_group_compiles_in_a_helper_meanwhile(groups):
    calls, done = groups
    notices = []
    took = prepare(announce=lambda m: notices.append((m, time.perf_counter())), after_s=0.05)
    assert [m for m, _ in notices] == [COMPILE_NOTICE]
    assert notices[0][1] - calls[0][1] < 0.5  # said while compiling, not after
    assert done.exists() and calls[1] == ("second", True)  # the helper finished before the second group loads
    assert 0.6 <= took < 0.6 + 0.3  # the helper ran beside the first group, not after it


def test_a_quick_preparation_is_not_announced_and_starts_no_helper(groups, monkeypatch):
    calls, done = groups
    monkeypatch.setattr(warmup, "FIRST", lambda: calls.append(("first", 0.0)))
    notices = []
    prepare(announce=notices.append, after_s=5.0)
    time.sleep(0.5)
    assert notices == [] and not done.exists() and calls[1] == ("second", False)


def test_a_failing_helper_leaves_the_work_here_with_a_warning(groups, monkeypatch, caplog):
    calls, _ = groups
    monkeypatch.setattr(warmup, "HELPER", [sys.executable, "-c", "import sys; sys.exit('boom')"])
    with caplog.at_level(logging.WARNING, logger="imarker"):
        prepare(after_s=0.05)
    assert "helper process failed (exit 1: boom); compiling them here instead" in caplog.text
    assert [c[0] for c in calls] == ["first", "second"]


def test_a_helper_that_cannot_start_leaves_the_work_here_with_a_warning(groups, monkeypatch, caplog):
    calls, _ = groups
    monkeypatch.setattr(warmup, "HELPER", ["/nonexistent/python"])
    notices = []
    with caplog.at_level(logging.WARNING, logger="imarker"):
        prepare(announce=notices.append, after_s=0.05)
    assert "could not start the kernel-compiling helper process" in caplog.text
    assert notices == [COMPILE_NOTICE] and [c[0] for c in calls] == ["first", "second"]


def test_an_interrupted_preparation_stops_its_helper(groups, monkeypatch, tmp_path):
    pid_file = tmp_path / "pid"
    monkeypatch.setattr(warmup, "HELPER", [sys.executable, "-c",
                                           f"import os, time; open({str(pid_file)!r}, 'w').write(str(os.getpid())); time.sleep(60)"])

    def interrupted() -> None:
        end = time.monotonic() + 10.0
        while not pid_file.exists() and time.monotonic() < end:
            time.sleep(0.02)
        time.sleep(0.1)
        raise KeyboardInterrupt

    monkeypatch.setattr(warmup, "FIRST", interrupted)
    with pytest.raises(KeyboardInterrupt):
        prepare(after_s=0.05)
    with pytest.raises(ProcessLookupError):
        os.kill(int(pid_file.read_text()), 0)  # killed and reaped


def test_the_helper_command_runs_the_second_group_of_this_package():
    prepare()  # the kernels ready (the cache warm): the helper then only loads them
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(warmup.__file__).resolve().parents[1]),
                                                         os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run(warmup.HELPER, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr


def test_a_quick_real_preparation_is_not_announced():
    prepare()
    notices = []
    prepare(announce=notices.append, after_s=30.0)
    assert notices == []


def test_the_announcement_delay_must_not_be_negative():
    with pytest.raises(ImarkerError, match="after_s must be >= 0"):
        prepare(announce=print, after_s=-1.0)


def test_detect_prints_the_notice_on_stderr_before_the_first_frame(groups, monkeypatch, tmp_path, capsys):
    img, _ = S.masking_scene()
    path = tmp_path / "masking.png"
    cv2.imwrite(str(path), img)
    order = []
    real_prepare = warmup.prepare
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
