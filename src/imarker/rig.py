"""The dual-vision rig file: the homography that registers the second view onto the first.

Written by ``imarker calibrate rig`` and read by ``--rig``. YAML with these keys::

    imarker_rig: 1
    homography: 3x3, maps pixels of the SECOND (reflected) view to the FIRST: x1 ~ H @ x2
    mirrored: true            # the second view is a mirror image (H includes the flip)
    first_size: [w, h]        # image sizes the rig is valid for, px
    second_size: [w, h]
    gain_ratio: 1.0           # multiply the second view by this to match the first's gain
    residual_px: 0.2          # registration error at calibration, px (informational)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from .fileio import load_yaml_file, write_text
from .types import ImarkerError

__all__ = ["RigCalibration", "load_rig", "save_rig"]


@dataclass(frozen=True)
class RigCalibration:
    """Alignment of a dual-vision pair. ``homography`` maps second-view px to first-view px."""

    homography: np.ndarray
    first_size: tuple[int, int]
    second_size: tuple[int, int]
    mirrored: bool = False
    gain_ratio: float = 1.0
    residual_px: float = float("nan")

    def __post_init__(self) -> None:
        h = np.asarray(self.homography, dtype=np.float64)
        if h.shape != (3, 3) or not np.all(np.isfinite(h)):
            raise ImarkerError("rig homography must be a finite 3x3 matrix; recalibrate with imarker calibrate rig")
        if abs(np.linalg.det(h)) < 1e-12:
            raise ImarkerError("rig homography is singular; recalibrate with imarker calibrate rig")
        if abs(h[2, 2]) < 1e-12:
            raise ImarkerError("rig homography has H[2,2] = 0 (maps the image to infinity); recalibrate with imarker calibrate rig")
        with np.errstate(all="ignore"):
            h = h / h[2, 2]
        if not np.all(np.isfinite(h)) or np.abs(h).max() > 1e12:
            raise ImarkerError(
                "rig homography entries are out of range (> 1e12 after normalisation); recalibrate with imarker calibrate rig"
            )
        for name, size in (("first_size", self.first_size), ("second_size", self.second_size)):
            if (isinstance(size, (str, bytes)) or len(size) != 2
                    or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and 0 < v <= 32767 for v in size)):
                raise ImarkerError(f"rig {name} must be [width, height], integers in 1-32767 px, got {size!r}")
        if not isinstance(self.mirrored, (bool, np.bool_)):
            raise ImarkerError(f"rig mirrored must be true or false, got {self.mirrored!r}")
        if not (np.isfinite(self.gain_ratio) and 0 < self.gain_ratio < 1e6):
            raise ImarkerError(f"rig gain_ratio must be > 0 and finite, got {self.gain_ratio}")
        object.__setattr__(self, "homography", h)
        object.__setattr__(self, "mirrored", bool(self.mirrored))
        object.__setattr__(self, "first_size", (int(self.first_size[0]), int(self.first_size[1])))
        object.__setattr__(self, "second_size", (int(self.second_size[0]), int(self.second_size[1])))

    def check_sizes(self, first_shape: tuple[int, ...], second_shape: tuple[int, ...]) -> None:
        """Raise ImarkerError unless the frames have the sizes the rig was calibrated for."""
        f = (first_shape[1], first_shape[0])
        s = (second_shape[1], second_shape[0])
        if f != self.first_size or s != self.second_size:
            raise ImarkerError(
                f"rig file is valid for {self.first_size[0]}x{self.first_size[1]} / "
                f"{self.second_size[0]}x{self.second_size[1]} frames, got {f[0]}x{f[1]} / {s[0]}x{s[1]}; "
                "recalibrate with imarker calibrate rig at this resolution"
            )

    def to_dict(self) -> dict:
        return {
            "imarker_rig": 1,
            "homography": [[float(v) for v in row] for row in self.homography],
            "mirrored": bool(self.mirrored),
            "first_size": list(self.first_size),
            "second_size": list(self.second_size),
            "gain_ratio": float(self.gain_ratio),
            "residual_px": float(self.residual_px),
        }


def save_rig(rig: RigCalibration, path: str | Path) -> Path:
    return write_text(path, yaml.safe_dump(rig.to_dict(), sort_keys=False))


def load_rig(path: str | Path) -> RigCalibration:
    """Read a rig file. Raises ImarkerError if it is missing or malformed."""
    p = Path(path)
    if not p.is_file():
        raise ImarkerError(f"rig file not found: {p}; create one with imarker calibrate rig FIRST SECOND --out {p.name}")
    data = load_yaml_file(p, "rig file")
    if not isinstance(data, dict) or "homography" not in data:
        raise ImarkerError(f"rig file {p} has no homography; create one with imarker calibrate rig")
    try:
        mirrored = data.get("mirrored", False)
        if not isinstance(mirrored, bool):  # "no" would be truthy: YAML true/false only
            raise ValueError(f"mirrored must be true or false, got {mirrored!r}")
        for key in ("gain_ratio", "residual_px"):
            if key in data and (isinstance(data[key], (bool, str)) or data[key] is None):
                raise ValueError(f"{key} must be a number, got {data[key]!r}")
        return RigCalibration(
            homography=np.asarray(data["homography"], dtype=np.float64),
            first_size=tuple(data["first_size"]),
            second_size=tuple(data["second_size"]),
            mirrored=mirrored,
            gain_ratio=float(data.get("gain_ratio", 1.0)),
            residual_px=float(data.get("residual_px", float("nan"))),
        )
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise ImarkerError(f"rig file {p} is malformed: {exc}") from None
    except ImarkerError as exc:
        raise ImarkerError(f"rig file {p}: {exc}") from None
