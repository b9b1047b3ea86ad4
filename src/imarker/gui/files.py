"""The one rule for the names of files the GUI writes: plain names inside one folder."""

from __future__ import annotations

import re
from pathlib import Path

from ..types import ImarkerError

__all__ = ["safe_file_name", "output_path"]

_BAD = re.compile(r"[^A-Za-z0-9._-]")


def safe_file_name(name: str, suffix: str = "") -> str:
    """A file name made only of ``[A-Za-z0-9._-]``, ending in ``suffix``.

    Characters outside the set are replaced by ``_``; a name that tries to leave the folder
    (a path separator, ``..``, a leading dot, a NUL) is refused rather than repaired, so a
    traversal attempt is visible to the caller.

    >>> safe_file_name("my marker", ".yaml")
    'my_marker.yaml'

    Raises
    ------
    ImarkerError
        If ``name`` is empty, longer than 100 characters, or contains ``/``, ``\\``, ``..``,
        a NUL or a leading dot.
    """
    if not isinstance(name, str) or not name.strip():
        raise ImarkerError("name must be a non-empty plain file name, e.g. marker42")
    name = name.strip()
    if len(name) > 100:
        raise ImarkerError(f"name must be at most 100 characters, got {len(name)}")
    if any(c in name for c in "/\\\0") or ".." in name or name.startswith("."):
        raise ImarkerError(
            f"name {name!r} must be a plain file name (letters, digits, . _ -), without path separators, '..' or a leading dot"
        )
    clean = _BAD.sub("_", name)
    if suffix and not clean.lower().endswith(suffix.lower()):
        clean += suffix
    return clean


def output_path(out_dir: str | Path, name: str, suffix: str = "") -> Path:
    """``out_dir / safe_file_name(name, suffix)``, checked to stay inside ``out_dir``."""
    root = Path(out_dir).resolve()
    path = (root / safe_file_name(name, suffix)).resolve()
    if path.parent != root:  # symlinked names or platform oddities
        raise ImarkerError(f"name {name!r} does not resolve inside the output folder {root}")
    return path
