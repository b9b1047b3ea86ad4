"""Per-marker decode confidence (Detection.hamming, Detection.margin) on rendered markers with known cells."""

from __future__ import annotations

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest
import scenes as S

from imarker.config import PipelineConfig, with_overrides
from imarker.dictionaries import get_dictionary
from imarker.pipeline import Pipeline
from imarker.recognition import MarkerDetector, decode_confidence, read_codes
from imarker.types import Detection, Frame, ImarkerError

DICT = "DICT_APRILTAG_36h11"  # corrects up to 5 bits (ARUCO_ORIGINAL: none at OpenCV's rate)
MARKER = with_overrides(PipelineConfig(), {"marker.dictionary": DICT}).marker


def _grey(img: np.ndarray) -> np.ndarray:
    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def _paint_cell(grey: np.ndarray, corners: np.ndarray, row: int, col: int, value: int) -> np.ndarray:
    """``grey`` with marker cell (row, col) (0 = border ring) filled with ``value`` through the quad's homography."""
    n = get_dictionary(DICT).markerSize + 2
    h = cv2.getPerspectiveTransform(np.float32([[0, 0], [n, 0], [n, n], [0, n]]), np.float32(corners))
    cell = np.float32([[[col, row], [col + 1, row], [col + 1, row + 1], [col, row + 1]]])
    poly = cv2.perspectiveTransform(cell, h).reshape(4, 2)
    out = grey.copy()
    cv2.fillConvexPoly(out, np.rint(poly * 16).astype(np.int32), int(value), lineType=cv2.LINE_AA, shift=4)
    return out


def _code(marker_id: int) -> np.ndarray:
    d = get_dictionary(DICT)
    return cv2.aruco.Dictionary.getBitsFromByteList(d.bytesList[marker_id : marker_id + 1], d.markerSize)


@pytest.mark.parametrize("mode,scene", [("printed", S.printed_scene), ("masking", S.masking_scene), ("thresholding", S.uv_scene)])
def test_every_detection_of_a_clean_marker_reads_zero_bit_errors_with_a_high_margin(mode, scene):
    for angle in (0, 50):
        img, truth = scene(distance=0.5, angle=angle, seed=4)
        (d,) = Pipeline(with_overrides(PipelineConfig(), {"mode": mode})).process(Frame(img)).detections
        assert d.id == truth.id and d.hamming == 0 and d.margin > 0.7, (mode, angle, d.hamming, d.margin)
        line = json.loads(json.dumps(d.to_dict()))
        assert line["hamming"] == 0 and line["margin"] == pytest.approx(d.margin, abs=1e-4)


def test_mirrored_and_inverted_markers_score_like_plain_ones():
    # (36h11: ARUCO_ORIGINAL 7 would read as its mirror twin 832, see test_recognition)
    img, truth = S.printed_scene(dictionary=DICT, distance=0.45, angle=20, seed=5)
    grey = _grey(img)
    mirrored = cv2.flip(grey, 1)
    det = MarkerDetector(with_overrides(PipelineConfig(), {"marker.dictionary": DICT, "marker.allow_mirrored": True}).marker,
                         binary_input=False)
    (m,) = det.detect(mirrored)
    assert m.mirrored and m.id == truth.id and m.hamming == 0 and m.margin > 0.7
    (inv,) = MarkerDetector(det.marker.model_copy(update={"allow_mirrored": False}), binary_input=False).detect(255 - grey)
    assert inv.inverted and inv.hamming == 0 and inv.margin > 0.7


