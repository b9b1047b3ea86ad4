"""Fuzz battery of the newer surfaces (hardening issue 26): result files, marker maps, ``calibrate
bundle``, ``sim:`` sizes and seeds, ``batch``, signals and the ROS start parameters.

Same contract as ``test_fuzz.py``: every case ends within a time bound with exit 0 or 2, at most
one ``error:`` line (exactly one for exit 2), no traceback; and, for the files the CLI writes, no
partial file under a final name, no overwritten input or result, no link target written. Each
category's cases are counted (``BATTERY``); ``docs/hardening.md`` gives the same counts.
"""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from test_fuzz import contract, json_lines

#: a printed three-member bundle (ids 10, 11, 12) seen by the simulator's camera: every frame posed
SCENE = "sim:setup=printed,bundle=plane,markers=3,size=0.05,width=320,height=240"
PRINTED = ["--mode", "printed"]
DOOR = {"bundles": [{"name": "door", "layout": [{"id": i, "size": 0.05, "x": 0.085 * (i - 10)} for i in (10, 11, 12)]}]}

#: category -> cases tried by this battery (each case is one run or call that must end cleanly)
BATTERY: dict[str, int] = {}


def _count(category: str, n: int = 1) -> None:
    BATTERY[category] = BATTERY.get(category, 0) + n


@pytest.fixture(scope="module", autouse=True)
def _battery_counts():
    """Print the cases tried per category once the module has run (``pytest -s`` shows them)."""
    yield
    print("\nbattery (tried, every one clean):", json.dumps(BATTERY, indent=1))


def scene(frames: int) -> str:
    return f"{SCENE},frames={frames}"


@pytest.fixture
def door(tmp_path) -> Path:
    p = tmp_path / "door.yaml"
    p.write_text(yaml.safe_dump(DOOR))
    return p


def _spawn(args: list, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "imarker", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def _final_names(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if not p.name.startswith(".") and not p.name.endswith(".partial"))


# ---- 1. result files: --format tum/csv/json --out -----------------------------------------------------------
@pytest.mark.parametrize("fmt", ["csv", "json", "tum"])
def test_result_file_of_a_failed_run_leaves_the_previous_one_whole(tmp_path, fmt):
    tiny = tmp_path / "tiny.png"
    cv2.imwrite(str(tiny), np.zeros((1, 1, 3), np.uint8))  # "frame is too small": the run fails at frame 0
    out = tmp_path / ("t" if fmt == "tum" else f"r.{fmt}")
    old = out / "marker_10.txt" if fmt == "tum" else out
    old.parent.mkdir(exist_ok=True)
    old.write_text("previous results\n")
    for source in (tiny, tmp_path / "missing.png"):
        _count("result files")
        rc, _, err = contract(["detect", source, "--format", fmt, "--out", out])
        assert rc == 2
        assert old.read_text() == "previous results\n", err
    assert not list(old.parent.glob("*.partial")) and not list(old.parent.glob(".*.tmp"))


@pytest.mark.parametrize("make", ["folder", "under_file", "dev_full", "read_only", "file_for_tum"])
def test_result_paths_are_checked_before_the_first_frame(tmp_path, make):
    afile = tmp_path / "afile"
    afile.write_text("x")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    out, fmt = {"folder": (tmp_path, "csv"), "under_file": (afile / "r.csv", "json"), "dev_full": ("/dev/full", "json"),
                "read_only": (ro / "r.csv", "csv"), "file_for_tum": (afile, "tum")}[make]
    if make == "read_only" and os.access(ro, os.W_OK):  # root writes anywhere: a folder under a file instead
        out = afile / "sub" / "r.csv"
    for f in ([fmt] if make != "folder" else ["csv", "json"]):
        _count("result files")
        t0 = time.perf_counter()
        rc, stdout, err = contract(["detect", "sim:frames=100000", "--format", f, "--out", out], bound=15)
        assert rc == 2 and str(out) in err and not stdout, err
        assert time.perf_counter() - t0 < 15
    assert afile.read_text() == "x"
    ro.chmod(0o755)


def test_result_file_links_are_replaced_not_followed(tmp_path, door):
    target = tmp_path / "precious.txt"
    target.write_text("keep me\n")
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    tum = tmp_path / "tum"
    tum.mkdir()
    (tum / "marker_10.txt").symlink_to(target)
    _count("result files", 2)
    assert contract(["detect", scene(2), *PRINTED, "--format", "csv", "--out", link])[0] == 0
    assert contract(["detect", scene(2), *PRINTED, "--format", "tum", "--out", tum])[0] == 0
    assert target.read_text() == "keep me\n"
    assert not link.is_symlink() and len(link.read_text().splitlines()) == 1 + 2 * 3
    assert not (tum / "marker_10.txt").is_symlink() and len((tum / "marker_10.txt").read_text().splitlines()) == 3


def test_result_files_on_a_full_disk_end_with_one_error_and_no_file(tmp_path, door):
    def small_files():  # a 4 KB file-size limit: writes past it fail with EFBIG, as on a full disk
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))

    for fmt, out in (("json", tmp_path / "r.json"), ("csv", tmp_path / "r.csv"), ("tum", tmp_path / "tum")):
        _count("result files")
        p = _spawn(["detect", scene(60), *PRINTED, "--map", door, "--format", fmt, "--out", out], preexec_fn=small_files)
        _, err = p.communicate(timeout=300)
        assert p.returncode == 2 and "Traceback" not in err, err
        assert len([line for line in err.splitlines() if line.startswith("error:")]) == 1, err
        assert "File too large" in err
        assert not out.exists() or (out.is_dir() and not _final_names(out))


