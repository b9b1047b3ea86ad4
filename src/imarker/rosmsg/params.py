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
``preset``, ``image_input``, ``image_is_rectified``, ``publish_tf``, ``output_frame``, ``camera_frame``, ``sync.slop_s``,
``sync.queue_size``, ``diagnostics_period_s``.

Numeric parameters carry the model's bounds (:attr:`RosParameter.min` / ``max``) for the node's
``FloatingPointRange`` / ``IntegerRange`` descriptors. A ROS params file (``<node>:
ros__parameters: ...``) is written by :func:`dump_ros_params` and read by
:func:`load_params_file`; an integer given for a floating-point parameter is accepted.

This module is ROS-free (plain YAML and pydantic): the node, the CLI and the GUI share it.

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
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Literal, Mapping

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..config import (
    PipelineConfig,
    _format_validation_error,
    config_to_dict,
    load_config,
    renamed_key,
    schema_fields,
    with_overrides,
)
from ..fileio import load_yaml_file
from ..types import ImarkerError

__all__ = [
    "SyncOptions",
    "NodeOptions",
    "RosParameter",
    "parameter_specs",
    "apply_parameters",
    "load_params_file",
    "parse_ros_params",
    "is_ros_params",
    "ros_params_dict",
    "dump_ros_params",
    "coerce_value",
    "READ_ONLY",
    "apriltag_ros_specs",
    "apriltag_ros_overrides",
    "apriltag_family",
    "split_apriltag_ros",
    "APRILTAG_ROS_NO_EFFECT",
    "unknown_parameters",
    "apply_parameter_changes",
    "images_rectified",
]

#: parameters fixed at start-up: the ones that choose subscriptions, and the ones that name files
#: (as in the GUI: a file path set at run time made the node read any file it can open, echo a
#: non-map's content into its log and /diagnostics, or stop detecting); changing them needs a restart
READ_ONLY = frozenset({"image_transport", "qos_profile", "preset", "image_input", "camera", "map.file", "reveal.spatial.rig"})


class SyncOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    slop_s: float = Field(0.02, gt=0, le=10, description="dual vision: largest stamp difference of a left/right pair, s")
    queue_size: int = Field(10, ge=1, le=1000, description="dual vision: images kept per side while waiting for a partner")


