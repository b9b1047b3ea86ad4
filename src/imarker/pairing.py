"""Pairing two timestamped streams (dual vision): the one pairer of live pairs, bags and the ROS node.

Each side keeps a bounded queue of ``(stamp, item)``. When an item arrives, the closest-stamped
item waiting on the other side is its partner if the stamps differ by at most ``slop_s``; the pair
is emitted and everything up to the paired stamps is dropped from both queues (older items can no
longer pair). Items arriving in stamp order per side, as camera drivers publish them, pair greedily
and at once, which is what hardware- or software-triggered stereo rigs need (an approximate-time
policy like ``message_filters``, without its look-ahead).

Example
-------
>>> pairer = TimestampPairer(slop_s=0.01, queue_size=5)
>>> pairer.push(0, 1.000, "left")
>>> pairer.push(1, 1.004, "right")
('left', 'right')
"""

from __future__ import annotations

from collections import deque
from typing import Any

from .types import ImarkerError

__all__ = ["TimestampPairer"]


class TimestampPairer:
    """Pairs items of side 0 (first/left) and side 1 (second/right) whose stamps are within ``slop_s``.

    Parameters
    ----------
    slop_s : float
        Largest stamp difference of a pair, seconds (> 0).
    queue_size : int
        Items remembered per side while waiting for a partner (>= 1); the oldest is dropped first.

    Attributes
    ----------
    dropped : list[int]
        Items of each side that left a queue without a partner (overflow or passed over).
    matched : int
        Pairs emitted.
    """

    def __init__(self, slop_s: float = 0.02, queue_size: int = 10) -> None:
        if not slop_s > 0:
            raise ImarkerError(f"slop_s must be > 0 seconds, got {slop_s}")
        if int(queue_size) != queue_size or queue_size < 1:
            raise ImarkerError(f"queue_size must be an integer >= 1, got {queue_size}")
        self.slop_s = float(slop_s)
        self.queue_size = int(queue_size)
        self._queues: tuple[deque, deque] = (deque(), deque())
        self.dropped = [0, 0]
        self.matched = 0

    def push(self, side: int, stamp: float, item: Any) -> tuple[Any, Any] | None:
        """Add ``item`` stamped ``stamp`` (seconds) on ``side``; return ``(first, second)`` when paired."""
        if side not in (0, 1):
            raise ImarkerError(f"side must be 0 (first/left) or 1 (second/right), got {side}")
        other = self._queues[1 - side]
        best = min(range(len(other)), key=lambda i: abs(other[i][0] - stamp), default=None)
        mine = self._queues[side]
        if best is not None and abs(other[best][0] - stamp) <= self.slop_s:
            _, partner = other[best]
            for _ in range(best + 1):
                other.popleft()
            self.dropped[1 - side] += best
            while mine and mine[0][0] <= stamp:
                mine.popleft()
                self.dropped[side] += 1
            self.matched += 1
            return (item, partner) if side == 0 else (partner, item)
        mine.append((float(stamp), item))
        if len(mine) > self.queue_size:
            mine.popleft()
            self.dropped[side] += 1
        return None

    def waiting(self, side: int) -> int:
        """Items of ``side`` waiting for a partner."""
        return len(self._queues[side])

    def pending(self) -> tuple[int, int]:
        """Items waiting on each side."""
        return len(self._queues[0]), len(self._queues[1])

    def clear(self) -> None:
        for q in self._queues:
            q.clear()