def test_damaged_cells_raise_hamming_and_lower_the_margin():
    img, truth = S.printed_scene(dictionary=DICT, distance=0.4, angle=15, seed=6)
    grey = _grey(img)
    (clean,) = MarkerDetector(MARKER, binary_input=False).detect(grey)
    code = _code(truth.id)
    white, black = [tuple(int(v) + 1 for v in np.argwhere(code == b)[0]) for b in (1, 0)]  # inner cells, ring = 0
    # one white cell painted black, then a black cell painted white too: 1 and 2 bit errors, no margin
    one = _paint_cell(grey, truth.corners, *white, 0)
    two = _paint_cell(one, truth.corners, *black, 255)
    (d1,), (d2,) = (decode_confidence(g, [replace(clean, hamming=-1, margin=-1.0)]) for g in (one, two))
    assert (d1.hamming, d2.hamming) == (1, 2) and d1.margin == 0.0 == d2.margin
    # a white cell greyed most of the way to black: still read right, with a small margin
    n = code.shape[0] + 2
    h = cv2.getPerspectiveTransform(np.float32([[0, 0], [n, 0], [n, n], [0, n]]), np.float32(truth.corners))
    lo, hi = (float(grey[y, x]) for x, y in np.rint(cv2.perspectiveTransform(
        np.float32([[[black[1] + 0.5, black[0] + 0.5], [white[1] + 0.5, white[0] + 0.5]]]), h)[0]).astype(int))
    faint = _paint_cell(grey, truth.corners, *white, int(lo + 0.7 * (hi - lo)))  # margin about (0.7 - 0.5) / 0.5
    (d3,) = decode_confidence(faint, [clean])
    assert d3.hamming == 0 and 0.2 < d3.margin < 0.6 < clean.margin, (d3.margin, clean.margin)
    # OpenCV's read corrects the painted bit and reports the same id: the hamming shows it
    (found,) = MarkerDetector(MARKER, binary_input=False).detect(one)
    assert found.id == truth.id and found.hamming == 1 and found.margin == 0.0


def test_decode_confidence_refuses_bad_input_and_passes_empty_lists():
    corners = np.float32([[10, 10], [40, 10], [40, 40], [10, 40]])
    grey = np.zeros((60, 60), np.uint8)
    assert decode_confidence(grey, []) == []
    with pytest.raises(ImarkerError, match="grey must be"):
        decode_confidence(grey.astype(np.float32), [Detection(1, corners, DICT)])
    with pytest.raises(ImarkerError, match="grey must be"):
        decode_confidence(np.zeros((60, 60, 3), np.uint8), [Detection(1, corners, DICT)])
    with pytest.raises(ImarkerError, match="marker id 5000 is not in DICT_APRILTAG_36h11"):
        decode_confidence(grey, [Detection(5000, corners, DICT)])
    with pytest.raises(ImarkerError, match=r"corners must be \(4, 2\)"):
        decode_confidence(grey, [Detection(1, corners[:3], DICT)])
    # a flat patch: no contrast, no bit reads either way, no margin
    (flat,) = decode_confidence(grey, [Detection(1, corners, DICT)])
    assert flat.hamming == _code(1).size and flat.margin == 0.0


def test_read_codes_confirms_the_rendered_id_and_counts_the_bits_of_another():
    img, truth = S.printed_scene(dictionary=DICT, distance=0.45, angle=25, seed=7)
    grey = _grey(img)
    other = (truth.id + 1) % 500
    read = read_codes(grey, np.stack([truth.corners, truth.corners]), DICT, [truth.id, other])
    assert read.border_errors.tolist() == [0, 0]
    # the code errors against another id are the Hamming distance of the two codes at rotation 0
    assert read.code_errors.tolist() == [0, int((_code(truth.id) != _code(other)).sum())]
    assert read.hamming[0] == 0 and read.margin[0] > 0.7 and read.hamming[1] == read.code_errors[1]
    # one painted cell: one code error, seen by the identity rule and the confidence alike
    code = _code(truth.id)
    white = tuple(int(v) + 1 for v in np.argwhere(code == 1)[0])
    one = read_codes(_paint_cell(grey, truth.corners, *white, 0), truth.corners[None], DICT, [truth.id])
    assert (one.code_errors[0], one.hamming[0], one.margin[0]) == (1, 1, 0.0)


def test_read_codes_refuses_bad_input_and_reads_no_quads_as_empty():
    corners = np.float32([[10, 10], [40, 10], [40, 40], [10, 40]])[None]
    grey = np.zeros((60, 60), np.uint8)
    empty = read_codes(grey, np.zeros((0, 4, 2)), DICT, [])
    assert all(len(a) == 0 for a in empty)
    with pytest.raises(ImarkerError, match="grey must be"):
        read_codes(grey[..., None].repeat(3, 2), corners, DICT, [1])
    with pytest.raises(ImarkerError, match=r"quads must be \(K, 4, 2\)"):
        read_codes(grey, corners[0], DICT, [1])
    with pytest.raises(ImarkerError, match="one id per quad: 2 ids for 1 quads"):
        read_codes(grey, corners, DICT, [1, 2])
    with pytest.raises(ImarkerError, match="marker id 5000 is not in DICT_APRILTAG_36h11"):
        read_codes(grey, corners, DICT, [5000])
