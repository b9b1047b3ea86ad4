"""The one interface every frame source implements (the floor of :mod:`imarker.sources`).

A source is an iterable of :class:`imarker.types.Frame`; it is opened from a string by
:func:`imarker.sources.opener.open_source` (OpenCV's ``create_capture`` is the model) and closed
with :meth:`Source.close` or a ``with`` block. URI options are parsed by
:mod:`imarker.sources.options`.
"""

from __future__ import annotations

import logging
import time
from abc import ABC, abstractmethod
from typing import Any, Callable, Iterator

from ..types import CameraIntrinsics, Frame, ImarkerError

log = logging.getLogger("imarker")

__all__ = ["Source", "missing_extra"]


class Source(ABC):
    """An iterable of frames (or frame pairs) with a name and optional device intrinsics.

    Subclasses implement :meth:`_frames`; iteration measures how long each frame took to arrive
    and stores it as ``Frame.acquisition_ms`` unless the source measured it itself.
    """

    #: True when each Frame carries ``second`` (a dual-vision pair).
    is_pair: bool = False
    #: True when the frames are consecutive views of one scene (a video, a camera, a bag, a
    #: ``sim:`` sequence): ``stream.tracking: auto`` turns tracking on; False for independent
    #: stills (a folder or a list of photos)
    sequence: bool = True
    #: what the source is, in the note that says which tracking is in effect
    kind: str = "stream"

    def __init__(self, name: str) -> None:
        self.name = name
        #: Intrinsics the device reports (RealSense, simulator); None when unknown.
        self.intrinsics: CameraIntrinsics | None = None
        self._closed = False
        self._lost: list[str] = []

    @property
    def lost(self) -> list[str]:
        """One line per input frame that could not be read (unreadable file, corrupt video frame).

        Sources with several frames skip such a frame, log a warning naming it and go on, so
        the good frames are all processed; front ends report the count and exit non-zero.
        """
        return list(self._lost)

    def lose(self, what: str) -> None:
        """Record (and log as a warning) an input frame that could not be used; see :attr:`lost`."""
        self._lost.append(what)
        log.warning("%s", what)

    def process_or_lose(self, process: Callable[[Frame], Any], frame: Frame) -> Any:
        """``process(frame)``; in a source of several frames, a frame it refuses with ImarkerError
        (too small, wrong type) is recorded in :attr:`lost` and None returned, so the good frames
        after it are read (a single frame's error propagates)."""
        try:
            return process(frame)
        except ImarkerError as exc:
            if self.length == 1:
                raise
            self.lose(f"skipped frame {frame.index} ({frame.source or self.name}): {exc}")
            return None

    @abstractmethod
    def _frames(self) -> Iterator[Frame]:
        """Yield frames in order; raise ImarkerError for unreadable input."""

    def __len__(self) -> int:
        """Number of frames when known in advance; live sources raise TypeError."""
        n = self.length
        if n is None:
            raise TypeError(f"source {self.name!r} has no known length (live or streamed)")
        return n

    @property
    def length(self) -> int | None:
        """Frames in the source when known in advance, else None."""
        return None

    def __iter__(self) -> Iterator[Frame]:
        gen = self._frames()
        while True:
            t0 = time.perf_counter()
            try:
                frame = next(gen)
            except StopIteration:
                return
            if frame.acquisition_ms == 0.0:
                frame.acquisition_ms = (time.perf_counter() - t0) * 1000.0
            yield frame

    def close(self) -> None:
        """Release files and devices; safe to call twice."""
        self._closed = True

    def __enter__(self) -> "Source":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


def missing_extra(package: str, extra: str, what: str) -> ImarkerError:
    """The error raised when an optional driver is not installed."""
    return ImarkerError(f"{what} needs the '{package}' package; install with pip install 'imarker[{extra}]'")
