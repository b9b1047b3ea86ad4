"""Crash-safe file output: every file imarker writes goes through one atomic-write helper.

A file appears under its final name only once it is complete: the bytes go to a temporary file
in the same folder, are flushed and fsynced, and the temporary file is renamed over the target
(``os.replace`` is atomic on POSIX and Windows). A SIGTERM, a full disk or a failed encoder
leaves the previous file (or none) and no partial one; the temporary file is removed on every
error. Every failure is an :class:`ImarkerError` naming the path and the reason.

Also here: the checks the CLI runs on output paths *before* the work starts, and the one-line
form of a YAML parser error.

Example
-------
>>> write_text(tmp_path / "rig.yaml", "imarker_rig: 1\\n")           # doctest: +SKIP
>>> write_image(tmp_path / "000001_raw.png", image)                   # doctest: +SKIP
>>> with atomic_write(tmp_path / "frames.jsonl", "w") as fh:           # doctest: +SKIP
...     fh.write(line)
"""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from pathlib import Path
from typing import IO, Any, Iterator

from .types import ImarkerError

__all__ = [
    "atomic_write",
    "write_text",
    "write_bytes",
    "write_image",
    "check_output_dir",
    "check_output_file",
    "yaml_problem",
    "load_yaml",
]

#: Python frames a YAML document may use beyond the caller's: ~10 per nesting level in PyYAML,
#: so about 30 levels (real files nest 4). Deeper documents fail with a clear error instead of
#: running the interpreter's C stack to its end.
_YAML_FRAMES = 300


def _reason(exc: OSError) -> str:
    if exc.errno == errno.ENOSPC:
        return "no space left on the device"
    return exc.strerror or str(exc)


def _parent_problem(parent: Path) -> str | None:
    """Why files cannot be created in ``parent`` (None when they can, or it can be created)."""
    p = parent
    while not p.exists():
        if p.parent == p:
            return None
        p = p.parent
    if not p.is_dir():
        return f"{p} is a file, not a folder"
    if not os.access(p, os.W_OK | os.X_OK):
        return f"{p} is not writable"
    return None


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "w", *, encoding: str | None = "utf-8") -> Iterator[IO[Any]]:
    """Open a temporary file next to ``path``; on a clean exit it replaces ``path``.

    ``mode`` is ``"w"`` (text) or ``"wb"`` (bytes). Missing parent folders are created. On an
    exception inside the block, or a failed write, flush, fsync or rename, the temporary file is
    removed and :class:`ImarkerError` names ``path`` (exceptions of the block itself propagate
    unchanged).
    """
    if mode not in ("w", "wb"):
        raise ImarkerError(f"atomic_write mode must be 'w' or 'wb', got {mode!r}")
    target = Path(path)
    if target.is_dir():
        raise ImarkerError(f"cannot write {target}: it is a folder")
    problem = _parent_problem(target.parent)
    if problem:
        raise ImarkerError(f"cannot write {target}: {problem}")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as exc:
        raise ImarkerError(f"cannot write {target}: {_reason(exc)}") from None
    try:
        fh = os.fdopen(fd, mode, encoding=encoding if mode == "w" else None, newline="" if mode == "w" else None)
    except BaseException:
        os.close(fd)
        os.unlink(tmp)
        raise
    done = False
    try:
        with fh:
            try:
                yield fh
                fh.flush()
                os.fsync(fh.fileno())
            except OSError as exc:
                raise ImarkerError(f"cannot write {target}: {_reason(exc)}") from None
        try:
            # keep the permissions an ordinary open() would give (mkstemp makes 0600 files)
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)
            os.replace(tmp, target)
        except OSError as exc:
            raise ImarkerError(f"cannot write {target}: {_reason(exc)}") from None
        done = True
    finally:
        if not done:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    with atomic_write(path, "w") as fh:
        fh.write(text)
    return Path(path)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_write(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def write_image(path: str | Path, image: Any, params: list[int] | None = None) -> Path:
    """Encode ``image`` in the format of ``path``'s extension and write it atomically.

    Unlike ``cv2.imwrite``, whose False return is easy to ignore, an encoder failure raises
    :class:`ImarkerError`.
    """
    import cv2

    p = Path(path)
    try:
        ok, buf = cv2.imencode(p.suffix or ".png", image, params or [])
    except cv2.error as exc:
        raise ImarkerError(f"cannot encode {p}: {getattr(exc, 'err', exc)}") from None
    if not ok:
        raise ImarkerError(f"cannot encode {p} as {p.suffix or '.png'}")
    return write_bytes(p, buf.tobytes())


def check_output_dir(path: str | Path, what: str) -> Path:
    """Create the output folder ``path`` now, before any work, or raise ImarkerError.

    ``what`` names the option in the message (``--save-dir``). The folder is tested by creating
    and removing a file in it, which catches read-only mounts that ``os.access`` misses.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ImarkerError(f"{what} {p} is a file, not a folder; pass a folder path")
    problem = _parent_problem(p)
    if problem:
        raise ImarkerError(f"{what} {p}: {problem}")
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".imarker-probe-", dir=p)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ImarkerError(f"{what} {p} is not writable: {_reason(exc)}") from None
    return p


def check_output_file(path: str | Path, what: str, *, overwrite: bool = True) -> Path:
    """Check now, before any work, that the file ``path`` can be created (its folder may be missing).

    Raises ImarkerError when ``path`` is a folder, exists and ``overwrite`` is False, or lies
    under a file or in a folder that is not writable.
    """
    p = Path(path)
    if p.exists() and not overwrite:
        raise ImarkerError(f"{what} target {p} exists; remove it or choose another path")
    if p.is_dir():
        raise ImarkerError(f"{what} {p} is a folder; pass a file path")
    problem = _parent_problem(p.parent)
    if problem:
        raise ImarkerError(f"{what} {p}: {problem}")
    return p


def load_yaml(text: str, loader: Any = None) -> Any:
    """``yaml.load(text, loader)`` (default SafeLoader) with a bounded nesting depth.

    Raises ImarkerError for a document nested too deeply; YAML errors propagate for the
    caller to name the file (see :func:`yaml_problem`).
    """
    import sys

    import yaml

    depth = 0
    frame = sys._getframe()
    while frame is not None:
        depth += 1
        frame = frame.f_back
    old = sys.getrecursionlimit()
    sys.setrecursionlimit(min(old, depth + _YAML_FRAMES))
    try:
        return yaml.load(text, Loader=loader or yaml.SafeLoader)  # noqa: S506 - SafeLoader or a subclass
    except RecursionError:
        raise ImarkerError("the YAML document is nested too deeply (more than ~30 levels)") from None
    finally:
        sys.setrecursionlimit(old)


def yaml_problem(exc: Exception) -> str:
    """A YAML parser error on one line: ``line L, column C: <problem>``."""
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    problem = getattr(exc, "problem", None) or getattr(exc, "context", None) or str(exc)
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    return where + " ".join(str(problem).split())
