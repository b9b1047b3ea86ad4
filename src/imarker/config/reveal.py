"""Parameters of the reveal stage (masking, thresholding, temporal, spatial) and of the
post-processing into the detector's binary image."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from .base import MAX_BLOCK, MAX_IMAGE_SIDE, _check_hsv, _Model, _odd_or_zero

__all__ = [
    "COLOR_PRESETS",
    "MaskingParams",
    "ThresholdingParams",
    "TemporalParams",
    "SpatialParams",
    "RevealParams",
    "RoiParams",
    "PostprocessParams",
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
    coarse_tile: int = Field(
        32, ge=0, le=256,
        description="tile px (a multiple of 4) of the range test's first pass over every third row: only tiles where it sees both "
        "sides are tested in full; 0 = every pixel (docs/tuning.md)",
    )

    @field_validator("coarse_tile")
    @classmethod
    def _tile(cls, v: int) -> int:
        if v % 4:
            raise ValueError(f"coarse_tile must be 0 or a multiple of 4 px, got {v}")
        return v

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
        description="ECC stops after its first step when that step is below this, px at full resolution (0-0.3): faster alignment of a "
        "still camera; 0 = always iterate to convergence (docs/tuning.md)",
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
    masking: MaskingParams = Field(MaskingParams(), description="masking mode: pixels outside the target colour range are revealed")
    thresholding: ThresholdingParams = Field(
        ThresholdingParams(), description="thresholding mode (UV/IR): a grey-level range on one channel")
    temporal: TemporalParams = Field(
        TemporalParams(), description="temporal mode: the difference of consecutive, oppositely polarized frames")
    spatial: SpatialParams = Field(SpatialParams(), description="spatial mode: the difference of two views after homography alignment")


class RoiParams(_Model):
    """Region of interest in pixels of the first view; outside it the binary image is cleared."""

    shape: Literal["rect", "circle"] = Field("rect", description="region shape: rect (x, y, width, height) or circle (x, y, radius)")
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

