"""The compiled kernels made ready before the first frame (:func:`prepare`), announced when that
takes a while, and compiled in two processes on a first run.

A first run after an install compiles every numba kernel: about 75 s on the 2-core development
machine, in two groups of about equal size (:data:`FIRST` here: the corner, code and pose loops and
the dual-vision pass, 38 s; :data:`SECOND` in a helper process: the own quad search, the border
following and the masking range test, 41 s); numba's cache then holds them, and later runs load
them in about a second. :func:`prepare` runs :data:`FIRST` itself; if that is still running after
``after_s`` seconds (a cold cache: loading takes about one), it says why the run waits and starts a
helper process on :data:`SECOND`, waits for it, and then loads :data:`SECOND` from the cache. A
helper that fails leaves the same work to this process (with a warning): the kernels are the same
either way. Measured on an empty ``NUMBA_CACHE_DIR``: ``imarker detect`` 46 s, against 68 s in one
process the same day; ``imarker batch`` of two recordings on two workers, which prepares the
kernels once before its workers start (they share the cache), 34 s against 57 s with every worker
compiling its own.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable

from .types import ImarkerError

__all__ = ["COMPILE_NOTICE", "prepare"]

log = logging.getLogger("imarker")

#: what :func:`prepare` announces when the kernels take a while (a first run compiles them)
COMPILE_NOTICE = ("compiling imarker's kernels: the first run after an install takes up to a minute on 2 cores, "
                  "later runs load them from the cache in about a second")


def _first() -> None:
    from .kernels import prepare as prepare_kernels

    prepare_kernels(("loops", "dual_vision"))


def _second() -> None:
    from .kernels import prepare as prepare_kernels
    from .recognition.quads import warm_up

    prepare_kernels(("masking",))
    warm_up()


#: the kernel groups: this process's, and the one a helper process compiles on a first run
FIRST: Callable[[], None] = _first
SECOND: Callable[[], None] = _second
#: the helper's command (the same interpreter, :data:`SECOND` of this package)
HELPER = [sys.executable, "-c", "from imarker.warmup import SECOND; SECOND()"]


class _Helper:
    """The timer that announces a slow preparation and starts the helper process while
    :data:`FIRST` runs (``phase`` "first"), and the helper's process."""

    def __init__(self, announce: Callable[[str], object] | None, after_s: float) -> None:
        self.announce = announce
        self.lock = threading.Lock()
        self.phase = "first"
        self.process: subprocess.Popen | None = None
        self.timer = threading.Timer(after_s, self._fire)
        self.timer.daemon = True

    def _fire(self) -> None:
        with self.lock:
            if self.phase == "first":
                env = dict(os.environ)
                # the helper imports this very package (a source tree on PYTHONPATH or sys.path alike)
                root = str(Path(__file__).resolve().parents[1])
                env["PYTHONPATH"] = os.pathsep.join([root] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
                try:
                    self.process = subprocess.Popen(HELPER, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                                    stderr=subprocess.PIPE)
                except OSError as exc:  # (no interpreter to start: this process compiles both groups)
                    log.warning("could not start the kernel-compiling helper process (%s); compiling them here instead", exc)
        if self.announce is not None:
            self.announce(COMPILE_NOTICE)

    def first_done(self) -> None:
        """:data:`FIRST` is done: no helper starts any more; a running one is waited for."""
        with self.lock:
            self.phase = "second"
            process = self.process
        if process is None:
            return
        _, err = process.communicate()
        if process.returncode != 0:
            tail = err.decode(errors="replace").strip().splitlines()[-1:] if err else []
            log.warning("the kernel-compiling helper process failed (exit %s%s); compiling them here instead",
                        process.returncode, f": {tail[0]}" if tail else "")

    def close(self) -> None:
        self.timer.cancel()
        with self.lock:
            self.phase = "closed"
            process = self.process
        if process is not None and process.poll() is None:  # interrupted: the helper goes too
            process.kill()
            process.wait()


def prepare(announce: Callable[[str], object] | None = None, after_s: float = 2.0) -> float:
    """Compile every loop recognition and pose run (or load them from the cache) now rather than in
    the first frame; returns the seconds it took, for front ends to report apart from the per-frame
    times. If it is still running after ``after_s`` seconds, ``announce`` (if given) is called once
    with :data:`COMPILE_NOTICE`, from a timer thread, and a helper process compiles the second
    group of kernels meanwhile (module docstring)."""
    if not after_s >= 0:
        raise ImarkerError(f"after_s must be >= 0 seconds, got {after_s!r}")
    helper = _Helper(announce, after_s)
    t0 = time.perf_counter()
    helper.timer.start()
    try:
        FIRST()
        helper.first_done()
        SECOND()
    finally:
        helper.close()
    return time.perf_counter() - t0
