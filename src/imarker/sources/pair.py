"""Two sources combined into synchronized pairs for dual vision.

Offline sources (files, folders, videos) pair by index: the i-th frame of each. Live cameras
pair by timestamp: each camera captures in its own thread, and a frame is paired with the other
camera's frame whose timestamp is within ``max_skew_ms``; frames left without a partner are
dropped and counted (:attr:`PairSource.dropped`). Timestamps are the host's monotonic clock at
arrival for USB cameras, so hardware-triggered pairs (two IDS cameras on one trigger line) match
within a millisecond or two and free-running pairs within half a frame period.

URI syntax: ``pair:FIRST+SECOND[+key=value,...]``, where FIRST and SECOND are any source strings
(with their own comma options) and the optional last part holds the pair's options::

    pair:uvc:/dev/video4,width=1280,height=720+uvc:/dev/video6,width=1280,height=720+max_skew_ms=8
    pair:ids:4104123456,trigger=master+ids:4104123457,trigger=slave
    pair:left.mp4,right.mp4            # two plain sources may also be separated by one comma

Pair options: ``max_skew_ms`` (default 15), ``sync`` (``auto`` = timestamp when a side is live,
``index``, ``timestamp``), ``resize_second`` (``1`` resizes the second view to the first's size).
"""

from __future__ import annotations

import logging
import time
from typing import Iterator

import cv2

from ..pairing import TimestampPairer
from ..types import Frame, ImarkerError
from .base import Source
from .capture import ThreadedCapture
from .options import parse_bool

__all__ = ["PairSource", "PAIR_OPTIONS", "split_pair_uri"]

log = logging.getLogger("imarker")


