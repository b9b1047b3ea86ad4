"""The GUI's looping frame feed: reads a source frame by frame, keeps a finite source that fits in
memory and replays it, and says where one pass of the loop ends."""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Iterator

from ..sources import Source
from ..types import Frame, ImarkerError

__all__ = ["FrameFeed", "RateMeter"]


class FrameFeed:
    """One source read in a loop (worker thread only).

    Parameters
    ----------
    cache_bytes : int
        A finite source (known length) whose frames fit in this many bytes is read once and then
        replayed from memory (replayed frames have ``acquisition_ms`` 0); 0 disables the cache.

    :meth:`begin` gives it its first source.
    """

    def __init__(self, cache_bytes: int) -> None:
        self._cache_limit = int(cache_bytes)
        self._pending: Frame | None = None
        self.source: Source | None = None

    def begin(self, source: Source) -> None:
        """Start reading ``source`` from its first frame (the caller closes the old one)."""
        self.source = source
        self._it: Iterator[Frame] = iter(source)
        self.frames_this_pass = 0
        self._replaying = False
        self._cache: list[Frame] | None = [] if self._cache_limit and source.length is not None else None
        self._cache_bytes = 0

    def prime(self) -> None:
        """Read the first frame now: a source that opens but cannot deliver (an unreadable image, a
        dead camera) raises here, at start-up. Raises ImarkerError when it has no frames."""
        try:
            self._pending = next(self._it)
        except StopIteration:
            raise ImarkerError(f"source {self.source.name!r} produced no frames") from None

    def pull(self) -> Frame | None:
        """The next frame, or None at the end of a pass (then :attr:`frames_this_pass` says whether
        the pass had any frames; call :meth:`replay` or :meth:`begin` to go round again).
        A source's own exceptions propagate."""
        if self._pending is not None:
            frame, self._pending = self._pending, None
            return self._keep(frame)
        try:
            frame = next(self._it)
        except StopIteration:
            return None
        return self._keep(frame)

    def replay(self) -> bool:
        """Start the next pass from memory if the whole source is cached; False otherwise."""
        self.frames_this_pass = 0
        if self._cache is None:
            return False
        self._replaying = True
        self._it = self._replayed()
        return True

    def _replayed(self) -> Iterator[Frame]:
        for f in list(self._cache or []):
            yield replace(f, acquisition_ms=0.0, meta={k: v for k, v in f.meta.items() if k != "gui_acquired"})

    def _keep(self, frame: Frame) -> Frame:
        self.frames_this_pass += 1
        if self._cache is not None and not self._replaying:
            self._cache_bytes += frame.image.nbytes + (0 if frame.second is None else frame.second.nbytes)
            if self._cache_bytes > self._cache_limit:
                self._cache = None
            else:
                self._cache.append(frame)
        frame.meta = {**frame.meta, "gui_acquired": time.time()}
        return frame


class RateMeter:
    """Processing rate (frames/s) smoothed over about ten frames."""

    def __init__(self) -> None:
        self.fps = 0.0
        self._last_t = 0.0

    def tick(self) -> None:
        """Count one processed frame now."""
        now = time.perf_counter()
        if self._last_t:
            dt = now - self._last_t
            self.fps = 1.0 / dt if not self.fps else 0.9 * self.fps + 0.1 / max(dt, 1e-6)
        self._last_t = now
