"""ROS 2 parameters <-> :class:`imarker.config.PipelineConfig` and the node's own options.

Every configuration leaf becomes one ROS parameter with the dotted name of the YAML file
(``mode``, ``marker.size``, ``reveal.masking.color``, ``postprocess.blur_kernel`` ...), so a ROS
params file nests exactly like the CLI's YAML. ROS parameters have no null and no maps, hence
these encodings:

==========================  ===============================  ==================================
config value                ROS parameter                    example
==========================  ===============================  ==================================
optional text (``None``)    string, ``""`` = None             ``camera: ""``
optional tuple (``None``)   integer array, ``[]`` = None      ``reveal.masking.hsv_lower: [35, 50, 40]``
``marker.sizes`` (id->m)    string array ``"id:metres"``      ``["3:0.05", "7:0.1"]``
``marker.frames`` (id->tf)  string array ``"id:frame"``       ``["3:dock", "7:shelf"]``
``postprocess.roi``         integer array                     ``[]`` none, ``[x, y, w, h]`` rect, ``[cx, cy, r]`` circle
==========================  ===============================  ==================================

The node's own parameters (:class:`NodeOptions`): ``image_transport``, ``qos_profile``,
``image_is_rectified``, ``publish_tf``, ``camera_frame``, ``sync.slop_s``, ``sync.queue_size``,
``diagnostics_period_s``.

Example
-------
>>> specs = parameter_specs(PipelineConfig(), NodeOptions())
>>> next(s for s in specs if s.name == "marker.sizes").kind
'string_array'
>>> cfg, opts = apply_parameters(PipelineConfig(), NodeOptions(), {"marker.sizes": ["3:0.05"]})
>>> cfg.marker.sizes
{3: 0.05}
"""

from __future__ import annotations

import enum
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Mapping

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..config import PipelineConfig, _format_validation_error, config_to_dict, load_config, with_overrides
from ..types import ImarkerError

__all__ = [
    "SyncOptions",
    "NodeOptions",
    "RosParameter",
    "parameter_specs",
    "apply_parameters",
    "load_params_file",
    "READ_ONLY",
]

#: parameters fixed at start-up (they choose subscriptions); changing them needs a restart
READ_ONLY = frozenset({"image_transport", "qos_profile"})


class SyncOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    slop_s: float = Field(0.02, gt=0, description="dual vision: largest stamp difference of a left/right pair, s")
    queue_size: int = Field(10, ge=1, le=1000, description="dual vision: images kept per side while waiting for a partner")


