"""Spectral and polarization optics of the simulator: bands, illuminants, materials, analyzers.

Light is described per spectral band (:data:`BANDS`) in a **circular basis**: every surface
point returns an unpolarized part ``U`` and right- and left-handed circular parts ``R``, ``L``,
each a *reflectance factor* (radiance relative to a perfect white Lambertian surface under the same
irradiance, dimensionless). Anything an analyzer made of circular polarizers and retarders does
to such light is three numbers per band, ``(t_u, t_r, t_l)``: the transmitted fraction of each
part (:class:`Analyzer`). Linearly polarized light (specular glints) passes a circular analyzer
at exactly one half, so it is treated as unpolarized.

All functions are pure; arrays are float32 or float64 with the band axis last.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..types import ImarkerError

__all__ = [
    "BANDS",
    "BAND_NM",
    "ILLUMINANTS",
    "QE",
    "CsrMaterial",
    "Glue",
    "Analyzer",
    "CSR_PRESETS",
    "GLUE_PRESETS",
    "POLARIZER_PRESETS",
    "ambient_photon_flux",
    "torch_photon_flux",
    "csr_components",
    "glue_components",
    "polarizer_analyzer",
    "lc_analyzer",
    "lc_retardance_fraction",
    "open_analyzer",
    "matched_board_albedo",
]

#: Spectral bands, in this order along every band axis.
BANDS = ("blue", "green", "red", "uv", "nir")
#: Centre wavelength of each band, nm.
BAND_NM = np.array([460.0, 550.0, 620.0, 365.0, 850.0])
#: Mean photopic luminous efficiency V(lambda) over each ~100 nm band (0 outside the visible).
_V_BAR = np.array([0.10, 0.80, 0.30, 0.0, 0.0])
_H_C = 6.62607015e-34 * 2.99792458e8  # J m

#: Relative spectral irradiance (W/m^2 per band, arbitrary scale) of ambient light sources.
#: ``daylight`` carries near-UV and near-IR, an indoor LED almost none.
ILLUMINANTS: dict[str, np.ndarray] = {
    "led": np.array([1.00, 0.90, 0.80, 0.002, 0.005]),
    "daylight": np.array([1.00, 1.00, 0.95, 0.35, 0.90]),
    "incandescent": np.array([0.35, 0.75, 1.00, 0.005, 2.50]),
}

#: Quantum efficiency (electrons per photon) of each camera kind, (channels, bands).
#: ``rgb``: Bayer colour sensor behind an IR-cut filter, channels in BGR order.
#: ``uv``: UV-sensitive mono sensor behind a 365 nm band-pass (small visible leak).
#: ``ir``: mono sensor behind a 720 nm long-pass filter.
QE: dict[str, np.ndarray] = {
    "rgb": np.array(
        [
            [0.50, 0.08, 0.02, 0.02, 0.00],
            [0.10, 0.60, 0.10, 0.00, 0.00],
            [0.02, 0.08, 0.52, 0.00, 0.01],
        ]
    ),
    "uv": np.array([[0.004, 0.002, 0.001, 0.30, 0.001]]),
    "ir": np.array([[0.0, 0.0, 0.003, 0.0, 0.35]]),
}


def ambient_photon_flux(lux: float, illuminant: str) -> np.ndarray:
    """Photon flux density of ambient light per band, photons s^-1 m^-2, for ``lux`` lux.

    The illuminant's relative spectrum is scaled so that 683 * sum(V_b * E_b) equals ``lux``.

    >>> float(ambient_photon_flux(100.0, "led")[1]) > 1e16
    True
    """
    if lux < 0 or not math.isfinite(lux):
        raise ImarkerError(f"lux must be a finite value >= 0, got {lux}")
    if illuminant not in ILLUMINANTS:
        raise ImarkerError(f"illuminant must be one of {', '.join(ILLUMINANTS)}, got {illuminant!r}")
    w = ILLUMINANTS[illuminant]
    scale = lux / (683.0 * float(np.sum(_V_BAR * w)))
    watts = w * scale
    return watts * (BAND_NM * 1e-9) / _H_C


def torch_photon_flux(kind: str, power_w: float, half_angle_deg: float) -> np.ndarray:
    """On-axis photon flux density of a torch at 1 m, per band, photons s^-1 m^-2.

    ``power_w`` is the radiant power in the torch's band, spread uniformly over a cone of
    ``half_angle_deg`` (radiant intensity = power / solid angle); irradiance falls as 1/d^2.
    """
    if kind == "none" or power_w == 0:
        return np.zeros(len(BANDS))
    if power_w < 0:
        raise ImarkerError(f"torch power must be >= 0 W, got {power_w}")
    if not 0 < half_angle_deg < 90:
        raise ImarkerError(f"torch half angle must be in (0, 90) degrees, got {half_angle_deg}")
    band = {"uv365": 3, "ir850": 4}.get(kind)
    if band is None:
        raise ImarkerError(f"torch must be none, uv365 or ir850, got {kind!r}")
    solid = 2 * math.pi * (1 - math.cos(math.radians(half_angle_deg)))
    out = np.zeros(len(BANDS))
    out[band] = (power_w / solid) * (BAND_NM[band] * 1e-9) / _H_C
    return out


@dataclass(frozen=True)
class CsrMaterial:
    """A layer of cholesteric spherical reflectors in transparent glue.

    Parameters (tuples are per band, in :data:`BANDS` order)
    ----------
    reflectance : 5 floats in [0, 1]
        Reflectance for light of the CSR's own handedness (the other handedness is not
        reflected). Unpolarized light is therefore reflected at most ``reflectance / 2``.
    transmission : 5 floats in [0, 1]
        Single-pass transmission of the light the layer does not reflect (the rest is scattered
        out of the view or absorbed); this light reaches the substrate and comes back.
    scatter : 5 floats in [0, 1]
        Unpolarized diffuse back-scatter of the layer (shell surfaces, defects).
    handedness : "right" or "left"
        Circular handedness the CSRs reflect.
    retro_gain : float
        Radiance of the retroreflected part under a coaxial torch relative to a Lambertian
        surface of the same reflectance (CSRs are retroreflectors); 1 under diffuse light.
    angle_falloff : float
        Relative loss of reflectance at grazing view, ``r(theta) = r (1 - angle_falloff sin^2 theta)``
        (CSRs are nearly angle independent; the band blue-shifts a little off-normal).
    """

    reflectance: tuple[float, float, float, float, float]
    transmission: tuple[float, float, float, float, float]
    scatter: tuple[float, float, float, float, float]
    handedness: str = "right"
    retro_gain: float = 12.0
    angle_falloff: float = 0.1

    def __post_init__(self) -> None:
        for name in ("reflectance", "transmission", "scatter"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (5,) or np.any(v < 0) or np.any(v > 1):
                raise ImarkerError(f"CsrMaterial.{name} must be 5 values in [0, 1] (bands {BANDS}), got {v}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        if self.handedness not in ("right", "left"):
            raise ImarkerError(f"CsrMaterial.handedness must be 'right' or 'left', got {self.handedness!r}")
        if self.retro_gain < 0:
            raise ImarkerError(f"CsrMaterial.retro_gain must be >= 0, got {self.retro_gain}")


@dataclass(frozen=True)
class Glue:
    """Transparent (UV-curable) glue or sheet over the substrate.

    ``transmission`` is per band and per pass (UV-curable glue absorbs near-UV, which is why a
    UV iMarker's sheet looks grey to a UV camera); ``haze`` is its unpolarized diffuse reflectance.
    """

    transmission: tuple[float, float, float, float, float] = (0.97, 0.97, 0.97, 0.75, 0.97)
    haze: tuple[float, float, float, float, float] = (0.004, 0.004, 0.004, 0.004, 0.004)

    def __post_init__(self) -> None:
        for name in ("transmission", "haze"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (5,) or np.any(v < 0) or np.any(v > 1):
                raise ImarkerError(f"Glue.{name} must be 5 values in [0, 1], got {v}")
            object.__setattr__(self, name, tuple(float(x) for x in v))


#: CSR layers per iMarker variant. The visible one is teal-green (its band covers green and part
#: of blue, as in the real captures); UV and IR CSRs are nearly transparent in the visible.
#: Calibration: through a blocking polarizer the visible CSR cells keep ~20 % of the board's
#: linear green signal, matching the real capture (``marker-detected-4.png``: cells ~0.5 of the
#: board in 8-bit gamma-encoded values).
CSR_PRESETS: dict[str, CsrMaterial] = {
    "visible": CsrMaterial(
        reflectance=(0.22, 0.38, 0.02, 0.02, 0.0),
        transmission=(0.45, 0.45, 0.45, 0.45, 0.90),
        scatter=(0.008, 0.010, 0.008, 0.01, 0.01),
    ),
    "uv": CsrMaterial(
        reflectance=(0.01, 0.0, 0.0, 0.65, 0.0),
        transmission=(0.97, 0.97, 0.97, 0.30, 0.97),
        scatter=(0.004, 0.004, 0.004, 0.006, 0.004),
    ),
    "ir": CsrMaterial(
        reflectance=(0.0, 0.0, 0.02, 0.0, 0.65),
        transmission=(0.93, 0.93, 0.92, 0.9, 0.45),
        scatter=(0.012, 0.012, 0.012, 0.012, 0.02),
    ),
}

GLUE_PRESETS: dict[str, Glue] = {"visible": Glue(), "uv": Glue(), "ir": Glue()}


@dataclass(frozen=True)
class Analyzer:
    """Transmission of the unpolarized, right- and left-handed parts, per band (each (5,))."""

    t_u: np.ndarray
    t_r: np.ndarray
    t_l: np.ndarray

    def scaled(self, k: float) -> "Analyzer":
        return Analyzer(self.t_u * k, self.t_r * k, self.t_l * k)

    def swapped(self) -> "Analyzer":
        """The analyzer seen through a mirror reflection, which inverts handedness."""
        return Analyzer(self.t_u, self.t_l, self.t_r)


def open_analyzer() -> Analyzer:
    """No polarizer: everything passes."""
    one = np.ones(len(BANDS))
    return Analyzer(one, one.copy(), one.copy())


#: Circular polarizers: (pass transmission, extinction ratio) per band. A visible polarizer's
#: quarter-wave plate is designed for green, so it is poorer in blue/red and useless in UV/NIR.
POLARIZER_PRESETS: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "visible": ((0.88, 0.90, 0.89, 0.30, 0.90), (60.0, 150.0, 80.0, 1.5, 2.0)),
    "uv": ((0.50, 0.50, 0.50, 0.70, 0.50), (2.0, 2.0, 2.0, 300.0, 1.5)),
    "ir": ((0.90, 0.90, 0.90, 0.30, 0.88), (1.5, 1.5, 2.0, 1.5, 80.0)),
}


def polarizer_analyzer(passes: str, pass_transmission: np.ndarray, extinction: np.ndarray) -> Analyzer:
    """A static circular polarizer passing handedness ``passes`` ("right"/"left").

    It passes its own handedness with ``pass_transmission``, the opposite with
    ``pass_transmission / extinction`` and unpolarized light with their mean (about one half).
    """
    p = np.asarray(pass_transmission, dtype=float)
    er = np.asarray(extinction, dtype=float)
    if np.any(er < 1):
        raise ImarkerError(f"polarizer extinction ratio must be >= 1, got {er}")
    if np.any(p < 0) or np.any(p > 1):
        raise ImarkerError(f"polarizer pass transmission must be in [0, 1], got {p}")
    t_pass, t_block = p, p / er
    t_u = 0.5 * (t_pass + t_block)
    if passes == "right":
        return Analyzer(t_u, t_pass, t_block)
    if passes == "left":
        return Analyzer(t_u, t_block, t_pass)
    raise ImarkerError(f"polarizer handedness must be 'right' or 'left', got {passes!r}")


def lc_retardance_fraction(
    times_s: np.ndarray, switch_times_s: np.ndarray, states: np.ndarray, tau_on_s: float, tau_off_s: float
) -> np.ndarray:
    """Relaxation of a nematic liquid-crystal cell, as the fraction ``x`` of its half-wave
    retardance (0 = field applied, ON, no retardance; 1 = relaxed, OFF, half-wave).

    ``states[i]`` (True = ON) is applied at ``switch_times_s[i]`` (sorted ascending). ON switching
    is an exponential decay of ``x`` with ``tau_on_s`` (fast), OFF relaxation an exponential rise
    with ``tau_off_s`` (slow). The cell is relaxed before the first event. Returns ``x`` at
    ``times_s`` (same shape).

    >>> float(lc_retardance_fraction(np.array([0.010]), np.array([0.0]), np.array([True]), 1e-3, 5e-3)[0]) < 1e-3
    True
    """
    if tau_on_s <= 0 or tau_off_s <= 0:
        raise ImarkerError(f"liquid-crystal time constants must be > 0 s, got on={tau_on_s}, off={tau_off_s}")
    t = np.asarray(times_s, dtype=float)
    te = np.asarray(switch_times_s, dtype=float).reshape(-1)
    st = np.asarray(states, dtype=bool).reshape(-1)
    if te.size != st.size:
        raise ImarkerError("switch_times_s and states must have the same length")
    if te.size > 1 and np.any(np.diff(te) < 0):
        raise ImarkerError("switch_times_s must be sorted ascending")
    x_at = np.empty(te.size)
    x = 1.0
    for i in range(te.size):
        if i > 0:
            x = _lc_evolve(x_at[i - 1], te[i] - te[i - 1], bool(st[i - 1]), tau_on_s, tau_off_s)
        x_at[i] = x
    out = np.ones_like(t)
    idx = np.searchsorted(te, t, side="right") - 1
    ok = idx >= 0
    if np.any(ok):
        i = idx[ok]
        dt = t[ok] - te[i]
        on = st[i]
        out[ok] = np.where(on, x_at[i] * np.exp(-dt / tau_on_s), 1.0 - (1.0 - x_at[i]) * np.exp(-dt / tau_off_s))
    return out


def _lc_evolve(x0: float, dt: float, on: bool, tau_on: float, tau_off: float) -> float:
    if on:
        return x0 * math.exp(-dt / tau_on)
    return 1.0 - (1.0 - x0) * math.exp(-dt / tau_off)


def lc_analyzer(base: Analyzer, x_samples: np.ndarray, design_nm: float) -> tuple[Analyzer, float]:
    """A switchable polarizer: liquid-crystal retarder in front of the fixed polarizer ``base``.

    ``x_samples`` are the cell's retardance fractions (see :func:`lc_retardance_fraction`)
    sampled over the exposure; the retardance per band is ``x * pi * design_nm / lambda`` (a
    half-wave plate is exact only at its design wavelength). A retarder of retardance delta
    sends a fraction cos^2(delta/2) of each circular part through unchanged and sin^2(delta/2)
    into the opposite handedness, whatever its axis. Returns the exposure-averaged analyzer and
    the mean "swap" fraction in the design band (0 = ON, 1 = OFF; in between = undefined).
    """
    x = np.asarray(x_samples, dtype=float).reshape(-1, 1)
    delta = x * math.pi * design_nm / BAND_NM.reshape(1, -1)
    swap = np.mean(np.sin(delta / 2) ** 2, axis=0)
    keep = 1.0 - swap
    t_r = keep * base.t_r + swap * base.t_l
    t_l = keep * base.t_l + swap * base.t_r
    design_band = int(np.argmin(np.abs(BAND_NM - design_nm)))
    return Analyzer(base.t_u.copy(), t_r, t_l), float(swap[design_band])


def _angle_reflectance(csr: CsrMaterial, view_angle_rad: float) -> np.ndarray:
    r = np.asarray(csr.reflectance)
    return r * (1.0 - csr.angle_falloff * math.sin(view_angle_rad) ** 2)


def csr_components(csr: CsrMaterial, glue: Glue, view_angle_rad: float = 0.0) -> dict[str, np.ndarray]:
    """Circular-basis return of a CSR cell, split into a substrate-independent part and a part
    proportional to the substrate albedo rho, per band.

    Returns a dict of (5,) arrays: ``self_u, self_r, self_l`` (CSR reflection and scatter,
    ambient light), ``retro_r, retro_l`` (the polarized reflection, to be scaled by the retro
    gain under a coaxial torch), and ``sub_u, sub_r, sub_l`` (per unit substrate albedo: light
    that crossed the CSR layer and the glue twice, reflected diffusely by the substrate, and lost
    part of the CSR's handedness on the way out).
    """
    r = _angle_reflectance(csr, view_angle_rad)
    tau = np.asarray(csr.transmission)
    s = np.asarray(csr.scatter)
    tg = np.asarray(glue.transmission)
    # going down: the CSR handedness half transmits (1 - r) tau, the other half tau
    down = tau * (1.0 - 0.5 * r)
    # substrate: Lambertian, depolarizing, glue both ways; one inter-reflection order with the layer
    y = down * tg**2 / (1.0 - 0.5 * r * tg**2 * 0.5)
    # going up: CSR handedness transmits (1 - r) tau, the other tau
    own_up = 0.5 * y * (1.0 - r) * tau
    other_up = 0.5 * y * tau
    # express (own, other) as unpolarized + excess of the other handedness
    sub_u = 2.0 * own_up
    sub_excess = other_up - own_up
    zero = np.zeros(len(BANDS))
    refl = 0.5 * r
    if csr.handedness == "right":
        return {
            "self_u": s.copy(), "self_r": refl, "self_l": zero,
            "retro_r": refl.copy(), "retro_l": zero.copy(),
            "sub_u": sub_u, "sub_r": zero.copy(), "sub_l": sub_excess,
        }
    return {
        "self_u": s.copy(), "self_r": zero, "self_l": refl,
        "retro_r": zero.copy(), "retro_l": refl.copy(),
        "sub_u": sub_u, "sub_r": sub_excess, "sub_l": zero.copy(),
    }


def glue_components(glue: Glue) -> tuple[np.ndarray, np.ndarray]:
    """(haze, per-unit-albedo factor) of glue/sheet over a substrate, unpolarized, per band."""
    tg = np.asarray(glue.transmission)
    return np.asarray(glue.haze), tg**2


def matched_board_albedo(csr: CsrMaterial, glue: Glue, bands: slice = slice(0, 3)) -> np.ndarray:
    """Board albedo per band that makes a CSR cell and a glue-over-board cell return the same
    unpolarized radiance (the camouflage design condition), clipped to [0.01, 0.95].

    Solves ``self + sub * rho = haze + tg^2 * rho`` for rho. Bands outside ``bands`` are NaN.
    """
    c = csr_components(csr, glue)
    haze, k = glue_components(glue)
    self_tot = c["self_u"] + c["self_r"] + c["self_l"]
    sub_tot = c["sub_u"] + c["sub_r"] + c["sub_l"]
    denom = k - sub_tot
    out = np.full(len(BANDS), np.nan)
    sel = np.arange(len(BANDS))[bands]
    out[sel] = np.clip((self_tot[sel] - haze[sel]) / np.maximum(denom[sel], 1e-6), 0.01, 0.95)
    return out
