"""What the node reports on ``/diagnostics``, ROS-free: a window of recent frames and errors.

The node feeds :class:`DiagnosticsWindow` each processed frame (:meth:`~DiagnosticsWindow.frame`)
and each error (:meth:`~DiagnosticsWindow.error`), and turns each period's
:meth:`~DiagnosticsWindow.summary` into a ``diagnostic_msgs/DiagnosticStatus`` (``level`` is
``"ok"``, ``"warn"`` or ``"error"``, the status's OK, WARN and ERROR).

Example
-------
>>> w = DiagnosticsWindow()
>>> w.frame(now_s=10.0, stamp_s=9.99, detections=2, process_ms=3.0, period_s=1.0)
>>> s = w.summary(now_s=10.5, period_s=1.0, stale_stamp_s=1.0, frames_total=1, frames_dropped=0, intrinsics=True)
>>> s.level, s.values["rate_hz"], s.values["detections_per_s"]
('ok', '1.00', '2.00')
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass
from typing import Any

from ..types import ImarkerError

__all__ = ["DiagnosticsWindow", "DiagnosticsSummary", "ErrorLog"]


@dataclass(frozen=True)
class DiagnosticsSummary:
    """One period's status: ``level`` (ok, warn, error), the message and the key-value pairs."""

    level: str
    message: str
    values: dict[str, str]


class DiagnosticsWindow:
    """Frames of the last period (node clock), their processing times and the errors since the
    last summary; ``errors`` and ``last_error`` over the node's life (``last_error`` is cleared by
    a frame processed without error). The period is passed on each call (a parameter the node may
    change at run time).
    """

    def __init__(self) -> None:
        self.errors = 0
        self.last_error = ""
        self._period_errors: list[str] = []
        self._window: list[tuple[float, float, int]] = []  # (receive time s, stamp age ms, detections)
        self._process_ms: list[float] = []

    def error(self, text: str) -> None:
        """Count an error (it makes the period's level ``error``)."""
        self.errors += 1
        self.last_error = text
        self._period_errors.append(text)

    @property
    def processing_ms(self) -> tuple[float, ...]:
        """Processing times of the frames since the last summary, ms."""
        return tuple(self._process_ms)

    def clear_error(self) -> None:
        """A frame was processed without error: ``last_error`` is cleared."""
        self.last_error = ""

    def frame(self, now_s: float, stamp_s: float, detections: int, process_ms: float, period_s: float) -> None:
        """One processed frame, received at ``now_s`` (node clock), stamped ``stamp_s``."""
        period = _period(period_s)
        if self._window and now_s - self._window[0][0] > 2 * period:  # bounded even if the timer stalls (sim time)
            self._window = [w for w in self._window if now_s - w[0] <= period]
            self._process_ms = self._process_ms[-len(self._window) - 1:]
        self._window.append((now_s, (now_s - stamp_s) * 1000.0, int(detections)))
        self._process_ms.append(float(process_ms))

    def summary(self, now_s: float, period_s: float, stale_stamp_s: float, frames_total: int, frames_dropped: int,
                intrinsics: bool, mode: str = "", clock: str = "system", tracking: str = "") -> DiagnosticsSummary:
        """The status of the ``period_s`` ending at ``now_s``, and a new period begun (processing
        times and period errors start again). ``stale_stamp_s``: a median stamp age beyond it (s)
        warns that the stamps are off the node clock (a bag played without ``--clock``);
        ``frames_total``: frames received, ``frames_dropped`` of them dropped (their message or
        their processing failed); ``intrinsics``: whether poses can be computed; ``tracking``: the
        note of ``stream.tracking`` in effect."""
        period = _period(period_s)
        window = [w for w in self._window if 0 <= now_s - w[0] <= period]
        self._window = window
        proc, self._process_ms = self._process_ms, []
        errors, self._period_errors = self._period_errors, []
        age = statistics.median(w[1] for w in window) if window else None
        values = {
            "rate_hz": f"{len(window) / period:.2f}",
            "latency_ms": f"{age:.2f}" if age is not None else "n/a",
            "processing_ms": f"{statistics.median(proc):.2f}" if proc else "n/a",
            "detections_per_s": f"{sum(w[2] for w in window) / period:.2f}",
            "frames_total": str(frames_total),
            "frames_dropped": str(frames_dropped),
            "errors_total": str(self.errors),
            "errors_in_period": str(len(errors)),
            "last_error": self.last_error,
            "mode": mode,
            "stream_tracking": tracking,
            "intrinsics": "yes" if intrinsics else "no (poses skipped)",
            "clock": clock,
        }
        level, message = "ok", "ok"
        if errors:
            level, message = "error", errors[-1]
        elif not window:
            level, message = "warn", "no images received"
        elif not intrinsics:
            level, message = "warn", "no camera intrinsics: poses skipped"
        elif age is not None and abs(age) > stale_stamp_s * 1000.0:
            level, message = "warn", (
                f"image stamps are {age / 1000.0:.1f} s off the node clock: for bag playback use "
                "ros2 bag play --clock and -p use_sim_time:=true")
        return DiagnosticsSummary(level, message, values)


class ErrorLog:
    """Errors counted in a :class:`DiagnosticsWindow` and logged the first time each text occurs;
    warnings logged once per key. ``logger`` has ``error(text)`` and ``warning(text)`` (the
    node's rclpy logger, or a :mod:`logging` logger)."""

    def __init__(self, logger: Any, window: DiagnosticsWindow) -> None:
        self._logger = logger
        self._window = window
        self._logged: set[str] = set()
        self._warned: set[str] = set()

    def error(self, text: str) -> None:
        """Count an error for /diagnostics and log it the first time this kind of error occurs."""
        self._window.error(text)
        if text not in self._logged:
            self._logged.add(text)
            self._logger.error(text + " (repeats are counted in /diagnostics, not logged)")

    def warn_once(self, key: str, text: str) -> None:
        """Log ``text`` as a warning the first time ``key`` is warned about."""
        if key not in self._warned:
            self._warned.add(key)
            self._logger.warning(text)


def _period(period_s: float) -> float:
    if not period_s > 0:
        raise ImarkerError(f"period_s must be > 0 s, got {period_s}")
    return float(period_s)
