"""Typed, serializable scene descriptions for the simulator, and the :func:`make_scene` builder.

Every class is a frozen dataclass with ``to_dict()`` / ``from_dict()`` (plain JSON types), so a
scene written next to rendered frames (``truth.json``) can be read back and re-rendered to the
same bytes with the same seed. Units: metres, degrees where a name ends in ``_deg``,
milliseconds where it ends in ``_ms``, pixels where it ends in ``_px``, lux, watts.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ..dictionaries import get_dictionary, resolve_dictionary_name, uniform_code_ids
from ..geometry import from_wxyz, matrix_to_quaternion, matrix_to_rvec, quaternion_to_matrix, rvec_to_matrix, to_wxyz, transform
from ..types import CameraIntrinsics, ImarkerError
from .optics import CSR_PRESETS, GLUE_PRESETS, CsrMaterial, Glue, matched_board_albedo

__all__ = [
    "CameraSpec",
    "Lighting",
    "SensorSetup",
    "MarkerSpec",
    "BoardSpec",
    "Background",
    "Occluder",
    "Effects",
    "EFFECT_PRESETS",
    "ISP_PRESETS",
    "effects_for",
    "Scene",
    "make_scene",
    "pose_facing",
    "BUNDLE_SHAPES",
    "bundle_layout",
    "make_bundle_scene",
    "scene_from_camera",
    "camera_path",
    "bundle_pose_of",
    "ALBEDO",
    "SETUPS",
    "VARIANTS",
    "BACKGROUNDS",
]

Vec3 = tuple[float, float, float]
Albedo = tuple[float, float, float, float, float]

SETUPS = ("static", "dynamic", "dual", "printed")
VARIANTS = ("visible", "uv", "ir")
BACKGROUNDS = ("board", "pattern", "texture", "grid", "net", "clutter", "plain")

#: Named albedos per band (blue, green, red, uv, nir). Paints and dyes reflect near-IR strongly
#: and absorb near-UV; carbon ink absorbs everywhere.
ALBEDO: dict[str, Albedo] = {
    "white_paper": (0.84, 0.86, 0.87, 0.30, 0.85),
    "black_ink": (0.045, 0.045, 0.045, 0.05, 0.06),
    "grey": (0.35, 0.35, 0.35, 0.20, 0.45),
    "light_grey": (0.60, 0.60, 0.60, 0.45, 0.65),
    "aluminium": (0.55, 0.56, 0.57, 0.60, 0.62),
    "dark": (0.06, 0.06, 0.06, 0.05, 0.30),
    "wall": (0.70, 0.72, 0.70, 0.25, 0.75),
    "wood": (0.15, 0.28, 0.42, 0.08, 0.60),
}


def _check_choice(name: str, value: str, valid: tuple[str, ...]) -> str:
    if value not in valid:
        raise ImarkerError(f"{name} must be one of {', '.join(valid)}, got {value!r}")
    return value


def _check_albedo(name: str, v: Any) -> Albedo:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (5,) or np.any(a < 0) or np.any(a > 1):
        raise ImarkerError(f"{name} must be 5 albedos in [0, 1] (blue, green, red, uv, nir), got {v}")
    return tuple(float(x) for x in a)  # type: ignore[return-value]


class _Serial:
    """to_dict/from_dict/JSON for frozen dataclasses (nested dataclasses, tuples, Optional)."""

    def to_dict(self) -> dict[str, Any]:
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}  # type: ignore[arg-type]

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]):
        if not isinstance(data, Mapping):
            raise ImarkerError(f"{cls.__name__}.from_dict needs a mapping, got {type(data).__name__}")
        hints = typing.get_type_hints(cls)
        names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = set(data) - names
        if unknown:
            raise ImarkerError(f"unknown {cls.__name__} keys {sorted(unknown)}; valid keys: {', '.join(sorted(names))}")
        kw = {k: _convert(hints[k], v) for k, v in data.items()}
        return cls(**kw)

    @classmethod
    def from_json(cls, text: str):
        return cls.from_dict(json.loads(text))


def _plain(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, (tuple, list)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _convert(tp: Any, v: Any) -> Any:
    if v is None:
        return None
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return _convert(args[0], v) if len(args) == 1 else v
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], x) for x in v)
        return tuple(_convert(a, x) for a, x in zip(args, v))
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if isinstance(v, tp):
            return v
        hints = typing.get_type_hints(tp)
        return tp(**{k: _convert(hints[k], x) for k, x in v.items()})
    if tp is float:
        return float(v)
    if tp is int:
        return int(v)
    return v


@dataclass(frozen=True)
class CameraSpec(_Serial):
    """Pinhole camera with OpenCV distortion, and its sensor.

    The default is a RealSense D435-like RGB camera at 1024x768: 69 degrees horizontal field of
    view (fx = fy = 745.2 px), principal point at the image centre, no distortion.
    """

    width: int = 1024  #: px
    height: int = 768  #: px
    hfov_deg: float = 69.0  #: horizontal field of view when ``matrix`` is None
    matrix: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]] | None = None
    distortion: tuple[float, ...] = ()  #: OpenCV coefficients (k1, k2, p1, p2[, k3...]); () = none
    kind: str = "rgb"  #: rgb (BGR output) | uv | ir (mono output)
    pixel_pitch_um: float = 1.4  #: pixel pitch, micrometres (D435 RGB: OV2740, 1.4 um)
    f_number: float = 2.0
    full_well_e: float = 4500.0  #: electrons at full scale with gain 1
    read_noise_e: float = 3.0  #: electrons RMS
    max_exposure_ms: float = 33.0  #: auto-exposure cap
    max_gain: float = 8.0  #: analog gain cap (x)
    exposure_ms: float | None = None  #: fixed exposure; None = auto-exposure
    gain: float | None = None  #: fixed analog gain; None = auto
    ae_target: float = 0.18  #: mean linear level (0-1) the auto-exposure aims at
    ae_metering: str = "sensor"  #: sensor (meter through the optics) | unpolarized (meter without the polarizer, then lock)
    gamma: float = 2.2  #: output encoding exponent
    jpeg_quality: int = 0  #: 0 = no JPEG round trip, else 1-100
    supersample: int = 2  #: anti-aliasing factor for planar objects (1-4)
    bayer: bool = False  #: simulate a Bayer mosaic + demosaicing (rgb only)
    denoise_sigma_px: float = 0.0  #: ISP spatial denoise: Gaussian low-pass sigma, output px (0 = off)
    sharpen_amount: float = 0.0  #: ISP unsharp mask gain (0 = off; 1 doubles detail above the sharpen scale)
    sharpen_sigma_px: float = 1.0  #: ISP unsharp mask scale (Gaussian sigma), output px

    def __post_init__(self) -> None:
        for name in ("denoise_sigma_px", "sharpen_amount", "sharpen_sigma_px"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= 20):
                raise ImarkerError(f"camera {name} must be a finite number in [0, 20], got {v}")
        if self.width < 16 or self.height < 16:
            raise ImarkerError(f"camera width and height must be >= 16 px, got {self.width}x{self.height}")
        _check_choice("camera kind", self.kind, ("rgb", "uv", "ir"))
        _check_choice("ae_metering", self.ae_metering, ("sensor", "unpolarized"))
        if not 1 <= self.supersample <= 4:
            raise ImarkerError(f"supersample must be 1-4, got {self.supersample}")
        if not 0 <= self.jpeg_quality <= 100:
            raise ImarkerError(f"jpeg_quality must be 0 (off) or 1-100, got {self.jpeg_quality}")
        if self.max_exposure_ms <= 0 or self.max_gain < 1:
            raise ImarkerError("max_exposure_ms must be > 0 and max_gain >= 1")
        if not 0 < self.ae_target < 1:
            raise ImarkerError(f"ae_target must be in (0, 1), got {self.ae_target}")
        if len(self.distortion) not in (0, 4, 5, 8, 12, 14):
            raise ImarkerError(f"distortion must have 0, 4, 5, 8, 12 or 14 coefficients, got {len(self.distortion)}")

    @property
    def channels(self) -> int:
        return 3 if self.kind == "rgb" else 1

    def intrinsics(self) -> CameraIntrinsics:
        """The camera's :class:`CameraIntrinsics` (what ``camera.yaml`` holds)."""
        dist = np.asarray(self.distortion, dtype=float) if self.distortion else np.zeros(5)
        if self.matrix is not None:
            return CameraIntrinsics(np.asarray(self.matrix, dtype=float), dist, self.width, self.height)
        base = CameraIntrinsics.from_fov(self.width, self.height, self.hfov_deg)
        return CameraIntrinsics(base.matrix, dist, self.width, self.height)


