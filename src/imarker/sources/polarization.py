"""Which frames of a switchable-polarizer (dynamic single-vision) camera are ON and which OFF.

A :class:`PolarizedSource` wraps any source and sets ``Frame.polarization`` with a tagger:

- :class:`PatternTagger` (``method=parity``): the function generator toggles the polarizer once
  per frame, so the state follows the frame index: ``pattern`` (default ``on-off``) repeated,
  shifted by ``phase``. Patterns with an ``undefined`` slot describe cameras fast enough to catch
  the liquid crystal relaxing (``on-undefined-off-off``...).
- :class:`AutoPhaseTagger` (``method=auto``): no wiring needed. Each frame is compared with the
  last well-defined one at 1/4 resolution; the pixels that changed most are the CSR regions and
  the sign of their mean change tells whether the frame is in the bright or the dark state. A
  frame whose change is weak relative to recent flips is UNDEFINED (relaxing polarizer).
- :class:`TriggerTagger` (``method=trigger``): the state comes from an external signal (see
  :mod:`imarker.sources.trigger`), e.g. a microcontroller reporting the drive signal's edges.

The temporal revealer skips UNDEFINED frames and pairs only opposite states when
``reveal.temporal.use_polarization_flags`` is true (the default).

URI: ``polarizer:SOURCE+method=...,key=value`` (the inner source keeps its own comma options)::

    polarizer:uvc:0,fps=60+method=parity,phase=1
    polarizer:recording.mp4+method=auto
    polarizer:uvc:0+method=trigger,trigger=serial:/dev/ttyACM0,baud=115200,settle_ms=8
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any, Iterator, Protocol

import cv2
import numpy as np

from ..types import Frame, ImarkerError, Polarization
from .base import Source
from .trigger import TriggerInput, open_trigger, parse_state

__all__ = [
    "PolarizationTagger",
    "PatternTagger",
    "AutoPhaseTagger",
    "TriggerTagger",
    "PolarizedSource",
    "change_sign",
    "make_tagger",
    "POLARIZER_OPTIONS",
]

_DOWN = 4


class PolarizationTagger(Protocol):
    """Decides the polarizer state of each frame, in capture order."""

    def tag(self, frame: Frame) -> Polarization: ...
    def reset(self) -> None: ...


@dataclass
class PatternTagger:
    """State from the frame index: ``pattern[(index + phase) % len(pattern)]``.

    The default ``("on", "off")`` with phase 0 is the paper's Equation 1 (ON on the 1st, 3rd,
    ... frame, i.e. even 0-based indices).
    """

    phase: int = 0
    pattern: tuple[Polarization | str, ...] = ("on", "off")

    def __post_init__(self) -> None:
        if not self.pattern:
            raise ImarkerError("polarizer pattern must have at least one state, e.g. on-off")
        self.pattern = tuple(p if isinstance(p, Polarization) else parse_state(p) for p in self.pattern)
        if self.phase < 0:
            raise ImarkerError(f"polarizer phase must be >= 0, got {self.phase}")

    def tag(self, frame: Frame) -> Polarization:
        return self.pattern[(frame.index + self.phase) % len(self.pattern)]  # type: ignore[return-value]

    def reset(self) -> None:
        pass


def _small_gray(image: np.ndarray) -> np.ndarray:
    g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    h, w = g.shape
    return cv2.resize(g, (max(8, w // _DOWN), max(8, h // _DOWN)), interpolation=cv2.INTER_AREA).astype(np.float32)


def change_sign(previous: np.ndarray, current: np.ndarray, top_fraction: float = 0.01) -> float:
    """Signed mean change (grey levels) of the ``top_fraction`` of pixels that changed most.

    Positive when those pixels got brighter from ``previous`` to ``current``. A polarizer flip
    changes the CSR regions coherently (large magnitude); scene motion changes edges both ways
    (they cancel) and noise is small.

    previous, current : (H, W) float32 of equal shape.
    """
    if previous.shape != current.shape:
        raise ImarkerError(f"frames differ in size: {previous.shape} vs {current.shape}")
    if not 0 < top_fraction <= 1:
        raise ImarkerError(f"top_fraction must be in (0, 1], got {top_fraction}")
    d = (current - previous).ravel()
    if d.size == 0:
        return 0.0
    k = max(1, min(d.size, int(round(top_fraction * d.size))))
    idx = np.argpartition(np.abs(d), d.size - k)[d.size - k:]
    return float(d[idx].mean())


@dataclass
class AutoPhaseTagger:
    """Polarizer state from the frames themselves (no trigger wiring).

    Parameters
    ----------
    bright : ``"on"`` or ``"off"``
        The state in which the CSR regions look brighter to this camera (depends on the CSR
        handedness and the fixed polarizer; swap it if ON/OFF come out inverted).
    undefined_ratio : float
        A frame whose change is below this fraction of the typical change of recent flips is
        UNDEFINED (a partly relaxed polarizer) ...
    same_ratio : float
        ... unless it is below this smaller fraction: then it is the same state as the last
        well-defined frame (what follows a relaxing frame).
    min_change : float
        Grey levels; changes below it never count as a flip.
    history : int
        Flips remembered for the typical change.
    """

    bright: str = "off"
    undefined_ratio: float = 0.6
    same_ratio: float = 0.25
    min_change: float = 4.0
    history: int = 8
    top_fraction: float = 0.01
    _ref: np.ndarray | None = field(default=None, init=False, repr=False)
    _ref_bright: bool | None = field(default=None, init=False, repr=False)
    _changes: deque = field(default_factory=deque, init=False, repr=False)
    _votes: deque = field(default_factory=lambda: deque(maxlen=32), init=False, repr=False)

    def __post_init__(self) -> None:
        if self.bright not in ("on", "off"):
            raise ImarkerError(f"polarizer bright must be 'on' or 'off', got {self.bright!r}")
        if not 0 < self.undefined_ratio < 1:
            raise ImarkerError(f"undefined_ratio must be in (0, 1), got {self.undefined_ratio}")
        if not 0 < self.same_ratio < self.undefined_ratio:
            raise ImarkerError(f"same_ratio must be in (0, undefined_ratio), got {self.same_ratio}")
        if self.history < 2:
            raise ImarkerError(f"history must be >= 2, got {self.history}")
        self._changes = deque(maxlen=self.history)

    def reset(self) -> None:
        self._ref = None
        self._ref_bright = None
        self._changes.clear()
        self._votes.clear()

    @property
    def typical_change(self) -> float:
        return float(np.median(self._changes)) if self._changes else 0.0

    @property
    def phase(self) -> int | None:
        """0 when ON falls on even frame indices, 1 when on odd ones; None before any decision."""
        if not self._votes:
            return None
        return Counter(self._votes).most_common(1)[0][0]

    def _state(self, is_bright: bool) -> Polarization:
        on = is_bright == (self.bright == "on")
        return Polarization.ON if on else Polarization.OFF

    def tag(self, frame: Frame) -> Polarization:
        small = _small_gray(frame.image)
        if self._ref is None or self._ref.shape != small.shape:
            self._ref, self._ref_bright = small, None
            return Polarization.UNKNOWN
        change = change_sign(self._ref, small, self.top_fraction)
        mag = abs(change)
        typical = self.typical_change
        settled = len(self._changes) >= 2
        is_bright = change > 0
        if self._ref_bright is not None and settled and mag < self.same_ratio * typical:
            # no change from the last well-defined frame: the same state again (e.g. the frame
            # after a relaxing one)
            self._ref = small
            return self._state(self._ref_bright)
        weak = mag < self.min_change or (settled and mag < self.undefined_ratio * typical)
        if weak or (self._ref_bright is not None and is_bright == self._ref_bright):
            # part of a flip, or a flip the wrong way: relaxing polarizer
            return Polarization.UNDEFINED
        self._changes.append(mag)
        self._ref, self._ref_bright = small, is_bright
        state = self._state(is_bright)
        self._votes.append((frame.index + (0 if state is Polarization.ON else 1)) % 2)
        return state


@dataclass
class TriggerTagger:
    """State from an external :class:`~imarker.sources.trigger.TriggerInput` at the frame's timestamp."""

    trigger: TriggerInput

    def tag(self, frame: Frame) -> Polarization:
        return self.trigger.state_at(frame.timestamp)

    def reset(self) -> None:
        pass


