"""Typed, validated parameters for every pipeline stage, nested into one configuration.

Every field states its unit and default where it is declared. Models are frozen: a runtime edit
(GUI slider, ROS parameter, CLI flag) makes a new value with :func:`with_overrides` instead of
mutating shared state. Unknown keys are an error that lists the valid keys.

Example
-------
>>> cfg = PipelineConfig()
>>> cfg = with_overrides(cfg, {"mode": "thresholding", "postprocess.blur_kernel": 5})
>>> cfg.postprocess.blur_kernel
5
"""

from __future__ import annotations

import re
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Literal, Mapping

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic.fields import FieldInfo

from .fileio import load_yaml_file
from .types import ImarkerError, Mode

__all__ = [
    "COLOR_PRESETS",
    "resolve_tracking",
    "MaskingParams",
    "ThresholdingParams",
    "TemporalParams",
    "SpatialParams",
    "RevealParams",
    "RoiParams",
    "PostprocessParams",
    "MarkerParams",
    "RecognitionParams",
    "RetryParams",
    "MapParams",
    "TrackingParams",
    "StreamParams",
    "PipelineConfig",
    "load_config",
    "dump_config",
    "default_config_yaml",
    "with_overrides",
    "config_from_dict",
    "flatten_config",
    "SchemaField",
    "schema_fields",
]

#: Named HSV ranges (OpenCV scale: H 0-179, S and V 0-255) of common CSR/background colours.
#: A range whose lower hue exceeds its upper hue wraps around 0 (red).
COLOR_PRESETS: dict[str, tuple[tuple[int, int, int], tuple[int, int, int]]] = {
    "green": ((35, 50, 40), (95, 255, 255)),
    "blue": ((95, 60, 40), (130, 255, 255)),
    "red": ((170, 70, 50), (10, 255, 255)),
    "yellow": ((18, 70, 60), (35, 255, 255)),
    "orange": ((8, 90, 60), (20, 255, 255)),
    "cyan": ((80, 60, 40), (100, 255, 255)),
    "magenta": ((140, 60, 40), (170, 255, 255)),
    "purple": ((125, 50, 30), (150, 255, 255)),
}


#: Largest image side, px, any pixel parameter may refer to: OpenCV's warp and remap functions
#: (spatial alignment, undistortion) require sides below SHRT_MAX = 32767.
MAX_IMAGE_SIDE = 32767

#: Largest morphology/median/blur kernel, px. A 101 px Gaussian blur already costs ~0.1 s on a
#: 1920x1080 frame (255 px: 0.6 s) and any kernel wider than a marker cell erases the marker;
#: unbounded kernels hung the process or tried to allocate terabytes.
MAX_KERNEL = 101

#: Largest adaptive-threshold window, odd px (a box filter, so the cost does not grow with it).
MAX_BLOCK = 1001


class _Model(BaseModel):
    # allow_inf_nan=False: inf and NaN fail every float field with a clear message instead of
    # passing comparisons (NaN) or bounds (inf) and breaking the stage that uses them.
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)


def _odd_or_zero(name: str, v: int) -> int:
    if v != 0 and (v < 1 or v % 2 == 0):
        raise ValueError(f"{name} must be 0 (off) or an odd integer >= 1, got {v}")
    if v > MAX_KERNEL:
        raise ValueError(f"{name} must be at most {MAX_KERNEL} px (wider kernels erase markers and take seconds per frame), got {v}")
    return v


def _check_hsv(name: str, v: tuple[int, int, int] | None) -> tuple[int, int, int] | None:
    if v is None:
        return v
    h, s, val = v
    if not 0 <= h <= 179:
        raise ValueError(f"{name} hue must be in 0-179 (OpenCV scale: degrees / 2), got {h}")
    if not (0 <= s <= 255 and 0 <= val <= 255):
        raise ValueError(f"{name} saturation and value must be in 0-255, got S={s}, V={val}")
    return v


class MaskingParams(_Model):
    """Static single-vision, visible range: pixels outside the target colour range are revealed."""

    color: str = Field("green", description="named preset of the target colour (see COLOR_PRESETS)")
    hsv_lower: tuple[int, int, int] | None = Field(
        None, description="explicit lower HSV bound (H 0-179, S, V 0-255); overrides color"
    )
    hsv_upper: tuple[int, int, int] | None = Field(
        None, description="explicit upper HSV bound; lower H > upper H wraps around red"
    )
    value_ratio: float = Field(
        0.75, ge=0, lt=1,
        description="also reveal target-coloured pixels darker than this fraction of the typical "
        "target-colour value (exposure-independent; the blocked CSR cells are ~0.55x the board); 0 = off",
    )

    @field_validator("color")
    @classmethod
    def _color(cls, v: str) -> str:
        name = v.strip().lower()
        if name not in COLOR_PRESETS:
            raise ValueError(f"unknown color {v!r}; valid presets: {', '.join(COLOR_PRESETS)}")
        return name

    @field_validator("hsv_lower", "hsv_upper")
    @classmethod
    def _hsv(cls, v, info):
        return _check_hsv(info.field_name, v)

    @model_validator(mode="after")
    def _both(self) -> "MaskingParams":
        if (self.hsv_lower is None) != (self.hsv_upper is None):
            raise ValueError("hsv_lower and hsv_upper must be given together")
        if self.hsv_lower is not None and self.hsv_upper is not None:
            if self.hsv_lower[1] > self.hsv_upper[1] or self.hsv_lower[2] > self.hsv_upper[2]:
                raise ValueError(
                    f"hsv_lower S,V must not exceed hsv_upper S,V, got {self.hsv_lower} > {self.hsv_upper}"
                )
        return self

    @property
    def bounds(self) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
        """The effective (lower, upper) HSV bounds."""
        if self.hsv_lower is not None and self.hsv_upper is not None:
            return tuple(self.hsv_lower), tuple(self.hsv_upper)  # type: ignore[return-value]
        return COLOR_PRESETS[self.color]


class ThresholdingParams(_Model):
    """Static single-vision, UV/IR: a grey-level range on one channel."""

    channel: Literal["gray", "blue", "green", "red"] = Field("gray", description="channel to threshold")
    method: Literal["otsu", "adaptive"] = Field(
        "adaptive", description="automatic range when `range` is not given"
    )
    range: tuple[int, int] | None = Field(None, description="fixed grey-level range LOW,HIGH (0-255), inclusive")
    adaptive_block_size: int = Field(
        0, description="adaptive window, odd px; 0 = several windows inside the detector (robust default)"
    )
    adaptive_c: float = Field(4.0, ge=-255, le=255, description="adaptive offset, grey levels below the local mean")

    @field_validator("range")
    @classmethod
    def _range(cls, v):
        if v is None:
            return v
        lo, hi = v
        if not (0 <= lo <= 255 and 0 <= hi <= 255 and lo <= hi):
            raise ValueError(f"range must be LOW,HIGH with 0 <= LOW <= HIGH <= 255, got {lo},{hi}")
        return v

    @field_validator("adaptive_block_size")
    @classmethod
    def _block(cls, v: int) -> int:
        if v != 0 and (v < 3 or v % 2 == 0):
            raise ValueError(f"adaptive_block_size must be 0 (auto) or odd >= 3, got {v}")
        if v > MAX_BLOCK:
            raise ValueError(f"adaptive_block_size must be at most {MAX_BLOCK} px, got {v}")
        return v