class NodeOptions(BaseModel):
    """What the node needs beyond the pipeline configuration."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    image_transport: Literal["raw", "compressed"] = Field(
        "raw", description="subscribe to image_raw (raw) or image_raw/compressed (compressed); read-only"
    )
    qos_profile: Literal["sensor_data", "default", "system_default"] = Field(
        "sensor_data", description="QoS of the image and camera_info subscriptions (sensor_data = best effort); read-only"
    )
    image_is_rectified: bool = Field(False, description="images are rectified: use camera_info P, no distortion")
    publish_tf: bool = Field(True, description="broadcast /tf image frame -> marker frames (needs tf2_ros)")
    camera_frame: str = Field("camera", description="frame_id used when an image header has none")
    diagnostics_period_s: float = Field(1.0, gt=0, description="period of /diagnostics messages, s")
    sync: SyncOptions = SyncOptions()


@dataclass(frozen=True)
class RosParameter:
    """One ROS parameter: dotted name, ROS-encoded value, ROS type name, description, read-only flag."""

    name: str
    value: Any
    kind: str  # bool | integer | double | string | integer_array | double_array | string_array
    description: str
    read_only: bool = False
    #: how the value is encoded: plain | optional | optional_tuple | id_map | roi
    encoding: str = "plain"
    target: str = "config"  # config | node


def _split_optional(ann: Any) -> tuple[Any, bool]:
    args = typing.get_args(ann)
    if typing.get_origin(ann) in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return rest[0], True
    return ann, False


def _is_model(t: Any) -> bool:
    return isinstance(t, type) and issubclass(t, BaseModel)


def _kind_of(base: Any) -> tuple[str, str]:
    """(ROS kind, encoding) of a non-model annotation."""
    origin = typing.get_origin(base)
    if base is bool:
        return "bool", "plain"
    if base is int:
        return "integer", "plain"
    if base is float:
        return "double", "plain"
    if base is str or origin is Literal or (isinstance(base, type) and issubclass(base, enum.Enum)):
        return "string", "plain"
    if origin in (tuple, list):
        inner = typing.get_args(base)[0]
        return ("integer_array" if inner is int else "double_array" if inner is float else "string_array"), "plain"
    if origin is dict:
        return "string_array", "id_map"
    raise ImarkerError(f"no ROS parameter type for {base!r}")


def _walk(model: type[BaseModel], values: Mapping[str, Any], prefix: str, target: str) -> list[RosParameter]:
    out: list[RosParameter] = []
    for name, field in model.model_fields.items():
        key = f"{prefix}{name}"
        value = values.get(name)
        base, optional = _split_optional(field.annotation)
        desc = field.description or ""
        if _is_model(base) and not optional:
            out.extend(_walk(base, value or {}, f"{key}.", target))
            continue
        if _is_model(base):  # postprocess.roi
            out.append(RosParameter(key, _encode_roi(value), "integer_array", desc + " ([] none, [x,y,w,h] rect, [cx,cy,r] circle)", encoding="roi", target=target))
            continue
        kind, encoding = _kind_of(base)
        if encoding == "id_map":
            ros_value = [f"{k}:{v}" for k, v in sorted((value or {}).items(), key=lambda kv: int(kv[0]))]
            desc += ' ("id:value" strings)'
        elif optional:
            encoding = "optional_tuple" if kind.endswith("_array") else "optional"
            ros_value = (list(value) if value is not None else []) if kind.endswith("_array") else ("" if value is None else value)
            desc += " ([] = none)" if kind.endswith("_array") else ' ("" = none)'
        else:
            ros_value = list(value) if kind.endswith("_array") else value
        if isinstance(ros_value, enum.Enum):
            ros_value = ros_value.value
        if kind == "double":
            ros_value = float(ros_value)
        out.append(RosParameter(key, ros_value, kind, desc, key in READ_ONLY, encoding, target))
    return out


def _encode_roi(value: Mapping[str, Any] | None) -> list[int]:
    if not value:
        return []
    if value.get("shape") == "circle":
        return [int(value["x"]), int(value["y"]), int(value["radius"])]
    return [int(value["x"]), int(value["y"]), int(value["width"]), int(value["height"])]


def parameter_specs(cfg: PipelineConfig, options: NodeOptions) -> list[RosParameter]:
    """Every ROS parameter of the node with its current (ROS-encoded) value."""
    return _walk(PipelineConfig, config_to_dict(cfg), "", "config") + _walk(NodeOptions, options.model_dump(), "", "node")


def _decode(spec: RosParameter, value: Any) -> Any:
    if spec.kind.endswith("_array") and value is not None and not isinstance(value, (str, Mapping)):
        value = list(value)
    if spec.encoding == "optional":
        return None if value == "" else value
    if spec.encoding == "optional_tuple":
        return None if value == [] else value
    if spec.encoding == "roi":
        if value in ([], None):
            return None
        if len(value) == 4:
            return {"shape": "rect", "x": value[0], "y": value[1], "width": value[2], "height": value[3]}
        if len(value) == 3:
            return {"shape": "circle", "x": value[0], "y": value[1], "radius": value[2]}
        raise ImarkerError(f"{spec.name} must be [] (none), [x, y, w, h] (rect) or [cx, cy, r] (circle), got {value}")
    if spec.encoding == "id_map":
        if isinstance(value, Mapping):
            return dict(value)
        out: dict[int, Any] = {}
        for item in value:
            key, sep, v = str(item).partition(":")
            try:
                out[int(key)] = v.strip() if spec.name.endswith("frames") else float(v)
            except ValueError:
                sep = ""
            if not sep or not v.strip():
                raise ImarkerError(f'{spec.name} entries must be "id:value" strings such as "3:0.05", got {item!r}')
        return out
    return value


def apply_parameters(
    cfg: PipelineConfig, options: NodeOptions, changes: Mapping[str, Any]
) -> tuple[PipelineConfig, NodeOptions]:
    """New (config, options) with ROS-encoded parameter ``changes`` applied and validated.

    Raises
    ------
    ImarkerError
        On an unknown name (listing close names), a malformed encoding or an invalid value; the
        message is the rejection reason the node returns to ``ros2 param set``.
    """
    specs = {s.name: s for s in parameter_specs(cfg, options)}
    cfg_over: dict[str, Any] = {}
    node_over: dict[str, Any] = {}
    for name, value in changes.items():
        spec = specs.get(name)
        if spec is None:
            group = name.rpartition(".")[0]
            near = [n for n in specs if n.startswith(group + ".")] if group else []
            raise ImarkerError(f"unknown parameter '{name}'" + (f"; parameters in {group}: {', '.join(near)}" if near else ""))
        (cfg_over if spec.target == "config" else node_over)[name] = _decode(spec, value)
    new_cfg = with_overrides(cfg, cfg_over) if cfg_over else cfg
    if not node_over:
        return new_cfg, options
    data = options.model_dump()
    for name, value in node_over.items():
        node = data
        *parents, leaf = name.split(".")
        for p in parents:
            node = node[p]
        node[leaf] = value
    try:
        return new_cfg, NodeOptions.model_validate(data)
    except ValidationError as exc:
        raise ImarkerError(_format_validation_error(exc, NodeOptions)) from None


def _flatten_ros(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and key not in ("marker.sizes", "marker.frames"):
            out.update(_flatten_ros(v, key + "."))
        else:
            out[key] = v
    return out


def load_params_file(path: str | Path, node_name: str = "imarker") -> tuple[PipelineConfig, NodeOptions]:
    """Read the CLI's YAML configuration or a ROS params file (``<node>: ros__parameters: ...``).

    A ROS params file may address the node by name or with ``/**``; its keys nest like the CLI's
    YAML and use the encodings in the module docstring.

    Raises
    ------
    ImarkerError
        If the file is missing or invalid, or a ROS params file has no section for ``node_name``.
    """
    p = Path(path)
    if not p.is_file():
        raise ImarkerError(f"params file not found: {p}")
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8")) or {}
    except yaml.YAMLError as exc:
        raise ImarkerError(f"params file {p} is not valid YAML: {exc}") from None
    sections = {k: v for k, v in data.items() if isinstance(v, Mapping) and "ros__parameters" in v} if isinstance(data, Mapping) else {}
    if not sections:
        return load_config(p), NodeOptions()
    merged: dict[str, Any] = {}
    for key in ("/**", node_name, f"/{node_name}"):
        if key in sections:
            merged.update(_flatten_ros(sections[key]["ros__parameters"] or {}))
    if not merged and not any(k in sections for k in ("/**", node_name, f"/{node_name}")):
        raise ImarkerError(f"params file {p} has no section for node '{node_name}' (sections: {', '.join(sections)})")
    return apply_parameters(PipelineConfig(), NodeOptions(), merged)