class NodeOptions(BaseModel):
    """What the node needs beyond the pipeline configuration."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    image_transport: Literal["raw", "compressed"] = Field(
        "raw", description="subscribe to image_raw (raw) or image_raw/compressed (compressed); read-only"
    )
    qos_profile: Literal["auto", "reliable", "sensor_data", "default", "system_default"] = Field(
        "auto",
        description="QoS of the image and camera_info subscriptions, read-only: auto = reliable, best effort when a publisher "
        "is; sensor_data = best effort, keep last 5 (docs/tuning.md)",
    )
    preset: Literal["imarker", "apriltag_ros"] = Field(
        "imarker", description="topic, parameter and frame names of imarker or of apriltag_ros (docs/ros.md); read-only")
    image_input: Literal["auto", "raw", "rect"] = Field(
        "auto", description="image_raw with camera_info K, D (raw) or image_rect with P, no distortion (rect); "
        "auto = rect under preset apriltag_ros, else raw; read-only")
    image_is_rectified: bool = Field(False, description="image_raw images are rectified: use camera_info P, no distortion")
    publish_tf: bool = Field(True, description="broadcast /tf image frame -> marker frames (needs tf2_ros, i.e. a full ROS 2 install)")
    output_frame: str = Field(
        "", description='parent frame of /tf and the outputs\' poses: "" = the image frame; another frame needs tf2_ros'
    )
    camera_frame: str = Field("camera", description="frame_id used when an image header has none")
    diagnostics_period_s: float = Field(
        1.0, ge=0.05, le=3600, description="period of /diagnostics messages, s (1e-6 kept an idle node at 90-97 % CPU)"
    )
    stale_stamp_s: float = Field(
        10.0, gt=0, le=1e10,
        description=("/diagnostics warns when the median image stamp is this far off the node clock, s (a live camera "
                     "is milliseconds behind; a bag played without --clock and use_sim_time is hours or years off)"),
    )
    sync: SyncOptions = Field(SyncOptions(), description="dual vision: pairing the left and right images by stamp")

    @property
    def image_topic(self) -> str:
        """The single-stream image topic: ``image_rect`` (rectified input) or ``image_raw``."""
        rect = self.image_input == "rect" or (self.image_input == "auto" and self.preset == "apriltag_ros")
        return "image_rect" if rect else "image_raw"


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
    #: inclusive bounds of a numeric parameter (None = unbounded); exclusive model bounds are
    #: given as the nearest inclusive value for integers and as the bound itself for floats
    #: (the model still rejects the bound, with its reason)
    min: float | int | None = None
    max: float | int | None = None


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


def _value_at(values: Mapping[str, Any], key: str) -> Any:
    value: Any = values
    for part in key.split("."):
        value = value.get(part) if isinstance(value, Mapping) else None
    return value


def _walk(model: type[BaseModel], values: Mapping[str, Any], target: str) -> list[RosParameter]:
    """One ROS parameter per leaf of ``model`` (:func:`imarker.config.schema_fields`, the one
    schema walker); an optional group (``postprocess.roi``) is one integer-array parameter."""
    out: list[RosParameter] = []
    for node in schema_fields(model):
        if node.kind == "section" or node.in_group:
            continue
        key, value, desc = node.key, _value_at(values, node.key), node.field.description or ""
        if node.kind == "group":  # postprocess.roi
            desc += " ([] none, [x,y,w,h] rect, [cx,cy,r] circle)"
            out.append(RosParameter(key, _encode_roi(value), "integer_array", desc, encoding="roi", target=target))
            continue
        base, optional = node.annotation, node.nullable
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
        lo, hi = _bounds(node.field, kind)
        out.append(RosParameter(key, ros_value, kind, desc, key in READ_ONLY, encoding, target, lo, hi))
    return out


def _bounds(field: Any, kind: str) -> tuple[Any, Any]:
    """The field's numeric bounds as inclusive (min, max) for a scalar integer/double parameter."""
    if kind not in ("integer", "double"):
        return None, None
    lo = hi = None
    for m in field.metadata:
        gt, ge, lt, le = (getattr(m, a, None) for a in ("gt", "ge", "lt", "le"))
        if ge is not None:
            lo = ge
        if gt is not None:
            lo = gt + 1 if kind == "integer" else gt
        if le is not None:
            hi = le
        if lt is not None:
            hi = lt - 1 if kind == "integer" else lt
    cast = int if kind == "integer" else float
    return (None if lo is None else cast(lo)), (None if hi is None else cast(hi))


def coerce_value(spec: RosParameter, value: Any) -> Any:
    """``value`` in the parameter's ROS type where that loses nothing: integers for a double (or
    double array) become floats; anything else is returned unchanged (and validated later)."""
    try:
        if spec.kind == "double" and isinstance(value, int) and not isinstance(value, bool):
            return float(value)
        if spec.kind == "double_array" and isinstance(value, (list, tuple)) and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            return [float(v) for v in value]
    except OverflowError:  # an integer beyond any double: left as it is, refused by the range check
        return value
    return value


def _encode_roi(value: Mapping[str, Any] | None) -> list[int]:
    if not value:
        return []
    if value.get("shape") == "circle":
        return [int(value["x"]), int(value["y"]), int(value["radius"])]
    return [int(value["x"]), int(value["y"]), int(value["width"]), int(value["height"])]


def parameter_specs(cfg: PipelineConfig, options: NodeOptions) -> list[RosParameter]:
    """Every ROS parameter of the node with its current (ROS-encoded) value."""
    return _walk(PipelineConfig, config_to_dict(cfg), "config") + _walk(NodeOptions, options.model_dump(), "node")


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
        if spec is None and renamed_key(name):
            raise ImarkerError(str(renamed_key(name)))
        if spec is None:
            group = name.rpartition(".")[0]
            near = [n for n in specs if n.startswith(group + ".")] if group else []
            if split_apriltag_ros({name: None})[1]:
                raise ImarkerError(f"unknown parameter '{name}'; apriltag_ros' parameter names need -p preset:=apriltag_ros")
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