@dataclass(frozen=True)
class Lighting(_Serial):
    """Ambient light (illuminance on the scene, lux) and an optional torch coaxial with the camera."""

    lux: float = 300.0
    illuminant: str = "led"  #: led | daylight (adds near-UV and near-IR) | incandescent
    torch: str = "none"  #: none | uv365 | ir850
    torch_power_w: float = 0.5  #: radiant power in the torch band, W
    torch_half_angle_deg: float = 18.0  #: beam half angle; a soft-edged spot
    highlights: int = 0  #: number of specular glints (unpolarized, saturating)
    glass_reflection: float = 0.0  #: veiling reflection over transparent sheets, fraction of ambient

    def __post_init__(self) -> None:
        if self.lux < 0:
            raise ImarkerError(f"lux must be >= 0, got {self.lux}")
        _check_choice("illuminant", self.illuminant, ("led", "daylight", "incandescent"))
        _check_choice("torch", self.torch, ("none", "uv365", "ir850"))
        if self.torch_power_w < 0:
            raise ImarkerError(f"torch_power_w must be >= 0 W, got {self.torch_power_w}")
        if not 0 <= self.glass_reflection < 1:
            raise ImarkerError(f"glass_reflection must be in [0, 1), got {self.glass_reflection}")


@dataclass(frozen=True)
class SensorSetup(_Serial):
    """The optics in front of the camera.

    - ``printed``: a plain camera, no polarizer.
    - ``static``: a fixed circular polarizer; ``analyzer`` says whether it blocks or passes the
      CSR handedness (or ``none``: no polarizer, e.g. an IR camera relying on retroreflection).
    - ``dynamic``: a fixed polarizer blocking the CSR handedness plus a liquid-crystal half-wave
      cell, switched ON (field, no retardance: CSR blocked) and OFF (relaxed, half-wave: CSR
      passes) every ``switch_every`` frames starting ON at frame 0.
    - ``dual``: a beamsplitter and two cameras with identical polarizers passing the CSR
      handedness; the reflected (second) view sees the opposite handedness and is mirrored.
    """

    kind: str = "static"
    polarizer: str = "visible"  #: polarizer design band: visible | uv | ir
    analyzer: str = "block"  #: static only: block | pass | none
    pass_transmission: tuple[float, float, float, float, float] | None = None  #: override preset
    extinction: tuple[float, float, float, float, float] | None = None  #: override preset
    fps: float = 30.0
    lc_tau_on_ms: float = 0.5  #: OFF->ON switching time constant (fast)
    lc_tau_off_ms: float = 4.0  #: ON->OFF relaxation time constant (slow)
    lc_design_nm: float = 550.0  #: wavelength at which the cell is an exact half-wave plate
    switch_every: int = 1  #: frames per LC state
    split_ratio: float = 0.5  #: dual: transmitted fraction of the beamsplitter (reflected = rest)
    second_gain: float = 1.0  #: dual: second camera's gain relative to the first
    second_rotation_deg: float = 0.6  #: dual: misregistration, in-plane rotation
    second_shift_px: tuple[float, float] = (4.0, -3.0)  #: dual: misregistration shift
    second_scale: float = 1.006  #: dual: misregistration scale
    second_perspective: tuple[float, float] = (2e-6, -1e-6)  #: dual: homography h31, h32
    sync_offset_frames: float = 0.0  #: dual: second exposure delayed by this fraction of a frame
    motion_px: float = 0.0  #: camera jitter, px per frame (random walk of small rotations)

    def __post_init__(self) -> None:
        _check_choice("setup", self.kind, SETUPS)
        _check_choice("polarizer", self.polarizer, VARIANTS)
        _check_choice("analyzer", self.analyzer, ("block", "pass", "none"))
        if self.pass_transmission is not None:
            _check_albedo("pass_transmission", self.pass_transmission)
        if self.extinction is not None and any(e < 1 for e in self.extinction):
            raise ImarkerError(f"extinction ratios must be >= 1, got {self.extinction}")
        if not self.fps > 0:
            raise ImarkerError(f"fps must be > 0, got {self.fps}")
        if not 0 < self.split_ratio < 1:
            raise ImarkerError(f"split_ratio must be in (0, 1), got {self.split_ratio}")
        if self.switch_every < 1:
            raise ImarkerError(f"switch_every must be >= 1, got {self.switch_every}")
        if not 0 <= self.sync_offset_frames <= 1:
            raise ImarkerError(f"sync_offset_frames must be in [0, 1], got {self.sync_offset_frames}")
        if self.motion_px < 0:
            raise ImarkerError(f"motion_px must be >= 0, got {self.motion_px}")
        if self.lc_tau_on_ms <= 0 or self.lc_tau_off_ms <= 0:
            raise ImarkerError("lc_tau_on_ms and lc_tau_off_ms must be > 0")