class TemporalParams(_Model):
    """Dynamic single-vision: difference of consecutive, oppositely polarized frames."""

    align: Literal["auto", "off", "ecc"] = Field(
        "auto", description="camera-motion compensation: auto = ECC translation, applied only when it helps; ecc = ECC rotation+translation"
    )
    max_shift_px: float = Field(25.0, gt=0, le=MAX_IMAGE_SIDE, description="largest inter-frame motion to compensate, px")
    still_px: float = Field(
        0.15, ge=0.0, le=0.3,
        description="the camera counts as still when ECC's first iteration moves the frame less than this (px, full "
        "resolution): the alignment stops there instead of iterating to convergence; any larger step iterates on. For "
        "the translation (align auto) that step is computed without OpenCV's per-iteration warps "
        "(reveal.base.ecc_first_step, the same step to 1e-3 px): 0.3 against 1.2 ms at 1/4 of 1024x768. Half the 0.3 px "
        "below which no warp is applied: on simulated textured frames shifted by known amounts the first step is within "
        "0.03 px of the converged one up to 0.5 px (0.1 -> 0.094, 0.3 -> 0.325, 0.5 -> 0.552 px). 0 = always iterate to "
        "convergence. Measured (sixth session, interleaved in one run): the 24 simulated still temporal frames of "
        "benchmarks/throughput.py, median CPU ms 0 -> 0.15: 5.24 -> 4.18, detection rate 1.000 and corner error 0.1606 px "
        "both; the moving 90-frame pan (full searches every 10 frames) 0.9924 and 0.4841 px both",
    )
    undefined_ratio: float = Field(
        0.6, gt=0, lt=1, description="a pair is undefined when its signal is below this fraction of the typical signal"
    )
    history: int = Field(8, ge=2, le=256, description="pairs remembered for the typical signal")
    use_polarization_flags: bool = Field(
        True, description="trust the source's ON/OFF/undefined flags when it provides them"
    )


class SpatialParams(_Model):
    """Dual-vision: subtraction of the second view after homography alignment."""

    rig: str | None = Field(None, description="rig file from `imarker calibrate rig`; None = estimate from the pair")
    mirrored: Literal["auto", "yes", "no"] = Field(
        "auto", description="the reflected view is mirrored; auto tries both and keeps the better registration"
    )
    gain_normalize: bool = Field(True, description="match the second camera's gain to the first before subtracting")
    gain_tolerance: float = Field(
        0.005, ge=0, le=0.5,
        description="gain ratios within 1 +- this are not applied (one pass per frame saved); 0.005 = 0.5 %, "
        "under one grey level at mid-grey, so the difference image is unchanged",
    )
    requalify_drop: float = Field(
        0.25, gt=0, lt=1, description="re-estimate the homography when registration quality falls by this fraction"
    )
    check_every: int = Field(10, ge=1, le=1_000_000, description="frames between registration-quality checks")
    max_features: int = Field(3000, ge=100, le=100_000, description="ORB features for automatic alignment (memory grows with it)")
    resize_second: bool = Field(False, description="resize the second view to the first when sizes differ")


class RevealParams(_Model):
    masking: MaskingParams = MaskingParams()
    thresholding: ThresholdingParams = ThresholdingParams()
    temporal: TemporalParams = TemporalParams()
    spatial: SpatialParams = SpatialParams()


class RoiParams(_Model):
    """Region of interest in pixels of the first view; outside it the binary image is cleared."""

    shape: Literal["rect", "circle"] = "rect"
    x: int = Field(0, ge=0, le=MAX_IMAGE_SIDE, description="rect: left, px; circle: centre x, px")
    y: int = Field(0, ge=0, le=MAX_IMAGE_SIDE, description="rect: top, px; circle: centre y, px")
    width: int = Field(0, ge=0, le=MAX_IMAGE_SIDE, description="rect width, px")
    height: int = Field(0, ge=0, le=MAX_IMAGE_SIDE, description="rect height, px")
    radius: int = Field(0, ge=0, le=MAX_IMAGE_SIDE, description="circle radius, px")

    @model_validator(mode="after")
    def _size(self) -> "RoiParams":
        if self.shape == "rect" and (self.width < 1 or self.height < 1):
            raise ValueError("a rect roi needs width >= 1 and height >= 1")
        if self.shape == "circle" and self.radius < 1:
            raise ValueError("a circle roi needs radius >= 1")
        return self


class PostprocessParams(_Model):
    """Enhancement of the reveal output into the binary image handed to the detector."""

    threshold: Literal["auto", "none", "binary", "otsu", "adaptive"] = Field(
        "auto", description="auto = the mode's default (none for masks, otsu for differences)"
    )
    threshold_value: int = Field(40, ge=0, le=255, description="binary threshold, grey levels")
    adaptive_block_size: int = Field(31, description=f"adaptive threshold window, odd px 3-{MAX_BLOCK}")
    adaptive_c: float = Field(-5.0, ge=-255, le=255, description="adaptive threshold offset, grey levels")
    invert: bool = Field(False, description="invert the binary image (polarity is automatic anyway)")
    despeckle: bool = Field(
        True, description="open binary masks with a 3x3 kernel, removing sensor-noise specks (grey images are left alone)"
    )
    median_kernel: int = Field(
        0, description="median filter kernel (removes specks of both polarities), odd px 1-101 (MAX_KERNEL); 0 = off"
    )
    open_kernel: int = Field(0, description="morphological opening kernel, odd px 1-101 (MAX_KERNEL); 0 = off")
    close_kernel: int = Field(0, description="morphological closing kernel, odd px 1-101 (MAX_KERNEL); 0 = off")
    erode_kernel: int = Field(0, description="erosion kernel, odd px 1-101 (MAX_KERNEL); 0 = off")
    erode_iterations: int = Field(1, ge=1, le=20, description="erosion iterations")
    blur_kernel: int = Field(0, description="Gaussian blur kernel, odd px 1-101 (MAX_KERNEL); 0 = off")
    roi: RoiParams | None = Field(None, description="region of interest; None = whole frame")

    @field_validator("median_kernel", "open_kernel", "close_kernel", "erode_kernel", "blur_kernel")
    @classmethod
    def _kernels(cls, v: int, info) -> int:
        return _odd_or_zero(info.field_name, v)

    @field_validator("adaptive_block_size")
    @classmethod
    def _block(cls, v: int) -> int:
        if v < 3 or v % 2 == 0:
            raise ValueError(f"adaptive_block_size must be an odd integer >= 3, got {v}")
        if v > MAX_BLOCK:
            raise ValueError(f"adaptive_block_size must be at most {MAX_BLOCK} px, got {v}")
        return v


#: most entries of marker.ids, marker.sizes and marker.frames (the largest dictionary,
#: DICT_APRILTAG_36h10, has 2320 ids); 100k ids made each GUI export block for 8-15 s
MAX_IDS = 4096
_FRAME_NAME = re.compile(r"[A-Za-z0-9_./-]{1,200}")


class MarkerParams(_Model):
    """Which markers to look for and their physical sizes."""

    dictionary: str = Field(
        "DICT_ARUCO_ORIGINAL",
        description="ArUco/AprilTag dictionary (4x4_50, apriltag_36h11), a custom dictionary .yml in OpenCV's format, "
        "or several (a list or comma-separated), searched together",
    )
    size: float = Field(0.07, gt=0, le=1000, description="default marker side length (black border, outer edge), metres")
    sizes: dict[int, float] = Field(default_factory=dict, max_length=MAX_IDS, description="per-id side lengths, metres")
    ids: list[int] = Field(default_factory=list, max_length=MAX_IDS, description="ids to report; empty = all")
    frames: dict[int, str] = Field(default_factory=dict, max_length=MAX_IDS, description="per-id TF child frame names")
    allow_mirrored: bool = Field(False, description="also decode mirror-image markers (seen from behind glass)")
    corner_noise_px: float = Field(
        0.2, ge=0, le=10,
        description="corner noise (std per image coordinate) behind each pose's covariance and the floor of a bundle's, px; 0 = none",
    )

    @field_validator("dictionary", mode="before")
    @classmethod
    def _dictionary(cls, v: Any) -> str:
        # one canonical string (comma-separated when several): a ROS string parameter, a GUI text
        # field and a CLI flag carry it as they carry one name
        from .dictionaries import resolve_dictionaries

        return ",".join(resolve_dictionaries(v))

    @field_validator("sizes")
    @classmethod
    def _sizes(cls, v: dict[int, float]) -> dict[int, float]:
        for k, s in v.items():
            if not s > 0:
                raise ValueError(f"marker size for id {k} must be > 0 metres, got {s}")
            if not s <= 1000:
                raise ValueError(f"marker size for id {k} must be at most 1000 metres, got {s}")
        return v

    @field_validator("ids")
    @classmethod
    def _ids(cls, v: list[int]) -> list[int]:
        bad = [i for i in v if not 0 <= i < 2**31]
        if bad:
            raise ValueError(f"marker ids must be in 0-{2**31 - 1}, got {bad[:5]}")
        return v

    @field_validator("frames")
    @classmethod
    def _frames(cls, v: dict[int, str]) -> dict[int, str]:
        bad = {k: f for k, f in v.items() if not _FRAME_NAME.fullmatch(f)}
        if bad:
            raise ValueError(f"TF frame names must be 1-200 characters of letters, digits, _ / . -, got {bad}")
        return v

    @property
    def dictionaries(self) -> tuple[str, ...]:
        """The canonical names of the dictionaries searched, in the order given."""
        return tuple(self.dictionary.split(","))

    def size_of(self, marker_id: int) -> float:
        """Side length of ``marker_id`` in metres."""
        return float(self.sizes.get(int(marker_id), self.size))