def apply_parameter_changes(
    cfg: PipelineConfig, options: NodeOptions, changes: Mapping[str, Any], apriltag_names: Iterable[str] = ()
) -> tuple[PipelineConfig, NodeOptions, dict[str, Any]]:
    """A running node's parameter change: new (config, options) and the apriltag_ros-named changes.

    ``changes`` may hold apriltag_ros' names (those in ``apriltag_names``, declared under
    ``preset:=apriltag_ros``); they set their marker.* and recognition.* keys.

    Raises
    ------
    ImarkerError
        As :func:`apply_parameters`, and for a mode change between single and dual vision (the
        subscriptions differ: it needs a restart).
    """
    names = set(apriltag_names)
    tags = {k: v for k, v in changes.items() if k in names}
    new_cfg, new_options = apply_parameters(cfg, options, {k: v for k, v in changes.items() if k not in tags})
    if tags:  # the live ones (z_up, detector.*; family, size and tag.* are read-only)
        new_cfg = with_overrides(new_cfg, apriltag_ros_overrides(tags))
    if new_cfg.mode.needs_pair != cfg.mode.needs_pair:
        raise ImarkerError(
            f"mode {new_cfg.mode.value} needs {'left/right' if new_cfg.mode.needs_pair else 'single'} image "
            "subscriptions; restart the node to switch between single and dual vision"
        )
    return new_cfg, new_options, tags


def images_rectified(cfg: PipelineConfig, options: NodeOptions) -> bool:
    """The node's images are rectified (camera_info P, no distortion): image_rect, or image_is_rectified."""
    return options.image_is_rectified or (not cfg.mode.needs_pair and options.image_topic == "image_rect")


def apriltag_family(dictionary: str) -> str:
    """apriltag_ros' family name of an AprilTag dictionary (``DICT_APRILTAG_36H11`` -> ``tag36h11``);
    other dictionaries keep their own name."""
    d = str(dictionary).upper()
    return "tag" + d[len("DICT_APRILTAG_"):].lower() if d.startswith("DICT_APRILTAG_") else str(dictionary)


#: apriltag_ros parameters without an imarker equivalent: accepted under the preset (so its params
#: files and launch files load), without effect, named in the node's start-up log
APRILTAG_ROS_NO_EFFECT: tuple[tuple[str, Any, str], ...] = (
    ("detector.threads", 1, "integer"), ("detector.blur", 0.0, "double"), ("detector.refine", True, "bool"),
    ("detector.sharpening", 0.25, "double"), ("detector.debug", False, "bool"), ("max_hamming", 0, "integer"),
    ("profile", False, "bool"), ("pose_estimation_method", "pnp", "string"),
)


def apriltag_ros_specs(cfg: PipelineConfig) -> list[RosParameter]:
    """apriltag_ros' parameters, declared under ``preset: apriltag_ros`` beside imarker's, with
    the values ``cfg`` implies (``family``, ``size``, ``tag.*`` are read-only, as in apriltag_ros)."""
    family = apriltag_family(cfg.marker.dictionary)
    m = cfg.marker
    ids = sorted(set(m.frames) | set(m.sizes))
    frames = [m.frames[i] for i in ids] if ids and all(i in m.frames for i in ids) else []
    sizes = [float(m.sizes[i]) for i in ids] if ids and all(i in m.sizes for i in ids) else []
    a = "apriltag_ros"
    return [
        RosParameter("family", family[3:] if family.startswith("tag") else "36h11", "string",
                     "tag family (16h5, 25h9, 36h10, 36h11) -> marker.dictionary", True, target=a),
        RosParameter("size", float(m.size), "double", "tag edge length, m -> marker.size", True, target=a, min=0.0, max=1000.0),
        RosParameter("tag.ids", ids, "integer_array", "ids named by tag.frames and tag.sizes", True, target=a),
        RosParameter("tag.frames", frames, "string_array", "TF frames of tag.ids; only these ids are reported -> marker.frames, marker.ids",
                     True, target=a),
        RosParameter("tag.sizes", sizes, "double_array", "edge lengths of tag.ids, m -> marker.sizes", True, target=a),
        RosParameter("z_up", True, "bool", "tag frame z out of the tag face (imarker's frame; false is refused)", target=a),
        RosParameter("detector.decimate", float(cfg.recognition.decimate), "double", "quad decimation -> recognition.decimate",
                     target=a, min=1.0, max=4.0),
        *(RosParameter(name, value, kind, "apriltag_ros only: accepted, no effect in imarker", target=a)
          for name, value, kind in APRILTAG_ROS_NO_EFFECT),
    ]