@dataclass(frozen=True)
class MarkerSpec(_Serial):
    """One marker: code, size, pose in the camera frame (rvec, tvec, metres), material.

    ``kind="imarker"``: CSR cells in transparent glue on a transparent sheet (the substrate is
    whatever lies behind: a board or the background). ``csr_cells="black"`` fills the code's black
    cells (border included) with CSRs; ``"white"`` fills the white cells plus a one-cell quiet
    zone, so the revealed image still reads as a normal marker.
    ``kind="printed"``: black ink on white paper with a one-cell white quiet zone.
    """

    id: int
    rvec: Vec3
    tvec: Vec3
    size: float = 0.07  #: side length of the black border's outer edge, m
    dictionary: str = "DICT_ARUCO_ORIGINAL"
    kind: str = "imarker"
    variant: str = "visible"
    csr_cells: str = "black"
    csr: CsrMaterial | None = None  #: None = the variant's preset
    glue: Glue | None = None  #: None = the variant's preset
    sheet_margin_cells: float = 0.6  #: transparent sheet beyond the glue, cells

    def __post_init__(self) -> None:
        object.__setattr__(self, "dictionary", resolve_dictionary_name(self.dictionary))
        d = get_dictionary(self.dictionary)
        n = int(d.bytesList.shape[0])
        if not 0 <= self.id < n:
            raise ImarkerError(f"marker id must be in 0..{n - 1} for {self.dictionary}, got {self.id}")
        if not self.size > 0:
            raise ImarkerError(f"marker size must be > 0 m, got {self.size}")
        _check_choice("marker kind", self.kind, ("imarker", "printed"))
        _check_choice("variant", self.variant, VARIANTS)
        _check_choice("csr_cells", self.csr_cells, ("black", "white"))
        if len(self.tvec) != 3 or len(self.rvec) != 3:
            raise ImarkerError("marker rvec and tvec must have 3 values each")
        if self.tvec[2] <= 0:
            raise ImarkerError(f"marker must be in front of the camera (tvec z > 0), got z={self.tvec[2]}")

    @property
    def material(self) -> CsrMaterial:
        return self.csr if self.csr is not None else CSR_PRESETS[self.variant]

    @property
    def glue_material(self) -> Glue:
        return self.glue if self.glue is not None else GLUE_PRESETS[self.variant]

    @property
    def rotation(self) -> np.ndarray:
        r = rvec_to_matrix(self.rvec)
        return r


@dataclass(frozen=True)
class BoardSpec(_Serial):
    """A flat rectangular board (the surface markers sit on) of uniform albedo with grain."""

    rvec: Vec3
    tvec: Vec3
    width: float  #: m, along the board's x
    height: float  #: m, along the board's y
    albedo: Albedo = ALBEDO["grey"]
    grain: float = 0.03  #: relative albedo noise (surface texture)

    def __post_init__(self) -> None:
        _check_albedo("board albedo", self.albedo)
        if self.width <= 0 or self.height <= 0:
            raise ImarkerError(f"board width and height must be > 0 m, got {self.width}x{self.height}")


@dataclass(frozen=True)
class Background(_Serial):
    """What fills the frame behind boards and markers, at ``distance`` m, facing the camera.

    Kinds: ``board`` (uniform albedo with grain: a same-colour board), ``plain`` (uniform, no
    grain), ``pattern`` (coloured stripes and dots, fabric-like), ``texture`` (1/f noise),
    ``grid`` (dark grid lines on white paper: a false-positive source), ``net`` (diagonal mesh),
    ``clutter`` (floor, furniture-like blocks, dark and marker-coloured objects).
    """

    kind: str = "board"
    albedo: Albedo = ALBEDO["grey"]  #: base colour (board/plain); the marker colour for clutter
    distance: float = 2.0
    grain: float = 0.03

    def __post_init__(self) -> None:
        _check_choice("background", self.kind, BACKGROUNDS)
        _check_albedo("background albedo", self.albedo)
        if not self.distance > 0:
            raise ImarkerError(f"background distance must be > 0 m, got {self.distance}")


