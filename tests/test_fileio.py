"""Crash-safe output: a full disk, a failed encoder or a SIGTERM never leaves a partial file
under its final name, and output paths are checked before the work starts."""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
import yaml

from imarker import fileio
from imarker.camera import save_intrinsics
from imarker.cli.main import main
from imarker.fileio import atomic_write, check_output_dir, check_output_file, write_image, write_text, yaml_problem
from imarker.rig import RigCalibration, load_rig, save_rig
from imarker.types import CameraIntrinsics, ImarkerError


def _full_disk(monkeypatch, where: str = "fsync") -> None:
    def fail(*_a, **_k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(fileio.os, where, fail)


def _names(folder) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_write_text_replaces_the_file_and_keeps_ordinary_permissions(tmp_path):
    p = write_text(tmp_path / "sub" / "a.txt", "one")
    write_text(p, "two")
    assert p.read_text() == "two" and _names(p.parent) == ["a.txt"]
    umask = os.umask(0)
    os.umask(umask)
    assert p.stat().st_mode & 0o777 == 0o666 & ~umask


@pytest.mark.parametrize("where", ["fsync", "replace"])
def test_a_full_disk_keeps_the_previous_file_and_leaves_no_temporary(tmp_path, monkeypatch, where):
    p = write_text(tmp_path / "rig.yaml", "old")
    _full_disk(monkeypatch, where)
    with pytest.raises(ImarkerError, match=r"cannot write .*rig.yaml: no space left on the device"):
        write_text(p, "new" * 1000)
    assert p.read_text() == "old" and _names(tmp_path) == ["rig.yaml"]


def test_a_full_disk_leaves_no_new_file(tmp_path, monkeypatch):
    _full_disk(monkeypatch)
    with pytest.raises(ImarkerError, match="no space left"):
        write_image(tmp_path / "x.png", np.zeros((8, 8), np.uint8))
    assert _names(tmp_path) == []


def test_an_exception_inside_the_block_propagates_and_removes_the_temporary(tmp_path):
    with pytest.raises(ZeroDivisionError):
        with atomic_write(tmp_path / "frames.jsonl") as fh:
            fh.write("{}\n")
            raise ZeroDivisionError("a failure while writing")
    assert _names(tmp_path) == []


def test_write_image_checks_the_encoder(tmp_path):
    img = np.full((16, 16, 3), 7, np.uint8)
    p = write_image(tmp_path / "ok.png", img)
    assert np.array_equal(cv2.imread(str(p)), img)
    with pytest.raises(ImarkerError, match="cannot encode"):
        write_image(tmp_path / "bad.nosuchformat", img)
    with pytest.raises(ImarkerError, match="cannot encode"):
        write_image(tmp_path / "empty.png", np.zeros((0, 0), np.uint8))
    assert _names(tmp_path) == ["ok.png"]


def test_atomic_write_refuses_folders_and_paths_under_files(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(ImarkerError, match="is a folder"):
        write_text(tmp_path, "x")
    with pytest.raises(ImarkerError, match="is a file, not a folder"):
        write_text(tmp_path / "f" / "a.txt", "x")
    with pytest.raises(ImarkerError, match="mode must be"):
        with atomic_write(tmp_path / "a", "a"):
            pass


def test_output_checks_run_before_the_work(tmp_path):
    (tmp_path / "f").write_text("x")
    assert check_output_dir(tmp_path / "new" / "dir", "--save-dir").is_dir()
    with pytest.raises(ImarkerError, match="--save-dir .*f is a file, not a folder"):
        check_output_dir(tmp_path / "f", "--save-dir")
    with pytest.raises(ImarkerError, match="is a file, not a folder"):
        check_output_dir(tmp_path / "f" / "sub", "--save-dir")
    with pytest.raises(ImarkerError, match="--out .*is a file, not a folder"):
        check_output_file(tmp_path / "f" / "rig.yaml", "--out")
    with pytest.raises(ImarkerError, match="exists; remove it"):
        check_output_file(tmp_path / "f", "--write-bag", overwrite=False)
    assert check_output_file(tmp_path / "missing" / "rig.yaml", "--out").name == "rig.yaml"
    assert not (tmp_path / "missing").exists()


def test_yaml_problem_is_one_line_with_the_position():
    with pytest.raises(yaml.YAMLError) as info:
        yaml.safe_load("a: [1,\n")
    text = yaml_problem(info.value)
    assert "\n" not in text and text.startswith("line 2, column 1:")


def test_rig_and_camera_files_are_written_atomically(tmp_path, monkeypatch):
    rig = RigCalibration(np.eye(3), (64, 48), (64, 48), mirrored=True)
    path = save_rig(rig, tmp_path / "rig.yaml")
    assert load_rig(path).mirrored is True
    cam = CameraIntrinsics(np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]]), np.zeros(5), 64, 48)
    save_intrinsics(cam, tmp_path / "cam.yaml")
    save_intrinsics(cam, tmp_path / "cam_info.yaml", fmt="ros")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    _full_disk(monkeypatch)
    for call in (lambda: save_rig(rig, path), lambda: save_intrinsics(cam, tmp_path / "cam.yaml"),
                 lambda: save_intrinsics(cam, tmp_path / "cam_info.yaml", fmt="ros")):
        with pytest.raises(ImarkerError, match="no space left"):
            call()
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_detect_save_dir_on_a_full_disk_is_one_error_and_no_partial_file(tmp_path, monkeypatch, capsys):
    _full_disk(monkeypatch)
    rc = main(["detect", "sim:frames=2,width=96,height=64,markers=1", "--save-dir", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("error:") == 1 and "no space left" in err
    assert _names(tmp_path / "out") == []


def test_batch_on_a_full_disk_fails_cleanly(tmp_path, monkeypatch, capsys):
    _full_disk(monkeypatch)
    rc = main(["batch", "sim:frames=1,width=96,height=64,markers=1", "--out", str(tmp_path / "out"), "--workers", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("error:") == 1 and "no space left" in err
    assert _names(tmp_path / "out") == []


WRITER = """
import sys, time
from imarker.fileio import atomic_write
with atomic_write(sys.argv[1], "wb") as fh:
    fh.write(b"x" * 1000)
    print("writing", flush=True)
    time.sleep(60)
"""


def test_sigterm_mid_write_leaves_nothing_under_the_final_name(tmp_path):
    target = tmp_path / "snapshot.png"
    p = subprocess.Popen([sys.executable, "-c", WRITER, str(target)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "writing"
    time.sleep(0.1)
    p.send_signal(signal.SIGTERM)
    p.wait(30)
    assert not target.exists()
    # only the hidden temporary may remain after an uncatchable kill; never the final name
    assert all(name.startswith(".snapshot.png.") for name in _names(tmp_path))