class PolarizedSource(Source):
    """``source`` with ``Frame.polarization`` set by ``tagger`` (and ``meta["polarizer"]``)."""

    def __init__(self, source: Source, tagger: PolarizationTagger, method: str = "") -> None:
        super().__init__(source.name)
        self.source = source
        self.tagger = tagger
        self.method = method or type(tagger).__name__
        self.intrinsics = source.intrinsics
        self.is_pair = source.is_pair
        self.sequence, self.kind = source.sequence, source.kind
        self.live = getattr(source, "live", False)
        self.counts: Counter = Counter()

    @property
    def length(self) -> int | None:
        return self.source.length

    def _frames(self) -> Iterator[Frame]:
        self.tagger.reset()
        for frame in self.source:
            state = self.tagger.tag(frame)
            self.counts[state.value] += 1
            frame.polarization = state
            frame.meta = {**dict(frame.meta), "polarizer": self.method}
            yield frame

    def close(self) -> None:
        trigger = getattr(self.tagger, "trigger", None)
        if trigger is not None:
            trigger.close()
        self.source.close()
        super().close()


def _pattern(text: str) -> tuple[str, ...]:
    parts = tuple(p for p in text.replace("/", "-").split("-") if p)
    for p in parts:
        parse_state(p)
    return parts


#: ``polarizer:`` URI options -> converters (opened by :func:`imarker.sources.opener.open_polarizer_uri`)
POLARIZER_OPTIONS: dict[str, Any] = {
    "method": str.lower,
    "phase": int,
    "pattern": _pattern,
    "bright": str.lower,
    "undefined_ratio": float,
    "same_ratio": float,
    "min_change": float,
    "trigger": str,
    "baud": int,
    "settle_ms": float,
    "exposure_ms": float,
    "latency_ms": float,
}


def make_tagger(opts: dict[str, Any]) -> tuple[PolarizationTagger, str]:
    """A tagger from parsed ``polarizer:`` options; raises ImarkerError on options of another method."""
    method = opts.pop("method", "parity")
    allowed = {
        "parity": {"phase", "pattern"},
        "auto": {"bright", "undefined_ratio", "same_ratio", "min_change"},
        "trigger": {"trigger", "baud", "settle_ms", "exposure_ms", "latency_ms"},
    }
    if method not in allowed:
        raise ImarkerError(f"polarizer method must be parity, auto or trigger, got {method!r}")
    extra = set(opts) - allowed[method]
    if extra:
        raise ImarkerError(
            f"polarizer option(s) {', '.join(sorted(extra))} do not apply to method={method}; "
            f"valid: {', '.join(sorted(allowed[method]))}"
        )
    if method == "parity":
        return PatternTagger(phase=opts.get("phase", 0), pattern=opts.get("pattern", ("on", "off"))), method
    if method == "auto":
        return AutoPhaseTagger(**opts), method
    spec = opts.pop("trigger", None)
    if not spec:
        raise ImarkerError("polarizer method=trigger needs trigger=serial:PORT or trigger=file:EDGES.csv")
    return TriggerTagger(open_trigger(spec, **opts)), method