@dataclass(frozen=True)
class Occluder(_Serial):
    """A polygon in front of everything (image pixels, first view), e.g. a cable or a hand."""

    points_px: tuple[tuple[float, float], ...]
    albedo: Albedo = ALBEDO["dark"]

    def __post_init__(self) -> None:
        if len(self.points_px) < 3:
            raise ImarkerError(f"an occluder needs >= 3 points, got {len(self.points_px)}")
        _check_albedo("occluder albedo", self.albedo)


@dataclass(frozen=True)
class Effects(_Serial):
    """Appearance effects of real iMarkers and real cameras, each with its unit.

    Values per setup come from measurements on real captures (:data:`EFFECT_PRESETS`,
    ``docs/simulator.md``); ``Effects()`` (all zero) is the ideal, clean marker and camera.

    - glitter: single CSR shells catching the light, isolated bright specks over the CSR film.
      ``glitter_density_per_cm2`` specks per cm2 of CSR cells, each returning
      ``glitter_energy_mm2`` (median, lognormal with ``glitter_spread`` log-sigma) of
      reflectance factor x mm2 in the CSR's own handedness, scaled by
      ``cos(illumination angle) ** glitter_angle_exp`` (a shell's cap reflects back toward a
      light near the film's normal). Under a coaxial torch they retroreflect (``retro_gain``).
    - frost: the CSR/glue film's mottled texture, relative standard deviation
      ``frost_contrast`` of its return with correlation length ``frost_grain_mm``.
    - edge glow: the laminate's cut edge scattering light, a band ``edge_glow_width_mm`` wide
      at the sheet's outer edge adding ``edge_glow`` (reflectance factor, unpolarized); with
      ``edge_glow_directional`` k in [0, 1] an edge whose outward normal is at phi (marker
      plane, degrees counter-clockwise from the marker's +x) glows by
      ``(1 - k) + k max(0, cos(phi - edge_glow_azimuth_deg))``: a side light lights one edge.
    - glare: specular sheen of the laminate (linearly polarized: passes circular analyzers at
      1/2), a Gaussian patch of peak ``glare_peak`` (reflectance factor) and radius
      ``glare_radius_mm`` centred on the marker.
    - defocus: a fixed-focus lens focused at ``focus_distance_m`` (0 = infinity) blurs an object
      at distance d by a Gaussian of sigma ``blur_aperture_mm * |1/d - 1/focus|`` milliradians
      (thin-lens blur angle; the aperture is the blur's sigma-equivalent diameter), the same at
      any output resolution; d is the first marker's distance.
    """

    glitter_density_per_cm2: float = 0.0
    glitter_energy_mm2: float = 0.0
    glitter_spread: float = 0.5
    glitter_angle_exp: float = 2.0
    frost_contrast: float = 0.0
    frost_grain_mm: float = 0.5
    edge_glow: float = 0.0
    edge_glow_width_mm: float = 1.0
    edge_glow_directional: float = 0.0
    edge_glow_azimuth_deg: float = 270.0
    glare_peak: float = 0.0
    glare_radius_mm: float = 20.0
    blur_aperture_mm: float = 0.0
    focus_distance_m: float = 0.0

    def __post_init__(self) -> None:
        limits = {
            "glitter_density_per_cm2": (0, 1000), "glitter_energy_mm2": (0, 10), "glitter_spread": (0, 3),
            "glitter_angle_exp": (0, 20), "frost_contrast": (0, 1), "frost_grain_mm": (0.05, 20),
            "edge_glow": (0, 2), "edge_glow_width_mm": (0.05, 10), "edge_glow_directional": (0, 1),
            "edge_glow_azimuth_deg": (-360, 360), "glare_peak": (0, 5),
            "glare_radius_mm": (1, 1000), "blur_aperture_mm": (0, 50), "focus_distance_m": (0, 1000),
        }
        for name, (lo, hi) in limits.items():
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ImarkerError(f"effects {name} must be a finite number in [{lo}, {hi}], got {v}")


#: Measured effect values per (setup, variant); see docs/simulator.md for image, region and method.
EFFECT_PRESETS: dict[tuple[str, str], Effects] = {}

#: Measured camera processing per (setup, variant): CameraSpec keyword arguments.
ISP_PRESETS: dict[tuple[str, str], dict[str, Any]] = {}


def _set_presets() -> None:
    # docs/simulator.md, "Calibration to the real captures": image, region and method per value
    film = dict(glitter_density_per_cm2=GLITTER_DENSITY, glitter_energy_mm2=GLITTER_ENERGY, glitter_spread=0.5)
    vis = Effects(**film, frost_contrast=FROST_VISIBLE, edge_glow=GLOW_FRONT, blur_aperture_mm=APERTURE_RGB, glare_peak=GLARE_VISIBLE,
                  glare_radius_mm=60.0)
    EFFECT_PRESETS.update({
        ("static", "visible"): vis,
        ("dynamic", "visible"): vis,
        ("dual", "visible"): dataclasses.replace(vis, edge_glow=GLOW_DUAL, edge_glow_width_mm=2.0, edge_glow_directional=1.0,
                                                 glare_peak=GLARE_DUAL),
        ("printed", "visible"): Effects(blur_aperture_mm=APERTURE_RGB),
        ("static", "uv"): Effects(**film, frost_contrast=FROST_UV, frost_grain_mm=3.0, edge_glow=GLOW_FRONT, blur_aperture_mm=APERTURE_UV),
        ("printed", "uv"): Effects(blur_aperture_mm=APERTURE_UV),
        ("static", "ir"): dataclasses.replace(vis, blur_aperture_mm=APERTURE_RGB),
        ("printed", "ir"): Effects(blur_aperture_mm=APERTURE_RGB),
    })
    rgb = {"denoise_sigma_px": DENOISE_RGB, "sharpen_amount": SHARPEN_RGB, "sharpen_sigma_px": 1.0}
    ISP_PRESETS.update({
        ("static", "visible"): rgb, ("dynamic", "visible"): rgb, ("printed", "visible"): rgb,
        ("dual", "visible"): {**rgb, "denoise_sigma_px": DENOISE_DUAL},
        ("static", "uv"): {**rgb, "denoise_sigma_px": DENOISE_UV}, ("printed", "uv"): {**rgb, "denoise_sigma_px": DENOISE_UV},
        ("static", "ir"): rgb, ("printed", "ir"): rgb,
    })


