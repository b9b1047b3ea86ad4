"""Unit tests of imarker.dictionaries: name spellings, unknown names, uniform-code ids."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from imarker.dictionaries import dictionary_names, get_dictionary, resolve_dictionary_name, uniform_code_ids
from imarker.types import ImarkerError


def test_dictionary_names_are_canonical_and_include_aruco_and_apriltag():
    names = dictionary_names()
    assert names == sorted(names)
    assert all(n.startswith("DICT_") and n == n.upper() for n in names)
    for n in ("DICT_4X4_50", "DICT_6X6_250", "DICT_ARUCO_ORIGINAL", "DICT_ARUCO_MIP_36H12", "DICT_APRILTAG_36H11"):
        assert n in names


@pytest.mark.parametrize(
    "spelling, canonical",
    [
        ("4x4_50", "DICT_4X4_50"),
        ("DICT_4X4_50", "DICT_4X4_50"),
        ("dict_4x4_50", "DICT_4X4_50"),
        (" 6X6_250 ", "DICT_6X6_250"),
        ("aruco_mip_36h12", "DICT_ARUCO_MIP_36H12"),
        ("apriltag_36h11", "DICT_APRILTAG_36H11"),
        ("apriltag-36h11", "DICT_APRILTAG_36H11"),
        ("ARUCO_ORIGINAL", "DICT_ARUCO_ORIGINAL"),
    ],
)
def test_resolve_dictionary_name_accepts_every_spelling(spelling, canonical):
    assert resolve_dictionary_name(spelling) == canonical


def test_unknown_dictionary_lists_valid_names():
    with pytest.raises(ImarkerError, match=r"unknown dictionary '5x5_42'; valid names .*4x4_50.*apriltag_36h11.*aruco_original"):
        resolve_dictionary_name("5x5_42")


@pytest.mark.parametrize("bad", ["", "   ", None, 42])
def test_empty_or_non_string_dictionary_name_is_rejected(bad):
    with pytest.raises(ImarkerError, match="dictionary must be a non-empty name"):
        resolve_dictionary_name(bad)


def test_get_dictionary_returns_the_opencv_dictionary_for_any_spelling():
    a = get_dictionary("apriltag_36h11")
    b = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    assert a.markerSize == b.markerSize == 6
    np.testing.assert_array_equal(a.bytesList, b.bytesList)
    assert get_dictionary("4x4_50").bytesList.shape[0] == 50


def test_get_dictionary_unknown_name():
    with pytest.raises(ImarkerError, match="unknown dictionary"):
        get_dictionary("nope")


def test_uniform_code_ids_of_aruco_original_are_the_row_uniform_codes():
    assert uniform_code_ids("ARUCO_ORIGINAL") == frozenset({0, 341, 682, 1023})


def test_uniform_code_ids_match_a_direct_bit_check():
    # ground truth from the rendered marker image: cells of a row (or column) all equal
    d = get_dictionary("DICT_ARUCO_ORIGINAL")
    n = d.markerSize
    for marker_id in (0, 1, 7, 341, 682, 1023):
        img = cv2.aruco.generateImageMarker(d, marker_id, (n + 2) * 10)
        bits = img[15::10, 15::10][:n, :n] > 127
        uniform = bool((bits == bits[0:1]).all() or (bits == bits[:, 0:1]).all())
        assert (marker_id in uniform_code_ids("DICT_ARUCO_ORIGINAL")) == uniform, marker_id


def test_uniform_code_ids_is_empty_for_well_designed_dictionaries():
    assert uniform_code_ids("4x4_50") == frozenset()
    assert uniform_code_ids("apriltag_36h11") == frozenset()


def test_uniform_code_ids_unknown_name():
    with pytest.raises(ImarkerError, match="unknown dictionary"):
        uniform_code_ids("DICT_9X9_1")
