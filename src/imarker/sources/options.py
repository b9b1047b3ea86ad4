"""URI option parsing shared by every source scheme: ``key=value,key=value`` and booleans.

Below every source module (it imports nothing of :mod:`imarker.sources`), so cameras, pairs, the
polarizer wrapper and the simulator take their option helpers from one place.
"""

from __future__ import annotations

from typing import Any, Callable

from ..types import ImarkerError

__all__ = ["parse_options", "parse_bool", "split_device", "device_options"]


def parse_options(text: str, allowed: dict[str, Callable[[str], Any]], what: str) -> dict[str, Any]:
    """Parse ``key=value,key=value`` URI options, converting each with ``allowed[key]``.

    Raises ImarkerError on an unknown key (listing the valid ones) or a bad value.
    """
    out: dict[str, Any] = {}
    text = text.strip()
    if not text:
        return out
    for item in text.split(","):
        key, sep, value = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep:
            raise ImarkerError(f"{what} option {item!r} must be key=value; valid keys: {', '.join(allowed)}")
        if key not in allowed:
            raise ImarkerError(f"unknown {what} option {key!r}; valid keys: {', '.join(allowed)}")
        try:
            out[key] = allowed[key](value.strip())
        except (TypeError, ValueError) as exc:
            raise ImarkerError(f"{what} option {key}={value!r} is invalid: {exc}") from None
    return out


def parse_bool(text: str) -> bool:
    """``1/0``, ``true/false``, ``yes/no``, ``on/off`` (case-insensitive)."""
    t = str(text).strip().lower()
    if t in ("1", "true", "yes", "on"):
        return True
    if t in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"expected 1/0, true/false, yes/no or on/off, got {text!r}")


def split_device(rest: str) -> tuple[str, str]:
    """``"/dev/video4,width=640"`` -> ``("/dev/video4", "width=640")``; the device has no ``=``."""
    head, sep, tail = rest.partition(",")
    if "=" in head:
        return "", rest
    return head.strip(), tail


def device_options(scheme: str, rest: str, table: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """``DEVICE,key=value,...`` of a camera URI -> (device text, converted options)."""
    device, opt_text = split_device(rest)
    return device, parse_options(opt_text, table, scheme)