def test_trajectory_names_are_unique_per_run(tmp_path):
    from imarker.bundle import BundlePose
    from imarker.results_io import TumWriter
    from imarker.types import FrameResult, Pose, StageTimings

    pose = Pose(np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.1, 0.0)
    bundles = [BundlePose("door", "door", pose, (1,), tracked=pose), BundlePose("door_tracked", "d", pose, (2,))]
    long = "x" * 100
    bundles.append(BundlePose(long, long, pose, (3,)))
    with TumWriter(tmp_path) as tum:
        for t in range(3):
            tum.write(FrameResult(t, "s", [], StageTimings(), timestamp=float(t), bundles=bundles))
    _count("result files", 2)
    files = {p.name: p.read_text().splitlines() for p in tmp_path.iterdir()}
    assert len(files) == 8 and all(len(lines) == 4 for lines in files.values()), files.keys()  # with camera_in_*
    assert {"bundle_door.txt", "bundle_door_tracked.txt", "bundle_door_tracked-2.txt", "camera_in_bundle_door_tracked-2.txt"} <= set(files)


def test_sigint_and_sigterm_leave_no_partial_result_file_under_its_final_name(tmp_path):
    for sig, fmt in ((signal.SIGINT, "csv"), (signal.SIGTERM, "json"), (signal.SIGTERM, "tum")):
        _count("signals")
        out = tmp_path / f"{sig.name}.{fmt}"
        p = _spawn(["detect", scene(1000), *PRINTED, "--format", fmt, "--out", out])
        partial = out if fmt == "tum" else out.parent
        deadline = time.time() + 120
        while time.time() < deadline and not any(q.stat().st_size > 200 for q in partial.glob(".*.tmp")
                                                  if q.is_file()) if partial.exists() else True:
            time.sleep(0.2)
        p.send_signal(sig)
        _, err = p.communicate(timeout=60)
        assert p.returncode == 128 + sig and "Traceback" not in err, err
        kept = list(partial.glob("*.partial"))
        assert kept and (not out.exists() or out.is_dir() and not _final_names(out)), err
        for q in kept:  # whole lines only
            assert q.read_text().endswith("\n")


def test_sigkill_leaves_whole_flushed_lines_and_no_final_trajectory(tmp_path):
    _count("signals")
    out = tmp_path / "tum"
    p = _spawn(["detect", scene(1000), *PRINTED, "--format", "tum", "--out", out])
    deadline = time.time() + 120
    tmp: list[Path] = []
    while time.time() < deadline and not tmp:
        time.sleep(0.2)
        tmp = [q for q in out.glob(".marker_10.txt.*.tmp") if q.read_text().count("\n") >= 3] if out.exists() else []
    p.kill()
    p.communicate(timeout=30)
    assert tmp and not _final_names(out)  # main left 0-byte files under their final names
    text = tmp[0].read_text()
    assert text.endswith("\n") and all(len(line.split()) == 8 for line in text.splitlines()[1:])


# ---- 2. marker maps --map -----------------------------------------------------------------------------------
def _layout(**member) -> dict:
    return {"bundles": [{"name": "door", "layout": [{"id": 10, "size": 0.05, **member}]}]}


