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


def _tutorial_style_file(path, dictionary, with_correction_bits=True):
    """A dictionary YAML as the ArUco tutorial's tutorial_dict.yml is written ("%YAML:1.0", no
    maxCorrectionBits when asked)."""
    m = dictionary.markerSize
    lines = ["%YAML:1.0", f"nmarkers: {len(dictionary.bytesList)}", f"markersize: {m}"]
    if with_correction_bits:
        lines.append(f"maxCorrectionBits: {dictionary.maxCorrectionBits}")
    for i in range(len(dictionary.bytesList)):
        bits = cv2.aruco.Dictionary.getBitsFromByteList(dictionary.bytesList[i : i + 1], m)
        lines.append(f'marker_{i}: "{"".join(str(int(b)) for b in bits.ravel())}"')
    path.write_text("\n".join(lines) + "\n")
    return path


def test_custom_dictionary_file_reads_as_opencv_reads_it(tmp_path):
    from imarker.dictionaries import write_dictionary_file

    custom = cv2.aruco.extendDictionary(35, 6, randomSeed=7)
    for path in (_tutorial_style_file(tmp_path / "tutorial_dict.yml", custom, with_correction_bits=False),
                 write_dictionary_file(tmp_path / "written.yaml", custom)):
        ours = get_dictionary(str(path))
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        theirs = cv2.aruco.Dictionary()
        assert theirs.readDictionary(fs.root())
        np.testing.assert_array_equal(ours.bytesList, theirs.bytesList)
        np.testing.assert_array_equal(ours.bytesList, custom.bytesList)
        assert ours.markerSize == theirs.markerSize == 6 and ours.maxCorrectionBits == theirs.maxCorrectionBits
        assert resolve_dictionary_name(str(path)) == str(path.resolve())


@pytest.mark.parametrize(
    "text, match",
    [
        ("nmarkers: [\n", "not YAML"),
        ("- 1\n- 2\n", "expected a mapping"),
        ("markersize: 4\nmarker_0: '0000000000000000'\n", "nmarkers must be an integer >= 1"),
        ("nmarkers: 1\nmarkersize: 4\nmarker_0: '0101'\n", "marker_0 must be a string of 16 bits"),
        ("nmarkers: 2\nmarkersize: 3\nmarker_0: '010101010'\n", "marker_1 must be a string of 9 bits"),
        ("nmarkers: 1\nmarkersize: 3\nmaxCorrectionBits: -1\nmarker_0: '010101010'\n", "maxCorrectionBits must be an integer >= 0"),
    ],
)
def test_bad_custom_dictionary_file_is_refused_naming_the_file_and_the_fix(tmp_path, text, match):
    path = tmp_path / "bad.yml"
    path.write_text(text)
    with pytest.raises(ImarkerError, match=f"dictionary file .*bad.yml: {match}"):
        resolve_dictionary_name(str(path))


def test_missing_custom_dictionary_file_is_refused(tmp_path):
    with pytest.raises(ImarkerError, match="dictionary file .*absent.yml: No such file"):
        resolve_dictionary_name(str(tmp_path / "absent.yml"))


def test_marker_dictionary_takes_a_list_a_comma_separated_string_and_files(tmp_path):
    from imarker.config import MarkerParams, PipelineConfig

    path = _tutorial_style_file(tmp_path / "tutorial_dict.yml", cv2.aruco.extendDictionary(10, 5, randomSeed=1))
    a = MarkerParams(dictionary=["4x4_50", "apriltag_36h11", str(path)])
    b = MarkerParams(dictionary=f"4x4_50, apriltag_36h11,{path}")
    assert a == b and a.dictionaries == ("DICT_4X4_50", "DICT_APRILTAG_36H11", str(path.resolve()))
    assert MarkerParams(dictionary="aruco_original").dictionaries == ("DICT_ARUCO_ORIGINAL",)
    with pytest.raises(ValueError, match="DICT_4X4_50 twice"):
        MarkerParams(dictionary=["4x4_50", "DICT_4X4_50"])
    with pytest.raises(ValueError, match="at least one dictionary|non-empty name"):
        MarkerParams(dictionary=[])
    with pytest.raises(ValueError, match="stream.tracking follows the markers of one dictionary"):
        PipelineConfig(marker=a, stream={"tracking": True})


def test_direct_reads_of_several_dictionaries_share_one_random_match_bound():
    from imarker.config import RecognitionParams
    from imarker.recognition.decode import random_match, direct_read_bits

    r = RecognitionParams().escalation
    names = ["DICT_ARUCO_ORIGINAL", "DICT_5X5_1000", "DICT_APRILTAG_36H11", "DICT_7X7_50", "DICT_4X4_50"]
    ds = [get_dictionary(n) for n in names]
    bits = direct_read_bits(ds, r.max_correction_rate, r.max_random_match)
    assert sum(random_match(d, b) for d, b in zip(ds, bits)) <= r.max_random_match
    alone = [direct_read_bits([d], r.max_correction_rate, r.max_random_match)[0] for d in ds]
    assert all(b <= a for a, b in zip(alone, bits)) and bits != alone  # each gets at most what it gets alone
    # ARUCO_ORIGINAL (1.22e-4) and 5X5_1000 (1.19e-4) cannot both read exactly: the cheaper one does
    assert (bits[0], bits[1]) == (-1, 0) and bits[2] >= 0 and bits[3] >= 0
    assert direct_read_bits(ds[:1], r.max_correction_rate, r.max_random_match) == alone[:1]
