"""Crash-safe file output: every file imarker writes goes through one atomic-write helper.

A file appears under its final name only once it is complete: the bytes go to a temporary file
in the same folder, are flushed and fsynced, and the temporary file is renamed over the target
(``os.replace`` is atomic on POSIX and Windows). A SIGTERM, a full disk or a failed encoder
leaves the previous file (or none) and no partial one; the temporary file is removed on every
error. Every failure is an :class:`ImarkerError` naming the path and the reason.

Files that grow during a run (results, trajectories) go through :class:`ResultFile`: whole
records go to the temporary file as they come (one ``write`` call each, so a killed run leaves
whole lines), and the file takes its final name when the run ends cleanly; an interrupted or
failed run leaves the previous file untouched and its whole lines in ``<name>.partial``. A
symbolic link at the final name is replaced, never followed (``os.replace`` renames over it).

Also here, the input side: :func:`load_yaml_file` (every YAML file imarker reads: UTF-8, bounded
nesting, no key given twice, one-line errors naming the file) and :func:`decode_image` (every
encoded image: capped by its decoded size before it is decoded, whatever the format). And the
checks the CLI runs on output paths *before* the work starts.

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

import yaml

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
    "load_yaml_file",
    "UniqueKeyLoader",
    "ResultFile",
    "decode_image",
    "MAX_IMAGE_PIXELS",
    "MAX_YAML_BYTES",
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
    if target.is_dir() and not target.is_symlink():
        raise ImarkerError(f"cannot write {target}: it is a folder")
    if target.exists() and not target.is_symlink() and not target.is_file():
        raise ImarkerError(f"cannot write {target}: it is not a regular file (a device, pipe or socket)")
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
        try:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
            fh.close()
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
        with contextlib.suppress(OSError):  # after a failed write, closing retries the flush: quietly
            fh.close()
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

    Raises ImarkerError when ``path`` is a folder or a device, pipe or socket (``/dev/full``),
    exists and ``overwrite`` is False, or lies under a file or in a folder that is not writable.
    A symbolic link is acceptable: it is replaced by the file, its target is never written.
    """
    p = Path(path)
    if (p.exists() or p.is_symlink()) and not overwrite:
        raise ImarkerError(f"{what} target {p} exists; remove it or choose another path")
    if p.is_dir() and not p.is_symlink():
        raise ImarkerError(f"{what} {p} is a folder; pass a file path")
    if p.exists() and not p.is_symlink() and not p.is_file():
        raise ImarkerError(f"{what} {p} is not a regular file (a device, pipe or socket); pass a file path")
    problem = _parent_problem(p.parent)
    if problem:
        raise ImarkerError(f"{what} {p}: {problem}")
    folder = p.parent
    while not folder.exists() and folder.parent != folder:
        folder = folder.parent
    try:  # probed now, nothing left behind: a read-only mount or /proc fails here, not after the work
        fd, probe = tempfile.mkstemp(prefix=".imarker-probe-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ImarkerError(f"{what} {p}: {folder} is not writable: {_reason(exc)}") from None
    return p


def load_yaml(text: str, loader: Any = None) -> Any:
    """``yaml.load(text, loader)`` (default SafeLoader) with a bounded nesting depth.

    Raises ImarkerError for a document nested too deeply; YAML errors propagate for the
    caller to name the file (see :func:`yaml_problem`).
    """
    import sys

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


# ---- files that grow during a run ---------------------------------------------------------------------
class ResultFile:
    """A text file written record by record that takes its final name only when the run ends cleanly.

    Each :meth:`write` is encoded and handed to the kernel in one ``write`` call on a temporary
    file next to ``path``, so a killed process leaves whole records (whole lines) in it, never
    half a line. :meth:`commit` fsyncs and renames it over ``path`` (a symbolic link there is
    replaced, its target is not written); :meth:`abort` (any exception in a ``with`` block)
    leaves ``path`` as it was and keeps the records written so far as ``<path>.partial``, or
    nothing when only the ``header`` was written. Every failure is an ImarkerError naming the path.
    """

    def __init__(self, path: str | Path, header: str = "") -> None:
        self.path = Path(path)
        check_output_file(self.path, "cannot write")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        except OSError as exc:
            raise ImarkerError(f"cannot write {self.path}: {_reason(exc)}") from None
        self._tmp = Path(tmp)
        self._header = len(header.encode())
        self._size = 0
        self._closed = False
        if header:
            self.write(header)

    def write(self, text: str) -> None:
        """Append ``text`` (whole lines) to the file, at once."""
        if self._closed:
            raise ImarkerError(f"{self.path} is already closed")
        data = text.encode()
        try:
            view = memoryview(data)
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
        except OSError as exc:
            self.abort()
            raise ImarkerError(f"cannot write {self.path}: {_reason(exc)}") from None
        self._size += len(data)

    def commit(self) -> Path:
        """fsync, close and rename to the final name; returns it."""
        if self._closed:
            return self.path
        try:
            os.fsync(self._fd)
            os.close(self._fd)
            self._closed = True
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(self._tmp, 0o666 & ~umask)
            os.replace(self._tmp, self.path)
        except OSError as exc:
            self.abort()
            raise ImarkerError(f"cannot write {self.path}: {_reason(exc)}") from None
        return self.path

    def abort(self) -> Path | None:
        """Leave the final name untouched; keep the records written so far as ``<path>.partial``
        (returned), or remove the temporary file when it holds only the header."""
        if not self._closed:
            self._closed = True
            with contextlib.suppress(OSError):
                os.close(self._fd)
        if not self._tmp.exists():
            return None
        if self._size <= self._header:
            with contextlib.suppress(OSError):
                self._tmp.unlink()
            return None
        partial = self.path.with_name(self.path.name + ".partial")
        try:
            os.replace(self._tmp, partial)
        except OSError:
            with contextlib.suppress(OSError):
                self._tmp.unlink()
            return None
        return partial

    def __enter__(self) -> "ResultFile":
        return self

    def __exit__(self, exc_type: Any, *_exc: Any) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()


# ---- the input side ------------------------------------------------------------------------------------
class UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses a key given twice in one mapping (PyYAML keeps the last silently)."""

    def construct_mapping(self, node, deep=False):
        seen: set = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            try:
                duplicate = key in seen
                seen.add(key)
            except TypeError:  # an unhashable key: the base class reports it
                continue
            if duplicate:
                raise yaml.constructor.ConstructorError(None, None, f"key {key!r} is given twice", key_node.start_mark)
        return super().construct_mapping(node, deep=deep)


#: Largest YAML file imarker reads, bytes: PyYAML parses ~100 KB/s (a 2.4 MB map of 100k members
#: took 29 s to parse); the largest legitimate file, a 4096-member map, is about 0.5 MB.
MAX_YAML_BYTES = 2**20


def load_yaml_file(path: str | Path, what: str) -> Any:
    """The parsed YAML document of the file ``path``: the one way imarker reads a YAML file.

    UTF-8 only, nesting bounded (:func:`load_yaml`), a key given twice in one mapping refused.
    Raises ImarkerError ``"<what> <path> ..."`` for a missing or unreadable file, bytes that are
    not UTF-8, or a YAML error (one line with its position).
    """
    p = Path(path)
    if not p.is_file():
        raise ImarkerError(f"{what} {p} not found")
    try:
        size = p.stat().st_size
        if size > MAX_YAML_BYTES:
            raise ImarkerError(f"{what} {p} is {size / 2**20:.1f} MB; imarker reads YAML files of at most "
                               f"{MAX_YAML_BYTES // 2**20} MB")
        text = p.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ImarkerError(f"{what} {p} cannot be read: {_reason(exc)}") from None
    except UnicodeDecodeError as exc:
        raise ImarkerError(f"{what} {p} is not UTF-8 text (byte {exc.start}); save it as UTF-8 YAML") from None
    try:
        return load_yaml(text, UniqueKeyLoader)
    except yaml.YAMLError as exc:
        raise ImarkerError(f"{what} {p} is not valid YAML: {yaml_problem(exc)}") from None
    except ImarkerError as exc:
        raise ImarkerError(f"{what} {p}: {exc}") from None


#: Largest image imarker decodes, pixels (134 MP, a 400 MB BGR frame), whatever the format: read
#: from the header before decoding (PNG, JPEG, BMP, TIFF, WebP, GIF, PNM/PAM/PFM, Sun raster,
#: Radiance HDR); for other formats OpenCV's own cap (``OPENCV_IO_MAX_IMAGE_PIXELS``, which
#: ``import imarker`` sets to this value) refuses it before the pixels are allocated. A 1 KB RLE8
#: BMP claiming 20000x20000 px decoded to 1.6 GB without it.
MAX_IMAGE_PIXELS = 2**27


def _u(b: bytes, at: int, n: int, order: str) -> int:
    return int.from_bytes(b[at:at + n], order)  # type: ignore[arg-type]


def _jpeg_size(b: bytes) -> tuple[int, int] | None:
    i = 2
    while i + 9 < len(b):
        if b[i] != 0xFF:
            return None
        marker = b[i + 1]
        if marker in (0xD8, 0x01, 0xFF) or 0xD0 <= marker <= 0xD7:
            i += 1 if marker == 0xFF else 2
            continue
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            return _u(b, i + 7, 2, "big"), _u(b, i + 5, 2, "big")
        i += 2 + _u(b, i + 2, 2, "big")
    return None


def _tiff_size(b: bytes) -> tuple[int, int] | None:
    order = "little" if b[:2] == b"II" else "big"
    ifd = _u(b, 4, 4, order)
    if ifd + 2 > len(b):
        return None
    n = _u(b, ifd, 2, order)
    size: dict[int, int] = {}
    for k in range(min(n, 512)):
        e = ifd + 2 + 12 * k
        if e + 12 > len(b):
            break
        tag, typ = _u(b, e, 2, order), _u(b, e + 2, 2, order)
        if tag in (256, 257):
            size[tag] = _u(b, e + 8, 2, order) if typ == 3 else _u(b, e + 8, 4, order)
    return (size[256], size[257]) if len(size) == 2 else None


def _webp_size(b: bytes) -> tuple[int, int] | None:
    kind = b[12:16]
    if kind == b"VP8 " and len(b) >= 30:
        return _u(b, 26, 2, "little") & 0x3FFF, _u(b, 28, 2, "little") & 0x3FFF
    if kind == b"VP8L" and len(b) >= 25:
        bits = _u(b, 21, 4, "little")
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if kind == b"VP8X" and len(b) >= 30:
        return _u(b, 24, 3, "little") + 1, _u(b, 27, 3, "little") + 1
    return None


def _pnm_size(b: bytes) -> tuple[int, int] | None:
    text = b[:4096].decode("latin-1")
    if text[:2] == "P7":  # PAM: WIDTH and HEIGHT lines
        fields = dict(line.split(None, 1) for line in text.splitlines()[1:40] if len(line.split(None, 1)) == 2)
        try:
            return int(fields["WIDTH"]), int(fields["HEIGHT"])
        except (KeyError, ValueError):
            return None
    words = []
    for line in text[2:].splitlines()[:40]:
        words += line.split("#", 1)[0].split()
        if len(words) >= 2:
            try:
                return abs(int(words[0])), abs(int(words[1]))
            except ValueError:
                return None
    return None


def _hdr_size(b: bytes) -> tuple[int, int] | None:
    for line in b[:4096].decode("latin-1").splitlines()[1:40]:
        parts = line.split()
        if len(parts) == 4 and parts[0][1:] in ("Y", "X") and parts[2][1:] in ("X", "Y"):
            try:
                return int(parts[3]), int(parts[1])
            except ValueError:
                return None
    return None


def image_header_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) an encoded image's header claims, None for a format not read here."""
    b = bytes(data[:65536])
    if b[:8] == b"\x89PNG\r\n\x1a\n" and len(b) >= 24 and b[12:16] == b"IHDR":
        return _u(b, 16, 4, "big"), _u(b, 20, 4, "big")
    if b[:2] == b"\xff\xd8":
        return _jpeg_size(b)
    if b[:2] == b"BM" and len(b) >= 26:
        if _u(b, 14, 4, "little") == 12:  # OS/2 BITMAPCOREHEADER
            return _u(b, 18, 2, "little"), _u(b, 20, 2, "little")
        return abs(int.from_bytes(b[18:22], "little", signed=True)), abs(int.from_bytes(b[22:26], "little", signed=True))
    if b[:4] in (b"II*\0", b"MM\0*") and len(b) >= 8:
        return _tiff_size(b)
    if b[:4] == b"RIFF" and b[8:12] == b"WEBP":
        return _webp_size(b)
    if b[:4] in (b"GIF8",) and len(b) >= 10:
        return _u(b, 6, 2, "little"), _u(b, 8, 2, "little")
    if len(b) >= 3 and b[0:1] == b"P" and b[1:2] in b"1234567Ff":
        return _pnm_size(b)
    if b[:4] == b"\x59\xa6\x6a\x95" and len(b) >= 12:
        return _u(b, 4, 4, "big"), _u(b, 8, 4, "big")
    if b[:2] == b"#?":
        return _hdr_size(b)
    return None


def decode_image(data: Any, what: str) -> Any:
    """Decode an encoded image (bytes or a uint8 array) with ``cv2.imdecode(IMREAD_UNCHANGED)``.

    The size its header claims is checked against :data:`MAX_IMAGE_PIXELS` before anything is
    decoded. Raises ImarkerError naming ``what`` for an image claiming more pixels, an image
    OpenCV refuses, or bytes that are no image; never returns None.
    """
    import cv2
    import numpy as np

    buf = np.frombuffer(data, dtype=np.uint8) if isinstance(data, (bytes, bytearray, memoryview)) else np.asarray(data, np.uint8)
    size = image_header_size(buf[:65536].tobytes())
    if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS:
        raise ImarkerError(f"{what} claims {size[0]}x{size[1]} px, more than the {MAX_IMAGE_PIXELS // 2**20} MP imarker "
                           "reads; downscale it first")
    try:
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    except (cv2.error, MemoryError) as exc:
        raise ImarkerError(f"{what} could not be decoded: {' '.join(str(getattr(exc, 'err', None) or exc).split())}") from None
    if img is None or img.size == 0:
        raise ImarkerError(f"{what} is not a readable image (PNG, JPEG, BMP, TIFF, ...): it could not be decoded")
    return img
