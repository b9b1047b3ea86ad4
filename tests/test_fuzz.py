"""Fuzz battery of the CLI contract: generated bad inputs of every kind the CLI reads.

Every case runs ``imarker.cli.main.main`` in-process (a handful of signal cases run a
subprocess) and must end within a time bound with exit 0 or 2, at most one ``error:`` line on
stderr (exactly one for exit 2) and no traceback; where the input was partly good, every good
frame's result must be on stdout. Inputs are generated here: out-of-range and non-finite values
for every numeric config key and ``sim:`` option, random bytes and truncations of real files
(``../shared/real``), corrupt videos, camera/rig/config files with wrong types, output paths on
or under files.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from imarker.cli.main import main, raised_from
from imarker.config import PipelineConfig, flatten_config

REAL = Path(__file__).resolve().parents[2] / "shared" / "real"
#: a one-marker scene small enough that every valid case runs in milliseconds
TINY = "sim:frames=1,width=128,height=96,markers=1"
TIME_BOUND_S = 20.0


class _Timeout(Exception):
    pass


def _alarm(_signum, _frame):
    raise _Timeout()


def run_cli(argv: list[str], bound: float = TIME_BOUND_S) -> tuple[int, str, str]:
    """``main(argv)`` with captured output; fails the test if it runs longer than ``bound`` s."""
    out, err = io.StringIO(), io.StringIO()
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, bound)
    t0 = time.perf_counter()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = main([str(a) for a in argv])
            except SystemExit as exc:  # --help, --version
                rc = int(exc.code or 0)
    except Exception as exc:
        # the alarm may land inside a C extension (numba loading a cached kernel), which wraps it
        if not raised_from(exc, _Timeout):
            raise
        pytest.fail(f"imarker {' '.join(map(str, argv))} ran longer than {bound} s")
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    assert time.perf_counter() - t0 < bound
    return rc, out.getvalue(), err.getvalue()


def check_contract(argv: list[str], rc: int, err: str) -> None:
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert "Traceback" not in err, f"imarker {argv}: traceback\n{err}"
    assert rc in (0, 2), f"imarker {argv}: exit {rc}\n{err}"
    assert len(errors) <= 1, f"imarker {argv}: {len(errors)} error lines\n{err}"
    if rc == 2:
        assert len(errors) == 1, f"imarker {argv}: exit 2 without one error: line\n{err}"


def contract(argv: list[str], bound: float = TIME_BOUND_S) -> tuple[int, str, str]:
    rc, out, err = run_cli(argv, bound)
    check_contract(argv, rc, err)
    return rc, out, err


def json_lines(out: str) -> list[dict]:
    return [json.loads(line) for line in out.splitlines() if line.startswith("{")]


# ---- 1. argv: argparse errors, help, bare command -------------------------------------------------
ARGV_CASES = [
    [],
    ["--bogus"],
    ["detect", "--mode", "foo"],
    ["detect", "--unknown-flag"],
    ["detect", "--max-frames", "x"],
    ["detect", "--max-frames", "0"],
    ["detect", "--max-frames", "-5"],
    ["detect", "--marker-size", "abc"],
    ["detect", "--marker-size", "nan"],
    ["detect", "--marker-size", "inf"],
    ["detect", "--marker-size", "-1"],
    ["detect", "--hsv-lower", "1,2"],
    ["detect", "--hsv-lower", "a,b,c", "--hsv-upper", "1,2,3"],
    ["detect", "--hsv-lower", "500,0,0", "--hsv-upper", "600,255,255"],
    ["detect", "--range", "9,1"],
    ["detect", "--range", "x"],
    ["detect", "--set", "noequals"],
    ["detect", "--set", "=3"],
    ["detect", "--set", "no.such.key=1"],
    ["detect", "--dictionary", "DICT_NOPE"],
    ["detect", "--channel", "purple"],
    ["config"],
    ["config", "--defaults", "--check", "x"],
    ["evaluate"],
    ["evaluate", "nope"],
    ["evaluate", "pose-vs-angle", "--frames", "x"],
    ["calibrate"],
    ["batch"],
    ["simulate"],
    ["gui", "--port", "70000", TINY],
    ["gui", "--port", "x"],
    ["--version"],
    ["-v"],
] + [[cmd, "--help"] for cmd in ("detect", "config", "simulate", "evaluate", "batch", "calibrate", "gui", "ros")] + [
    ["evaluate", name, "--help"] for name in ("pose-vs-angle", "range-vs-angle", "low-light", "profile", "all", "recorded")
]


@pytest.mark.parametrize("argv", ARGV_CASES, ids=lambda a: " ".join(a) or "bare")
def test_fuzz_argv(argv):
    rc, out, err = contract(argv)
    if "--help" in argv or "--version" in argv:
        assert rc == 0 and (out or err)
    elif argv and argv[0] in ("detect", "config", "evaluate", "calibrate", "batch", "simulate", "gui") and argv[-1] != "-v":
        assert rc == 2


# ---- 2. every numeric config key, out of range and non-finite -------------------------------------
def _numeric_keys() -> list[str]:
    flat = flatten_config(PipelineConfig())
    return sorted(k for k, v in flat.items() if isinstance(v, (int, float)) and not isinstance(v, bool))


BAD_NUMBERS = ["1e300", "-1e300", ".nan", ".inf", "nan", "abc", "100001", "999999", "-3", "[1, 2]"]


@pytest.mark.parametrize("key", _numeric_keys())
def test_fuzz_config_values(key):
    accepted = 0
    for value in BAD_NUMBERS:
        rc, out, err = contract(["detect", TINY, "--json", "--set", f"{key}={value}"])
        if rc == 0:
            accepted += 1
            assert len(json_lines(out)) == 1
    # the huge, non-finite and non-numeric values are refused for every key
    assert accepted <= 3, f"{key} accepted {accepted} of {BAD_NUMBERS}"


@pytest.mark.parametrize("key", ["postprocess.median_kernel", "postprocess.blur_kernel", "postprocess.open_kernel",
                                 "postprocess.close_kernel", "postprocess.erode_kernel"])
def test_fuzz_kernel_sizes_are_bounded(key):
    rc, _, err = contract(["detect", TINY, "--set", f"{key}=100001"], bound=10)
    assert rc == 2 and "at most 101" in err
    rc, out, _ = contract(["detect", TINY, "--json", "--set", f"{key}=101"], bound=10)
    assert rc == 0 and len(json_lines(out)) == 1


# ---- 3. sim: options --------------------------------------------------------------------------------
SIM_NUMERIC = ["frames", "seed", "width", "height", "distance", "angle", "roll", "markers", "id", "size", "lux", "fps",
               "jpeg", "motion", "torch_power", "extinction", "split_ratio", "sync_offset", "lc_tau_off_ms",
               "occluders", "highlights", "defocus"]
SIM_BAD = ["inf", "nan", "-1", "1e9", "20000", "1000000", "abc", "", "-inf"]


@pytest.mark.parametrize("key", SIM_NUMERIC)
def test_fuzz_sim_options(key):
    base = {"frames": "1", "width": "128", "height": "96", "markers": "1"}
    for value in SIM_BAD:
        opts = {**base, key: value}
        uri = "sim:" + ",".join(f"{k}={v}" for k, v in opts.items())
        rc, out, err = contract(["detect", uri, "--json", "--max-frames", "1"])
        if rc == 0:
            assert len(json_lines(out)) == 1
            assert value not in ("inf", "nan", "-inf", "abc", "", "1e9"), f"sim {key}={value} accepted"


def test_fuzz_sim_unknown_and_malformed_options():
    for uri in ["sim:nope=1", "sim:width", "sim:,,,", "sim:setup=nope", "sim:variant=", "sim:realtime=maybe",
                "sim:" + "x" * 10000, "sim:width=1e2", "sim:frames=1.5"]:
        contract(["detect", uri, "--max-frames", "1"])


def test_fuzz_simulate_command_uses_the_same_ranges(tmp_path):
    for extra in (["--width", "20000"], ["--fps", "inf"], ["--motion", "nan"], ["--occluders", "1000000"],
                  ["--highlights", "-1"], ["--torch-power", "nan"]):
        rc, _, _ = contract(["simulate", "--out", tmp_path / "s", "--frames", "1", *extra])
        assert rc == 2
    assert not (tmp_path / "s").exists()


# ---- 4. image files: random bytes, truncations of real files, lying headers ----------------------------
def _png_header(w: int, h: int) -> bytes:
    import struct
    import zlib

    def chunk(t: bytes, d: bytes) -> bytes:
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")


def _real_files() -> list[Path]:
    if not REAL.is_dir():
        pytest.skip(f"real captures not found at {REAL}")
    return sorted(p for p in REAL.iterdir() if p.suffix.lower() in (".png", ".jpg"))


def test_fuzz_random_bytes_as_images(tmp_path):
    rng = np.random.default_rng(0)
    for k, ext in enumerate([".png", ".jpg", ".bmp", ".tif", ".webp", ".pgm", ".exr", ".unknown", ".png", ".jpg"]):
        p = tmp_path / f"r{k}{ext}"
        p.write_bytes(rng.integers(0, 256, int(rng.integers(0, 4096)), dtype=np.uint8).tobytes())
        rc, _, _ = contract(["detect", p])
        assert rc == 2


@pytest.mark.parametrize("w, h", [(60000, 60000), (20000, 20000), (0, 10), (1, 1), (65535, 1)])
def test_fuzz_lying_png_headers(tmp_path, w, h):
    p = tmp_path / "lie.png"
    p.write_bytes(_png_header(w, h))
    rc, _, _ = contract(["detect", p], bound=10)
    assert rc == 2


def test_fuzz_truncated_real_files(tmp_path):
    for src in _real_files()[:3]:
        data = src.read_bytes()
        for frac in (0.0, 0.01, 0.3, 0.9):
            p = tmp_path / f"t{int(frac * 100)}{src.suffix}"
            p.write_bytes(data[: int(len(data) * frac)])
            contract(["detect", p, "--json"])


def test_fuzz_folder_with_bad_images_processes_every_good_one(tmp_path):
    rng = np.random.default_rng(1)
    good = []
    for i in range(6):
        p = tmp_path / f"{i:02d}.png"
        if i in (1, 4):
            p.write_bytes(rng.integers(0, 256, 300, dtype=np.uint8).tobytes() if i == 1 else b"")
        else:
            cv2.imwrite(str(p), np.full((48, 64, 3), 40 * i, np.uint8))
            good.append(i)
    rc, out, err = contract(["detect", tmp_path, "--json"])
    assert rc == 2
    assert [d["frame"] for d in json_lines(out)] == good
    assert "01.png" in err and "04.png" in err


# ---- 5. videos ----------------------------------------------------------------------------------------
def _video(path: Path, n: int = 20) -> Path:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (96, 64))
    for i in range(n):
        w.write(np.full((64, 96, 3), 10 * i, np.uint8))
    w.release()
    return path


def test_fuzz_video_with_corrupt_frames_reports_the_loss(tmp_path):
    data = bytearray(_video(tmp_path / "v.avi").read_bytes())
    rng = np.random.default_rng(2)
    for frac in (0.35, 0.55):
        o = int(len(data) * frac)
        data[o:o + 300] = rng.integers(0, 256, 300, dtype=np.uint8).tobytes()
    bad = tmp_path / "c.avi"
    bad.write_bytes(bytes(data))
    rc, out, err = contract(["detect", bad, "--json"])
    frames = json_lines(out)
    assert 10 <= len(frames) < 20
    assert rc == 2 and f"{20 - len(frames)} of 20 frames could not be decoded" in err


def test_fuzz_truncated_and_random_videos(tmp_path):
    data = _video(tmp_path / "v.avi").read_bytes()
    for frac in (0.05, 0.5, 0.95):
        p = tmp_path / f"t{int(frac * 100)}.avi"
        p.write_bytes(data[: int(len(data) * frac)])
        rc, out, err = contract(["detect", p, "--json"])
        if rc == 0:
            assert len(json_lines(out)) == 20
    rng = np.random.default_rng(3)
    for ext in (".mp4", ".avi", ".mkv"):
        p = tmp_path / f"r{ext}"
        p.write_bytes(rng.integers(0, 256, 5000, dtype=np.uint8).tobytes())
        assert contract(["detect", p])[0] == 2


# ---- 6. camera, rig and config files ------------------------------------------------------------------
def _camera_info(**over) -> dict:
    d = {"image_width": 128, "image_height": 96, "camera_name": "c",
         "camera_matrix": {"rows": 3, "cols": 3, "data": [100.0, 0, 64, 0, 100.0, 48, 0, 0, 1]},
         "distortion_model": "plumb_bob", "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.0] * 5}}
    d.update(over)
    return d


CAMERA_CASES = [
    _camera_info(image_width="abc"),
    _camera_info(image_height=1e300),
    _camera_info(image_width=-5),
    _camera_info(image_width=True),
    _camera_info(camera_matrix={"data": ["a"] * 9}),
    _camera_info(camera_matrix={"data": [[1, 2], [3]]}),
    _camera_info(camera_matrix={"data": [1e300] * 9}),
    _camera_info(camera_matrix={"data": "1 2 3"}),
    _camera_info(camera_matrix={"data": None}),
    _camera_info(camera_matrix={"data": [1] * 8}),
    _camera_info(distortion_coefficients={"data": ["x"]}),
    _camera_info(distortion_coefficients={"data": [float("nan")] * 5}),
    {"camera_matrix": 5},
    [1, 2, 3],
    "just a string",
]


def test_fuzz_camera_files(tmp_path):
    for k, case in enumerate(CAMERA_CASES):
        p = tmp_path / f"cam{k}.yaml"
        p.write_text(yaml.safe_dump(case))
        rc, _, _ = contract(["detect", TINY, "--camera", p])
        assert rc == 2, case
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump(_camera_info()))
    assert contract(["detect", TINY, "--camera", good])[0] == 0
    text = good.read_bytes()
    rng = np.random.default_rng(4)
    for k in range(6):
        p = tmp_path / f"cut{k}.yaml"
        p.write_bytes(text[: int(rng.integers(0, len(text)))] if k < 3 else rng.integers(0, 256, 200, dtype=np.uint8).tobytes())
        contract(["detect", TINY, "--camera", p])
    opencv = tmp_path / "cv.yaml"
    opencv.write_text("%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1, 2 ]\n")
    contract(["detect", TINY, "--camera", opencv])


RIG = {"imarker_rig": 1, "homography": np.eye(3).tolist(), "mirrored": True, "first_size": [128, 96],
       "second_size": [128, 96], "gain_ratio": 1.0, "residual_px": 0.1}
RIG_CASES = [
    {**RIG, "mirrored": "no"},
    {**RIG, "mirrored": 1},
    {**RIG, "homography": [[1e300, 0, 0], [0, 1e300, 0], [0, 0, 1e-300]]},
    {**RIG, "homography": [[1, 0, 0], [0, 1, 0], [0, 0, 0]]},
    {**RIG, "homography": [["a", 0, 0], [0, 1, 0], [0, 0, 1]]},
    {**RIG, "homography": [[1, 0], [0, 1]]},
    {**RIG, "homography": "eye"},
    {**RIG, "first_size": ["a", "b"]},
    {**RIG, "first_size": [1e300, 5]},
    {**RIG, "first_size": [128.5, 96]},
    {**RIG, "second_size": 5},
    {**RIG, "gain_ratio": "x"},
    {**RIG, "gain_ratio": float("inf")},
    {**RIG, "gain_ratio": -1},
    {k: v for k, v in RIG.items() if k != "first_size"},
    [1, 2],
]


def test_fuzz_rig_files(tmp_path):
    base = ["detect", "--mode", "spatial", "sim:setup=dual,frames=1,width=128,height=96,markers=1", "--rig"]
    for k, case in enumerate(RIG_CASES):
        p = tmp_path / f"rig{k}.yaml"
        p.write_text(yaml.safe_dump(case))
        rc, _, err = contract([*base, p])
        assert rc == 2, (case, err)
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump(RIG))
    assert contract([*base, good])[0] == 0
    data = good.read_bytes()
    for frac in (0.1, 0.5, 0.9):
        p = tmp_path / f"cut{int(frac * 100)}.yaml"
        p.write_bytes(data[: int(len(data) * frac)])
        contract([*base, p])


CONFIG_TEXTS = [
    "a: [1,\n",
    "mode: {\n",
    "\t- tab",
    "mode: masking\nmode: temporal\n",
    "postprocess:\n  median_kernel: 100001\n",
    "postprocess: 5\n",
    "!!python/object/apply:os.system ['echo pwned']\n",
    "[" * 5000 + "]" * 5000,
    "a: &a [1,2]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a]\nc: &c [*b,*b,*b,*b,*b,*b,*b,*b]\nd: [*c,*c,*c,*c,*c,*c,*c,*c]\n",
    "marker:\n  sizes: {1: .nan}\n",
    "marker:\n  ids: [-1, 99999999999]\n",
    "marker:\n  size: 1e400\n",
    "\x00\x01\x02",
    "",
    "42",
]


def test_fuzz_config_files(tmp_path):
    for k, text in enumerate(CONFIG_TEXTS):
        p = tmp_path / f"c{k}.yaml"
        p.write_text(text, encoding="utf-8", errors="surrogateescape")
        rc, _, _ = contract(["config", "--check", p])
        assert rc == (0 if text.strip() == "" else 2), text[:40]
        contract(["detect", TINY, "--config", p])
    rng = np.random.default_rng(5)
    for k in range(5):
        p = tmp_path / f"rand{k}.yaml"
        p.write_bytes(rng.integers(0, 256, 300, dtype=np.uint8).tobytes())
        contract(["config", "--check", p])


# ---- 7. output paths: checked before the work --------------------------------------------------------------
def test_fuzz_output_paths_on_or_under_files(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    cases = [
        ["detect", TINY, "--save-dir", afile],
        ["detect", TINY, "--save-dir", afile / "sub"],
        ["detect", TINY, "--save-dir", "/proc/imarker-test"],
        ["detect", TINY, "--write-bag", afile / "x.mcap"],
        ["detect", TINY, "--write-bag", afile],
        ["calibrate", "rig", "first", "second", "--out", afile / "rig.yaml"],
        ["calibrate", "camera", "nothing", "--board", "chessboard:9x6:0.025", "--out", afile / "cam.yaml"],
        ["simulate", "--out", afile, "--frames", "1", "--width", "64", "--height", "48"],
        ["batch", TINY, "--out", afile],
    ]
    for argv in cases:
        rc, out, err = contract(argv, bound=10)
        named = "/proc/imarker-test" if "/proc/imarker-test" in argv else str(afile)
        assert rc == 2 and named in err, (argv, err)
        assert not json_lines(out)
    assert afile.read_text() == "x"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


# ---- 8. batch: failing recordings are reported, the rest complete --------------------------------------------
def test_fuzz_batch_with_failing_recordings(tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    out = tmp_path / "out"
    rc, stdout, err = contract(["batch", TINY, bad, "sim:frames=2,width=128,height=96,markers=1,seed=1",
                                tmp_path / "missing", "--out", out, "--workers", "1"], bound=120)
    assert rc == 2 and "2 of 4 recordings failed" in err
    assert len((out / "sim.jsonl").read_text().splitlines()) == 1
    assert len((out / "sim-2.jsonl").read_text().splitlines()) == 2
    summary = json.loads((out / "summary.json").read_text())
    assert [bool(s["error"]) for s in summary] == [False, True, False, True]
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


# ---- 9. the library: 0x0 images and non-finite numbers give ImarkerError -------------------------------------
def test_fuzz_library_rejects_empty_images_with_imarker_error():
    from imarker import ImarkerError
    from imarker.drawing import to_bgr
    from imarker.pipeline import Pipeline
    from imarker.postprocess import erode, gaussian_blur, median_filter, morphology
    from imarker.recognition import detect_markers
    from imarker.types import Frame

    calls = [
        lambda img: detect_markers(img),
        lambda img: median_filter(img, 3),
        lambda img: erode(img, 3),
        lambda img: gaussian_blur(img, 3),
        lambda img: morphology(img, "open", 3),
        lambda img: to_bgr(img),
        lambda img: Pipeline(PipelineConfig()).process(Frame(img, index=0, timestamp=0.0)),
    ]
    tried = 0
    for shape in [(0, 0), (0, 7), (7, 0)]:
        for call in calls:
            tried += 1
            with pytest.raises(ImarkerError):
                call(np.zeros(shape, np.uint8))
    assert tried == 21


# ---- 10. signals (subprocesses) -------------------------------------------------------------------------------
def _spawn(args: list[str], **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "imarker", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


#: what the ``imarker`` console script runs, with a line once its three tiny modules are imported
#: (a signal during Python's own start-up, before any imarker code runs, is not ours to handle);
#: the heavy start-up (numpy, OpenCV, pydantic, the sub-commands: ~1 s) follows inside main()
ENTRY = "import sys; from imarker.cli.main import main; print('ready', flush=True); sys.exit(main(sys.argv[1:]))"


@pytest.mark.parametrize("delay", [0.05, 0.3, 0.8])
def test_sigint_during_start_up_prints_no_traceback(delay):
    p = subprocess.Popen([sys.executable, "-c", ENTRY, "detect", TINY], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    time.sleep(delay)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert p.returncode in (0, 130, -signal.SIGINT)


def test_sigint_mid_run_keeps_every_json_line_whole():
    p = _spawn(["detect", "sim:frames=400,width=160,height=120,markers=1", "--json"])
    first = p.stdout.readline()
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    lines = [first] + out.splitlines()
    assert all(json.loads(line)["frame"] >= 0 for line in lines if line.strip())
    assert p.returncode == 130 and "Traceback" not in err


def test_sigterm_during_save_dir_leaves_no_partial_file(tmp_path):
    p = _spawn(["detect", "sim:frames=400,width=320,height=240,markers=1", "--json", "--save-dir", tmp_path])
    p.stdout.readline()
    time.sleep(0.7)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143 and "Traceback" not in err
    pngs = sorted(tmp_path.glob("*.png"))
    assert pngs and not [q for q in tmp_path.iterdir() if q.name.startswith(".")]
    for q in pngs:  # every file under its final name is complete
        assert cv2.imread(str(q), cv2.IMREAD_UNCHANGED) is not None, q


def test_gui_ctrl_c_exits_cleanly(tmp_path):
    pytest.importorskip("aiohttp")
    p = _spawn(["gui", "sim:frames=3,width=128,height=96,markers=1", "--port", "0", "--out-dir", tmp_path])
    assert p.stdout.readline().startswith("http://")
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=30)
    assert "Traceback" not in err and "Event loop is closed" not in err, err
    assert p.returncode in (0, 130)


def test_gui_with_an_unreadable_source_exits_2(tmp_path):
    pytest.importorskip("aiohttp")
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\nbroken")
    rc, out, err = contract(["gui", bad, "--port", "0", "--out-dir", tmp_path], bound=30)
    assert rc == 2 and "bad.png" in err and not out


def test_time_bound_helper_fails_a_slow_case():
    assert math.isfinite(TIME_BOUND_S)
    with pytest.raises(pytest.fail.Exception, match="ran longer than"):
        run_cli(["detect", "sim:frames=10000,width=128,height=96,markers=1", "--json"], bound=0.3)
