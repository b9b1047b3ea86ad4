"""The GUI's request rules as pure functions: no aiohttp, no session, testable on plain data.

The server (:mod:`imarker.gui.server`) calls these before it touches the worker:

- :func:`is_read_only`, :func:`check_changes`, :func:`keep_read_only`,
  :func:`check_read_only_kept` -- the one rule for the keys that name files (``camera``,
  ``reveal.spatial.rig``): they are set on the command line, never by an edit or an upload,
  whatever the spelling (the key itself, a parent object ``{"reveal.spatial": {"rig": ...}}``,
  nested mappings, an uploaded file). The last check compares the resulting configuration with
  the current one, so no spelling gets past it.
- :func:`eyedropper_request`, :func:`check_eyedropper_mode` -- the eyedropper's input and the
  mode it works in.
- :func:`file_name`, :func:`check_overwrite` -- the name an export or snapshot is written under,
  and the rule that an existing export is replaced by different content only on request.
- :func:`client_views`, :func:`client_message` -- a websocket client's messages.
- :func:`pause_request` -- the ``paused`` flag (a JSON boolean; ``"no"`` is refused).
- :func:`reset_changes` -- the edit that puts the defaults back (all, or one section), keeping
  the mode and the file keys.
- :func:`check_session_options`, :func:`views_grew` -- the live session's options, and when a
  change of the watched views needs a paused frame published again.

Every refusal is an :class:`~imarker.types.ImarkerError` whose message is shown to the user.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Iterable, Mapping

from ..types import ImarkerError, Mode
from .files import safe_file_name

__all__ = [
    "is_read_only",
    "check_changes",
    "keep_read_only",
    "check_read_only_kept",
    "check_dictionary_files",
    "expand_keys",
    "pause_request",
    "client_message",
    "eyedropper_request",
    "check_eyedropper_mode",
    "file_name",
    "check_overwrite",
    "FileExists",
    "client_views",
    "reset_changes",
    "check_session_options",
    "views_grew",
]


def is_read_only(key: str, read_only: Iterable[str]) -> bool:
    """Whether the dotted ``key`` is a read-only key or lies below one."""
    return any(key == k or key.startswith(k + ".") for k in read_only)


def expand_keys(changes: Mapping[str, Any], prefix: str = "") -> list[str]:
    """Every dotted key an edit touches: ``{"reveal.spatial": {"rig": x}}`` -> ``["reveal.spatial",
    "reveal.spatial.rig"]`` (nested mappings are walked; key parts are stripped of spaces)."""
    out: list[str] = []
    for key, value in changes.items():
        full = ".".join(p.strip() for p in f"{prefix}.{key}".strip(".").split("."))
        out.append(full)
        if isinstance(value, Mapping):
            out.extend(expand_keys(value, full))
    return out


def _touches(key: str, read_only: list[str]) -> str | None:
    """The read-only key ``key`` is, lies below or contains (a parent object), else None."""
    for k in read_only:
        if key == k or key.startswith(k + ".") or k.startswith(key + "."):
            return k
    return None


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
    for key in expand_keys(changes):
        hit = _touches(key, read_only)
        if hit is None:
            continue
        if key == hit or key.startswith(hit + "."):
            raise ImarkerError(f"{key} names a file and is set on the command line (--camera, --rig), not in the GUI")
        # a parent object: fine as long as it leaves the file key out (checked again on the result)
        value = _lookup(changes, key)
        if not isinstance(value, Mapping):
            raise ImarkerError(f"{key} holds a file key ({hit}); edit its other keys one by one")
    return changes


def _lookup(changes: Mapping[str, Any], dotted: str) -> Any:
    """The value an edit gives ``dotted`` (walking dotted and nested spellings), else None."""
    for key, value in changes.items():
        full = ".".join(p.strip() for p in str(key).split("."))
        if full == dotted:
            return value
        if dotted.startswith(full + ".") and isinstance(value, Mapping):
            found = _lookup(value, dotted[len(full) + 1:])
            if found is not None:
                return found
    return None


def check_read_only_kept(new: Mapping[str, Any], current: Mapping[str, Any], read_only: Iterable[str]) -> None:
    """Refuse a resulting configuration whose file keys differ from the current one's.

    ``new`` and ``current`` are flat (:func:`imarker.config.flatten_config`). This is the
    backstop behind :func:`check_changes` and :func:`keep_read_only`: whatever spelling an edit
    used, the values of ``camera`` and ``reveal.spatial.rig`` cannot change in the GUI.
    """
    for key in read_only:
        if new.get(key) != current.get(key):
            raise ImarkerError(
                f"{key} names a file and is set on the command line (--camera, --rig), not in the GUI "
                f"(this edit would change it from {current.get(key)!r})"
            )


def check_dictionary_files(changes: Mapping[str, Any], current: Iterable[str]) -> None:
    """Refuse an edit whose ``marker.dictionary`` names a custom dictionary file the current
    configuration does not: such files are given on the command line (the GUI opens no request
    paths), checked on the raw value before the configuration is validated (which reads the file)."""
    from ..dictionaries import is_dictionary_file, split_dictionaries

    value = _lookup(changes, "marker.dictionary") if "marker.dictionary" in expand_keys(changes) else None
    if value is None:
        return
    known = {str(Path(n)) for n in current}
    try:
        entries = split_dictionaries(value)
    except ImarkerError as exc:
        raise ImarkerError(f"marker.dictionary: {exc}") from None
    for entry in entries:
        if is_dictionary_file(entry) and not (Path(entry).is_absolute() and str(Path(entry)) in known):
            raise ImarkerError(f"marker.dictionary: the custom dictionary file {entry!r} is given on the command line "
                               "(--dictionary, --config), not in the GUI")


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
    if (not isinstance(region, list) or len(region) not in (2, 4)
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and abs(v) < 1e9
                       for v in region)):
        raise ImarkerError("region must be [x, y] or [x0, y0, x1, y1] in raw-image pixels (finite numbers)")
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


class FileExists(ImarkerError):
    """An export would replace an existing file without ``"overwrite": true`` (HTTP 409)."""


def check_overwrite(path: Path, data: Mapping[str, Any], text: str) -> None:
    """Refuse to replace ``path`` by different ``text`` unless the request says ``"overwrite": true``
    (the JSON boolean); writing the same text again loses nothing and is allowed."""
    if not path.exists() or data.get("overwrite") is True:
        return
    try:
        same = path.read_text(encoding="utf-8") == text
    except (OSError, UnicodeDecodeError):
        same = False
    if not same:
        raise FileExists(f"{path.name} already exists in {path.parent}; choose another name or confirm the overwrite")


def pause_request(data: Mapping[str, Any]) -> bool:
    """The ``paused`` flag of a pause request (default true); only JSON booleans are accepted."""
    paused = data.get("paused", True)
    if not isinstance(paused, bool):
        raise ImarkerError(f"paused must be true or false, got {paused!r}")
    return paused


def client_views(data: Any, known: Iterable[str]) -> tuple[set[str], int | None] | None:
    """``(views, width)`` of a websocket ``{"type": "views", ...}`` message, else ``None``.

    Unknown view names are dropped; a ``width`` under 16 px, over 32767 px or not a finite
    number means full size. Anything but a JSON object is not a views message.
    """
    if not isinstance(data, dict) or data.get("type") != "views" or not isinstance(data.get("views"), list):
        return None
    known = set(known)
    views = {v for v in data["views"] if isinstance(v, str) and v in known}
    width = data.get("width")
    ok = isinstance(width, (int, float)) and not isinstance(width, bool) and math.isfinite(width) and 16 <= width <= 32767
    return views, int(width) if ok else None


def client_message(text: str) -> Any:
    """A websocket text message parsed as JSON, or None when it is not JSON (too deep, too
    long a number, invalid): the hub ignores such messages instead of dropping the client."""
    import json

    try:
        return json.loads(text)
    except (ValueError, RecursionError):
        return None


def reset_changes(data: Mapping[str, Any], current: Mapping[str, Any], defaults: Mapping[str, Any],
                  section_of: Mapping[str, str], keep: Iterable[str]) -> dict[str, Any]:
    """The changes that reset ``current`` to ``defaults`` (both flat), for a reset request
    ``{}`` (everything) or ``{"section": "recognition"}`` (one page section; ``section_of`` maps
    each key to its section, as :func:`imarker.gui.controls.control_specs` does).

    The keys in ``keep`` (the mode and the file keys, set on the command line) are never reset.

    Raises
    ------
    ImarkerError
        If ``section`` is given and is no section of ``section_of``.
    """
    section = data.get("section")
    known = sorted(set(section_of.values()))
    if section is not None and section not in known:
        raise ImarkerError(f"section must be one of {', '.join(known)}, got {section!r}")
    keep = list(keep)
    out: dict[str, Any] = {}
    for key, value in defaults.items():
        if is_read_only(key, keep) or current.get(key) == value:
            continue
        if section is None or section_of.get(key) == section:
            out[key] = value
    return out


def check_session_options(max_fps: float, jpeg_quality: int, cache_mb: float) -> None:
    """Refuse a live session's options out of range: ``max_fps`` > 0, ``jpeg_quality`` 1-100,
    ``cache_mb`` >= 0."""
    if not max_fps > 0:
        raise ImarkerError(f"max_fps must be > 0, got {max_fps}")
    if cache_mb < 0:
        raise ImarkerError(f"cache_mb must be >= 0, got {cache_mb}")
    if not 1 <= jpeg_quality <= 100:
        raise ImarkerError(f"jpeg_quality must be in 1-100, got {jpeg_quality}")


def views_grew(old: frozenset[str], old_width: int | None, new: frozenset[str], width: int | None) -> bool:
    """Whether the watched views ``new`` shown ``width`` px wide (None: full size) add a view to
    ``old`` or show it larger than ``old_width``: then a paused frame must be encoded again."""
    return not new <= old or (old_width is not None and (width is None or width > old_width))