class PairSource(Source):
    """Synchronized pairs of ``first`` and ``second`` (the first view is the transmitted one).

    Parameters
    ----------
    first, second : Source
    resize_second : bool
        Resize the second view to the first's size instead of refusing different sizes.
    sync : ``"auto"``, ``"index"`` or ``"timestamp"``
        ``auto`` pairs by index for offline sources and by timestamp when either side is live.
    max_skew_ms : float
        Largest timestamp difference of a pair (timestamp sync).
    queue_size : int
        Frames each camera's capture queue holds (timestamp sync).

    Frames are checked for equal size unless ``resize_second`` is set. Index sync stops at the
    shorter source.
    """

    is_pair = True

    def __init__(self, first: Source, second: Source, resize_second: bool = False, sync: str = "auto",
                 max_skew_ms: float = 15.0, queue_size: int = 4) -> None:
        if sync not in ("auto", "index", "timestamp"):
            raise ImarkerError(f"pair sync must be auto, index or timestamp, got {sync!r}")
        if not max_skew_ms > 0:
            raise ImarkerError(f"max_skew_ms must be > 0, got {max_skew_ms}")
        super().__init__(f"{first.name} + {second.name}")
        self.first, self.second = first, second
        self.sequence = first.sequence and second.sequence
        self.kind = first.kind if first.kind == second.kind else f"{first.kind} + {second.kind}"
        self.resize_second = resize_second
        self.intrinsics = first.intrinsics
        self.live = bool(getattr(first, "live", False) or getattr(second, "live", False))
        self.sync = ("timestamp" if self.live else "index") if sync == "auto" else sync
        self.max_skew_ms = max_skew_ms
        self.queue_size = queue_size
        #: frames dropped for lack of a partner within max_skew_ms, per side (timestamp sync)
        self.dropped = [0, 0]

    @property
    def length(self) -> int | None:
        if self.sync == "timestamp":
            return None
        a, b = self.first.length, self.second.length
        return None if a is None or b is None else min(a, b)

    def _combine(self, f1: Frame, f2: Frame, index: int, acq: float) -> Frame:
        img2 = f2.image
        if img2.shape[:2] != f1.image.shape[:2]:
            if not self.resize_second:
                raise ImarkerError(
                    f"pair frame {index}: views differ in size "
                    f"({f1.image.shape[1]}x{f1.image.shape[0]} vs {img2.shape[1]}x{img2.shape[0]}); "
                    "use a rig file or --resize-second"
                )
            img2 = cv2.resize(img2, (f1.image.shape[1], f1.image.shape[0]), interpolation=cv2.INTER_AREA)
        meta = {**dict(f2.meta), **dict(f1.meta)}
        if self.sync == "timestamp":
            meta["pair_skew_ms"] = (f2.timestamp - f1.timestamp) * 1000.0
        return Frame(
            f1.image, index=index, timestamp=f1.timestamp, source=f1.source, acquisition_ms=acq,
            second=img2, polarization=f1.polarization, meta=meta,
        )

    def _frames(self) -> Iterator[Frame]:
        if self.sync == "timestamp":
            yield from self._matched_frames()
            return
        it2 = iter(self.second)
        for f1 in self.first:
            t0 = time.perf_counter()
            try:
                f2 = next(it2)
            except StopIteration:
                return
            acq = f1.acquisition_ms + f2.acquisition_ms + (time.perf_counter() - t0) * 1000.0
            yield self._combine(f1, f2, f1.index, acq)

    def _matched_frames(self) -> Iterator[Frame]:
        caps = [s if isinstance(s, ThreadedCapture) else
                ThreadedCapture(s, queue_size=self.queue_size, drop="oldest" if getattr(s, "live", False) else "never")
                for s in (self.first, self.second)]
        self.first, self.second = caps
        matcher = TimestampPairer(self.max_skew_ms / 1000.0, queue_size=8)
        n = 0
        try:
            # a side that has ended and has no frame waiting can complete no more pairs (nor two ended sides)
            while not (all(cap.finished for cap in caps)
                       or any(cap.finished and not matcher.waiting(side) for side, cap in enumerate(caps))):
                got = False
                for side, cap in enumerate(caps):
                    frame = cap.poll(timeout=0)
                    if frame is None:
                        continue
                    got = True
                    pair = matcher.push(side, frame.timestamp, frame)
                    if pair is not None:
                        f1, f2 = pair
                        # the pair's acquisition time is the slower camera's
                        yield self._combine(f1, f2, n, max(f1.acquisition_ms, f2.acquisition_ms))
                        n += 1
                if not got:
                    time.sleep(0.001)
        finally:
            self.dropped = list(matcher.dropped)
            if sum(self.dropped):
                log.info("%s: %d + %d frames dropped without a partner within %g ms",
                         self.name, self.dropped[0], self.dropped[1], self.max_skew_ms)

    @property
    def lost(self) -> list[str]:
        return list(self._lost) + list(getattr(self.first, "lost", [])) + list(getattr(self.second, "lost", []))

    def close(self) -> None:
        self.first.close()
        self.second.close()
        super().close()


#: ``pair:`` URI options -> converters (opened by :func:`imarker.sources.opener.open_pair_uri`)
PAIR_OPTIONS = {"max_skew_ms": float, "sync": str.lower, "resize_second": parse_bool, "queue": int}


def split_pair_uri(rest: str) -> tuple[str, str, str]:
    """``"A+B+opts"`` -> (A, B, opts); legacy ``"A,B"`` (two option-free sources) is accepted."""
    parts = [p for p in rest.split("+")]
    if len(parts) == 1:
        legacy = [p for p in rest.split(",") if p]
        if len(legacy) == 2 and not any("=" in p for p in legacy):
            return legacy[0], legacy[1], ""
        raise ImarkerError(
            f"pair: needs two sources separated by '+', e.g. pair:uvc:0,width=640+uvc:1,width=640+max_skew_ms=10; got {rest!r}"
        )
    if len(parts) == 2:
        return parts[0], parts[1], ""
    if len(parts) == 3 and "=" in parts[2] and ":" not in parts[2].split("=")[0]:
        return parts[0], parts[1], parts[2]
    raise ImarkerError(f"pair: takes FIRST+SECOND[+options], got {len(parts)} '+'-separated parts in {rest!r}")