#: the measured values (docs/simulator.md); _set_presets() builds the tables from them
GLITTER_DENSITY = 16.0  #: specks per cm2 of CSR film (ir-marker-in-hand.jpg, frosted cells)
GLITTER_ENERGY = 0.006  #: reflectance factor x mm2 per speck, median
FROST_VISIBLE = 0.16  #: relative std of the film's return (marker-detected-4.png)
FROST_UV = 0.3  #: (marker-detected-3.png)
GLOW_FRONT = 0.025  #: reflectance factor of the cut edge, front-lit (ir-marker-in-hand.jpg)
GLOW_DUAL = 1.5  #: (marker-detected-2.png, side-lit edge)
GLARE_DUAL = 0.0  #: laminate sheen peak (marker-detected-2.png)
GLARE_VISIBLE = 0.05  #: laminate sheen peak (marker-detected-4.png, CSR/board contrast)
APERTURE_RGB = 0.0  #: blur aperture, mm, focus at infinity (marker-detected-4.png)
APERTURE_UV = 1.71  #: mm: 10.5 mrad sigma at 0.163 m, focus at infinity (marker-detected-3.png)
DENOISE_RGB = 0.42  #: px (marker-detected-4.png, board noise spectrum)
DENOISE_UV = 0.82  #: px (marker-detected-3.png)
DENOISE_DUAL = 0.67  #: px (marker-detected-2.png)
SHARPEN_RGB = 0.0


def effects_for(setup: str, variant: str) -> Effects:
    """The calibrated :class:`Effects` of a make_scene setup and variant (clean if unmeasured)."""
    return EFFECT_PRESETS.get((setup, variant), EFFECT_PRESETS.get(("*", variant), Effects()))


@dataclass(frozen=True)
class Scene(_Serial):
    """Everything needed to render frames. Randomness (background content, noise) comes only from
    the ``rng`` given to the renderer."""

    camera: CameraSpec = field(default_factory=CameraSpec)
    setup: SensorSetup = field(default_factory=SensorSetup)
    lighting: Lighting = field(default_factory=Lighting)
    background: Background = field(default_factory=Background)
    boards: tuple[BoardSpec, ...] = ()
    markers: tuple[MarkerSpec, ...] = ()
    occluders: tuple[Occluder, ...] = ()
    defocus_px: float = 0.0  #: Gaussian defocus blur sigma, px
    motion_blur: bool = True  #: blur by the camera motion during the exposure
    name: str = "scene"
    effects: Effects = field(default_factory=Effects)  #: glitter, frost, edge glow, glare, defocus

    def __post_init__(self) -> None:
        if self.defocus_px < 0:
            raise ImarkerError(f"defocus_px must be >= 0, got {self.defocus_px}")
        if self.setup.kind in ("dynamic", "dual", "static") and self.camera.kind == "rgb" and self.setup.polarizer != "visible":
            pass  # allowed: e.g. a study of a mismatched polarizer

    def replace(self, **changes: Any) -> "Scene":
        return dataclasses.replace(self, **changes)

    def unpolarized(self) -> "Scene":
        """The same scene seen by the same camera with every polarizer removed (what people and
        plain cameras see)."""
        return dataclasses.replace(self, setup=dataclasses.replace(self.setup, kind="static", analyzer="none"))