def apriltag_ros_overrides(values: Mapping[str, Any]) -> dict[str, Any]:
    """Configuration overrides (dotted keys, plain values) from the apriltag_ros parameter
    ``values`` that were given (names of :func:`apriltag_ros_specs`).

    ``tag.frames`` also sets ``marker.ids``: apriltag_ros reports only the tags it names.

    Raises
    ------
    ImarkerError
        When ``tag.frames`` or ``tag.sizes`` is neither empty nor one per ``tag.ids``, or
        ``z_up`` is false.
    """
    out: dict[str, Any] = {}
    if "family" in values:
        family = str(values["family"]).strip()
        out["marker.dictionary"] = "DICT_APRILTAG_" + (family[3:] if family.lower().startswith("tag") else family).lower()
    if "size" in values:
        out["marker.size"] = values["size"]
    if values.get("z_up", True) is not True:
        raise ImarkerError("z_up must be true: imarker's marker frame is apriltag_ros' z_up frame (z out of the tag face)")
    if "detector.decimate" in values:
        out["recognition.decimate"] = float(values["detector.decimate"])
    ids = [int(i) for i in values.get("tag.ids", [])]
    for name, key in (("tag.frames", "marker.frames"), ("tag.sizes", "marker.sizes")):
        items = list(values.get(name, []))
        if items and len(items) != len(ids):
            raise ImarkerError(f"{name} must give one entry per tag.ids ({len(ids)}) or none, got {len(items)}")
        if items:
            out[key] = dict(zip(ids, items))
            if name == "tag.frames":
                out["marker.ids"] = ids
    return out


