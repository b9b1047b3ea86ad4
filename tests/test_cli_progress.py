"""`imarker detect` progress and summary: a tqdm bar on stderr (also under --json with stdout
redirected), one summary line at the end, -v after the sub-command, the sub-command's usage for an
unknown option."""

from __future__ import annotations

import fcntl
import json
import os
import pty
import re
import struct
import subprocess
import sys
import termios

import numpy as np

from imarker.cli.detect import RunSummary
from imarker.cli.main import main
from imarker.types import Detection, FrameResult, StageTimings

SIM = "sim:frames=8,width=320,height=240"


def _run_with_terminal_stderr(argv):
    """Run the CLI with stdout a pipe (redirected) and stderr a terminal; return (stdout, stderr)."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))  # a 120-column terminal
    proc = subprocess.Popen([sys.executable, "-m", "imarker", *argv], stdout=subprocess.PIPE, stderr=slave)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    out = proc.stdout.read().decode()
    proc.wait(120)
    os.close(master)
    return proc.returncode, out, b"".join(chunks).decode(errors="replace")


def test_progress_goes_to_a_terminal_stderr_while_json_goes_to_the_redirected_stdout():
    code, out, err = _run_with_terminal_stderr(["detect", SIM, "--mode", "temporal", "--json"])
    assert code == 0, err
    assert len([json.loads(line) for line in out.splitlines()]) == 8
    assert "8/8" in err and "frame/s" in err  # count, rate
    assert re.search(r"\[\d\d:\d\d<\d\d:\d\d", err)  # elapsed < remaining (ETA)
    assert re.search(r"summary: 8 frames \(1 skipped\), \d+ markers in \d+ frames", err)


def test_without_a_terminal_there_is_no_bar_but_one_summary_line(capsys):
    assert main(["detect", SIM, "--mode", "temporal", "--json"]) == 0
    out, err = capsys.readouterr()
    assert len(out.splitlines()) == 8
    lines = [line for line in err.splitlines() if line]
    assert len(lines) == 1 and lines[0].startswith("summary: 8 frames (1 skipped)"), err
    assert re.search(r"ms/frame: acquisition [\d.]+, preprocessing [\d.]+, processing [\d.]+, postprocessing [\d.]+, "
                     r"recognition [\d.]+, pipeline [\d.]+"
                     r"(; kernels compiled or loaded in \d+ s, apart \(not in the ms/frame\))?"
                     r"; stream tracking on \(auto: sim: sequence\)$", lines[0])


def test_summary_line_counts_frames_markers_and_mean_stage_times():
    s = RunSummary()
    det = Detection(id=7, corners=np.zeros((4, 2)), dictionary="DICT_ARUCO_ORIGINAL")
    other = Detection(id=3, corners=np.zeros((4, 2)), dictionary="DICT_ARUCO_ORIGINAL")
    s.add(FrameResult(0, "x", [det, other], StageTimings(1, 2, 3, 4, 5)))
    s.add(FrameResult(1, "x", [], StageTimings(3, 4, 5, 6, 7), skipped="first frame"))
    assert s.line() == ("summary: 2 frames (1 skipped), 2 markers in 1 frames (ids 3, 7); "
                        "ms/frame: acquisition 2.0, preprocessing 3.0, processing 4.0, postprocessing 5.0, "
                        "recognition 6.0, pipeline 18.0")


def test_verbose_is_accepted_after_the_sub_command(capsys):
    assert main(["detect", "sim:frames=1,width=320,height=240", "--json", "-v"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 1


def test_an_unknown_option_is_reported_with_the_sub_command_usage():
    r = subprocess.run([sys.executable, "-m", "imarker", "detect", "sim:frames=1", "--bogus"], capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "--bogus" in r.stderr and "imarker detect" in r.stderr and "COMMAND" not in r.stderr  # not the top-level usage
