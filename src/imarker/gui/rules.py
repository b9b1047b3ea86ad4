"""The GUI's request rules as pure functions: no aiohttp, no session, testable on plain data.

The server (:mod:`imarker.gui.server`) calls these before it touches the worker:

- :func:`is_read_only`, :func:`check_changes`, :func:`keep_read_only` -- the one rule for the
  keys that name files (``camera``, ``reveal.spatial.rig``): they are set on the command line,
  never by an edit or an upload.
- :func:`eyedropper_request`, :func:`check_eyedropper_mode` -- the eyedropper's input and the
  mode it works in.
- :func:`file_name` -- the name an export or snapshot is written under.
- :func:`client_views` -- a websocket client's ``views`` message.

Every refusal is an :class:`~imarker.types.ImarkerError` whose message is shown to the user.
"""

from __future__ import annotations

import time
from typing import Any, Iterable, Mapping

from ..types import ImarkerError, Mode
from .files import safe_file_name

__all__ = [
    "is_read_only",
    "check_changes",
    "keep_read_only",
    "eyedropper_request",
    "check_eyedropper_mode",
    "file_name",
    "client_views",
]


def is_read_only(key: str, read_only: Iterable[str]) -> bool:
    """Whether the dotted ``key`` is a read-only key or lies below one."""
    return any(key == k or key.startswith(k + ".") for k in read_only)


def check_changes(data: Mapping[str, Any], read_only: Iterable[str]) -> dict[str, Any]:
    """The ``changes`` of an edit request ``{"changes": {dotted key: value}}``, checked.

    Raises
    ------
    ImarkerError
        If ``changes`` is missing, empty or not a mapping, or names a read-only key.
    """
    changes = data.get("changes")
    if not isinstance(changes, dict) or not changes:
        raise ImarkerError('body must be {"changes": {"dotted.key": value, ...}}')
    read_only = list(read_only)
    for key in changes:
        if is_read_only(key, read_only):
            raise ImarkerError(f"{key} names a file and is set on the command line (--camera, --rig), not in the GUI")
    return changes


def keep_read_only(uploaded: Mapping[str, Any], current: Mapping[str, Any], read_only: Iterable[str]) -> dict[str, Any]:
    """The read-only values an uploaded configuration must keep from the current one.

    ``uploaded`` and ``current`` are flat (:func:`imarker.config.flatten_config`). A read-only
    key the upload leaves unset (``None``) keeps its current value; one it sets to the current
    value is fine; one it sets to anything else is refused.
    """
    read_only = list(read_only)
    keep: dict[str, Any] = {}
    for key, value in uploaded.items():
        if not is_read_only(key, read_only):
            continue
        if value is None:
            keep[key] = current.get(key)
        elif value != current.get(key):
            raise ImarkerError(
                f"the uploaded config sets {key}={value!r}; file paths are set on the command line "
                f"(--camera, --rig), not by upload (current: {current.get(key)!r})"
            )
    return keep


def eyedropper_request(data: Mapping[str, Any]) -> tuple[list, int | None]:
    """``(region, seq)`` of an eyedropper request; ``seq`` is ``None`` unless an integer."""
    region = data.get("region")
    if not isinstance(region, list):
        raise ImarkerError("region must be [x, y] or [x0, y0, x1, y1] in raw-image pixels")
    seq = data.get("seq")
    return region, seq if isinstance(seq, int) else None


def check_eyedropper_mode(mode: Mode | str) -> None:
    """The eyedropper sets the masking colour range: refuse it in any other mode."""
    if Mode.parse(mode) is not Mode.MASKING:
        raise ImarkerError("the eyedropper sets the masking colour range; switch the mode to masking first")


def file_name(data: Mapping[str, Any], default_prefix: str, now: float | None = None) -> str:
    """The checked file name of a request's ``name``, or ``PREFIX-YYYYmmdd-HHMMSS`` without one."""
    name = data.get("name") or time.strftime(f"{default_prefix}-%Y%m%d-%H%M%S", time.localtime(now))
    return safe_file_name(str(name))


def client_views(data: Any, known: Iterable[str]) -> tuple[set[str], int | None] | None:
    """``(views, width)`` of a websocket ``{"type": "views", ...}`` message, else ``None``.

    Unknown view names are dropped; a ``width`` under 16 px or not a number means full size.
    """
    if data.get("type") != "views" or not isinstance(data.get("views"), list):
        return None
    known = set(known)
    views = {v for v in data["views"] if v in known}
    width = data.get("width")
    return views, int(width) if isinstance(width, (int, float)) and width >= 16 else None
