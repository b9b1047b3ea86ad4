"""GUI controls generated from the configuration model, so they never drift from it.

:func:`control_specs` walks :class:`imarker.config.PipelineConfig` with
:func:`imarker.config.schema_fields` (the one schema walker) and describes every leaf as a
plain-JSON control (kind, default, bounds, choices, description);
the page renders one widget per spec and sends edits as ``{dotted key: value}``, which the
server validates with :func:`imarker.config.with_overrides`.
"""

from __future__ import annotations

import enum
import typing
from typing import Any, Literal

from pydantic import BaseModel

from ..config import PipelineConfig, RevealParams, schema_fields
from ..types import Mode

__all__ = ["control_specs", "mode_sections", "path_keys", "BASIC_RECOGNITION", "control_level"]

#: kinds the page knows how to render
KINDS = ("enum", "bool", "int", "float", "str", "hsv", "tuple", "json", "path", "group")

#: the recognition knobs a first session needs; the others (windows, contour and edge-refinement
#: internals) are "advanced": folded away in the page until asked for
BASIC_RECOGNITION = frozenset({
    "recognition.candidates", "recognition.escalate", "recognition.corner_refinement", "recognition.min_side_px",
    "recognition.decimate", "recognition.both_polarities", "recognition.reject_uniform",
})


def control_level(key: str) -> str:
    """``"advanced"`` for a recognition knob outside :data:`BASIC_RECOGNITION`, else ``"basic"``."""
    return "advanced" if key.startswith("recognition.") and key not in BASIC_RECOGNITION else "basic"


def _bounds(field) -> dict[str, float]:
    out: dict[str, float] = {}
    for m in field.metadata:
        for name in ("ge", "gt", "le", "lt"):
            v = getattr(m, name, None)
            if v is not None:
                out[{"ge": "min", "gt": "exclusive_min", "le": "max", "lt": "exclusive_max"}[name]] = v
    return out


def _plain(v: Any) -> Any:
    if isinstance(v, enum.Enum):
        return v.value
    if isinstance(v, tuple):
        return list(v)
    if isinstance(v, BaseModel):
        return v.model_dump(mode="json")
    return v


def _leaf(key: str, section: str, name: str, field, ann: Any, nullable: bool) -> dict[str, Any]:
    default = field.get_default(call_default_factory=True)
    spec: dict[str, Any] = {
        "key": key,
        "section": section,
        "name": name,
        "label": name.replace("_", " "),
        "description": field.description or "",
        "default": _plain(default),
        "nullable": nullable,
        "level": control_level(key),
    }
    origin = typing.get_origin(ann)
    desc = (field.description or "").lower()
    if origin is Literal:
        spec.update(kind="enum", choices=[_plain(a) for a in typing.get_args(ann)])
    elif isinstance(ann, type) and issubclass(ann, enum.Enum):
        spec.update(kind="enum", choices=[m.value for m in ann])
    elif ann is bool:
        spec["kind"] = "bool"
    elif ann is int or ann is float:
        spec.update(kind=ann.__name__, **_bounds(field))
        if "odd" in desc:
            spec["odd"] = True
    elif ann is str:
        # a string naming a file is fixed on the command line: the GUI never opens request paths
        spec["kind"] = "path" if "file" in desc else "str"
    elif origin is tuple:
        args = typing.get_args(ann)
        spec.update(kind="hsv" if name.startswith("hsv") else "tuple", length=len(args))
        if spec["kind"] == "tuple" and "0-255" in desc:
            spec.update(min=0, max=255)
    else:  # lists and mappings: edited as JSON text
        spec["kind"] = "json"
    return spec


def control_specs(model: type[BaseModel] = PipelineConfig) -> list[dict[str, Any]]:
    """One JSON-able control description per configuration leaf, in declaration order.

    Each spec has ``key`` (dotted, as :func:`imarker.config.with_overrides` takes it),
    ``section`` (``general``, ``marker``, ``reveal.masking``, ``postprocess``, ...), ``kind``
    (one of :data:`KINDS`), ``default``, ``nullable``, ``description``, ``level`` (``basic`` or
    ``advanced``: :func:`control_level`) and, where the model
    declares them, ``min``/``max``/``exclusive_min``/``exclusive_max``, ``choices``, ``odd``.

    >>> [s["key"] for s in control_specs()][:2]
    ['mode', 'camera']
    """
    out: list[dict[str, Any]] = []
    for node in schema_fields(model):
        if node.kind == "group":  # an optional group (roi): enabled by setting the whole mapping
            out.append({
                "key": node.key, "section": node.section, "name": node.name, "label": node.name.replace("_", " "),
                "kind": "group", "nullable": True, "default": None, "level": control_level(node.key),
                "description": node.field.description or (node.annotation.__doc__ or "").strip(),
            })
        elif node.kind == "leaf":
            out.append(_leaf(node.key, node.section, node.name, node.field, node.annotation, node.nullable))
    return out


def mode_sections(mode: Mode | str) -> list[str]:
    """Sections the page shows for ``mode``: only that mode's reveal group."""
    mode = Mode.parse(mode)
    reveal = [f"reveal.{mode.value}"] if mode.value in RevealParams.model_fields else []
    return ["general", "marker", *reveal, "postprocess", "recognition"]


def path_keys(model: type[BaseModel] = PipelineConfig) -> list[str]:
    """Keys whose values name files: read-only in the GUI (set with --camera / --rig)."""
    return [s["key"] for s in control_specs(model) if s["kind"] == "path"]