def pose_facing(
    camera: CameraSpec,
    distance: float,
    angle_deg: float = 0.0,
    roll_deg: float = 0.0,
    at_px: tuple[float, float] | None = None,
    tilt_axis_deg: float = 0.0,
) -> tuple[Vec3, Vec3]:
    """(rvec, tvec) of a plane whose centre is ``distance`` m from the camera along the ray
    through pixel ``at_px`` (default: the principal point), turned by ``angle_deg`` away from
    facing the camera (viewing angle: between the plane normal and the line of sight) about an
    in-plane axis at ``tilt_axis_deg`` from the plane's y axis, then rolled by ``roll_deg`` about
    its normal. The plane's x is right, y up as seen from the camera when angles are 0.
    """
    if not distance > 0:
        raise ImarkerError(f"distance must be > 0 m, got {distance}")
    if not 0 <= abs(angle_deg) < 89.5:
        raise ImarkerError(f"viewing angle must be in [0, 89.5) degrees, got {angle_deg}")
    k = camera.intrinsics().matrix
    u, v = (k[0, 2], k[1, 2]) if at_px is None else at_px
    ray = np.linalg.solve(k, np.array([u, v, 1.0]))
    ray /= np.linalg.norm(ray)
    t = ray * distance
    z = -ray  # plane normal toward the camera
    x = np.cross(np.array([0.0, -1.0, 0.0]), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r_face = np.stack([x, y, z], axis=1)
    a = math.radians(tilt_axis_deg)
    axis = np.array([math.sin(a), math.cos(a), 0.0])
    r_tilt = rvec_to_matrix(axis * math.radians(angle_deg))
    r_roll = rvec_to_matrix([0.0, 0.0, math.radians(roll_deg)])
    r = r_face @ r_tilt @ r_roll
    rvec = matrix_to_rvec(r)
    return tuple(float(x) for x in rvec), tuple(float(x) for x in t)  # type: ignore[return-value]


def _usable_ids(dictionary: str, first: int, count: int) -> list[int]:
    bad = uniform_code_ids(dictionary)
    n = int(get_dictionary(dictionary).bytesList.shape[0])
    out, i = [], first
    while len(out) < count:
        if i >= n:
            raise ImarkerError(f"not enough marker ids in {dictionary} from id {first} for {count} markers")
        if i not in bad or (i == first and count == 1):
            out.append(i)
        i += 1
    return out


def make_scene(
    setup: str = "static",
    variant: str = "visible",
    *,
    width: int = 1024,
    height: int = 768,
    distance: float = 0.6,
    angle: float = 0.0,
    roll: float = 0.0,
    markers: int = 1,
    id: int = 10,
    dictionary: str = "DICT_ARUCO_ORIGINAL",
    size: float = 0.07,
    lux: float | None = None,
    background: str = "clutter",
    fps: float = 30.0,
    jpeg: int | None = None,
    csr_cells: str = "black",
    motion: float = 0.0,
    polarizer: str | None = None,
    torch_power: float | None = None,
    illuminant: str = "led",
    extinction: float | None = None,
    split_ratio: float = 0.5,
    sync_offset: float = 0.0,
    lc_tau_off_ms: float = 4.0,
    occluders: int = 0,
    highlights: int = 0,
    defocus: float = 0.0,
    distortion: tuple[float, ...] = (),
    spacing: float = 1.7,
    realism: str = "calibrated",
) -> Scene:
    """A ready-made scene for one sensor setup and iMarker variant (what ``sim:`` URIs build).

    Markers (``markers`` of them, ids from ``id`` skipping codes without 2-D structure) lie on
    one flat board ``distance`` m away, viewed at ``angle`` degrees and rolled by ``roll``; they
    are laid out on a grid ``spacing`` x ``size`` apart. Per variant:

    - visible: a dark teal-green board whose colour is matched to the CSR's unpolarized
      appearance (the camouflage design), RGB camera, indoor LED light (300 lux).
    - uv: the marker on a transparent sheet over an aluminium-grey board, UV camera with a 365 nm
      torch (0.5 W), blocking UV polarizer for ``static``.
    - ir: the marker on a transparent sheet over a grey board, IR camera with an 850 nm torch and
      a long-pass filter, no polarizer for ``static`` (retroreflection makes CSR cells bright).
    - setup ``printed``: a black-on-white printed marker on a grey board, RGB camera (IR/UV
      camera for the ir/uv variants), no polarizer.

    ``background`` other than ``board`` puts the board in front of that background (board width
    = the marker layout plus a margin). ``realism="calibrated"`` (default) turns on the effects
    and camera processing measured on real captures for this setup (:data:`EFFECT_PRESETS`,
    :data:`ISP_PRESETS`); ``"clean"`` renders the ideal marker and camera. ``jpeg`` (quality
    1-100, 0 = off) overrides the preset's JPEG quality. Raises :class:`ImarkerError` for
    invalid values.
    """
    _check_choice("realism", realism, ("calibrated", "clean"))
    _check_choice("setup", setup, SETUPS)
    _check_choice("variant", variant, VARIANTS)
    _check_choice("background", background, BACKGROUNDS)
    if markers < 1 or markers > 64:
        raise ImarkerError(f"markers must be 1-64, got {markers}")
    if fps <= 0:
        raise ImarkerError(f"fps must be > 0, got {fps}")
    dictionary = resolve_dictionary_name(dictionary)
    cam_kind = {"visible": "rgb", "uv": "uv", "ir": "ir"}[variant]
    # static visible: exposure metered without the polarizer and locked (how the real capture
    # marker-detected-4.png was exposed: the polarized view is ~0.55x the unpolarized in 8-bit)
    metering = "unpolarized" if (setup == "static" and variant == "visible") else "sensor"
    isp = dict(ISP_PRESETS.get((setup, variant), {})) if realism == "calibrated" else {}
    if jpeg is not None:
        isp["jpeg_quality"] = jpeg
    camera = CameraSpec(
        width=width, height=height, kind=cam_kind, distortion=tuple(distortion), ae_metering=metering, **isp
    )
    printed = setup == "printed"
    if polarizer is None:
        polarizer = "none" if (printed or (variant == "ir" and setup == "static")) else "block"
    _check_choice("polarizer", polarizer, ("block", "pass", "none"))
    ext = None if extinction is None else tuple([float(extinction)] * 5)
    sensor = SensorSetup(
        kind="static" if printed else setup,
        polarizer=variant,
        analyzer="none" if printed else polarizer,
        extinction=ext,
        fps=fps,
        motion_px=motion,
        split_ratio=split_ratio,
        sync_offset_frames=sync_offset,
        lc_tau_off_ms=lc_tau_off_ms,
    )
    torch = {"visible": "none", "uv": "uv365", "ir": "ir850"}[variant]
    if lux is None:
        lux = 300.0
    lighting = Lighting(
        lux=lux,
        illuminant=illuminant,
        torch=torch,
        torch_power_w=(0.5 if torch_power is None else torch_power) if torch != "none" else 0.0,
        highlights=highlights,
    )
    csr = CSR_PRESETS[variant]
    glue = GLUE_PRESETS[variant]
    if printed:
        board_albedo = ALBEDO["grey"]
    elif variant == "visible":
        vis = matched_board_albedo(csr, glue)
        board_albedo = (float(vis[0]), float(vis[1]), float(vis[2]), 0.06, 0.55)
    elif variant == "uv":
        board_albedo = ALBEDO["aluminium"]
    else:
        board_albedo = ALBEDO["grey"]

    # layout on the board
    cols = int(math.ceil(math.sqrt(markers)))
    rows = int(math.ceil(markers / cols))
    pitch = spacing * size
    ids = _usable_ids(dictionary, id, markers)
    rvec_b, tvec_b = pose_facing(camera, distance, angle, roll)
    r_b = rvec_to_matrix(rvec_b)
    t_b = np.asarray(tvec_b)
    specs = []
    for i, mid in enumerate(ids):
        rr, cc = divmod(i, cols)
        ox = (cc - (cols - 1) / 2.0) * pitch
        oy = ((rows - 1) / 2.0 - rr) * pitch
        t = t_b + r_b @ np.array([ox, oy, 0.0])
        specs.append(
            MarkerSpec(
                id=mid,
                rvec=rvec_b,
                tvec=tuple(float(x) for x in t),  # type: ignore[arg-type]
                size=size,
                dictionary=dictionary,
                kind="printed" if printed else "imarker",
                variant=variant,
                csr_cells=csr_cells,
            )
        )
    margin = 1.2 * size
    board = BoardSpec(
        rvec=rvec_b,
        tvec=tvec_b,
        width=cols * pitch + 2 * margin,
        height=rows * pitch + 2 * margin,
        albedo=board_albedo,
    )
    # "board": the same-colour board fills the frame (a large board behind a tilted one)
    bg = Background(kind=background, albedo=board_albedo, distance=distance + (0.05 if background == "board" else 1.5))
    boards: tuple[BoardSpec, ...] = (board,)
    occ: list[Occluder] = []
    for j in range(occluders):
        # deterministic bars across the layout (a cable, a finger)
        cx = width * (0.35 + 0.3 * ((j * 0.618) % 1.0))
        occ.append(
            Occluder(
                points_px=((cx - 6, -5.0), (cx + 6, -5.0), (cx + 40 + 6, height + 5.0), (cx + 40 - 6, height + 5.0)),
                albedo=ALBEDO["dark"],
            )
        )
    return Scene(
        camera=camera,
        setup=sensor,
        lighting=lighting,
        background=bg,
        boards=boards,
        markers=tuple(specs),
        occluders=tuple(occ),
        defocus_px=defocus,
        name=f"{setup}-{variant}",
        effects=effects_for(setup, variant) if realism == "calibrated" else Effects(),
    )


# ------------------------------------------------------------------------------ bundles, motion
#: marker bundles the simulator builds: members on one plane, or one per face of a box
BUNDLE_SHAPES = ("plane", "box")
#: box faces in the bundle frame (member z = face normal, member y = face "up"), in the order used
_BOX_FACES = (
    ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),  # front (+z)
    ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0)),  # right (+x)
    ((1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),  # top (+y)
    ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (-1.0, 0.0, 0.0)),  # left (-x)
)
#: how a box bundle is turned (bundle frame relative to facing the camera) so that its front,
#: right and top faces are all seen: yaw -35 deg about y, then pitch 25 deg about x
_BOX_VIEW = (math.radians(-35.0), math.radians(25.0))


