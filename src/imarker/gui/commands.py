"""The worker thread's command queue: other threads queue a function and wait for its result;
the worker runs queued functions between frames."""

from __future__ import annotations

import concurrent.futures
import queue
import time
from typing import Any, Callable

__all__ = ["CommandQueue"]


class CommandQueue:
    """Functions queued by any thread, run by the one thread that calls :meth:`serve`."""

    def __init__(self) -> None:
        self._queue: queue.Queue = queue.Queue()

    def submit(self, fn: Callable[[], Any]) -> concurrent.futures.Future:
        """Queue ``fn`` without waiting; its future holds the result or the exception."""
        fut: concurrent.futures.Future = concurrent.futures.Future()
        self._queue.put((fn, fut))
        return fut

    def call(self, fn: Callable[[], Any], timeout: float) -> Any:
        """Queue ``fn``, wait up to ``timeout`` s, and return its result (or raise its exception)."""
        return self.submit(fn).result(timeout)

    def wake(self) -> None:
        """End a :meth:`serve` that waits (used to stop the worker)."""
        self._queue.put(None)

    def serve(self, timeout: float) -> None:
        """Run queued commands; wait up to ``timeout`` s for the first one."""
        deadline = time.perf_counter() + timeout
        while True:
            try:
                item = self._queue.get(timeout=max(0.0, deadline - time.perf_counter()))
            except queue.Empty:
                return
            if item is None:
                return
            fn, fut = item
            try:
                fut.set_result(fn())
            except BaseException as exc:
                fut.set_exception(exc)
            if deadline - time.perf_counter() <= 0:
                return
