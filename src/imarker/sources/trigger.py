"""External polarizer-state signals: which frames were taken with the switchable polarizer ON or OFF.

A :class:`TriggerInput` records the polarizer's state edges on the host monotonic clock
(``time.monotonic()``, the clock live ``uvc:`` frames are stamped with) and answers
:meth:`TriggerInput.state_at` for a frame timestamp. Implementations:

- :class:`EdgeListTrigger`: edges given in code or a CSV file ``time_s,state`` (replay, tests).
- :class:`SerialTrigger`: a microcontroller on a serial port prints ``1`` / ``0`` (or ``on`` /
  ``off``) each time the function generator's drive signal rises / falls (``pyserial``, extra
  ``imarker[serial]``).

New inputs plug in with :func:`register_trigger` (``name`` -> ``factory(target, options)``) and
are then named in URIs as ``trigger=name:target``.
"""

from __future__ import annotations

import bisect
import csv
import logging
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable

from ..types import ImarkerError, Polarization
from .base import missing_extra

__all__ = [
    "TriggerInput",
    "EdgeListTrigger",
    "SerialTrigger",
    "parse_state",
    "register_trigger",
    "open_trigger",
]

log = logging.getLogger("imarker")


def parse_state(text: str) -> Polarization:
    """``1/on/high`` -> ON, ``0/off/low`` -> OFF, ``u/undefined`` -> UNDEFINED."""
    t = str(text).strip().lower()
    if t in ("1", "on", "high", "h"):
        return Polarization.ON
    if t in ("0", "off", "low", "l"):
        return Polarization.OFF
    if t in ("u", "undefined", "x"):
        return Polarization.UNDEFINED
    raise ImarkerError(f"polarizer state must be 1/on or 0/off (or undefined), got {text!r}")


class TriggerInput:
    """Polarizer state edges and the state in force at a given time.

    Parameters
    ----------
    settle_ms : float
        After an ON->OFF edge the liquid crystal relaxes slowly: frames within this time are
        UNDEFINED. (OFF->ON switching is fast and needs no settling.)
    exposure_ms : float
        A frame whose exposure (the ``exposure_ms`` before its timestamp) contains an edge saw
        both states: UNDEFINED.
    latency_ms : float
        Delay of the edge report (serial transmission): edges are placed this much earlier.
    """

    def __init__(self, settle_ms: float = 0.0, exposure_ms: float = 0.0, latency_ms: float = 0.0) -> None:
        for name, v in (("settle_ms", settle_ms), ("exposure_ms", exposure_ms), ("latency_ms", latency_ms)):
            if v < 0:
                raise ImarkerError(f"trigger {name} must be >= 0, got {v}")
        self.settle_s = settle_ms / 1000.0
        self.exposure_s = exposure_ms / 1000.0
        self.latency_s = latency_ms / 1000.0
        self._times: list[float] = []
        self._states: list[Polarization] = []
        self._lock = threading.Lock()

    def record(self, t: float, state: Polarization) -> None:
        """Add an edge at host time ``t`` (s); out-of-order edges are inserted in place."""
        t -= self.latency_s
        with self._lock:
            i = bisect.bisect_right(self._times, t)
            self._times.insert(i, t)
            self._states.insert(i, state)
            if len(self._times) > 4096:  # keep memory bounded on long runs
                del self._times[:1024], self._states[:1024]

    def state_at(self, t: float) -> Polarization:
        """State of the polarizer during a frame stamped ``t`` (host monotonic seconds)."""
        with self._lock:
            i = bisect.bisect_right(self._times, t) - 1
            if i < 0:
                return Polarization.UNKNOWN
            state = self._states[i]
            t_edge = self._times[i]
            prev = self._states[i - 1] if i > 0 else None
        if self.exposure_s > 0 and t - t_edge < self.exposure_s and prev is not None and prev is not state:
            return Polarization.UNDEFINED
        if state is Polarization.OFF and prev is Polarization.ON and t - t_edge < self.settle_s:
            return Polarization.UNDEFINED
        return state

    def start(self) -> "TriggerInput":
        return self

    def close(self) -> None:
        """Stop listening; safe to call twice."""