def split_apriltag_ros(values: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``values`` split into (imarker's parameters, apriltag_ros' parameters of the preset)."""
    names = {s.name for s in apriltag_ros_specs(PipelineConfig())}
    return ({k: v for k, v in values.items() if k not in names}, {k: v for k, v in values.items() if k in names})


#: parameters every rclpy node has (not the node's to refuse)
_ROS_OWN = ("use_sim_time", "start_type_description_service", "qos_overrides.")


def unknown_parameters(names: Iterable[str], known: Iterable[str]) -> str:
    """"" when every name in ``names`` is known (or rclpy's own), else the error for the first
    unknown one, naming the nearest known names (``-p marker.sise:=0.05`` -> marker.size)."""
    import difflib

    known = list(known)
    for name in names:
        if name in known or any(name == p or (p.endswith(".") and name.startswith(p)) for p in _ROS_OWN):
            continue
        if renamed_key(name):
            return str(renamed_key(name))
        near = difflib.get_close_matches(name, known, n=3, cutoff=0.6)
        hint = f"; did you mean {' or '.join(near)}?" if near else "; ros2 param list shows the node's parameters"
        if name in split_apriltag_ros({name: None})[1]:
            hint = "; apriltag_ros' parameter names need -p preset:=apriltag_ros"
        elif name.startswith("tag_bundles."):
            hint = "; for apriltag_ros' tag_bundles give the same YAML as map.file (imarker reads tag_bundles)"
        return f"unknown parameter '{name}'{hint}"
    return ""


def _flatten_ros(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and key not in ("marker.sizes", "marker.frames"):
            out.update(_flatten_ros(v, key + "."))
        else:
            out[key] = v
    return out


def is_ros_params(data: Any) -> bool:
    """True for a parsed ROS params document (``{<node>: {ros__parameters: {...}}}``)."""
    return isinstance(data, Mapping) and bool(data) and any(
        isinstance(v, Mapping) and "ros__parameters" in v for v in data.values())


def _section_keys(node_name: str, namespace: str) -> tuple[str, ...]:
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return ("/**", "/**/" + node_name, node_name, "/" + node_name, f"{ns}/{node_name}")


def parse_ros_params(data: Mapping[str, Any], node_name: str = "imarker", namespace: str = "", source: str = "params",
                     base: tuple[PipelineConfig, NodeOptions] | None = None) -> tuple[PipelineConfig, NodeOptions]:
    """(config, options) from a parsed ROS params document, applied over ``base`` (defaults).

    Sections apply in the order rcl applies them: ``/**`` first, then the node's own name (bare,
    absolute or with its namespace). Integers given for floating-point parameters are accepted.

    Raises
    ------
    ImarkerError
        If no section addresses ``node_name`` or a value is unknown or invalid (naming the key).
    """
    cfg, opts = base or (PipelineConfig(), NodeOptions())
    if not is_ros_params(data):
        raise ImarkerError(f"{source} is not a ROS params file: it needs a top-level '<node name>: ros__parameters:' section")
    keys = [k for k in _section_keys(node_name, namespace) if k in data]
    if not keys:
        raise ImarkerError(f"{source} has no section for node '{node_name}' (sections: {', '.join(map(str, data))}); "
                           "use '/**:' or the node name")
    merged: dict[str, Any] = {}
    for key in dict.fromkeys(keys):
        section = data[key]
        params = section.get("ros__parameters") if isinstance(section, Mapping) else None
        if params is None:
            continue
        if not isinstance(params, Mapping):
            raise ImarkerError(f"{source}: '{key}: ros__parameters' must be a mapping of parameter names, got {params!r}")
        merged.update(_flatten_ros(params))
    specs = {sp.name: sp for sp in parameter_specs(cfg, opts)}
    merged = {k: (coerce_value(specs[k], v) if k in specs else v) for k, v in merged.items()}
    tags: dict[str, Any] = {}
    if merged.get("preset", opts.preset) == "apriltag_ros":  # apriltag_ros' own params files load as they are
        merged, tags = split_apriltag_ros(merged)
    try:
        cfg, opts = apply_parameters(cfg, opts, merged)
        return (with_overrides(cfg, apriltag_ros_overrides(tags)) if tags else cfg), opts
    except ImarkerError as exc:
        raise ImarkerError(f"{source}: {exc}") from None


def load_params_file(path: str | Path, node_name: str = "imarker", namespace: str = "",
                     base: tuple[PipelineConfig, NodeOptions] | None = None) -> tuple[PipelineConfig, NodeOptions]:
    """Read the CLI's YAML configuration or a ROS params file (``<node>: ros__parameters: ...``).

    A ROS params file may address the node by name or with ``/**``; its keys nest like the CLI's
    YAML and use the encodings in the module docstring. A CLI YAML file replaces the configuration
    of ``base`` and keeps its node options.

    Raises
    ------
    ImarkerError
        If the file is missing or invalid, or a ROS params file has no section for ``node_name``.
    """
    p = Path(path)
    if not p.is_file():
        raise ImarkerError(f"params file not found: {p}")
    data = load_yaml_file(p, "params file") or {}
    if not is_ros_params(data):
        return load_config(p), (base[1] if base else NodeOptions())
    return parse_ros_params(data, node_name, namespace, f"params file {p}", base)


def ros_params_dict(cfg: PipelineConfig, options: NodeOptions | None = None, node_name: str = "/**") -> dict[str, Any]:
    """The ROS params document of ``cfg`` (and node ``options``): ``{node_name: {ros__parameters: ...}}``.

    Keys nest like the CLI's YAML; values use the ROS encodings of the module docstring (``""``
    and ``[]`` for none), so ``--params-file``, ``ros2 param load`` and ``ros2 launch`` read it.
    Read-only node options are left out unless they differ from their defaults.
    """
    params: dict[str, Any] = {}
    defaults = {sp.name: sp.value for sp in _walk(NodeOptions, NodeOptions().model_dump(), "node")}
    for spec in parameter_specs(cfg, options or NodeOptions()):
        if spec.target == "node" and options is None:
            continue
        if spec.target == "node" and spec.read_only and spec.value == defaults.get(spec.name):
            continue
        node = params
        *parents, leaf = spec.name.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = spec.value
    return {node_name: {"ros__parameters": params}}


def dump_ros_params(cfg: PipelineConfig, options: NodeOptions | None = None, node_name: str = "/**") -> str:
    """:func:`ros_params_dict` as YAML text (with a comment saying how to use it)."""
    head = ("# imarker ROS 2 parameters: imarker-ros --ros-args --params-file THIS.yaml\n"
            "# or ros2 launch launch/imarker.launch.py params_file:=THIS.yaml\n")
    return head + yaml.safe_dump(ros_params_dict(cfg, options, node_name), sort_keys=False, default_flow_style=None)