class RetryParams(_Model):
    """The escalation pass: a bounded second look at candidate quads that did not decode.

    OpenCV rejects a quad when its cells, read once at the contour's corners with one Otsu
    threshold, miss the dictionary. Code-like quads (grey-level contrast inside) get, in order: a
    direct read of their cells at edge-refined corners (both polarities; cell means, then cell
    medians against specks), all quads in one vectorised pass, and, for small or steeply
    foreshortened quads still undecoded, a contour search in an upscaled crop (plain, negative,
    despeckled, CLAHE). Every step is bounded: ``max_candidates`` quads and ``max_crops`` crop
    searches per pass, so the worst case per frame is one direct-read pass (~1 ms) plus
    ``max_crops`` OpenCV searches of a ~200x200 crop (~1 ms each); the time spent is in
    ``MarkerDetector.last_timings["escalation"]``.
    """

    max_candidates: int = Field(
        12, ge=0, le=200,
        description="code-like quads escalated per pass, most contrast first; bounds the pass's cost (0 = no escalation)",
    )
    min_spread: float = Field(
        8.0, ge=0, le=128,
        description="grey-level std inside a quad's inner 60 % for it to count as code-like, grey levels; "
        "grid and net cells, blobs and window panes are flatter (simulated grid/net scenes: < 5)",
    )
    inner_fraction: float = Field(0.6, gt=0, le=1, description="part of the quad (about its centre) whose spread is measured")
    min_side_factor: float = Field(
        0.5, gt=0, le=1, description="quads with a mean side under this x recognition.min_side_px are not escalated"
    )
    samples_per_cell: int = Field(
        3, ge=1, le=7, description="samples per cell and axis in the direct read (averaged: 3 -> 9 per cell)"
    )
    sample_span: float = Field(
        0.5, gt=0, le=1, description="part of each cell (about its centre) the samples cover; the rest is blur from the neighbours"
    )
    max_correction_rate: float = Field(
        0.34, ge=0, le=1,
        description="bit errors a direct read may correct, as a fraction of the dictionary's correction capacity "
        "(OpenCV's default is 0.6 for its own read); 36h11: 1 bit of 5",
    )
    max_random_match: float = Field(
        2e-4, gt=0, le=1,
        description="the direct read corrects only as many bits as keep the chance that a random cell pattern reads "
        "as a code below this; dictionaries where even an exact match is likelier (4x4, 16h5) are left to OpenCV's "
        "read. 2e-4 admits exact reads of ARUCO_ORIGINAL and 5X5_1000 (1.2e-4, OpenCV's own read takes the same risk "
        "on every candidate) and decodes a UV marker at 60 deg the crop search misses; 4X4_1000 (6e-2) read 4 false "
        "codes on 13 marker-free real photos without this rule",
    )
    max_border_errors: float = Field(
        0.1, ge=0, le=1, description="fraction of border cells a direct read may find on the wrong side of its threshold"
    )
    min_contrast: float = Field(
        7.0, ge=0, le=255, description="grey-level gap between the two cell classes of a direct read (docs/faint-codes.md)"
    )
    despeckle_kernel: int = Field(
        5,
        description="despeckling against CSR glitter and sensor specks, odd px; 0 = off. The direct read also takes "
        "the median of each cell's samples; the crop search retries on a median-filtered crop with this kernel",
    )
    edge_search_in: float = Field(
        0.5, ge=0, le=2,
        description="the edge search before a direct read reaches this many cells inside the quad "
        "(recognition.edge_search_in=0.9 here lost one 36h11 tag of 109 on the real corridor photos)",
    )
    max_crops: int = Field(
        1, ge=0, le=20, description="contour searches in upscaled crops per pass (each ~1 ms; each polarity and CLAHE counts one)"
    )
    crop_max_side_px: float = Field(
        48.0, gt=0, le=1000, description="quads with a mean side up to this many px get the crop search"
    )
    crop_steep_ratio: float = Field(
        2.0, ge=1, le=20, description="quads whose longest side is at least this x the shortest (steep views) get it too"
    )
    crop_target_side_px: float = Field(
        75.0, gt=0, le=1000, description="the crop is upscaled until its quad's short side is about this long, px"
    )
    crop_min_scale: float = Field(1.5, ge=1, le=8, description="smallest upscale factor of a crop")
    crop_max_scale: float = Field(3.0, ge=1, le=8, description="largest upscale factor of a crop")
    crop_margin: float = Field(0.75, ge=0, le=4, description="crop margin around the quad, in short sides (+4 px)")
    clahe_clip: float = Field(
        2.0, ge=0, le=40, description="CLAHE clip limit of the last crop search (faint transparent markers); 0 = skip it"
    )
    coarse_factor: float = Field(
        4.0, ge=0, le=16,
        description="grey frames in which the full-resolution search decoded nothing: the negative of the frame "
        "shrunk by this factor is searched once more with coarse_window, and its quads join the escalated ones "
        "(large low-contrast markers whose outline a 13 px window breaks up, e.g. a UV marker darker than its lit "
        "surround, marker-detected-3.png: found at 4 x 23 px, not at 13 px); about 1/16 of a search; 0 = off",
    )
    coarse_window: int = Field(
        23, ge=3, le=255, description="the coarse search's one adaptive-threshold window, px of the shrunk frame"
    )

    @field_validator("despeckle_kernel")
    @classmethod
    def _kernel(cls, v: int, info) -> int:
        return _odd_or_zero(info.field_name, v)

    @model_validator(mode="after")
    def _scales(self) -> RetryParams:
        if 0 < self.coarse_factor <= 1:
            raise ValueError(f"coarse_factor ({self.coarse_factor}) must be 0 (off) or > 1")
        if self.crop_min_scale > self.crop_max_scale:
            raise ValueError(f"crop_min_scale ({self.crop_min_scale}) must be <= crop_max_scale ({self.crop_max_scale})")
        return self


