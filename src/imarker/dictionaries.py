"""Names of the ArUco and AprilTag dictionaries OpenCV predefines.

Names are case-insensitive, with or without ``DICT_``: ``4x4_50``, ``DICT_6X6_250``,
``aruco_mip_36h12``, ``apriltag_36h11`` all work; an unknown name lists the valid ones.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from .types import ImarkerError

__all__ = ["dictionary_names", "resolve_dictionary_name", "get_dictionary", "uniform_code_ids"]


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


def resolve_dictionary_name(name: str) -> str:
    """Canonical ``DICT_...`` name for ``name``.

    Raises
    ------
    ImarkerError
        If no predefined dictionary has that name; the message lists the valid ones.
    """
    if not isinstance(name, str) or not name.strip():
        raise ImarkerError(f"dictionary must be a non-empty name such as 4x4_50, got {name!r}")
    key = name.strip().upper().replace("-", "_")
    if not key.startswith("DICT_"):
        key = "DICT_" + key
    if key not in _table():
        valid = ", ".join(n[5:].lower() for n in dictionary_names())
        raise ImarkerError(f"unknown dictionary {name!r}; valid names (case-insensitive, DICT_ optional): {valid}")
    return key


@lru_cache(maxsize=None)
def get_dictionary(name: str) -> cv2.aruco.Dictionary:
    """The OpenCV dictionary object for ``name`` (any accepted spelling)."""
    key = resolve_dictionary_name(name)
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, _table()[key]))


@lru_cache(maxsize=None)
def uniform_code_ids(name: str) -> frozenset[int]:
    """Ids whose inner code has no 2-D structure: (almost) all bits equal, or every row (or
    every column) identical.

    Such codes are what blobs and stripes in a noisy binary mask decode as (ARUCO_ORIGINAL ids
    0, 341, 682 and 1023, whose rows are all alike, are the classic case), so recognition rejects
    them unless the user lists them explicitly in ``marker.ids``.
    """
    d = get_dictionary(name)
    n = d.markerSize
    out = set()
    for marker_id in range(d.bytesList.shape[0]):
        bits = cv2.aruco.Dictionary_getBitsFromByteList(d.bytesList[marker_id : marker_id + 1], n)
        ones = int(np.count_nonzero(bits))
        same_rows = bool((bits == bits[0:1, :]).all())
        same_cols = bool((bits == bits[:, 0:1]).all())
        if ones <= 1 or ones >= n * n - 1 or same_rows or same_cols:
            out.add(marker_id)
    return frozenset(out)
