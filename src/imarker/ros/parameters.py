"""The node's ROS parameters on the rclpy side: declared with descriptors, integers coerced to doubles.

What the parameters are and mean (names, types, ranges, read-only ones, apriltag_ros' names)
is ROS-free, in :mod:`imarker.rosmsg.params`; this module declares them on an rclpy node and
turns rclpy's refusals into one :class:`imarker.types.ImarkerError` naming the parameter.
"""

from __future__ import annotations

import sys
from typing import Any

from ..config import PipelineConfig, with_overrides
from ..rosmsg.params import (
    APRILTAG_ROS_NO_EFFECT,
    NodeOptions,
    RosParameter,
    apply_parameters,
    apriltag_ros_overrides,
    apriltag_ros_specs,
    coerce_value,
    parameter_specs,
    unknown_parameters,
)
from ..types import ImarkerError

__all__ = ["declare_parameters", "coerce_parameters", "descriptor"]


def declare_parameters(node: Any, cfg: PipelineConfig, opts: NodeOptions) -> tuple[PipelineConfig, NodeOptions, dict[str, Any]]:
    """Declare every parameter on ``node`` (start values ``cfg``, ``opts``; ``-p`` and params files
    override them) and return the configuration, the options and apriltag_ros' parameters in
    effect (empty unless ``preset:=apriltag_ros``).

    Raises
    ------
    ImarkerError
        For an override of the wrong type, out of range, invalid, or of an unknown name.
    """
    values: dict[str, Any] = {}
    for spec in parameter_specs(cfg, opts):
        values[spec.name] = _declare_one(node, spec)
    cfg, opts = apply_parameters(cfg, opts, values)
    tag_params: dict[str, Any] = {}
    if opts.preset == "apriltag_ros":
        cfg, tag_params = _declare_apriltag_ros(node, cfg)
    unknown = unknown_parameters(node._parameter_overrides, set(values) | set(tag_params))
    if unknown:
        raise ImarkerError(unknown)
    return cfg, opts, tag_params


def _declare_apriltag_ros(node: Any, cfg: PipelineConfig) -> tuple[PipelineConfig, dict[str, Any]]:
    """apriltag_ros' names (family, size, tag.*, z_up, detector.*) beside imarker's: the given
    ones set marker.* (and recognition.decimate); printed mode unless a mode was given
    (apriltag_ros detects printed tags)."""
    overrides = node._parameter_overrides
    tag_params = {spec.name: _declare_one(node, spec) for spec in apriltag_ros_specs(cfg)}
    over = apriltag_ros_overrides({k: v for k, v in tag_params.items() if k in overrides})
    if "mode" not in overrides and cfg.mode is PipelineConfig().mode:
        over["mode"] = "printed"
    cfg = with_overrides(cfg, over)
    node.get_logger().info(
        "preset apriltag_ros: " + ", ".join(name for name, _, _ in APRILTAG_ROS_NO_EFFECT)
        + " are accepted and have no effect in imarker (docs/ros.md, Coming from apriltag_ros)")
    return cfg, tag_params


def descriptor(spec: RosParameter) -> Any:
    """The ``rcl_interfaces/ParameterDescriptor`` of ``spec``: description, read-only, range."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    desc = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.kind == "double" and (spec.min is not None or spec.max is not None):
        desc.floating_point_range = [FloatingPointRange(
            from_value=float(spec.min if spec.min is not None else -sys.float_info.max),
            to_value=float(spec.max if spec.max is not None else sys.float_info.max), step=0.0)]
    elif spec.kind == "integer" and (spec.min is not None or spec.max is not None):
        desc.integer_range = [IntegerRange(
            from_value=int(spec.min if spec.min is not None else -(2**63)),
            to_value=int(spec.max if spec.max is not None else 2**63 - 1), step=1)]
    return desc


def _declare_one(node: Any, spec: RosParameter) -> Any:
    import rclpy
    from rclpy.parameter import Parameter

    ptype = Parameter.Type[spec.kind.upper()]
    desc = descriptor(spec)
    overrides = node._parameter_overrides
    override = overrides.get(spec.name)
    if override is not None:  # -p marker.size:=1 arrives as an integer: accept it for a double
        value = coerce_value(spec, override.value)
        if value is not override.value:
            overrides[spec.name] = Parameter(spec.name, ptype, value)
    try:
        if isinstance(spec.value, list) and not spec.value:
            # rclpy cannot infer the type of an empty list: declare by type, then set it
            param = node.declare_parameter(spec.name, ptype, desc)
            if param.type_ is Parameter.Type.NOT_SET:
                node.set_parameters([Parameter(spec.name, ptype, [])])
                return []
            return param.value
        return node.declare_parameter(spec.name, spec.value, desc).value
    except rclpy.exceptions.InvalidParameterValueException:
        given = overrides[spec.name].value if spec.name in overrides else spec.value
        raise ImarkerError(f"parameter {spec.name} must be a {spec.kind.replace('_', ' ')} in "
                           f"[{'-inf' if spec.min is None else spec.min}, {'inf' if spec.max is None else spec.max}], "
                           f"got {given!r}") from None
    except rclpy.exceptions.InvalidParameterTypeException as exc:
        raise ImarkerError(f"parameter {spec.name} must be a {spec.kind.replace('_', ' ')} ({exc})") from None


def coerce_parameters(params: list, cfg: PipelineConfig, opts: NodeOptions, apriltag_ros: bool) -> list:
    """The node's pre-set callback: integers set for floating-point parameters become floats
    (``apriltag_ros``: apriltag_ros' names are declared too)."""
    from rclpy.parameter import Parameter

    specs = {s.name: s for s in parameter_specs(cfg, opts)}
    if apriltag_ros:
        specs.update((s.name, s) for s in apriltag_ros_specs(cfg))
    out = []
    for p in params:
        spec = specs.get(p.name)
        value = coerce_value(spec, p.value) if spec is not None else p.value
        out.append(p if value is p.value else Parameter(p.name, Parameter.Type[spec.kind.upper()], value))
    return out