class OwnQuadParams(_Model):
    """imarker's own candidate quad search (:mod:`imarker.recognition.quads`; measurements in docs/faint-codes.md)."""

    tile: int = Field(
        2, ge=1, le=16, description="binarisation tile, px; the min/max window spans 3 x 3 tiles (small: a 1-cell quiet zone stays apart)",
    )
    min_contrast: float = Field(8.0, ge=1, le=128, description="grey levels a pixel's window must span to be called dark or bright")
    median: bool = Field(True, description="a 3 x 3 median first: isolated glitter specks up to 2 x 2 px vanish")
    decimate: float = Field(1.0, ge=1, le=4, description="search a copy shrunk by this factor; corners are refined at full resolution")
    max_rms: float = Field(0.06, gt=0, le=0.5, description="a side's rms distance from its line, fraction of the mean side (+0.7 px)")
    max_quads: int = Field(40, ge=0, le=500, description="own quads read per pass, most inner contrast first; bounds the cost")
    min_spread: float = Field(
        4.0, ge=0, le=128, description="grey-level std inside an own quad's inner 60 % for it to be read, grey levels",
    )
    max_crops: int = Field(
        4, ge=0, le=20, description="OpenCV searches in crops of unread own quads per pass (each polarity and despeckle one)",
    )
    inset_cells: float = Field(
        1.0, ge=0, le=3, description="each own quad is also read this many cells inside (a quiet zone merged with the border); 0 = off",
    )
    edge_search_out: float = Field(
        0.35, ge=0, le=2, description="an own decode's edge fit reaches this many cells outside its outline (glow: further out)",
    )


class RecognitionParams(_Model):
    """Marker detection on the binary (or grey) image: OpenCV's contour search, the escalation
    pass for quads that did not decode, edge-line corner refinement, rejection rules."""

    candidates: Literal["auto", "both", "own", "opencv"] = Field(
        "auto",
        description="quad sources: auto = imarker's own search (faint, speckled codes) on the grey image where OpenCV's decodes nothing; "
        "both; own; opencv",
    )
    own: OwnQuadParams = OwnQuadParams()
    upscale: Literal["auto", "off"] = Field(
        "auto",
        description="auto = code-like quads that did not decode get the escalation pass (recognition.retry: direct "
        "read, despeckled read, upscaled-crop search up to retry.crop_max_scale); off = OpenCV's read only",
    )
    corner_refinement: Literal["subpix", "contour", "none"] = Field(
        "subpix", description="subpix = lines fitted to the four outer edges on the grey image (cornerSubPix where that fails)"
    )
    min_side_px: float = Field(
        8.0, gt=0, le=10000,
        description="smallest marker side to accept, px (AprilTag 3 decodes 36h11 tags of ~8 px; 12 px lost every tag "
        "of a 320x240 photo of 30 small tags)",
    )
    candidate_side_factor: float = Field(
        0.9, gt=0, le=1,
        description="OpenCV's contour search keeps quads down to this x min_side_px (~7 px: refinement may grow them)",
    )
    decimate: float = Field(
        1.0, ge=1, le=4,
        description="grey frames: search candidates on the frame shrunk by this factor (AprilTag's quad_decimate), "
        "refine corners and read undecoded quads at full resolution; 1 = full-resolution search",
    )
    reject_uniform: bool = Field(
        True, description="reject codes whose inner bits are all equal (blob false positives), unless listed in marker.ids"
    )
    both_polarities: bool = Field(True, description="decode black-on-white and white-on-black markers")
    grey_window_min: int = Field(
        13, ge=3, le=255,
        description="smallest adaptive-threshold window on grey frames, px (OpenCV's default: 3). One 13 px window "
        "(OpenCV's middle one) with the escalation pass: 107/109 tags on 36 real corridor photos and 15/15 on a "
        "rotation set at 0.99x and 0.90x OpenCV's default time; windows 5+21 (the previous default): 106/109, 15/15 at 1.6x and 1.4x; "
        "OpenCV's 3/13/23 alone: 102/109, 14/15",
    )
    grey_window_max: int = Field(
        13, ge=3, le=255, description="largest adaptive-threshold window on grey frames, px (OpenCV's default: 23)"
    )
    grey_window_step: int = Field(16, ge=1, le=255, description="window step on grey frames, px (OpenCV's default: 10)")
    binary_window: int = Field(15, ge=3, le=255, description="the one thresholding window on revealed binary masks, px")
    binary_crop: bool = Field(
        True,
        description="on a binary detector input, OpenCV searches only the bounding box of its foreground (grown by "
        "the thresholding window and 4 px, its size rounded up to 64 px; the whole image when the box covers more "
        "than half of it): beyond it the thresholded image is uniform and holds no contour, so the detections are the "
        "same (tests/test_recognition.py compares them). A difference image (temporal, spatial) is foreground only "
        "where the scene changed. Measured (sixth session, interleaved in one run, median CPU ms off -> on): the 24 "
        "simulated still frames of benchmarks/throughput.py, temporal 3.85 -> 3.08, spatial 5.12 -> 4.49, masking 4.78 "
        "-> 4.81 (its mask is foreground outside the board: searched whole); the 90-frame pans unchanged; detection rate "
        "and corner error the same to 4 decimals in every mode",
    )
    polygon_accuracy: float = Field(
        0.05, gt=0, le=0.5, description="polygon approximation tolerance, fraction of the contour's perimeter (OpenCV's default 0.03)"
    )
    min_corner_distance: float = Field(
        0.05, ge=0, le=0.5, description="smallest corner distance, fraction of the perimeter (OpenCV's default 0.05)"
    )
    edge_points: int = Field(14, ge=6, le=64, description="points per side in the edge-line refinement")
    edge_search_in: float = Field(
        0.5, ge=0, le=2,
        description="edge search reaches this many cells inside the quad. 0.9 improved simulator corner p95 in every "
        "mode (printed 0.56 -> 0.49 px) but moved a fronto-parallel marker's corners 0.04 px and its tilt past 2 deg "
        "(tests/test_pose.py), so 0.5 stays",
    )
    edge_search_out: float = Field(0.9, ge=0, le=2, description="edge search reaches this many cells outside the quad")
    edge_gamma: float = Field(
        1.6, ge=0.2, le=5,
        description="edges are located on grey levels linearised as (v / 255) ** edge_gamma: a blurred step's "
        "gradient peaks on the dark side of gamma-encoded levels, which put corners inside the outline; 1 = off; not "
        "applied to the difference images of the temporal and spatial modes. 1.6 is where a code's dark and bright "
        "cells come out equally wide on the 36 real corridor photos (phone JPEG; 1.0: bright ones 0.09 cell "
        "wider, 2.2: dark ones 0.08 cell wider); the rectified rotation photos equalise below 1 (blur after "
        "encoding), the simulator's camera at 2.2 (benchmarks/sim_corners.py)",
    )
    edge_peak_px: float = Field(
        2.5, gt=0, le=5,
        description="each edge point is the centroid of its step's gradient within this many px of the gradient's "
        "maximum (the first maximum sat up to 0.5 px inside on sharp steps; 1.5 px truncated blurred ones: printed "
        "corner p95 0.25 vs 0.10 px)",
    )
    edge_peak_floor: float = Field(
        0.25, ge=0, lt=1, description="the centroid keeps the contiguous gradient samples above this fraction of the maximum"
    )
    edge_peak_cells: float = Field(
        0.3, gt=0, le=2,
        description="and within this many cells of the maximum: a UV iMarker's sheet margin (0.6 cell) puts a second "
        "step just outside the code; simulated UV corners at 512x384: median 0.99 px without this limit, 0.54 with it",
    )
    edge_max_shift: float = Field(
        1.2, ge=0, le=5, description="an edge-refined corner may move this many cells (at least 1.5 px); else cornerSubPix"
    )
    edge_step_px: float = Field(
        0.5, ge=0.1, le=2, description="spacing of the edge search's samples along each side's normal, px. 0.25 (twice the "
        "samples) was mixed on calibrated simulated scenes (median masking 0.112 -> 0.102 px, UV 0.372 -> 0.429; p95 "
        "printed 0.170 -> 0.182, spatial 0.213 -> 0.225) and lost one tag of 109 on the corridor photos",
    )
    edge_min_step: float = Field(
        2.0, ge=0, le=255, description="a point of the edge line counts only when its step exceeds this many grey levels "
        "(the gradient over one px); 6 lost a masking frame of 24 and a UV frame of 24 on calibrated simulated scenes"
    )
    edge_weight_fraction: float = Field(
        0.3, ge=0, le=1, description="... and this fraction of its side's strongest step (points on a glare or a shadow drop "
        "out); 0.2 and 0.45 gave the same simulated corners (every mode within 0.001 px) and the same 107/109 real tags",
    )
    edge_min_points: int = Field(
        6, ge=2, le=64, description="points each side needs for its line (a refit after outlier rejection: one fewer); else "
        "the corner falls back to cornerSubPix",
    )
    edge_outlier_medians: float = Field(
        3.125, gt=0, le=20,
        description="a point farther from its side's first line than this many median residuals is dropped and the "
        "line refitted (2.5 mean residuals of a half-normal spread; 2.0 changed no simulated corner by more than 0.003 "
        "px). The median, not the mean: one point on a second "
        "step 5 px out inflated the mean and kept another outlier on a corridor photo (a corner 0.3 px off); "
        "simulated UV corner p95 0.740 (mean rule) -> 0.684 px with exact bilinear samples, other modes unchanged",
    )
    edge_outlier_floor_px: float = Field(
        0.5, ge=0, le=10, description="... and at least this many px (residuals of sharp straight edges are ~0.05 px)",
    )
    retry: RetryParams = RetryParams()

    @model_validator(mode="after")
    def _windows(self) -> RecognitionParams:
        if self.candidates == "own" and self.upscale == "off":
            raise ValueError("candidates 'own' needs upscale 'auto': the own quads are read by the escalation pass")
        if self.grey_window_min > self.grey_window_max:
            raise ValueError(f"grey_window_min ({self.grey_window_min}) must be <= grey_window_max ({self.grey_window_max})")
        return self