def _bundle_members(shape: str, count: int, size: float, spacing: float) -> list[np.ndarray]:
    """``T_bundle_member`` (4, 4) per member."""
    _check_choice("bundle shape", shape, BUNDLE_SHAPES)
    if not size > 0 or not spacing >= 1.0:
        raise ImarkerError(f"bundle size must be > 0 m and spacing >= 1 (marker sides), got size={size}, spacing={spacing}")
    if shape == "plane":
        if not 1 <= count <= 64:
            raise ImarkerError(f"a plane bundle has 1-64 members, got {count}")
        cols = int(math.ceil(math.sqrt(count)))
        rows = int(math.ceil(count / cols))
        pitch = spacing * size
        return [
            transform(np.eye(3), ((c - (cols - 1) / 2.0) * pitch, ((rows - 1) / 2.0 - r) * pitch, 0.0))
            for r, c in (divmod(i, cols) for i in range(count))
        ]
    if not 1 <= count <= len(_BOX_FACES):
        raise ImarkerError(f"a box bundle has 1-{len(_BOX_FACES)} members (one per face), got {count}")
    half = spacing * size / 2.0
    return [transform(np.stack(f, axis=1), np.asarray(f[2]) * half) for f in _BOX_FACES[:count]]


def bundle_layout(
    shape: str = "plane",
    *,
    markers: int = 4,
    id: int = 10,
    dictionary: str = "DICT_ARUCO_ORIGINAL",
    size: float = 0.07,
    spacing: float = 1.7,
    name: str = "bundle",
) -> dict[str, Any]:
    """The marker-map layout (``imarker.bundle`` YAML shape) of :func:`make_bundle_scene` with the
    same arguments: ``{"name", "frame", "layout": [{id, size, x, y, z, qw, qx, qy, qz}]}``.

    ``plane``: a grid ``spacing * size`` apart, bundle frame at the grid centre (z out of the
    plane). ``box``: a cube of edge ``spacing * size``, one member per face (front, right, top,
    left), bundle frame at the cube centre.
    """
    ids = _usable_ids(resolve_dictionary_name(dictionary), id, markers)
    layout = []
    for mid, t in zip(ids, _bundle_members(shape, markers, size, spacing)):
        qw, qx, qy, qz = to_wxyz(matrix_to_quaternion(t[:3, :3]))
        layout.append({"id": int(mid), "size": float(size), "x": float(t[0, 3]), "y": float(t[1, 3]), "z": float(t[2, 3]),
                       "qw": qw, "qx": qx, "qy": qy, "qz": qz})
    return {"name": name, "frame": name, "layout": layout}


