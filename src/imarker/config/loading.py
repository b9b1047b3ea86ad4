"""The whole configuration (:class:`PipelineConfig`) and how it is read, written, walked and
overridden."""

from __future__ import annotations

import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping

import yaml
from pydantic import BaseModel, Field, ValidationError, field_validator, model_validator
from pydantic.fields import FieldInfo

from ..fileio import load_yaml_file
from ..types import ImarkerError, Mode
from .base import _Model, renamed_key, renamed_value
from .pose import MapParams, TrackingParams
from .recognition import MarkerParams, RecognitionParams
from .reveal import PostprocessParams, RevealParams
from .stream import StreamParams

__all__ = [
    "PipelineConfig",
    "resolve_tracking",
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


class PipelineConfig(_Model):
    """Every pipeline parameter; the YAML file the CLI, GUI and ROS node read."""

    mode: Mode = Field(Mode.MASKING, description="reveal mode: masking|thresholding|temporal|spatial|printed")
    camera: str | None = Field(None, description="intrinsics file (OpenCV YAML/XML or ROS camera_info); None = no pose")
    marker: MarkerParams = Field(MarkerParams(), description="which markers to look for and their physical sizes")
    reveal: RevealParams = Field(RevealParams(), description="the reveal stage, one subsection per mode")
    postprocess: PostprocessParams = Field(
        PostprocessParams(), description="enhancement of the reveal output into the binary image handed to the detector")
    recognition: RecognitionParams = Field(
        RecognitionParams(), description="marker detection: candidate search, escalation pass, corner refinement, rejection rules")
    map: MapParams = Field(MapParams(), description="marker maps (bundles): one pose per visible bundle from all its members' corners")
    tracking: TrackingParams = Field(TrackingParams(), description="pose tracking over time: flip rejection and a constant-velocity filter")
    stream: StreamParams = Field(
        StreamParams(), description="shortcuts for streams (video, cameras, bags): search near the markers of the last frames")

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


def _refuse_renamed(data: Mapping[str, Any], prefix: str = "") -> None:
    """One ImarkerError naming the new key (or value) for the first old one in ``data``."""
    for key, value in data.items():
        dotted = f"{prefix}{key}"
        message = renamed_key(dotted) or renamed_value(dotted, value)
        if message:
            raise ImarkerError(message)
        if isinstance(value, Mapping):
            _refuse_renamed(value, dotted + ".")


def config_from_dict(data: Mapping[str, Any]) -> PipelineConfig:
    """Validate a nested mapping into a :class:`PipelineConfig`.

    Raises
    ------
    ImarkerError
        On an unknown key (the message lists the valid keys), an old key or value (the message
        names the new one: ``recognition.upscale is now recognition.escalate``) or an invalid value.
    """
    if not isinstance(data, Mapping):
        raise ImarkerError(f"configuration must be a mapping of keys to values, got {type(data).__name__}")
    _refuse_renamed(data)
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
        message = renamed_key(str(key)) or renamed_value(str(key), value)
        if message:
            raise ImarkerError(message)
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