class MapParams(_Model):
    """Marker maps (bundles): one pose per visible bundle from all its members' corners.

    Defaults measured on rendered 640x480 printed bundles (5 cm members at 0.7 m; plane at 0 and
    30 deg, box; 3 seeds each): under the best IPPE pose of one member, the other members' RMS
    reprojection error is 0.018 of their side (median), 0.048 at most; after refinement a member's
    RMS error is 0.24 px (median), 0.44 px at most. A member whose corners are 7 px off is rejected.
    """

    file: str | None = Field(None, description="marker-map YAML file (imarker layout or apriltag_ros tag_bundles); None = no bundles")
    min_members: int = Field(1, ge=1, le=1000, description="fewest visible members for a bundle pose")
    seed_inlier_fraction: float = Field(
        0.1, gt=0, le=1,
        description="a member agrees with a seed pose when its RMS reprojection error is below this share of its side, px/px"
    )
    outlier_px: float = Field(
        3.0, gt=0, le=1e6, description="after refinement, a member whose RMS reprojection error exceeds this is rejected, px"
    )
    alternative_min_deg: float = Field(
        5.0, gt=0, le=180,
        description="a refined seed whose rotation differs by more than this is the bundle's alternative (flip) solution, deg",
    )
    corner_offset: bool = Field(
        True,
        description="with 2+ members, estimate one corner offset common to all members (px along their diagonals) with the "
        "pose: corners inside the outline make every member look farther alike, which averaging cannot remove. Median "
        "translation error off -> on: rendered printed bundles on a 40 deg arc (12 frames) plane 2.03 -> 0.90 mm, box "
        "4.11 -> 0.45 mm (fitted offset -0.15 / -0.22 px); synthetic corners 0.3 px inside: depth error 2.1 -> 0.05-0.15 mm; "
        "no offset, 0.1 px noise: 0.17 -> 0.14 mm",
    )
    corner_offset_max_px: float = Field(
        2.0, gt=0, le=100, description="a fitted common corner offset larger than this is not believed (the plain pose is kept), px"
    )
    corner_offset_iterations: int = Field(10, ge=1, le=100, description="Gauss-Newton iterations of the corner-offset fit")


class TrackingParams(_Model):
    """Pose over time, per marker id and per bundle: flip rejection and a constant-velocity filter.

    The frontal test (``corner_noise_px``, ``frontal_margin``) has a physical scale instead of a
    tuned angle: noise alone gives a face-on square's IPPE pair a separation of about
    4 sqrt(noise / side) rad (Monte Carlo). On 15 rendered sequences (masking, printed, UV
    thresholding; 27-150 px sides; 40 and 300 lux; static and turning through 0 deg at 0.4 and
    4 deg/frame; ``benchmarks/flip_sequences.py``) the median random corner error was 0.05-0.22 px
    (pooled median 0.14, 75th percentile 0.22; 0.03-0.20 after the edge-centroid corners); with 0.2
    the tracked error at 0 deg is 0.05-0.3 deg on every static sequence (raw 2.0-7.0 deg). The
    merge alone took a tilt smaller than the noise tilt (about 2 sqrt(noise / side) rad, 4-7 deg
    for a 30-55 px marker) to face-on: a static 5 deg marker was tracked at 5.0 deg (raw 1.4-1.6);
    the branch evidence over frames (``evidence_*``) picks the tilt direction the frames agree on
    (docs/maps.md, tracking). The filter gains alpha 0.5 / beta 0.15:
    0.4 / 0.05 lagged 3.3 deg behind a camera turning 3.6 deg/frame, 0.5 / 0.15 lags 0.9-1.0 deg
    (``benchmarks/bundle_sequences.py``). On the real turntable set (pupil-rotation, 10 deg steps)
    the 8 deg jump threshold restarts the filter on every step but one.
    """

    enabled: bool = Field(False, description="track poses; outputs keep the raw pose and add tracked_pose")
    ambiguity_threshold: float = Field(
        0.3, ge=0, le=1,
        description="outside the frontal test, at or above this IPPE ambiguity the prediction may pick the alternative solution "
        "(when it is nearer it by more than the frontal threshold)",
    )
    corner_noise_px: float = Field(
        0.2, ge=0, le=100,
        description="random corner error (after removing shift, scale and rotation) the frontal test assumes, px; measured "
        "on 15 rendered sequences: pooled median 0.14, 75th percentile 0.22 (per-sequence medians 0.03-0.20 with the "
        "edge-centroid corners); 0.1 or 0.12 left 0 deg UV / 40 lux at 0.2-2.3 deg (p90 8-9), 0.2 gives 0.1-0.2. "
        "An IPPE pair closer than frontal_margin x "
        "4 sqrt(corner_noise_px / side_px) rad is what noise gives a face-on target (tracking.frontal_separation_deg): "
        "their mean is used; 0 = never merge",
    )
    frontal_margin: float = Field(
        1.3, gt=0, le=100,
        description="the frontal test's threshold in units of 4 sqrt(corner_noise_px / side_px) rad: 1.30 is the 95th "
        "percentile of the separation noise gives a face-on square (Monte Carlo, IPPE_SQUARE), 1.44 the 99th",
    )
    evidence_ratio: float = Field(
        3.0, ge=0, le=1e6,
        description="within the frontal test, the tilt direction whose running evidence reaches this is used instead of the "
        "pair's mean: |exponentially weighted sum over frames of (better solution's unit tilt direction, "
        "tracking.branch_tilt) x (other's - better's squared reprojection error)| / (same sum of the better's squared "
        "error), a ratio. Measured on rendered static sequences (benchmarks/flip_sequences.py, 3 seeds, after 5 frames): "
        "0 deg -2.0..1.7, 5 deg 3.3..28. 2 left 0 deg UV at 1.16 deg median (3: 0.31, before counting only frames "
        "inside the frontal test; 0.21 after), 4 printed 5 deg at 1.86 (3: 1.76, raw 1.59)",
    )
    evidence_frames: float = Field(
        5.0, gt=0, le=1e4,
        description="time constant of the branch evidence, frames (each older frame weighs exp(-1 / evidence_frames) less); "
        "15 kept a marker turning 0.4 deg/frame on its old tilt direction through face-on (2.64 deg there, 5: 0.45)",
    )
    evidence_min_frames: int = Field(
        5, ge=1, le=100000,
        description="frames of a track before its branch evidence may pick a tilt direction: 3 left 0 deg UV at 0.43 deg "
        "median (5: 0.31; one seed's evidence was 8.8 after 3 frames)",
    )
    filter: bool = Field(True, description="constant-velocity filter on position and rotation")
    alpha: float = Field(0.5, gt=0, le=1, description="filter gain on the pose innovation (1 = no smoothing)")
    beta: float = Field(0.15, ge=0, le=1, description="filter gain on the velocity innovation (0 = constant position)")
    jump_m: float = Field(0.05, gt=0, le=1000, description="an innovation larger than this resets the track, m")
    jump_deg: float = Field(8.0, gt=0, le=180, description="a rotation innovation larger than this resets the track, deg")
    max_gap_s: float = Field(0.5, gt=0, le=86400, description="a track not updated for this long restarts, s")


