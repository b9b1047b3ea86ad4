"""Reveal stages, one module per mode, dispatched through :data:`REVEALERS`."""

from __future__ import annotations

from typing import Callable

from ..config import PipelineConfig
from ..rig import RigCalibration
from ..types import Mode
from .base import RevealOutput, Revealer
from .masking import ColorRevealer, hsv_in_range, reveal_color
from .printed import PrintedRevealer
from .spatial import SpatialRevealer, estimate_homography, spatial_difference
from .temporal import TemporalRevealer, temporal_difference
from .thresholding import RangeRevealer, auto_threshold, reveal_range, select_channel

__all__ = [
    "REVEALERS",
    "make_revealer",
    "RevealOutput",
    "Revealer",
    "ColorRevealer",
    "RangeRevealer",
    "TemporalRevealer",
    "SpatialRevealer",
    "PrintedRevealer",
    "reveal_color",
    "hsv_in_range",
    "reveal_range",
    "auto_threshold",
    "select_channel",
    "temporal_difference",
    "spatial_difference",
    "estimate_homography",
]

#: mode -> factory(config, rig) of that mode's revealer
REVEALERS: dict[Mode, Callable[[PipelineConfig, RigCalibration | None], Revealer]] = {
    Mode.MASKING: lambda cfg, rig: ColorRevealer(cfg.reveal.masking),
    Mode.THRESHOLDING: lambda cfg, rig: RangeRevealer(cfg.reveal.thresholding),
    Mode.TEMPORAL: lambda cfg, rig: TemporalRevealer(cfg.reveal.temporal),
    Mode.SPATIAL: lambda cfg, rig: SpatialRevealer(cfg.reveal.spatial, rig),
    Mode.PRINTED: lambda cfg, rig: PrintedRevealer(),
}


def make_revealer(config: PipelineConfig, rig: RigCalibration | None = None) -> Revealer:
    """The revealer for ``config.mode``."""
    return REVEALERS[config.mode](config, rig)