MAP_TEXTS = {
    "deep nesting": "a: " + "[" * 3000 + "]" * 3000,
    "/** not a mapping": "/**: 5\n",
    "ros__parameters not a mapping": "/**:\n  ros__parameters: 7\n",
    "huge integer size": "bundles: [{name: d, layout: [{id: 1, size: " + "9" * 400 + "}]}]\n",
    "huge integer position": "bundles: [{name: d, layout: [{id: 1, size: 0.05, x: " + "9" * 400 + "}]}]\n",
    "huge id": "bundles: [{name: d, layout: [{id: " + "9" * 400 + ", size: 0.05}]}]\n",
    "duplicate key": "bundles: [{name: d, name: e, layout: [{id: 1, size: 0.05}]}]\n",
    "duplicate member key": "bundles: [{name: d, layout: [{id: 1, size: 0.05, size: 1}]}]\n",
    "size true": yaml.safe_dump(_layout(size=True)),
    "x true": yaml.safe_dump(_layout(x=True)),
    "size 1e300": yaml.safe_dump(_layout(size=1e300)),
    "size 2000 m": yaml.safe_dump(_layout(size=2000.0)),
    "size nan": "bundles: [{name: d, layout: [{id: 1, size: .nan}]}]\n",
    "size inf": "bundles: [{name: d, layout: [{id: 1, size: .inf}]}]\n",
    "size 0": yaml.safe_dump(_layout(size=0)),
    "size -1": yaml.safe_dump(_layout(size=-1)),
    "size string": yaml.safe_dump(_layout(size="big")),
    "position 1e300": yaml.safe_dump(_layout(x=1e300)),
    "position nan": "bundles: [{name: d, layout: [{id: 1, size: 0.05, y: .nan}]}]\n",
    "quaternion zero": yaml.safe_dump(_layout(qw=0, qx=0, qy=0, qz=0)),
    "quaternion 1e300": yaml.safe_dump(_layout(qw=1e300)),
    "negative id": yaml.safe_dump({"bundles": [{"name": "d", "layout": [{"id": -1, "size": 0.05}]}]}),
    "id 1.5": yaml.safe_dump({"bundles": [{"name": "d", "layout": [{"id": 1.5, "size": 0.05}]}]}),
    "id true": yaml.safe_dump({"bundles": [{"name": "d", "layout": [{"id": True, "size": 0.05}]}]}),
    "no id": yaml.safe_dump({"bundles": [{"name": "d", "layout": [{"size": 0.05}]}]}),
    "repeated ids": yaml.safe_dump({"bundles": [{"name": "d", "layout": [{"id": 1, "size": 0.05}] * 2}]}),
    "5000 members": yaml.safe_dump({"bundles": [{"name": "d", "layout": [{"id": i, "size": 0.05} for i in range(5000)]}]}),
    "100k repeated-free ids": "bundles: [{name: d, layout: [" + ",".join(f"{{id: {i}, size: 0.05}}" for i in range(100000)) + "]}]\n",
    "name 250 characters": yaml.safe_dump({"bundles": [{"name": "n" * 250, "layout": [{"id": 1, "size": 0.05}]}]}),
    "name empty": yaml.safe_dump({"bundles": [{"name": "", "layout": [{"id": 1, "size": 0.05}]}]}),
    "name a number": yaml.safe_dump({"bundles": [{"name": 5, "layout": [{"id": 1, "size": 0.05}]}]}),
    "names door/1 and door_1": yaml.safe_dump({"bundles": [{"name": n, "layout": [{"id": i, "size": 0.05}]}
                                                           for i, n in ((1, "door/1"), (2, "door_1"))]}),
    "names repeated": yaml.safe_dump({"bundles": [{"name": "d", "layout": [{"id": i, "size": 0.05}]} for i in (1, 2)]}),
    "no layout": yaml.safe_dump({"bundles": [{"name": "d"}]}),
    "empty layout": yaml.safe_dump({"bundles": [{"name": "d", "layout": []}]}),
    "layout a string": yaml.safe_dump({"bundles": [{"name": "d", "layout": "ids 1 2"}]}),
    "bundles a number": "bundles: 3\n",
    "a list": "[1, 2, 3]\n",
    "a scalar": "42\n",
    "empty file": "",
    "not YAML": "bundles: [{\n",
    "python tag": "!!python/object/apply:os.system ['echo pwned']\n",
    "tag_bundles with a bad entry": yaml.safe_dump({"tag_bundles": [{"name": "d", "layout": [{"id": 1, "size": "x"}]}]}),
}