_TRUE_FALSE = {"true": "on", "yes": "on", "1": "on", "false": "off", "no": "off", "0": "off"}


class StreamParams(_Model):
    """Shortcuts for streams (video, cameras, bags): search near the markers of the last frames.

    ``tracking: auto`` (the default) turns them on where the source is a sequence of one scene (a
    video, a camera, a bag, a ROS topic, a ``sim:`` sequence) and leaves them off for independent
    stills (a folder or a list of photos), which must be searched whole every time; the front ends
    decide (:func:`resolve_tracking`) and say which is in effect; a :class:`imarker.pipeline.Pipeline`
    given ``auto`` alone, without a source, searches whole frames. Measured with
    the defaults below on simulated 1024x768 pans (90 frames, 3 px/frame, six markers entering
    and leaving; ``benchmarks/throughput.py --compare``, sixth session, two runs), tracking against
    the full search per frame: detection rate within 1 % (masking 1.000 vs 0.996, temporal 1.000
    vs 0.992, spatial 1.000 vs 0.996, thresholding 0.341 both, printed 0.992 vs 1.000: two entering
    markers found two frames later), mean corner error equal or lower (masking 0.082 vs 0.084 px,
    thresholding 0.64 vs 0.92, temporal 0.48 vs 1.76, spatial 0.120 vs 0.122, printed 0.076 vs
    0.083), median time 2.2x (temporal) to 5.9x (masking) lower; against OpenCV's default
    ``detectMarkers`` on the grey frames 2.3x (spatial), 2.8x (temporal), 3.3x (masking), 4.2x
    (printed), 5.7x (thresholding). On the real-printed photos played as sequences: the same
    107/107 (swat-mapping, where tracking keeps failing and backs off) and 15/15 ids
    (pupil-rotation, 4x faster, corners within 0.30 px of the full search), no false ids.
    """

    tracking: Literal["auto", "on", "off"] = Field(
        "auto",
        description="search windows around the last frames' markers between full searches: on, off, or auto "
        "(on for video, cameras, bags, ROS topics and sim:, off for photo folders and lists); true/false = on/off",
    )

    @field_validator("tracking", mode="before")
    @classmethod
    def _tracking(cls, v: Any) -> Any:
        if isinstance(v, bool):
            return "on" if v else "off"
        if isinstance(v, str) and v.strip().lower() in _TRUE_FALSE:
            return _TRUE_FALSE[v.strip().lower()]
        return v

    @property
    def tracking_on(self) -> bool:
        """Whether the shortcuts are in effect (``auto`` undecided counts as off)."""
        return self.tracking == "on"

    full_every: int = Field(
        10, ge=1, le=1000,
        description="frames between full-resolution searches while tracking (a lost marker or an empty frame "
        "triggers one at once); a new marker away from the border is found within this many frames",
    )
    window_margin: float = Field(
        0.3, ge=0.2, le=5.0,
        description="padding around a tracked marker's predicted quad, in marker sides (the quiet zone and "
        "the prediction error must fit inside)",
    )
    motion_margin: float = Field(
        2.0, ge=0.0, le=10.0,
        description="extra padding per px/frame of the marker's last motion, in frames of motion "
        "(absorbs acceleration between frames)",
    )
    border_sides: float = Field(
        1.2, ge=0.0, le=10.0,
        description="width of the border strip searched for entering markers, in sides of the largest "
        "tracked marker (plus twice the fastest motion, px); 0 = no border search (new markers wait for a full search)",
    )
    inflow_only: bool = Field(
        True,
        description="search only the border strips where the scene enters (opposite to the tracked markers' mean "
        "image motion; all four while it is below still_px): a pan brings markers in on one or two sides",
    )
    still_px: float = Field(0.5, ge=0.0, le=50.0, description="image motion below this (px/frame) counts as no motion for inflow_only")
    border_every: int = Field(
        2, ge=1, le=100,
        description="frames between searches of each border strip while tracking; 1 = every frame. The side edges' "
        "searches fall a frame after the top and bottom ones, so a diagonal pan's two inflow strips take turns (one strip "
        "per frame instead of two every other frame: on the 90-frame masking pan, 3 px/frame, consecutive runs, median CPU "
        "ms 2.8 -> 2.3, printed 2.3 -> 2.4 within noise, detection rate and corner error unchanged). A marker entering is "
        "found at most border_every - 1 frames after it becomes wholly visible, or border_travel of its side further in where a "
        "slow pan makes that longer (tests/test_streaming.py holds both bounds "
        "against the full search). Measured before the stagger (same run per sequence, every 1/2/3: median CPU ms, detection "
        "rate, entering latency in frames): "
        "simulated 1024x768 masking pan, 90 frames at 3 px/frame, 2 entries: 9.0/8.2/8.0 ms, 1.000/1.000/0.998, "
        "latency 0,0 / 0,0 / 1,0 (full search 0.996); 80 frames at 6 px/frame, 12 markers, 4 entries: masking 15.6/14.0/12.4 ms, "
        "temporal 15.7/13.5/13.0 ms, printed 14.0/13.0/12.2 ms, detection rate 1.000 and latency 0 in each",
    )
    border_travel: float = Field(
        0.1, ge=0.0, le=1.0,
        description="how far the scene may move into a border edge between two searches of its strip, in sides of the "
        "smallest tracked marker (about 0.7 of a 7-cell marker's cells at 0.1): an edge the scene enters at v px/frame "
        "is searched every max(border_every, travel // v) frames, so the border search costs what the motion brings in, "
        "and a marker entering is found at most this far in after it is wholly visible; the strip widens to hold it "
        "(border_sides plus this). 0 = every border_every frames at any speed. Measured on the simulated 1024x768 pans (sixth "
        "session, interleaved A/B in one run, 3 runs each, median CPU ms 0 -> 0.1, detection rate; corner error equal): 90 "
        "frames at 3 px/frame (left edge every 3 frames, top every 10) masking 1.68 -> 1.15 (1.000 -> 0.999), printed "
        "1.59 -> 1.07 (1.000 -> 0.992: two markers found 2 frames later), thresholding 0.89 -> 0.67, temporal 2.86 -> "
        "2.77, spatial 3.41 -> 2.95 (1.000 -> 0.999); 80 frames at 6 px/frame masking 1.68 -> 1.53, printed 1.97 -> 1.69, "
        "spatial 3.15 -> 2.93, rates equal. 0.25 lost 1.1 % of the masking pan's detections (one marker found 6 frames later)",
    )
    search_side_px: float = Field(
        40.0, ge=16.0, le=400.0,
        description="the border strip is downscaled until the smallest tracked marker's side is this many "
        "px (ArUco 3's minimum marker size); markers found there are decoded again at full resolution",
    )
    track_refine: Literal["auto", "subpix", "edges"] = Field(
        "auto",
        description="corner refinement of the tracked markers from their predicted corners: edges = the detector's "
        "edge-line fit (recognition.refine_corners_batch, one vectorised call for every track), subpix = "
        "cv2.cornerSubPix (one call per search size), auto = edges. Measured on the 90-frame simulated pans of "
        "benchmarks/throughput.py (same run, with recognition's gamma-linearised edge centroid), mean corner error and "
        "median ms edges/subpix/full search: masking 0.081/0.159/0.084 px, 15.3/10.0/23.9 ms; thresholding "
        "0.64/1.28/0.92 px, 7.5/4.6/11.0 ms; on a small 24-frame temporal pan 1.59/1.78/1.59 px; on the real "
        "pupil-rotation photos (10 deg/frame) subpix lands up to 2.1 px from the full search's edge fit",
    )
    track_search_out: float = Field(
        0.5, ge=0.2, le=2.0,
        description="how far outside a tracked marker its edge-line fit searches for the outline, in marker cells (a "
        "full search's is recognition.edge_search_out, 0.9: a detector's corners may be further off than a prediction, "
        "whose correction is held under 0.2 cells + 1 px). Measured on the simulated 1024x768 pans (interleaved A/B, 3 "
        "runs each, median CPU ms 0.9 -> 0.5, detection rate and mean corner error): 90 frames at 3 px/frame masking "
        "1.66 -> 1.53 (0.0815 -> 0.0816 px), printed 1.59 -> 1.46 (0.0761 -> 0.0762), spatial 3.31 -> 3.24 (0.1201 "
        "both), temporal 2.54 -> 2.46 (0.4845 both); 80 frames at 6 px/frame masking 1.85 -> 1.75 (0.0951 both), printed "
        "1.71 -> 1.60 (0.0902 both), temporal 2.75 -> 2.67 (0.7434 -> 0.7424); detection rates equal",
    )
    window_motion: Literal["tracks", "ecc"] = Field(
        "tracks",
        description="temporal mode between full searches (with window_reveal): the reference frame is laid over "
        "the current one by the tracked markers' mean image motion (tracks) instead of ECC on the whole frame "
        "(ecc, ~3 ms at 1024x768); full searches always use the revealer's own alignment. Measured on the 90-frame "
        "simulated temporal pan (same run): tracks 12.4 ms, rate 0.989, corner error 0.54 px; ecc 16.3 ms, 0.989, "
        "1.79 px; tracking off 16.9 ms, 0.985, 1.79 px (ECC finds no texture there and leaves the frames unaligned)",
    )
    turn_strips: bool = Field(
        True,
        description="paste the left and right border strips into the search mosaic turned a quarter (they then "
        "share a row with the top or bottom strip: a ~3x smaller mosaic to reveal and search); off = upright. "
        "Measured on the 90-frame simulated pans (same run): masking 13.4 against 15.7 ms, printed 7.3 against "
        "7.9 ms, detection rate and corner error unchanged",
    )
    window_reveal: bool = Field(
        True,
        description="temporal and spatial modes between full searches: compute the difference image only in the "
        "searched windows (the reference or second view warped into each window) instead of the whole frame; "
        "off = the whole frame is revealed and the windows cut from it. Masking, thresholding and printed always "
        "reveal only the windows. Measured on the 90-frame simulated pans of benchmarks/throughput.py (3 px/frame, "
        "same run, CPU ms median): spatial 16.7 on / 18.8 off / 19.5 tracking off, detection rate 0.996 each, "
        "corner error 0.167/0.165/0.173 px",
    )
    reidentify_inside_px: float = Field(
        2.0, ge=0.0, le=100.0,
        description="a tracked marker predicted at least this many px (plus reidentify_inside_sides of its side) inside "
        "the image is re-identified from its predicted corners; nearer the edge it is detected again in a padded window",
    )
    reidentify_inside_sides: float = Field(
        0.0, ge=0.0, le=2.0,
        description="the part of the re-identification's distance from the image edge that grows with the marker, in "
        "marker sides. Measured on the simulated 1024x768 pans (fifth session, interleaved in one run, 3 runs each, median "
        "CPU ms 0.2 -> 0, detection rate and mean corner error equal to 4 decimals in every mode): 90 frames at 3 px/frame "
        "masking 1.86 -> 1.74, thresholding 0.83 -> 0.79, temporal 3.17 -> 3.11, spatial 3.67 -> 3.56 (0.1203 -> 0.1201 px), "
        "printed 2.04 -> 1.96; 80 frames at 6 px/frame masking 2.03 -> 1.98, temporal 2.83 -> 2.76, spatial 3.58 -> 3.53. "
        "(0.2 was chosen when spatial corners landed worse near the edge, 0.124 against 0.120 px, before a tracked window "
        "held the edge fit's reach)",
    )
    drop_outside_px: float | None = Field(
        2.0, ge=0.0, le=100.0,
        description="a tracked marker predicted more than this many px outside the image is no longer searched until "
        "the border strips find it whole again (a quad cut by the image edge cannot be decoded); None = searched in a "
        "window until it is a window's margin outside. Measured on the 90-frame simulated pans (3 px/frame, interleaved per "
        "mode, median / mean CPU ms None against 2): masking 13.1/16.4 against 12.8/15.5, thresholding 7.3/8.3 against "
        "6.9/7.4, temporal 18.4/19.7 against 17.8/18.5, spatial 12.1/14.9 against 11.9/13.8, printed 11.8/12.8 against "
        "11.5/12.0; detection rate and corner error unchanged in every mode",
    )
    blank_known: bool = Field(
        True,
        description="clear the markers already found in a frame (grown by one cell plus 2 px) from the border "
        "strips' binary detector input before the strip search (masking, temporal, spatial): they are not detected "
        "and decoded a second time; grey detector inputs (printed, adaptive thresholding) are searched as they are. "
        "Measured on the 90-frame simulated pans (3 px/frame, interleaved in one run, median CPU ms off/on): masking 12.5/12.3, "
        "temporal 17.6/16.6, spatial 17.8/16.4; detection rate and corner error unchanged (0.991/0.081 px, 0.996/0.49, "
        "0.996/0.120)",
    )
    min_scale: float = Field(0.25, gt=0.0, le=1.0, description="lowest downscaling factor of the border search")
    prefetch: int = Field(
        2, ge=0, le=64,
        description="frames read ahead in a reader thread by imarker batch (sources.capture.ThreadedCapture, "
        "drop='never': acquisition overlapped with processing, no frame lost); 0 = read in the processing thread",
    )


