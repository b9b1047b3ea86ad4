"""Batch processing of many recordings: a local process pool, or Ray for a cluster.

Each recording (any source string :func:`imarker.sources.open_source` accepts: a folder, a
video, a bag, ``pair:A,B``, ``sim:...``) is processed by one worker with its own
:class:`~imarker.pipeline.Pipeline`. The worker returns the detections as JSON Lines (one object
per frame, without the timings, which are machine-dependent) and a summary; the driver writes
``<name>.jsonl`` per recording and ``summary.json``/``summary.csv``. Both engines run the same
function and the driver writes every file, so the outputs are byte-identical whichever engine
ran, and Ray workers need no shared output folder (inputs must be readable on every node).

Each recording's file is written (atomically) as soon as it finishes, and the summaries are
rewritten after each one, so an interrupted batch keeps every finished result. A recording
that fails in any way (unreadable input, a bug, a crashed worker) is reported in its summary's
``error`` and the others complete.

Example
-------
>>> summaries = run_batch(["rec1/", "rec2.mp4"], PipelineConfig(mode="thresholding"), "out/")  # doctest: +SKIP
>>> summaries = run_batch(inputs, cfg, "out/", engine="ray", address="ray://head:10001")       # doctest: +SKIP
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import logging
import os
import re
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import multiprocessing
import numpy as np

from ..config import PipelineConfig, config_from_dict, config_to_dict
from ..fileio import check_output_dir, write_text
from ..sources.base import missing_extra
from ..types import ImarkerError
from ..warmup import prepare

__all__ = ["ENGINES", "RecordingSummary", "process_recording", "run_batch", "output_names"]

ENGINES = ("process", "ray")


@dataclass
class RecordingSummary:
    """What one recording produced (the timings are the only machine-dependent fields)."""

    input: str
    name: str
    frames: int = 0
    processed: int = 0  #: frames not skipped
    detections: int = 0
    ids: dict[str, int] = field(default_factory=dict)  #: id -> frames it was detected in (not detections)
    sha256: str = ""  #: digest of the JSON Lines output
    median_ms: float = 0.0  #: median total stage time per frame
    error: str = ""

    def to_row(self) -> dict[str, Any]:
        d = asdict(self)
        d["ids"] = json.dumps(self.ids, sort_keys=True)
        return d


def _frame_line(result) -> str:
    d = result.to_dict()
    d.pop("timings_ms", None)
    return json.dumps(d, sort_keys=True, separators=(",", ":"))


class _WorkerLog(logging.Handler):
    """A worker process's log lines on stderr with the CLI's prefix and the recording's name
    (``warning: sim-2: no camera intrinsics ...``); a worker has no CLI to set one up."""

    recording = ""

    def emit(self, record: logging.LogRecord) -> None:
        prefix = "info" if record.levelno < logging.WARNING else "warning"
        sys.stderr.write(f"{prefix}: {self.recording}: {record.getMessage()}\n")


def _worker_log(name: str) -> None:
    """Name ``name`` in this process's imarker log lines; installs :class:`_WorkerLog` where the
    ``imarker`` logger has no handler of its own (a pool or Ray worker)."""
    log = logging.getLogger("imarker")
    handler = next((h for h in log.handlers if isinstance(h, _WorkerLog)), None)
    if handler is None and not log.handlers:
        handler = _WorkerLog()
        log.addHandler(handler)
        log.setLevel(logging.WARNING)
    if handler is not None:
        handler.recording = name


def process_recording(spec: str, config: dict[str, Any], name: str) -> tuple[RecordingSummary, str]:
    """Run the pipeline over one recording; returns (summary, JSON Lines text).

    Module-level and picklable: both engines call it in the worker. A recording that fails
    (ImarkerError for an unreadable input, or any other exception) yields a summary with
    ``error`` set and the frames processed before the failure, so one bad input neither aborts
    a long batch nor loses the good frames.
    """
    import cv2

    from ..pipeline import Pipeline
    from ..sources import open_source
    from ..sources.capture import ThreadedCapture

    cv2.setNumThreads(1)
    _worker_log(name)
    summary = RecordingSummary(input=spec, name=name)
    lines: list[str] = []
    totals: list[float] = []
    try:
        cfg = config_from_dict(config)
        pipe = Pipeline(cfg)
        with open_source(spec) as opened:
            if cfg.mode.needs_pair and not opened.is_pair:
                raise ImarkerError(f"{spec}: spatial mode needs a pair source per recording (pair:A,B or sim:setup=dual)")
            # frames read ahead in a reader thread, none dropped: decoding overlaps processing
            ahead = cfg.stream.prefetch
            src = ThreadedCapture(opened, queue_size=ahead, drop="never") if ahead else opened
            try:
                pipe.adopt_intrinsics(opened)
                for frame in src:
                    res = opened.process_or_lose(pipe.process, frame)
                    if res is None:
                        continue
                    summary.frames += 1
                    if not res.skipped:
                        summary.processed += 1
                    summary.detections += len(res.detections)
                    for mid in sorted({d.id for d in res.detections}):
                        summary.ids[str(mid)] = summary.ids.get(str(mid), 0) + 1
                    totals.append(res.timings.total)
                    lines.append(_frame_line(res))
            finally:
                src.close()  # stops the reader thread (the source closes twice: safe)
            if opened.lost:  # as detect exits 2 on the same input, the recording is reported failed
                summary.error = (f"{len(opened.lost)} input frame(s) or file(s) could not be used "
                                 f"({'; '.join(opened.lost[:3])}); the {summary.frames} good frames are in the file")
    except ImarkerError as exc:
        summary.error = str(exc)
    except Exception as exc:  # noqa: BLE001 - reported in the summary; the batch goes on
        summary.error = f"internal error {type(exc).__name__}: {exc}"
    text = "".join(line + "\n" for line in lines)
    summary.sha256 = hashlib.sha256(text.encode()).hexdigest()
    summary.median_ms = float(np.median(totals)) if totals else 0.0
    return summary, text


def output_names(inputs: Sequence[str]) -> list[str]:
    """A distinct, file-system-safe output name per input (stem, de-duplicated with -2, -3...)."""
    names: list[str] = []
    seen: dict[str, int] = {}
    taken: set[str] = set()
    from ..sources import scheme_names

    schemes = set(scheme_names())
    for spec in inputs:
        head = str(spec).partition(":")[0].lower()
        # a URI (sim:..., uvc:0) is named by its scheme; a path by its stem
        stem = head if head in schemes else (Path(str(spec).rstrip("/\\")).stem or "recording")
        stem = re.sub(r"[^A-Za-z0-9._-]+", "_", stem).strip("._") or "recording"
        stem = stem[:120]
        n = seen.get(stem, 0) + 1
        name = stem if n == 1 else f"{stem}-{n}"
        while name in taken:  # x/a, y/a, z/a-2: the second a must not become a-2 as well
            n += 1
            name = f"{stem}-{n}"
        seen[stem] = n
        taken.add(name)
        names.append(name)
    return names


Job = tuple[str, dict, str]


def _failed(job: Job, exc: BaseException) -> tuple[RecordingSummary, str]:
    """The summary of a recording whose worker raised (or died): reported, the batch goes on."""
    spec, _, name = job
    what = str(exc) if isinstance(exc, ImarkerError) else f"internal error {type(exc).__name__}: {exc}"
    return RecordingSummary(input=spec, name=name, error=what, sha256=hashlib.sha256(b"").hexdigest()), ""


def _run_process(jobs: list[Job], workers: int) -> Iterator[tuple[int, tuple[RecordingSummary, str]]]:
    """(job index, result) in completion order."""
    # spawn: a forked child would inherit OpenCV's and Ray's threads mid-state
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_quiet_worker)
    try:
        futures = {pool.submit(process_recording, *job): k for k, job in enumerate(jobs)}
        for fut in as_completed(futures):
            k = futures[fut]
            try:
                yield k, fut.result()
            except Exception as exc:  # noqa: BLE001 - any failure of one recording is reported, not fatal
                yield k, _failed(jobs[k], exc)
    except BaseException:
        # Ctrl-C or SIGTERM: the finished recordings are written; stop the others now rather
        # than wait for them (the workers leave quietly on SIGINT, see _quiet_worker)
        pool.shutdown(wait=False, cancel_futures=True)
        for child in multiprocessing.active_children():
            child.terminate()
        raise
    pool.shutdown(wait=True)


def _quiet_worker() -> None:
    """Pool worker start-up: a Ctrl-C (sent to the whole process group) ends the worker at once,
    without the KeyboardInterrupt traceback an idle worker prints; the driver reports the stop."""
    import signal

    signal.signal(signal.SIGINT, lambda *_: os._exit(130))


def _run_ray(jobs: list[Job], workers: int, address: str | None) -> Iterator[tuple[int, tuple[RecordingSummary, str]]]:
    try:
        import ray
    except ImportError:
        raise missing_extra("ray", "ray", "the Ray batch engine") from None
    started = False
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if address:
            kwargs["address"] = address
        else:
            kwargs["num_cpus"] = workers
        try:
            ray.init(**kwargs)
        except ConnectionError as exc:
            raise ImarkerError(f"cannot reach the Ray cluster at {address!r}: {exc}; start it with ray start --head") from None
        started = True
    try:
        remote = ray.remote(num_cpus=1)(process_recording)
        refs = {remote.remote(*job): k for k, job in enumerate(jobs)}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            k = refs[done[0]]
            try:
                yield k, ray.get(done[0])
            except Exception as exc:  # noqa: BLE001 - a failed task (RayTaskError, dead worker) is one recording
                yield k, _failed(jobs[k], exc)
    finally:
        if started:
            ray.shutdown()


def _write_summaries(out: Path, summaries: list[RecordingSummary]) -> None:
    stable = [{k: v for k, v in asdict(s).items() if k != "median_ms"} for s in summaries]
    write_text(out / "summary.json", json.dumps(stable, indent=2, sort_keys=True) + "\n")
    buf = io.StringIO(newline="")
    rows = [s.to_row() for s in summaries]
    fields = list(rows[0]) if rows else list(RecordingSummary.__dataclass_fields__)
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    w.writerows(rows)
    write_text(out / "summary.csv", buf.getvalue())


def run_batch(
    inputs: Sequence[str],
    config: PipelineConfig,
    out_dir: str | Path,
    *,
    engine: str = "process",
    workers: int | None = None,
    address: str | None = None,
    on_result: Callable[[RecordingSummary], None] | None = None,
) -> list[RecordingSummary]:
    """Process every input and write ``<out_dir>/<name>.jsonl``, ``summary.json`` and ``summary.csv``.

    Parameters
    ----------
    inputs : source strings, one per recording.
    config : the pipeline configuration every worker uses.
    engine : ``"process"`` (local process pool) or ``"ray"`` (joins ``address``, or starts a
        local Ray instance with ``workers`` CPUs when no address is given).
    workers : parallel workers (default: the CPU count, at most the number of inputs).
    on_result : called with each recording's summary as soon as its file is written.

    Returns the summaries in input order. Raises ImarkerError on an unknown engine, no inputs,
    or a missing Ray installation.
    """
    if engine not in ENGINES:
        raise ImarkerError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if not isinstance(config, PipelineConfig):
        raise ImarkerError(f"config must be a PipelineConfig, got {type(config).__name__}")
    inputs = [str(s) for s in inputs]
    if not inputs:
        raise ImarkerError("no inputs given; pass one or more recordings (folders, videos, bags, sim: URIs)")
    if workers is not None and workers < 1:
        raise ImarkerError(f"workers must be >= 1, got {workers}")
    n = workers or max(1, min(len(inputs), multiprocessing.cpu_count()))
    cfg = config_to_dict(config)
    jobs = [(spec, cfg, name) for spec, name in zip(inputs, output_names(inputs))]
    out = check_output_dir(out_dir, "out_dir")
    if engine == "process" or address is None:
        # the workers share this machine's kernel cache: a first run compiles the kernels once
        # here (in two processes), not in every worker at once
        prepare(announce=lambda notice: logging.getLogger("imarker").warning("%s", notice))
    results = _run_process(jobs, n) if engine == "process" else _run_ray(jobs, n, address)
    done: dict[int, RecordingSummary] = {}
    for k, (summary, text) in results:
        write_text(out / f"{summary.name}.jsonl", text)
        done[k] = summary
        _write_summaries(out, [done[i] for i in sorted(done)])
        if on_result is not None:
            on_result(summary)
    return [done[i] for i in sorted(done)]
