"""What every configuration model shares: the frozen, strict base model, the size limits and
the small validators several stages use."""

from __future__ import annotations

from typing import Any, Literal, get_args, get_origin

from pydantic import BaseModel, ConfigDict, model_validator

__all__ = ["MAX_IMAGE_SIDE", "MAX_KERNEL", "MAX_BLOCK", "RENAMED_KEYS", "RENAMED_VALUES", "renamed_key", "renamed_value"]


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

    @model_validator(mode="before")
    @classmethod
    def _yaml_switches(cls, data: Any) -> Any:
        """YAML reads an unquoted ``off`` / ``on`` (and ``no`` / ``yes``) as a boolean: a field whose
        values include "off" (and "on") takes the boolean as that word (``--set recognition.escalate=off``)."""
        if not isinstance(data, dict):
            return data
        out = dict(data)
        for name, value in data.items():
            field = cls.model_fields.get(name)
            if not isinstance(value, bool) or field is None or get_origin(field.annotation) is not Literal:
                continue
            word = "on" if value else "off"
            if word in get_args(field.annotation):
                out[name] = word
        return out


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



#: old dotted keys -> their new names (a key below an old section is renamed with it). An old key
#: is refused with one message naming the new one, never read under its old meaning.
RENAMED_KEYS = {
    "recognition.upscale": "recognition.escalate",
    "recognition.retry": "recognition.escalation",
}

#: (dotted key, old value) -> the new value
RENAMED_VALUES = {
    ("recognition.corner_refinement", "subpix"): "edges",
}


def renamed_key(key: str) -> str | None:
    """The error message for an old configuration key (``recognition.retry.max_crops``), or None.

    >>> renamed_key("recognition.retry.max_crops")
    'recognition.retry.max_crops is now recognition.escalation.max_crops'
    """
    for old, new in RENAMED_KEYS.items():
        if key == old or key.startswith(old + "."):
            return f"{key} is now {new}{key[len(old):]}"
    return None


def renamed_value(key: str, value: object) -> str | None:
    """The error message for an old value of ``key`` (``corner_refinement: subpix``), or None."""
    new = RENAMED_VALUES.get((key, value)) if isinstance(value, str) else None
    if new is None:
        return None
    return f"{key} '{value}' is now '{new}' (the edge-line fit; subpix names cv2.cornerSubPix, as in stream.track_refine)"