@pytest.mark.parametrize("case", sorted(MAP_TEXTS))
def test_fuzz_marker_maps(tmp_path, case):
    _count("marker maps")
    p = tmp_path / "map.yaml"
    p.write_text(MAP_TEXTS[case])
    rc, out, err = contract(["detect", "sim:frames=1,width=128,height=96,markers=1", "--map", p, "--json"], bound=15)
    assert rc == 2 and str(p) in err, err
    assert not json_lines(out)


def test_fuzz_marker_map_bytes(tmp_path):
    cases = {"not UTF-8": b"bundles: [{name: \xff\xfe}]\n", "a credentials file": b"password: hunter2\n",
             "random bytes": np.random.default_rng(3).integers(0, 256, 400, dtype=np.uint8).tobytes()}
    for name, data in cases.items():
        _count("marker maps")
        p = tmp_path / "map.yaml"
        p.write_bytes(data)
        rc, _, err = contract(["detect", "sim:frames=1,width=128,height=96,markers=1", "--map", p])
        assert rc == 2 and "hunter2" not in err, (name, err)
    _count("marker maps", 2)
    assert contract(["detect", "sim:frames=1", "--map", tmp_path / "missing.yaml"])[0] == 2
    assert contract(["detect", "sim:frames=1", "--map", tmp_path])[0] == 2


def test_a_map_of_4096_members_loads_in_well_under_a_second(tmp_path):
    from imarker.bundle import load_maps

    _count("marker maps")
    p = tmp_path / "big.yaml"
    p.write_text("bundles: [{name: d, layout: [" + ",".join(f"{{id: {i}, size: 0.05}}" for i in range(4096)) + "]}]\n")
    t0 = time.thread_time()
    (m,) = load_maps(p)
    assert len(m.ids) == 4096 and time.thread_time() - t0 < 5.0


def test_set_with_deep_nesting_is_one_error_line():
    _count("marker maps")
    rc, _, err = contract(["detect", "sim:frames=1", "--set", "marker.ids=" + "[" * 5000 + "]" * 5000])
    assert rc == 2 and "nest" in err


# ---- 3. calibrate bundle ------------------------------------------------------------------------------------
def test_fuzz_calibrate_bundle_outputs_are_checked_before_the_frames(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    base = ["calibrate", "bundle", scene(100000), *PRINTED]
    cases = [["--name", "door", "--out", tmp_path], ["--name", "door", "--out", afile / "m.yaml"],
             ["--name", "door", "--out", "/dev/full"], ["--name", "n" * 250, "--out", tmp_path / "m.yaml"],
             ["--name", "", "--out", tmp_path / "m.yaml"], ["--name", "door", "--out", "/proc/imarker/m.yaml"]]
    for extra in cases:
        _count("calibrate bundle")
        rc, _, err = contract([*base, *extra], bound=15)  # 100000 frames: refused before the first
        assert rc == 2, (extra, err)
    assert afile.read_text() == "x" and not (tmp_path / "m.yaml").exists()


def test_calibrate_bundle_on_a_full_disk_and_through_a_link(tmp_path):
    def small_files():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (64, 64))

    _count("calibrate bundle", 2)
    out = tmp_path / "m.yaml"
    p = _spawn(["calibrate", "bundle", scene(3), *PRINTED, "--name", "door", "--out", out], preexec_fn=small_files)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 2 and "Traceback" not in err and "File too large" in err, err
    assert not out.exists() and not list(tmp_path.iterdir())
    target = tmp_path / "precious.txt"
    target.write_text("keep\n")
    out.symlink_to(target)
    assert contract(["calibrate", "bundle", scene(3), *PRINTED, "--name", "door", "--out", out], bound=120)[0] == 0
    assert target.read_text() == "keep\n" and not out.is_symlink() and "door" in out.read_text()


# ---- 4. sim: sizes and seeds --------------------------------------------------------------------------------
@pytest.mark.parametrize("side", [16, 17, 31, 48, 64, 90, 92])
def test_fuzz_small_sim_frames_render(tmp_path, side):
    for setup in ("static", "dynamic", "dual", "printed"):
        _count("sim sizes and seeds")
        uri = f"sim:setup={setup},frames=1,width={side},height={side}"
        rc, out, err = contract(["detect", uri, "--json"])
        assert rc == 0 and len(json_lines(out)) == 1, err
    _count("sim sizes and seeds")
    rc, _, err = contract(["simulate", "--out", tmp_path / "s", "--frames", "1", "--width", side, "--height", side])
    assert rc == 0, err


