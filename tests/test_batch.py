"""Batch processing: process pool and Ray give identical outputs."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from imarker.cli.main import main
from imarker.config import PipelineConfig
from imarker.evaluation.batch import output_names, process_recording, run_batch
from imarker.config import config_to_dict
from imarker.types import ImarkerError

INPUTS = [
    "sim:setup=printed,markers=1,frames=3,seed=1,width=320,height=240,distance=0.35",
    "sim:setup=printed,markers=1,frames=3,seed=2,width=320,height=240,distance=0.4,angle=20",
    "sim:setup=printed,frames=2,seed=3,width=320,height=240,markers=2,distance=0.45",
]


def _files(d):
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.suffix in (".jsonl", ".json")}


@pytest.fixture(scope="module")
def process_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("proc")
    summaries = run_batch(INPUTS, PipelineConfig(mode="printed"), out, engine="process", workers=2)
    return out, summaries


def test_process_pool_writes_one_file_per_recording(process_out):
    out, summaries = process_out
    assert [s.name for s in summaries] == ["sim", "sim-2", "sim-3"]
    assert [s.frames for s in summaries] == [3, 3, 2]
    assert summaries[0].detections >= 3 and summaries[0].ids == {"10": 3}
    lines = (out / "sim.jsonl").read_text().splitlines()
    assert len(lines) == 3 and json.loads(lines[0])["markers"][0]["id"] == 10
    assert "timings_ms" not in lines[0]
    assert json.loads((out / "summary.json").read_text())[2]["frames"] == 2
    assert (out / "summary.csv").read_text().startswith("input,name,frames")


def test_in_process_run_matches_the_pool(process_out):
    out, summaries = process_out
    summary, text = process_recording(INPUTS[1], config_to_dict(PipelineConfig(mode="printed")), "sim-2")
    assert text.encode() == (out / "sim-2.jsonl").read_bytes() and summary.sha256 == summaries[1].sha256


def test_ray_engine_gives_identical_results(process_out, tmp_path):
    ray = pytest.importorskip("ray")
    out, _ = process_out
    ctx = ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        # the CLI joins the local Ray instance started here through its address
        address = ctx.address_info["gcs_address"]
        rc = subprocess.run(
            [sys.executable, "-m", "imarker", "batch", *INPUTS, "--out", str(tmp_path), "--mode", "printed",
             "--engine", "ray", "--address", address],
            capture_output=True, text=True, timeout=240,
        )
        assert rc.returncode == 0, rc.stderr
        assert "wrote 3 result files" in rc.stdout
    finally:
        ray.shutdown()
    assert _files(tmp_path) == _files(out)


def test_bad_input_is_reported_not_fatal(tmp_path):
    summaries = run_batch([str(tmp_path / "missing"), INPUTS[2]], PipelineConfig(mode="printed"), tmp_path / "o", workers=1)
    assert "source not found" in summaries[0].error and not summaries[1].error


def test_batch_argument_errors(tmp_path, capsys):
    with pytest.raises(ImarkerError, match="engine must be one of"):
        run_batch(INPUTS, PipelineConfig(), tmp_path, engine="spark")
    with pytest.raises(ImarkerError, match="no inputs given"):
        run_batch([], PipelineConfig(), tmp_path)
    with pytest.raises(ImarkerError, match="workers must be >= 1"):
        run_batch(INPUTS, PipelineConfig(), tmp_path, workers=0)
    assert main(["batch", INPUTS[0], "--out", str(tmp_path), "--address", "auto"]) == 2
    assert "--address needs --engine ray" in capsys.readouterr().err


def test_output_names_are_unique_and_safe():
    assert output_names(["a/rec.mp4", "b/rec.mp4", "c/x y/", "sim:setup=dual"]) == ["rec", "rec-2", "x_y", "sim"]


def test_batch_lines_say_what_is_counted_and_worker_warnings_carry_the_prefix(tmp_path):
    import cv2
    import numpy as np

    folder = tmp_path / "photos"
    folder.mkdir()
    from imarker.sources import open_source

    with open_source("sim:setup=printed,markers=2,frames=2,seed=3,width=320,height=240,distance=0.45") as frames:
        for k, f in enumerate(frames):
            cv2.imwrite(str(folder / f"{k:03d}.png"), np.asarray(f.image))
    rc = subprocess.run([sys.executable, "-m", "imarker", "batch", str(folder), "--out", str(tmp_path / "o"),
                         "--mode", "printed", "--workers", "1"], capture_output=True, text=True, timeout=240)
    assert rc.returncode == 0, rc.stderr
    line = next(x for x in rc.stdout.splitlines() if x.startswith("photos:"))
    assert line == "photos: 2 frames, 4 detections; frames per id: 10: 2, 11: 2", line
    warnings = [x for x in rc.stderr.splitlines() if "no camera intrinsics" in x]
    assert warnings and all(x.startswith("warning: photos: no camera intrinsics") for x in warnings), rc.stderr


def test_a_local_batch_prepares_the_kernels_once_before_its_workers_start(tmp_path, monkeypatch):
    """The workers share this machine's kernel cache: a first run compiles once, in the caller
    (two processes), not in every worker at once; a remote Ray cluster is left to its own."""
    import imarker.evaluation.batch as batch

    calls = []
    monkeypatch.setattr(batch, "prepare", lambda announce: calls.append("prepare") or 0.0)
    real = batch._run_process
    monkeypatch.setattr(batch, "_run_process", lambda jobs, n: (calls.append("workers"), real(jobs, n))[1])
    summaries = run_batch(INPUTS[:1], PipelineConfig(mode="printed"), tmp_path / "o", workers=1)
    assert calls == ["prepare", "workers"] and not summaries[0].error
    calls.clear()
    monkeypatch.setattr(batch, "_run_ray", lambda jobs, n, address: iter(()))
    run_batch(INPUTS[:1], PipelineConfig(mode="printed"), tmp_path / "r", engine="ray", address="ray://elsewhere:10001")
    assert calls == []
