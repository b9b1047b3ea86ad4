"""Threaded capture: acquisition runs in its own thread and hands frames over a bounded queue.

A slow consumer (a long pipeline frame, a GUI redraw) never blocks the camera: when the queue is
full the oldest waiting frame (``drop="oldest"``, the default: lowest latency) or the newly
captured one (``drop="newest"``) is discarded and counted. ``Frame.acquisition_ms`` is the time
the wrapped source spent producing the frame (measured in the capture thread, at the source), not
the time the frame waited in the queue.

Example
-------
>>> from imarker.sources import open_source
>>> with ThreadedCapture(open_source("uvc:0"), queue_size=2) as cam:  # doctest: +SKIP
...     for frame in cam:
...         ...
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass
from typing import Iterator

from ..types import Frame, ImarkerError
from .base import Source

__all__ = ["CaptureStats", "ThreadedCapture", "threaded_if"]

log = logging.getLogger("imarker")

@dataclass
class CaptureStats:
    """Counters of a threaded capture."""

    captured: int = 0  #: frames the source produced
    delivered: int = 0  #: frames handed to the consumer
    dropped: int = 0  #: frames discarded because the queue was full


class ThreadedCapture(Source):
    """Iterate ``source`` in a background thread through a bounded queue.

    Parameters
    ----------
    source : Source
        Any source; it is iterated (and closed) by this wrapper.
    queue_size : int
        Frames that may wait for the consumer (>= 1).
    drop : ``"oldest"``, ``"newest"`` or ``"never"``
        Which frame to discard when the queue is full; ``never`` makes the capture thread wait
        (for offline sources read in a thread, where no frame may be lost).

    Errors raised by the source in the capture thread are re-raised to the consumer.
    """

    def __init__(self, source: Source, queue_size: int = 2, drop: str = "oldest") -> None:
        if queue_size < 1:
            raise ImarkerError(f"queue_size must be >= 1, got {queue_size}")
        if drop not in ("oldest", "newest", "never"):
            raise ImarkerError(f"drop must be 'oldest', 'newest' or 'never', got {drop!r}")
        super().__init__(source.name)
        self.source = source
        self.queue_size = queue_size
        self.drop = drop
        self.is_pair = source.is_pair
        self.sequence, self.kind = source.sequence, source.kind
        self.intrinsics = source.intrinsics
        self.live = getattr(source, "live", True)
        self.stats = CaptureStats()
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._ended = False
        self._done = threading.Event()
        self._failure: BaseException | None = None

    @property
    def length(self) -> int | None:
        return self.source.length

    def _put(self, frame: Frame) -> None:
        """Enqueue without blocking the capture thread; drop per policy when full."""
        while not self._stop.is_set():
            try:
                if self.drop == "never":  # offline input: wait for the consumer, lose nothing
                    self._queue.put(frame, timeout=0.05)
                else:
                    self._queue.put_nowait(frame)
                return
            except queue.Full:
                if self.drop == "never":
                    continue
            if self.drop == "oldest":
                try:
                    self._queue.get_nowait()
                except queue.Empty:
                    continue
            with self._lock:
                self.stats.dropped += 1
            if self.drop == "newest":
                return

    def _run(self) -> None:
        try:
            for frame in self.source:
                if self._stop.is_set():
                    break
                with self._lock:
                    self.stats.captured += 1
                self._put(frame)
        except BaseException as exc:  # handed to the consumer, re-raised there
            self._failure = exc
        finally:
            self._done.set()

    def start(self) -> "ThreadedCapture":
        """Start the capture thread (iteration starts it too)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"capture {self.name}", daemon=True)
            self._thread.start()
        return self

    @property
    def finished(self) -> bool:
        """True once the source has ended and every queued frame was taken."""
        return self._ended

    def poll(self, timeout: float | None = None) -> Frame | None:
        """The next frame, or None if none arrives within ``timeout`` s or the source has ended.

        Re-raises an error of the source once the frames captured before it were taken.
        """
        self.start()
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._ended:
            try:
                frame = self._queue.get(timeout=0.02 if deadline is None else max(0.0, min(0.02, deadline - time.monotonic())))
            except queue.Empty:
                if self._done.is_set() and self._queue.empty():
                    self._ended = True
                    if self._failure is not None:
                        raise self._failure
                    return None
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                continue
            with self._lock:
                self.stats.delivered += 1
            return frame
        return None

    def _frames(self) -> Iterator[Frame]:
        while True:
            frame = self.poll(timeout=None)
            if frame is None:
                return
            yield frame

    def __iter__(self) -> Iterator[Frame]:
        # acquisition_ms was measured at the source, in the capture thread; never overwrite it
        # with the queue wait, even for a source that reported 0.
        for frame in self._frames():
            yield frame

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            # unblock a capture thread waiting on a full queue
            try:
                while True:
                    self._queue.get_nowait()
            except queue.Empty:
                pass
            self._thread.join(timeout=2.0)
            if self._thread.is_alive():
                log.warning("capture thread of %s did not stop within 2 s", self.name)
        self.source.close()
        if self.stats.dropped:
            log.info("%s: %d of %d frames dropped by the capture queue", self.name, self.stats.dropped, self.stats.captured)
        super().close()


def threaded_if(src: Source, threaded: bool, queue: int) -> Source:
    """``src`` behind a bounded-queue capture thread when ``threaded``."""
    if not threaded:
        return src
    return ThreadedCapture(src, queue_size=queue)