@pytest.mark.parametrize("argv", [["sim-check", "IMAGE", "--seed", "-1"], ["sim-check", "IMAGE", "--seed", str(2**40)],
                                  ["sim-check", "IMAGE", "--px-per-cm", "-3"],
                                  ["evaluate", "pose-vs-angle", "--seed", "-1", "--out", "OUT"],
                                  ["evaluate", "pose-vs-angle", "--frames", "0", "--out", "OUT"]])
def test_fuzz_seeds_and_counts_are_refused_with_exit_2(tmp_path, argv):
    _count("sim sizes and seeds")
    img = tmp_path / "img.png"
    cv2.imwrite(str(img), np.full((64, 64, 3), 128, np.uint8))
    argv = [str(img) if a == "IMAGE" else str(tmp_path / "o") if a == "OUT" else a for a in argv]
    if argv[0] == "sim-check":
        from imarker.evaluation.realism import REFERENCES

        argv[2:2] = ["--setup", sorted(REFERENCES)[0]]
    rc, _, err = contract(argv)
    assert rc == 2 and ("--seed" in err or "--px-per-cm" in err or "--frames" in err), err


# ---- 5. batch -----------------------------------------------------------------------------------------------
def test_batch_names_every_input_uniquely(tmp_path):
    from imarker.evaluation.batch import output_names

    _count("batch")
    names = output_names(["x/a", "y/a", "z/a-2"])
    assert len(set(names)) == 3 and names[0] == "a", names  # main named them a, a-2, a-2
    _count("batch")
    names = output_names(["x/a", "y/a", "z/a-2", "w/a-2", "a-3", "sim:frames=1", "sim:frames=2", "/" + "n" * 300])
    assert len(set(names)) == len(names) and all(len(n) <= 120 for n in names)


def _folder(tmp_path: Path, bad: bytes | None, tiny: bool = False) -> Path:
    folder = tmp_path / ("tiny" if tiny else "bad")
    folder.mkdir()
    src = cv2.imread(str(_first_frame(tmp_path)))
    cv2.imwrite(str(folder / "a.png"), src)
    if tiny:
        cv2.imwrite(str(folder / "b.png"), np.zeros((1, 1, 3), np.uint8))
    else:
        (folder / "b.png").write_bytes(bad)
    cv2.imwrite(str(folder / "c.png"), src)
    return folder


def _first_frame(tmp_path: Path) -> Path:
    out = tmp_path / "sim"
    if not out.exists():
        assert contract(["simulate", "--out", out, "--frames", "1", "--width", "160", "--height", "120"])[0] == 0
    return sorted(out.rglob("*.png"))[0]


@pytest.mark.parametrize("kind", ["unreadable", "tiny"])
def test_batch_reports_lost_frames_and_exits_2(tmp_path, kind):
    _count("batch")
    folder = _folder(tmp_path, b"\x89PNG\r\n\x1a\nbroken", tiny=kind == "tiny")
    out = tmp_path / "out"
    rc, _, err = contract(["batch", folder, "--out", out, "--workers", "1"], bound=120)
    assert rc == 2, err
    (summary,) = json.loads((out / "summary.json").read_text())
    assert summary["error"] and "b.png" in summary["error"] and summary["frames"] == 2


@pytest.mark.parametrize("kind", ["unreadable", "tiny"])
def test_detect_on_a_folder_with_one_bad_file_reads_every_good_one(tmp_path, kind):
    _count("batch")
    folder = _folder(tmp_path, b"\x00" * 10, tiny=kind == "tiny")
    rc, out, err = contract(["detect", folder, "--json"], bound=60)
    assert rc == 2 and "b.png" in err and len(json_lines(out)) == 2, err


def test_batch_with_a_video_losing_frames_fails_that_recording(tmp_path):
    _count("batch")
    video = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for _ in range(24):
        w.write(np.full((48, 64, 3), 90, np.uint8))
    w.release()
    data = bytearray(video.read_bytes())
    soi = [i for i in range(len(data) - 1) if data[i] == 0xFF and data[i + 1] == 0xD8]
    for i in soi[5:22]:  # 17 of 24 JPEG frames broken
        data[i + 2 : i + 200] = b"\x00" * 198
    video.write_bytes(bytes(data))
    out = tmp_path / "out"
    rc, _, err = contract(["batch", video, "--out", out, "--workers", "1"], bound=120)
    (summary,) = json.loads((out / "summary.json").read_text())
    assert rc == 2 and summary["error"], (summary, err)


