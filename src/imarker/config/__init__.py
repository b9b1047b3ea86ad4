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

The models live by stage: :mod:`.reveal` (reveal and post-processing), :mod:`.recognition`
(markers, candidates, escalation, corners), :mod:`.stream`, :mod:`.pose` (maps and tracking),
:mod:`.loading` (the whole configuration, files, overrides, the schema walker); the measurements
behind the defaults are in docs/tuning.md.
"""

from __future__ import annotations

from .base import MAX_BLOCK, MAX_IMAGE_SIDE, MAX_KERNEL, renamed_key, renamed_value
from .loading import (
    PipelineConfig,
    SchemaField,
    _format_validation_error as _format_validation_error,  # the ROS node options' errors read alike
    config_from_dict,
    config_to_dict,
    default_config_yaml,
    dump_config,
    flatten_config,
    load_config,
    resolve_tracking,
    schema_fields,
    with_overrides,
)
from .pose import MapParams, TrackingParams
from .recognition import MAX_IDS, EscalationParams, MarkerParams, OwnQuadParams, RecognitionParams, RetryParams
from .reveal import (
    COLOR_PRESETS,
    MaskingParams,
    PostprocessParams,
    RevealParams,
    RoiParams,
    SpatialParams,
    TemporalParams,
    ThresholdingParams,
)
from .stream import StreamParams

__all__ = [
    "MAX_IMAGE_SIDE",
    "MAX_KERNEL",
    "MAX_BLOCK",
    "MAX_IDS",
    "renamed_key",
    "renamed_value",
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
    "EscalationParams",
    "RetryParams",
    "OwnQuadParams",
    "MapParams",
    "TrackingParams",
    "StreamParams",
    "PipelineConfig",
    "load_config",
    "dump_config",
    "default_config_yaml",
    "with_overrides",
    "config_from_dict",
    "config_to_dict",
    "flatten_config",
    "SchemaField",
    "schema_fields",
]
