"""The ArUco and AprilTag dictionaries: OpenCV's predefined ones and custom dictionary files.

Names are case-insensitive, with or without ``DICT_``: ``4x4_50``, ``DICT_6X6_250``,
``aruco_mip_36h12``, ``apriltag_36h11`` all work; an unknown name lists the valid ones. A custom
dictionary is a YAML file in OpenCV's own format (``cv2.aruco.Dictionary.writeDictionary``,
the ArUco tutorial's ``tutorial_dict.yml``): ``nmarkers``, ``markersize``, ``maxCorrectionBits``
and one ``marker_<i>`` string of markersize squared bits (``1`` = white, row by row) per marker
(``maxCorrectionBits`` may be left out: 0, as OpenCV reads it). A file is named by a path ending
in ``.yml`` or ``.yaml``; its canonical name is the absolute path. Several dictionaries are one
comma-separated string (:func:`split_dictionaries`).
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from .types import ImarkerError

__all__ = ["dictionary_names", "resolve_dictionary_name", "resolve_dictionaries", "split_dictionaries", "get_dictionary",
           "read_dictionary_file", "write_dictionary_file", "is_dictionary_file", "dictionary_label", "uniform_code_ids"]

#: endings that make a dictionary entry a custom dictionary file
DICTIONARY_FILE_SUFFIXES = (".yml", ".yaml")


@lru_cache(maxsize=1)
def _table() -> dict[str, str]:
    table: dict[str, str] = {}
    for attr in dir(cv2.aruco):
        if attr.startswith("DICT_"):
            table.setdefault(attr.upper(), attr)
    return table


def dictionary_names() -> list[str]:
    """Canonical names (``DICT_...``, upper case) of every predefined dictionary."""
    return sorted(_table())


def is_dictionary_file(name: str) -> bool:
    """True when ``name`` names a custom dictionary file (it ends in ``.yml`` or ``.yaml``)."""
    return isinstance(name, str) and name.strip().lower().endswith(DICTIONARY_FILE_SUFFIXES)


def resolve_dictionary_name(name: str) -> str:
    """Canonical name for ``name``: ``DICT_...`` for a predefined dictionary, the absolute path
    for a custom dictionary file (read and checked here).

    Raises
    ------
    ImarkerError
        If no predefined dictionary has that name (the message lists the valid ones), or the
        custom dictionary file cannot be read or is malformed (the message names the file).
    """
    if not isinstance(name, str) or not name.strip():
        raise ImarkerError(f"dictionary must be a non-empty name such as 4x4_50, got {name!r}")
    if is_dictionary_file(name):
        path = str(Path(os.path.expanduser(name.strip())).resolve())
        read_dictionary_file(path)
        return path
    key = name.strip().upper().replace("-", "_")
    if not key.startswith("DICT_"):
        key = "DICT_" + key
    if key not in _table():
        valid = ", ".join(n[5:].lower() for n in dictionary_names())
        raise ImarkerError(f"unknown dictionary {name!r}; valid names (case-insensitive, DICT_ optional): {valid}")
    return key


def split_dictionaries(value) -> list[str]:
    """The entries of a ``marker.dictionary`` value: a name, a comma-separated string of names
    and files, or a list of them (entries stripped, not resolved)."""
    items = [value] if isinstance(value, str) else list(value) if isinstance(value, (list, tuple)) else None
    if items is None or not all(isinstance(v, str) for v in items):
        raise ImarkerError(f"dictionary must be a name, a file, or a list of them (e.g. [4x4_50, apriltag_36h11]), got {value!r}")
    return [part.strip() for v in items for part in v.split(",")]


def resolve_dictionaries(value) -> tuple[str, ...]:
    """The canonical names (:func:`resolve_dictionary_name`) of every entry of ``value`` (a name,
    a comma-separated string, or a list), in order.

    Raises
    ------
    ImarkerError
        For an empty list, an unknown name, a bad file, or an entry given twice.
    """
    names = [resolve_dictionary_name(v) for v in split_dictionaries(value)]
    if not names:
        raise ImarkerError("dictionary must name at least one dictionary, e.g. 4x4_50")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ImarkerError(f"dictionary lists {', '.join(twice)} twice; name each dictionary once")
    return tuple(names)


def dictionary_label(name: str) -> str:
    """A short name for output: ``DICT_4X4_50`` -> ``4X4_50``; a custom file -> its file name."""
    return os.path.basename(name) if is_dictionary_file(name) else name[5:] if name.startswith("DICT_") else name


def get_dictionary(name: str) -> cv2.aruco.Dictionary:
    """The OpenCV dictionary object for ``name`` (any accepted spelling, or a dictionary file)."""
    if is_dictionary_file(name):
        return read_dictionary_file(name)
    return _predefined(resolve_dictionary_name(name))


@lru_cache(maxsize=None)
def _predefined(key: str) -> cv2.aruco.Dictionary:
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, _table()[key]))


def read_dictionary_file(path: str | Path) -> cv2.aruco.Dictionary:
    """The custom dictionary in ``path`` (OpenCV's YAML format, see the module docstring); read
    again when the file changes.

    Raises
    ------
    ImarkerError
        Naming the file: it cannot be read, is not YAML, lacks a field, or a marker string has the
        wrong length or characters other than 0 and 1.
    """
    p = Path(os.path.expanduser(str(path)))
    try:
        st = p.stat()
    except OSError as exc:
        raise ImarkerError(f"dictionary file {p}: {exc.strerror or exc}; give the path of an OpenCV dictionary YAML") from None
    return _read_file(str(p.resolve()), st.st_mtime_ns, st.st_size)


@lru_cache(maxsize=16)
def _read_file(path: str, mtime_ns: int, size: int) -> cv2.aruco.Dictionary:
    import yaml

    from .fileio import MAX_YAML_BYTES, UniqueKeyLoader, load_yaml, yaml_problem

    # (fileio.load_yaml_file's rules: size cap, UTF-8, bounded nesting, no key twice; read here
    # because OpenCV's FileStorage writes a "%YAML:1.0" (older) or "%YAML 1.2" directive PyYAML refuses)
    hint = "write it with cv2.aruco.Dictionary.writeDictionary (nmarkers, markersize, maxCorrectionBits, marker_0, ...)"
    if size > MAX_YAML_BYTES:
        raise ImarkerError(f"dictionary file {path} is {size / 2**20:.1f} MB; imarker reads YAML files of at most "
                           f"{MAX_YAML_BYTES // 2**20} MB")
    try:
        text = Path(path).read_bytes().decode("utf-8")
    except OSError as exc:
        raise ImarkerError(f"dictionary file {path}: cannot read it ({exc.strerror or exc}); {hint}") from None
    except UnicodeDecodeError as exc:
        raise ImarkerError(f"dictionary file {path} is not UTF-8 text (byte {exc.start}); {hint}") from None
    lines = text.splitlines()
    if lines and lines[0].startswith("%YAML"):
        text = "\n".join(lines[1:])
    try:
        doc = load_yaml(text, UniqueKeyLoader)
    except ImarkerError as exc:
        raise ImarkerError(f"dictionary file {path}: {exc}") from None
    except yaml.YAMLError as exc:
        raise ImarkerError(f"dictionary file {path}: not YAML ({yaml_problem(exc)}); {hint}") from None
    if not isinstance(doc, dict):
        raise ImarkerError(f"dictionary file {path}: expected a mapping of nmarkers, markersize, ...; {hint}")
    # maxCorrectionBits may be left out (the ArUco tutorial's tutorial_dict.yml): 0, as OpenCV reads it
    for key, least in (("nmarkers", 1), ("markersize", 1), ("maxCorrectionBits", 0)):
        v = doc.setdefault(key, 0) if key == "maxCorrectionBits" else doc.get(key)
        if not isinstance(v, int) or isinstance(v, bool) or v < least:
            raise ImarkerError(f"dictionary file {path}: {key} must be an integer >= {least}, got {v!r}; {hint}")
    n, m = doc["nmarkers"], doc["markersize"]
    if not 2 <= m <= 16:
        raise ImarkerError(f"dictionary file {path}: markersize must be 2-16 cells, got {m}")
    rows = []
    for i in range(n):
        code = doc.get(f"marker_{i}")
        if isinstance(code, int) and not isinstance(code, bool):
            code = str(code).zfill(m * m)  # an unquoted bit string reads as an integer
        if not isinstance(code, str) or len(code) != m * m or set(code) - {"0", "1"}:
            raise ImarkerError(f"dictionary file {path}: marker_{i} must be a string of {m * m} bits (0/1), got {code!r}; {hint}")
        bits = np.frombuffer(code.encode(), np.uint8).reshape(m, m) - ord("0")
        rows.append(cv2.aruco.Dictionary.getByteListFromBits(bits.astype(np.uint8)))
    return cv2.aruco.Dictionary(np.concatenate(rows), m, int(doc["maxCorrectionBits"]))


def write_dictionary_file(path: str | Path, dictionary: cv2.aruco.Dictionary) -> Path:
    """Write ``dictionary`` to ``path`` in OpenCV's YAML format (what :func:`read_dictionary_file`
    and ``cv2.aruco.Dictionary.readDictionary`` read); the path written."""
    from .fileio import write_text

    m = int(dictionary.markerSize)
    lines = [f"nmarkers: {len(dictionary.bytesList)}", f"markersize: {m}", f"maxCorrectionBits: {int(dictionary.maxCorrectionBits)}"]
    for i in range(len(dictionary.bytesList)):
        bits = cv2.aruco.Dictionary.getBitsFromByteList(dictionary.bytesList[i : i + 1], m)
        lines.append(f'marker_{i}: "{"".join(str(int(b)) for b in bits.ravel())}"')
    return write_text(path, "%YAML:1.0\n---\n" + "\n".join(lines) + "\n")


def uniform_code_ids(name: str) -> frozenset[int]:
    """Ids whose inner code has no 2-D structure: (almost) all bits equal, or every row (or
    every column) identical.

    Such codes are what blobs and stripes in a noisy binary mask decode as (ARUCO_ORIGINAL ids
    0, 341, 682 and 1023, whose rows are all alike, are the classic case), so recognition rejects
    them unless the user lists them explicitly in ``marker.ids``.
    """
    d = get_dictionary(name)
    return _uniform(d.bytesList.tobytes(), d.bytesList.shape, int(d.markerSize))


@lru_cache(maxsize=32)
def _uniform(data: bytes, shape: tuple, n: int) -> frozenset[int]:
    byte_list = np.frombuffer(data, np.uint8).reshape(shape)
    out = set()
    for marker_id in range(byte_list.shape[0]):
        bits = cv2.aruco.Dictionary_getBitsFromByteList(byte_list[marker_id : marker_id + 1], n)
        ones = int(np.count_nonzero(bits))
        same_rows = bool((bits == bits[0:1, :]).all())
        same_cols = bool((bits == bits[:, 0:1]).all())
        if ones <= 1 or ones >= n * n - 1 or same_rows or same_cols:
            out.add(marker_id)
    return frozenset(out)