def make_bundle_scene(
    shape: str = "plane",
    *,
    markers: int = 4,
    id: int = 10,
    dictionary: str = "DICT_ARUCO_ORIGINAL",
    size: float = 0.07,
    spacing: float = 1.7,
    distance: float = 0.6,
    angle: float = 0.0,
    roll: float = 0.0,
    bundle_pose: tuple[Vec3, Vec3] | None = None,
    **scene_options: Any,
) -> Scene:
    """A scene with one bundle (see :func:`bundle_layout`), each member on its own board face.

    The bundle frame is at ``bundle_pose`` (rvec, tvec: bundle -> camera) or, by default,
    ``distance`` m away viewed at ``angle`` and rolled by ``roll`` as in :func:`make_scene`
    (a box is also turned so that its front, right and top faces are seen). Every other keyword
    (setup, variant, width, height, lux, background, ...) goes to :func:`make_scene`.
    Use :func:`bundle_pose_of` for the bundle's true pose.
    """
    for k in ("markers", "spacing"):
        if k in scene_options:
            raise ImarkerError(f"make_bundle_scene takes {k} itself")
    base = make_scene(distance=distance, angle=angle, roll=roll, id=id, dictionary=dictionary, size=size, **scene_options)
    t_cam_bundle = transform(np.eye(3), (0, 0, 0))
    if bundle_pose is None:
        rvec_b, tvec_b = pose_facing(base.camera, distance, angle, roll)
        t_cam_bundle = transform(rvec_to_matrix(rvec_b), tvec_b)
        if shape == "box":
            yaw, pitch = _BOX_VIEW
            turn = rvec_to_matrix([pitch, 0.0, 0.0]) @ rvec_to_matrix([0.0, yaw, 0.0])
            t_cam_bundle[:3, :3] = t_cam_bundle[:3, :3] @ turn
    else:
        t_cam_bundle = transform(rvec_to_matrix(bundle_pose[0]), bundle_pose[1])
    proto = base.markers[0]
    board = base.boards[0]
    ids = _usable_ids(proto.dictionary, id, markers)
    specs, boards = [], []
    face = spacing * size
    for mid, t_bm in zip(ids, _bundle_members(shape, markers, size, spacing)):
        t = t_cam_bundle @ t_bm
        rvec = tuple(float(v) for v in matrix_to_rvec(t[:3, :3]))
        tvec = tuple(float(v) for v in t[:3, 3])
        specs.append(dataclasses.replace(proto, id=mid, rvec=rvec, tvec=tvec))
        if shape == "box":
            boards.append(dataclasses.replace(board, rvec=rvec, tvec=tvec, width=face, height=face))
    if shape == "plane":
        cols = int(math.ceil(math.sqrt(markers)))
        rows = int(math.ceil(markers / cols))
        rvec = tuple(float(v) for v in matrix_to_rvec(t_cam_bundle[:3, :3]))
        tvec = tuple(float(v) for v in t_cam_bundle[:3, 3])
        boards.append(dataclasses.replace(board, rvec=rvec, tvec=tvec, width=cols * face + 2.4 * size, height=rows * face + 2.4 * size))
    return dataclasses.replace(base, markers=tuple(specs), boards=tuple(boards), name=f"{base.name}-bundle-{shape}")


def _scene_matrix(rvec: Any, tvec: Any) -> np.ndarray:
    return transform(rvec_to_matrix(rvec), tvec)


def bundle_pose_of(scene: Scene, layout: Mapping[str, Any]) -> np.ndarray:
    """True ``T_cam_bundle`` (4, 4) of a scene built by :func:`make_bundle_scene`, from its first
    layout member (``layout`` from :func:`bundle_layout` with the same arguments)."""
    first = layout["layout"][0]
    m = next((m for m in scene.markers if m.id == first["id"]), None)
    if m is None:
        raise ImarkerError(f"the scene has no marker {first['id']} of the layout")
    r = quaternion_to_matrix(from_wxyz(first["qw"], first["qx"], first["qy"], first["qz"]))
    t_bm = transform(r, (first["x"], first["y"], first["z"]))
    return _scene_matrix(m.rvec, m.tvec) @ np.linalg.inv(t_bm)


def scene_from_camera(scene: Scene, t_world_cam: np.ndarray) -> Scene:
    """The scene seen by a camera at ``t_world_cam`` (4, 4; camera -> world), where ``scene``'s
    markers and boards are given in the world frame (the scene as seen by a camera at identity).

    Raises ImarkerError if the transform is malformed or puts a marker behind the camera.
    """
    t = np.asarray(t_world_cam, dtype=np.float64)
    if t.shape != (4, 4) or not np.all(np.isfinite(t)) or abs(np.linalg.det(t[:3, :3]) - 1.0) > 1e-6:
        raise ImarkerError("t_world_cam must be a finite (4, 4) rigid transform")
    t_cam_world = np.linalg.inv(t)

    def moved(obj: Any) -> Any:
        m = t_cam_world @ _scene_matrix(obj.rvec, obj.tvec)
        return dataclasses.replace(
            obj, rvec=tuple(float(v) for v in matrix_to_rvec(m[:3, :3])), tvec=tuple(float(v) for v in m[:3, 3])
        )

    return dataclasses.replace(scene, markers=tuple(moved(m) for m in scene.markers), boards=tuple(moved(b) for b in scene.boards))


def camera_path(
    frames: int,
    *,
    kind: str = "arc",
    radius: float = 0.6,
    sweep_deg: float = 30.0,
    look_at: Vec3 | None = None,
    fps: float = 30.0,
) -> list[tuple[float, np.ndarray]]:
    """A known camera trajectory: ``[(t, T_world_cam)]``, times ``k / fps`` s.

    ``arc``: the camera moves on a horizontal arc of ``radius`` m about ``look_at`` (default
    ``(0, 0, radius)``: the point the identity camera looks at), from ``-sweep_deg/2`` to
    ``+sweep_deg/2``, always looking at it. ``still``: the identity camera for every frame.
    """
    if frames < 1:
        raise ImarkerError(f"frames must be >= 1, got {frames}")
    if fps <= 0:
        raise ImarkerError(f"fps must be > 0, got {fps}")
    _check_choice("camera path", kind, ("arc", "still"))
    if not radius > 0:
        raise ImarkerError(f"radius must be > 0 m, got {radius}")
    centre = np.array(look_at if look_at is not None else (0.0, 0.0, radius), dtype=np.float64)
    out = []
    for k in range(frames):
        if kind == "still":
            out.append((k / fps, np.eye(4)))
            continue
        a = math.radians(sweep_deg) * ((k / (frames - 1) if frames > 1 else 0.5) - 0.5)
        pos = centre + radius * np.array([math.sin(a), 0.0, -math.cos(a)])
        z = centre - pos
        z /= np.linalg.norm(z)
        x = np.cross(np.array([0.0, 1.0, 0.0]), z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        out.append((k / fps, transform(np.stack([x, y, z], axis=1), pos)))
    return out


_set_presets()