def test_batch_ctrl_c_prints_no_traceback(tmp_path):
    _count("signals")
    p = _spawn(["batch", "sim:frames=2000,width=160,height=120", "sim:frames=2000,width=160,height=120",
                "--out", tmp_path / "out", "--workers", "2"], start_new_session=True)
    time.sleep(8.0)
    os.killpg(p.pid, signal.SIGINT)  # a terminal's Ctrl-C reaches the whole process group
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "Traceback" not in err and "KeyboardInterrupt" not in err, err


def test_gui_ctrl_c_exits_130(tmp_path):
    pytest.importorskip("aiohttp")
    _count("signals")
    p = _spawn(["gui", "sim:frames=3,width=128,height=96,markers=1", "--port", "0", "--out-dir", tmp_path])
    assert p.stdout.readline().startswith("http://")
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "Traceback" not in err, err


def test_ros_ctrl_c_exits_130():
    pytest.importorskip("rclpy")
    pytest.importorskip("imarker_msgs")
    _count("signals")
    p = _spawn(["ros", "--node-name", "imarker_sigint_probe"],
               env={**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    deadline = time.time() + 60
    time.sleep(6.0)
    assert p.poll() is None and time.time() < deadline
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "Traceback" not in err, err


# ---- 6. ROS start parameters and params files ------------------------------------------------------------------
PARAMS_TEXTS = {
    "deep nesting": "/**:\n  ros__parameters:\n    a: " + "[" * 3000 + "]" * 3000 + "\n",
    "/** a number": "/**: 5\n",
    "ros__parameters a list": "/**:\n  ros__parameters: [1]\n",
    "huge integer": "/**:\n  ros__parameters:\n    marker:\n      size: " + "9" * 400 + "\n",
    "duplicate key": "/**:\n  ros__parameters:\n    mode: masking\n    mode: temporal\n",
    "diagnostics_period_s 1e-6": "/**:\n  ros__parameters:\n    diagnostics_period_s: 1.0e-6\n",
    "stale_stamp_s 1e300": "/**:\n  ros__parameters:\n    stale_stamp_s: 1.0e300\n",
    "sync.slop_s 1e300": "/**:\n  ros__parameters:\n    sync:\n      slop_s: 1.0e300\n",
    "marker.frames empty name": "/**:\n  ros__parameters:\n    marker:\n      frames: {3: ''}\n",
    "unknown key": "/**:\n  ros__parameters:\n    no_such_key: 1\n",
    "not YAML": "/**: [\n",
    "over 1 MB": "# " + "x" * (2**20 + 10) + "\n",
}


@pytest.mark.parametrize("case", sorted(PARAMS_TEXTS))
def test_fuzz_ros_params_files(tmp_path, case):
    _count("ROS start parameters and params files")
    p = tmp_path / "params.yaml"
    p.write_text(PARAMS_TEXTS[case])
    rc, _, err = contract(["ros", "--params-file", p], bound=30)
    assert rc == 2 and str(p) in err or "params" in err, err


def test_fuzz_ros_params_file_bytes(tmp_path):
    for data in (b"/**: {ros__parameters: {mode: \xff}}\n", np.random.default_rng(1).integers(0, 256, 300, np.uint8).tobytes()):
        _count("ROS start parameters and params files")
        p = tmp_path / "params.yaml"
        p.write_bytes(data)
        assert contract(["ros", "--params-file", p], bound=30)[0] == 2


# ---- 7. numeric bounds: every numeric field of the config and of the node refuses 1e300 -------------------------
def test_every_numeric_field_has_an_upper_bound():
    from imarker.config import PipelineConfig, flatten_config, with_overrides
    from imarker.rosmsg.params import NodeOptions, SyncOptions
    from imarker.types import ImarkerError

    cfg = PipelineConfig()
    accepted = []
    for key, value in flatten_config(cfg).items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        _count("numeric bounds")
        try:
            with_overrides(cfg, {key: 1e300 if isinstance(value, float) else 10**300})
            accepted.append(key)
        except ImarkerError:
            pass
    for model in (NodeOptions, SyncOptions):
        for name, f in model.model_fields.items():
            if f.annotation in (int, float):
                _count("numeric bounds")
                with pytest.raises(Exception, match=name):
                    model(**{name: 1e300})
    assert not accepted