class PipelineConfig(_Model):
    """Every pipeline parameter; the YAML file the CLI, GUI and ROS node read."""

    mode: Mode = Field(Mode.MASKING, description="reveal mode: masking|thresholding|temporal|spatial|printed")
    camera: str | None = Field(None, description="intrinsics file (OpenCV YAML/XML or ROS camera_info); None = no pose")
    marker: MarkerParams = MarkerParams()
    reveal: RevealParams = RevealParams()
    postprocess: PostprocessParams = PostprocessParams()
    recognition: RecognitionParams = RecognitionParams()
    map: MapParams = MapParams()
    tracking: TrackingParams = TrackingParams()
    stream: StreamParams = StreamParams()

    @field_validator("mode", mode="before")
    @classmethod
    def _mode(cls, v: Any) -> Mode:
        return Mode.parse(v)

    @model_validator(mode="after")
    def _one_dictionary_tracked(self) -> "PipelineConfig":
        if self.stream.tracking == "on" and len(self.marker.dictionaries) > 1:
            raise ValueError(
                f"stream.tracking follows the markers of one dictionary, marker.dictionary names "
                f"{len(self.marker.dictionaries)}; set stream.tracking off (or auto) or name one dictionary"
            )
        return self


def _format_validation_error(exc: ValidationError, model: type[BaseModel]) -> str:
    msgs = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"])
        if err["type"] == "extra_forbidden":
            parent = _model_at(model, err["loc"][:-1])
            valid = ", ".join(parent.model_fields) if parent is not None else "?"
            msgs.append(f"unknown config key '{loc}'; valid keys here: {valid}")
        else:
            text = err["msg"]
            if text.startswith("Value error, "):
                text = text[len("Value error, "):]
            msgs.append(f"{loc}: {text}" if loc else text)
    return "; ".join(msgs)


