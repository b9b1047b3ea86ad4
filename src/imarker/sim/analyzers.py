"""What each view of a sensor setup passes: its analyzer (the setup's circular polarizer, the
liquid-crystal switch over the exposure, the beamsplitter's two arms) and its photometric weights."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..types import ImarkerError, Polarization
from . import optics
from .optics import Analyzer
from .scene import SensorSetup

__all__ = ["View", "setup_polarizer", "setup_views"]


@dataclass
class View:
    """One view of one frame: what its analyzer passes and the photon rates it collects."""

    analyzer: Analyzer
    w_amb: np.ndarray  # (C, 5) e-/s per unit reflectance factor, ambient
    w_torch: np.ndarray  # (C, 5) e-/s per unit reflectance factor, torch at 1 m on axis
    polarization: Polarization = Polarization.UNKNOWN
    lc_swap: float | None = None


def setup_polarizer(st: SensorSetup, passes: str) -> Analyzer:
    """The setup's circular polarizer passing handedness ``passes`` (preset, then overrides)."""
    p_t, er = optics.POLARIZER_PRESETS[st.polarizer]
    p_t = st.pass_transmission or p_t
    er = st.extinction or er
    return optics.polarizer_analyzer(passes, np.asarray(p_t), np.asarray(er))


def _opposite(handed: str) -> str:
    return "left" if handed == "right" else "right"


def setup_views(st: SensorSetup, handed: str, view_name: str, index: int, exposure_s: float,
                w_amb0: np.ndarray, w_torch0: np.ndarray) -> list[View]:
    """The views of frame ``index`` (two for a dual setup): ``handed`` is the CSR's handedness,
    ``view_name`` 'sensor' or 'unpolarized', ``exposure_s`` the exposure the LC state is averaged over."""
    if view_name == "unpolarized" or st.kind == "printed" or (st.analyzer == "none" and st.kind == "static"):
        return [View(optics.open_analyzer(), w_amb0, w_torch0)]
    if st.kind in ("static", "printed"):
        passes = _opposite(handed) if st.analyzer == "block" else handed
        a = setup_polarizer(st, passes)
        return [View(a, w_amb0, w_torch0)]
    if st.kind == "dynamic":
        base = setup_polarizer(st, _opposite(handed))
        period = 1.0 / st.fps
        t_end = (index + 1) * period
        t0 = t_end - exposure_s
        samples = np.linspace(t0, t_end, 24)
        n_events = index + 2
        ev = np.arange(n_events)
        ev = ev[ev % st.switch_every == 0]
        times = ev * period
        states = (ev // st.switch_every) % 2 == 0
        x = optics.lc_retardance_fraction(samples, times, states, st.lc_tau_on_ms * 1e-3, st.lc_tau_off_ms * 1e-3)
        a, swap = optics.lc_analyzer(base, x, st.lc_design_nm)
        pol = Polarization.ON if swap < 0.1 else Polarization.OFF if swap > 0.9 else Polarization.UNDEFINED
        return [View(a, w_amb0, w_torch0, pol, swap)]
    if st.kind == "dual":
        a = setup_polarizer(st, handed)
        first = View(a.scaled(st.split_ratio), w_amb0, w_torch0)
        second = View(a.swapped().scaled(1.0 - st.split_ratio), w_amb0 * st.second_gain, w_torch0 * st.second_gain)
        return [first, second]
    raise ImarkerError(f"unknown setup kind {st.kind!r}")