class EdgeListTrigger(TriggerInput):
    """Edges from ``(time_s, state)`` pairs or a CSV file with ``time_s,state`` rows."""

    def __init__(self, edges: Iterable[tuple[float, Polarization | str]] | str | Path = (), **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if isinstance(edges, (str, Path)):
            edges = self._read_csv(Path(edges))
        for t, s in edges:
            self.record(float(t), s if isinstance(s, Polarization) else parse_state(s))

    @staticmethod
    def _read_csv(path: Path) -> list[tuple[float, str]]:
        if not path.is_file():
            raise ImarkerError(f"trigger edge file not found: {path}")
        rows = []
        with path.open(newline="", encoding="utf-8") as fh:
            for n, row in enumerate(csv.reader(fh), 1):
                if not row or row[0].strip().startswith("#") or row[0].strip().lower() == "time_s":
                    continue
                if len(row) < 2:
                    raise ImarkerError(f"{path}:{n}: expected time_s,state, got {row!r}")
                try:
                    rows.append((float(row[0]), row[1]))
                except ValueError:
                    raise ImarkerError(f"{path}:{n}: time_s must be a number, got {row[0]!r}") from None
        return rows


class SerialTrigger(TriggerInput):
    """Edges reported over a serial line, one per text line: ``1``/``on`` or ``0``/``off``.

    A reader thread stamps each line with ``time.monotonic()`` on arrival. ``serial_factory``
    (``port, baudrate, timeout -> object with readline() and close()``) defaults to
    ``serial.Serial`` from pyserial.
    """

    def __init__(self, port: str, baudrate: int = 115200, serial_factory: Callable[..., Any] | None = None,
                 **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if serial_factory is None:
            try:
                import serial  # pyserial
            except ImportError:
                raise missing_extra("pyserial", "serial", "the serial trigger input") from None
            serial_factory = serial.Serial
        try:
            self._port = serial_factory(port, baudrate=baudrate, timeout=0.1)
        except (OSError, ValueError) as exc:
            raise ImarkerError(f"cannot open serial trigger port {port}: {exc}") from None
        self.port = port
        self.bad_lines = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name=f"trigger {port}", daemon=True)

    def start(self) -> "SerialTrigger":
        if not self._thread.is_alive() and not self._stop.is_set():
            self._thread.start()
        return self

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                line = self._port.readline()
            except OSError as exc:
                log.warning("serial trigger %s failed: %s", self.port, exc)
                return
            t = time.monotonic()
            if not line:
                continue
            text = line.decode("ascii", "replace") if isinstance(line, bytes) else str(line)
            text = text.strip()
            if not text:
                continue
            try:
                state = parse_state(text.split()[0])
            except ImarkerError:
                self.bad_lines += 1
                continue
            self.record(t, state)

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)
        self._port.close()


_TRIGGERS: dict[str, Callable[[str, dict[str, Any]], TriggerInput]] = {
    "serial": lambda target, o: SerialTrigger(target, baudrate=int(o.pop("baud", 115200)), **o),
    "file": lambda target, o: EdgeListTrigger(target, **o),
}


def register_trigger(name: str, factory: Callable[[str, dict[str, Any]], TriggerInput]) -> None:
    """Make ``trigger=name:target`` open with ``factory(target, options)``."""
    if not name.isidentifier():
        raise ImarkerError(f"trigger name must be an identifier, got {name!r}")
    _TRIGGERS[name.lower()] = factory


def open_trigger(spec: str, **options: Any) -> TriggerInput:
    """Open ``serial:/dev/ttyACM0`` or ``file:edges.csv`` (or a registered ``name:target``).

    ``options``: ``settle_ms``, ``exposure_ms``, ``latency_ms``, and ``baud`` for serial.
    """
    name, sep, target = str(spec).partition(":")
    if not sep or name.lower() not in _TRIGGERS:
        raise ImarkerError(f"trigger must be NAME:TARGET with NAME one of {', '.join(sorted(_TRIGGERS))}, got {spec!r}")
    if not target:
        raise ImarkerError(f"trigger {name}: needs a target (port or file), got {spec!r}")
    return _TRIGGERS[name.lower()](target, dict(options)).start()