def _model_at(model: type[BaseModel], loc: tuple) -> type[BaseModel] | None:
    cur: Any = model
    for part in loc:
        if not (isinstance(cur, type) and issubclass(cur, BaseModel)):
            return None
        field = cur.model_fields.get(str(part))
        if field is None:
            return None
        ann = field.annotation
        args = getattr(ann, "__args__", None)
        if args:
            ann = next((a for a in args if isinstance(a, type) and issubclass(a, BaseModel)), ann)
        cur = ann
    return cur if isinstance(cur, type) and issubclass(cur, BaseModel) else None


@dataclass(frozen=True)
class SchemaField:
    """One node of the configuration schema, as :func:`schema_fields` yields it.

    ``kind`` is ``"section"`` (a nested model that is always present: ``marker``,
    ``reveal.masking``), ``"group"`` (an optional nested model: ``postprocess.roi``; its fields
    follow it with ``in_group=True``) or ``"leaf"``. ``annotation`` is the field's type without
    ``Optional`` (``nullable`` says whether ``None`` is allowed); ``section`` is the dotted key of
    the innermost section (``"general"`` for top-level leaves).
    """

    key: str
    name: str
    kind: str
    section: str
    field: FieldInfo
    annotation: Any
    nullable: bool
    in_group: bool = False

    @property
    def depth(self) -> int:
        """Nesting level: 0 for top-level fields."""
        return self.key.count(".")


def _unwrap_optional(ann: Any) -> tuple[Any, bool]:
    if typing.get_origin(ann) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(ann) if a is not type(None)]
        if len(args) == 1 and len(args) < len(typing.get_args(ann)):
            return args[0], True
    return ann, False


def schema_fields(
    model: type[BaseModel] | None = None, prefix: str = "", section: str = "", in_group: bool = False
) -> Iterator[SchemaField]:
    """Every node of the configuration schema, depth-first in declaration order.

    The one walker over the model: the GUI's controls, the ROS parameters and the commented
    default YAML are all generated from it.

    >>> [f.key for f in schema_fields() if f.kind == "section"][:3]
    ['marker', 'reveal', 'reveal.masking']
    """
    model = PipelineConfig if model is None else model
    for name, field in model.model_fields.items():
        key = f"{prefix}{name}"
        ann, nullable = _unwrap_optional(field.annotation)
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            if nullable:
                yield SchemaField(key, name, "group", section or "general", field, ann, True, in_group)
                yield from schema_fields(ann, f"{key}.", section, True)
            else:
                yield SchemaField(key, name, "section", key, field, ann, False, in_group)
                yield from schema_fields(ann, f"{key}.", key, in_group)
        else:
            yield SchemaField(key, name, "leaf", section or "general", field, ann, nullable, in_group)


def config_from_dict(data: Mapping[str, Any]) -> PipelineConfig:
    """Validate a nested mapping into a :class:`PipelineConfig`.

    Raises
    ------
    ImarkerError
        On an unknown key (the message lists the valid keys) or an invalid value.
    """
    if not isinstance(data, Mapping):
        raise ImarkerError(f"configuration must be a mapping of keys to values, got {type(data).__name__}")
    try:
        return PipelineConfig.model_validate(dict(data))
    except ValidationError as exc:
        raise ImarkerError(_format_validation_error(exc, PipelineConfig)) from None
    except ImarkerError as exc:
        raise ImarkerError(str(exc)) from None


def load_config(path: str | Path) -> PipelineConfig:
    """Read a YAML configuration file.

    Raises
    ------
    ImarkerError
        If the file is missing, is not YAML, or holds invalid values.
    """
    p = Path(path)
    if not p.is_file():
        raise ImarkerError(f"config file not found: {p}; pass an existing YAML file (imarker config --defaults prints one)")
    data = load_yaml_file(p, "config file")
    if data is None:
        data = {}
    try:
        return config_from_dict(data)
    except ImarkerError as exc:
        raise ImarkerError(f"config file {p}: {exc}") from None


def _plain(value: Any) -> Any:
    if isinstance(value, Mode):
        return value.value
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def config_to_dict(cfg: PipelineConfig) -> dict[str, Any]:
    """The configuration as plain YAML/JSON-able types."""
    return _plain(cfg.model_dump(mode="python"))


def dump_config(cfg: PipelineConfig) -> str:
    """YAML text of ``cfg`` that :func:`load_config` reads back identically."""
    return yaml.safe_dump(config_to_dict(cfg), sort_keys=False)


def default_config_yaml() -> str:
    """The full default configuration, with each field's description as a comment."""
    lines = ["# imarker pipeline configuration (all keys optional; unknown keys are an error)"]
    values = config_to_dict(PipelineConfig())
    for node in schema_fields():
        if node.in_group:  # optional groups are None by default: written as `name: null`
            continue
        pad = "  " * node.depth
        if node.field.description:
            lines.append(f"{pad}# {node.field.description}")
        if node.kind == "section":
            lines.append(f"{pad}{node.name}:")
            continue
        value: Any = values
        for part in node.key.split("."):
            value = value[part]
        dumped = yaml.safe_dump({node.name: value}, default_flow_style=True, sort_keys=False).strip()
        dumped = dumped[1:-1] if dumped.startswith("{") else dumped
        lines.append(f"{pad}{dumped}")
    return "\n".join(lines) + "\n"


def flatten_config(cfg: PipelineConfig) -> dict[str, Any]:
    """Dotted keys to leaf values, e.g. ``{"postprocess.blur_kernel": 0, ...}``."""
    out: dict[str, Any] = {}

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, dict) and not prefix.endswith(("sizes", "frames")):
            for k, v in value.items():
                walk(f"{prefix}.{k}" if prefix else k, v)
        else:
            out[prefix] = value

    walk("", config_to_dict(cfg))
    return out


def with_overrides(cfg: PipelineConfig, overrides: Mapping[str, Any]) -> PipelineConfig:
    """A new configuration with dotted-key overrides applied and validated.

    ``overrides`` maps dotted keys (``"reveal.masking.color"``) to values; a value of a nested
    model may also be a mapping. Raises :class:`ImarkerError` on unknown keys or bad values.
    """
    data = config_to_dict(cfg)
    for key, value in overrides.items():
        parts = str(key).split(".")
        node: Any = data
        for i, part in enumerate(parts[:-1]):
            if not isinstance(node, dict) or part not in node:
                valid = ", ".join(node) if isinstance(node, dict) else "(none: not a section)"
                raise ImarkerError(f"unknown config key '{'.'.join(parts[: i + 1])}'; valid keys here: {valid}")
            if node[part] is None:
                node[part] = {}
            node = node[part]
        if not isinstance(node, dict):
            raise ImarkerError(f"unknown config key '{key}'")
        node[parts[-1]] = _plain(value)
    return config_from_dict(data)


def resolve_tracking(cfg: PipelineConfig, sequence: bool, source: str = "") -> tuple[PipelineConfig, str]:
    """``cfg`` with ``stream.tracking: auto`` decided for a source, and a note saying which is in
    effect and why (for ``-v``, the run summary, the GUI and the ROS diagnostics).

    ``sequence``: the source's frames are consecutive views of one scene (a video, a camera, a
    bag, a ROS topic, a ``sim:`` sequence), not independent stills; ``source`` names its kind.

    >>> resolve_tracking(PipelineConfig(), True, "video file")[1]
    'stream tracking on (auto: video file)'
    """
    chosen = cfg.stream.tracking
    if chosen != "auto":
        return cfg, f"stream tracking {chosen} (set)"
    several = len(cfg.marker.dictionaries) > 1
    state = "on" if sequence and not several else "off"
    kind = "several dictionaries" if sequence and several else source or ("a sequence" if sequence else "independent stills")
    return cfg.model_copy(update={"stream": cfg.stream.model_copy(update={"tracking": state})}), f"stream tracking {state} (auto: {kind})"
