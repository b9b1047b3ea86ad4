"""Unit tests of imarker.recognition: polarity, mirroring, small markers, uniform codes, dictionaries."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import scenes

from imarker.config import MarkerParams, RecognitionParams
from imarker.recognition import (
    Candidates,
    MarkerDetector,
    deduplicate,
    detect_markers,
    refine_corners_by_edges,
)
from imarker.recognition.candidates import foreground_box
from imarker.types import Detection, ImarkerError


def _binary(img) -> np.ndarray:
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
    return cv2.threshold(g, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)[1]


def _flip_corners(c: np.ndarray) -> np.ndarray:
    out = np.asarray(c, np.float64).copy()
    out[:, 0] = (scenes.W - 1) - out[:, 0]
    return out


@pytest.fixture(scope="module")
def scene():
    img, truth = scenes.printed_scene(marker_id=7, angle=25.0, roll=10.0)
    return _binary(img), truth


def test_black_on_white_marker_decodes_with_accurate_corners(scene):
    binary, truth = scene
    dets = MarkerDetector().detect(binary)
    assert [d.id for d in dets] == [7]
    assert not dets[0].inverted and not dets[0].mirrored
    assert scenes.corner_error(dets[0].corners, truth.corners) < 1.0
    assert dets[0].corners.dtype == np.float32 and dets[0].corners.shape == (4, 2)


def test_inverted_marker_decodes_and_says_so(scene):
    binary, truth = scene
    dets = MarkerDetector().detect(cv2.bitwise_not(binary))
    assert [d.id for d in dets] == [7] and dets[0].inverted
    assert scenes.corner_error(dets[0].corners, truth.corners) < 1.5


def test_inverted_marker_is_not_decoded_when_both_polarities_is_off(scene):
    binary, _ = scene
    assert MarkerDetector(params=RecognitionParams(both_polarities=False)).detect(cv2.bitwise_not(binary)) == []


def test_mirrored_marker_decodes_only_with_allow_mirrored_in_true_corner_order(scene):
    binary, truth = scene
    flipped = cv2.flip(binary, 1)
    plain = MarkerDetector(MarkerParams(ids=[7])).detect(flipped)
    assert plain == []
    # ids=[7]: ARUCO_ORIGINAL id 7 seen in a mirror is also the valid code 832 (see the next test)
    dets = MarkerDetector(MarkerParams(allow_mirrored=True, ids=[7])).detect(flipped)
    assert [d.id for d in dets] == [7] and dets[0].mirrored
    # the marker's own corner order, i.e. the un-mirrored truth mapped through the flip
    assert scenes.corner_error(dets[0].corners, _flip_corners(truth.corners)) < 1.5


def test_small_marker_in_a_noisy_mask_decodes_through_the_escalation_pass():
    img, truth = scenes.printed_scene(marker_id=7, distance=0.82, noise=2.0, seed=3)
    binary = _binary(img)
    rng = np.random.default_rng(3)
    speck = rng.random(binary.shape) < 0.02
    binary[speck] = 255 - binary[speck]  # 2 % salt-and-pepper
    side = float(np.mean(np.linalg.norm(truth.corners - np.roll(truth.corners, -1, axis=0), axis=1)))
    assert 36 < side < 44
    dets = MarkerDetector().detect(binary)
    assert [d.id for d in dets] == [7]
    assert scenes.corner_error(dets[0].corners, truth.corners) < 2.0


@pytest.mark.parametrize("marker_id", [0, 341, 682, 1023])
def test_uniform_aruco_original_codes_are_rejected_unless_listed(marker_id):
    img, _ = scenes.printed_scene(marker_id=marker_id)
    binary = _binary(img)
    assert MarkerDetector().detect(binary) == []
    assert [d.id for d in MarkerDetector(MarkerParams(ids=[marker_id])).detect(binary)] == [marker_id]
    assert [d.id for d in MarkerDetector(params=RecognitionParams(reject_uniform=False)).detect(binary)] == [marker_id]


def test_ids_filter_drops_unlisted_markers(scene):
    binary, _ = scene
    assert MarkerDetector(MarkerParams(ids=[8])).detect(binary) == []


def test_same_marker_is_reported_once(scene):
    binary, _ = scene
    dets = MarkerDetector(MarkerParams(allow_mirrored=True)).detect(binary)
    # one physical quad is one marker: its mirror image must not add a second (mirrored) id
    assert [(d.id, d.mirrored) for d in dets] == [(7, False)]


def test_deduplicate_keeps_one_per_marker_and_prefers_the_unmirrored():
    c = np.float32([[10, 10], [50, 10], [50, 50], [10, 50]])
    a = Detection(3, c, "D", mirrored=True)
    b = Detection(3, c + 1, "D")
    other = Detection(3, c + 200, "D")
    out = deduplicate([a, b, other])
    assert len(out) == 2 and out[0] is b and out[1] is other


@pytest.mark.parametrize(
    "render, spelling, marker_id",
    [
        ("DICT_4X4_50", "4x4_50", 9),
        ("DICT_4X4_50", "DICT_4X4_50", 9),
        ("DICT_ARUCO_MIP_36H12", "aruco_mip_36h12", 21),
        ("DICT_APRILTAG_36H11", "apriltag_36h11", 42),
        ("DICT_APRILTAG_16H5", "APRILTAG_16h5", 5),
    ],
)
def test_every_dictionary_spelling_decodes_its_family(render, spelling, marker_id):
    img, truth = scenes.printed_scene(marker_id=marker_id, dictionary=render, size=0.09)
    dets = MarkerDetector(MarkerParams(dictionary=spelling)).detect(_binary(img))
    assert [d.id for d in dets] == [marker_id]
    assert dets[0].dictionary == render
    assert scenes.corner_error(dets[0].corners, truth.corners) < 1.0


def test_grey_input_mode_decodes_a_printed_frame():
    img, truth = scenes.printed_scene(marker_id=7, angle=40.0)
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    dets = MarkerDetector(binary_input=False).detect(gray)
    assert [d.id for d in dets] == [7] and scenes.corner_error(dets[0].corners, truth.corners) < 1.0


def test_refine_image_gives_sub_pixel_corners_from_the_grey_frame():
    img, truth = scenes.printed_scene(marker_id=7, angle=30.0)
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    dets = MarkerDetector().detect(_binary(img), refine_image=gray)
    assert scenes.corner_error(dets[0].corners, truth.corners) < 0.5


def test_blank_image_gives_no_detections_not_none():
    for img in (np.zeros((120, 160), np.uint8), np.full((120, 160), 255, np.uint8)):
        assert MarkerDetector().detect(img) == []


def test_detect_rejects_colour_and_float_images_and_mismatched_refine_image(scene):
    binary, _ = scene
    det = MarkerDetector()
    with pytest.raises(ImarkerError, match=r"image must be a \(H, W\) uint8 array"):
        det.detect(np.zeros((32, 32, 3), np.uint8))
    with pytest.raises(ImarkerError, match=r"image must be a \(H, W\) uint8 array"):
        det.detect(np.zeros((32, 32), np.float32))
    with pytest.raises(ImarkerError, match="refine_image must be"):
        det.detect(binary, refine_image=binary[:100])


def test_unknown_dictionary_in_marker_params_lists_valid_names():
    # constructing the pydantic model directly wraps the ImarkerError in a ValidationError (a ValueError)
    with pytest.raises(ValueError, match="unknown dictionary 'dict_9x9'.*4x4_50"):
        MarkerParams(dictionary="dict_9x9")


def test_detect_markers_convenience_function(scene):
    binary, _ = scene
    assert [d.id for d in detect_markers(binary)] == [7]


def _blurred_small_tag():
    img, truth = scenes.printed_scene(marker_id=42, dictionary="DICT_APRILTAG_36H11", distance=1.0, angle=20, roll=10, seed=1)
    return cv2.GaussianBlur(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), (0, 0), 2.0), truth


def test_escalation_reads_a_blurred_small_tag_that_opencvs_own_read_rejects():
    grey, truth = _blurred_small_tag()  # a 32 px 36h11 tag under a 2 px Gaussian blur
    marker = MarkerParams(dictionary="apriltag_36h11")
    assert MarkerDetector(marker, RecognitionParams(escalate="off"), binary_input=False).detect(grey) == []
    # the blur here acts on encoded grey levels (as rectification or an ISP's would): edges are
    # located on them as they are
    det = MarkerDetector(marker, RecognitionParams(edge_gamma=1.0), binary_input=False)
    found = det.detect(grey)
    assert [d.id for d in found] == [42] and not found[0].inverted
    assert scenes.corner_error(found[0].corners, truth.corners) < 0.6
    assert det.last_timings["escalation"] > 0.0 and det.last_timings["candidates"] > 0.0
    # and in the other polarity, read directly too
    inv = det.detect(255 - grey)
    assert [d.id for d in inv] == [42] and inv[0].inverted


def test_escalation_is_bounded_by_max_candidates():
    grey, _ = _blurred_small_tag()
    params = RecognitionParams(escalation={"max_candidates": 0, "max_crops": 0}, own={"max_quads": 0})
    assert MarkerDetector(MarkerParams(dictionary="apriltag_36h11"), params, binary_input=False).detect(grey) == []
    # the own search's quads are bounded by own.max_quads (its defaults find this tag)
    params = RecognitionParams(escalation={"max_candidates": 0, "max_crops": 0})
    assert [d.id for d in MarkerDetector(MarkerParams(dictionary="apriltag_36h11"), params, binary_input=False).detect(grey)] != []


@pytest.mark.parametrize(
    "dictionary", ["DICT_APRILTAG_36H11", "DICT_ARUCO_MIP_36H12", "DICT_7X7_50", "DICT_ARUCO_ORIGINAL", "DICT_4X4_50", "DICT_4X4_1000"]
)
def test_direct_read_corrects_only_bits_a_random_pattern_would_rarely_match(dictionary):
    from math import comb

    from imarker.dictionaries import get_dictionary
    from imarker.recognition.decode import direct_read_bits

    r = RecognitionParams().escalation
    d = get_dictionary(dictionary)
    n, codes = d.markerSize**2, 4 * d.bytesList.shape[0]

    def chance(c: int) -> float:  # a random n-bit pattern within c bits of some code, any rotation
        return codes * sum(comb(n, e) for e in range(c + 1)) / 2.0**n

    bits = direct_read_bits([d], r.max_correction_rate, r.max_random_match)[0]
    capacity = int(d.maxCorrectionBits * r.max_correction_rate)
    if bits < 0:
        assert chance(0) > r.max_random_match  # dense (4x4): left to OpenCV's read
    else:
        assert chance(bits) <= r.max_random_match and bits <= capacity
        assert bits == capacity or chance(bits + 1) > r.max_random_match
    assert (bits < 0) == dictionary.startswith("DICT_4X4")


def test_all_markers_of_a_frame_are_refined_in_one_pass_exactly_as_one_by_one():
    from imarker.kernels import edge_lines
    from imarker.recognition import refine_corners_by_edges

    grey = np.zeros((scenes.H, scenes.W), np.uint8)
    truths = []
    for k, off in enumerate([(-0.12, 0.0), (0.1, 0.02), (0.02, -0.08)]):
        img, t = scenes.printed_scene(marker_id=7 + k, size=0.05, angle=15.0 * k, roll=20.0 * k, offset=off)
        mask = np.zeros_like(grey)
        cv2.fillConvexPoly(mask, np.round(t.corners * 1.3 - t.corners.mean(0) * 0.3).astype(np.int32), 255)
        grey = np.where(mask > 0, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), np.maximum(grey, 150)).astype(np.uint8)
        truths.append(t.corners)
    start = np.stack(truths) + np.random.default_rng(0).normal(0, 0.8, (3, 4, 2))
    cells = np.sqrt(((start - start[:, [1, 2, 3, 0]]) ** 2).sum(2)).mean(1) / 7
    batch, ok, dark = edge_lines(grey, start, cells, np.ones(3, bool), None)
    assert ok.all() and dark.all()
    for k in range(3):
        one = refine_corners_by_edges(grey, start[k], cells[k])
        np.testing.assert_allclose(batch[k], one, atol=1e-4)
        assert scenes.corner_error(batch[k], truths[k]) < 1.0


def test_refine_corners_by_edges_rejects_malformed_input():
    with pytest.raises(ImarkerError, match=r"corners must be \(4, 2\)"):
        refine_corners_by_edges(np.zeros((50, 50), np.uint8), np.zeros((3, 2)), 4.0)
    with pytest.raises(ImarkerError, match=r"grey must be a \(H, W\) array"):
        refine_corners_by_edges(np.zeros((50, 50, 3), np.uint8), np.zeros((4, 2)), 4.0)


def test_recognition_params_reject_inconsistent_ranges_with_the_fix():
    with pytest.raises(ValueError, match="grey_window_min .* must be <= grey_window_max"):
        RecognitionParams(grey_window_min=23, grey_window_max=13)
    with pytest.raises(ValueError, match="crop_min_scale .* must be <= crop_max_scale"):
        RecognitionParams(escalation={"crop_min_scale": 3.0, "crop_max_scale": 2.0})
    with pytest.raises(ValueError, match="despeckle_kernel must be 0 .* or an odd integer"):
        RecognitionParams(escalation={"despeckle_kernel": 4})
    with pytest.raises(ValueError, match="max_candidates"):
        RecognitionParams(escalation={"max_candidates": -1})
    with pytest.raises(ValueError, match=r"coarse_factor \(1.0\) must be 0 \(off\) or > 1"):
        RecognitionParams(escalation={"coarse_factor": 1.0})


def _sim_printed_frame():
    from imarker.sim import make_scene, render_sequence

    sc = make_scene("printed", "visible", width=512, height=384, angle=20.0, distance=0.6)  # camera gamma 2.2
    r = next(iter(render_sequence(sc, 1, rng=4)))
    return cv2.cvtColor(r.image, cv2.COLOR_BGR2GRAY) if r.image.ndim == 3 else r.image, r.truth.markers[0]


def test_edge_corners_sit_on_the_true_outline_when_levels_are_linearised_with_the_cameras_gamma():
    from imarker.evaluation.experiments import corner_radial_bias

    grey, truth = _sim_printed_frame()
    bias = {}
    for gamma in (1.0, 2.2):
        found = MarkerDetector(params=RecognitionParams(edge_gamma=gamma), binary_input=False).detect(grey)
        assert [d.id for d in found] == [truth.id]
        bias[gamma] = corner_radial_bias(found[0].corners, truth.corners)
    # encoded levels put a blurred step's gradient peak on its dark side: corners inside the outline
    assert bias[1.0] < -0.1
    assert abs(bias[2.2]) < 0.1, bias


def test_difference_images_are_refined_without_linearisation():
    grey, _ = _sim_printed_frame()
    linearised = MarkerDetector(params=RecognitionParams(edge_gamma=2.2), binary_input=False)
    plain = MarkerDetector(params=RecognitionParams(edge_gamma=1.0), binary_input=False)
    as_difference = linearised.detect(grey, refine_encoded=False)
    np.testing.assert_array_equal(as_difference[0].corners, plain.detect(grey)[0].corners)
    assert np.abs(linearised.detect(grey)[0].corners - as_difference[0].corners).max() > 0.01


def _sparse_binary(places, size=(768, 1024), side=70, seed=0):
    """A black frame with white-on-black and black-on-white codes at ``places`` (x, y, id, inverted)
    and a few specks: the foreground of a difference image."""
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_ARUCO_ORIGINAL)
    img = np.zeros(size, np.uint8)
    for x, y, i, inverted in places:
        code = cv2.aruco.generateImageMarker(d, i, side)
        tile = cv2.copyMakeBorder(code, 10, 10, 10, 10, cv2.BORDER_CONSTANT, value=255)
        tile = 255 - tile if inverted else tile
        h, w = min(tile.shape[0], size[0] - y), min(tile.shape[1], size[1] - x)
        img[y : y + h, x : x + w] = tile[:h, :w]
    rng = np.random.default_rng(seed)
    near = places[0][:2] if places else (size[1] // 2, size[0] // 2)
    for _ in range(12):  # specks around the first marker (a difference image's noise after despeckling)
        sx = int(np.clip(near[0] + rng.integers(0, 120), 0, size[1] - 3))
        sy = int(np.clip(near[1] + rng.integers(0, 120), 0, size[0] - 3))
        img[sy : sy + 2, sx : sx + 2] = 255
    return img


@pytest.mark.parametrize("places", [
    [(400, 300, 7, False)],  # one marker in the middle
    [(400, 300, 7, True)],  # white on black
    [(0, 0, 23, False), (934, 678, 99, True)],  # at two corners, one cut by the image edge
    [(0, 300, 23, False)],  # touching the left edge: its box meets the image's
    [(950, 700, 99, False)],  # cut by the bottom right corner
    [(100, 80, 5, True), (300, 110, 6, False), (600, 500, 8, False)],  # apart: one box for all
    [],  # specks only
])
def test_a_binary_input_searched_in_its_foregrounds_box_gives_the_same_detections(places):
    img = _sparse_binary(places)
    # (OpenCV's search of masks: the contour source searches the whole mask anyway)
    cropped = MarkerDetector(params=RecognitionParams(mask_candidates="opencv", binary_crop=True), binary_input=True)
    whole = MarkerDetector(params=RecognitionParams(mask_candidates="opencv", binary_crop=False), binary_input=True)
    a, b = cropped.detect(img), whole.detect(img)
    assert [(d.id, d.inverted) for d in a] == [(d.id, d.inverted) for d in b]
    for da, db in zip(a, b):
        np.testing.assert_array_equal(da.corners, db.corners)
    expected = {i for x, y, i, inverted in places if x + 90 <= 1024 and y + 90 <= 768 and not inverted}
    assert {d.id for d in a} >= expected
    box = foreground_box(img, RecognitionParams().binary_window)
    if len(places) == 3:
        assert box is not None and {d.id for d in a} == {5, 6, 8}
    if places and len(places) == 1:
        x0, y0, x1, y1 = box
        assert (x1 - x0) % 64 == 0 and (y1 - y0) % 64 == 0 and (x1 - x0) * (y1 - y0) < 0.1 * img.size
    full = np.full((768, 1024), 255, np.uint8)
    assert foreground_box(full, RecognitionParams().binary_window) is None  # a mask that is foreground everywhere: searched whole


class _FixedQuads:
    """A candidate source that finds the given quads and decodes none of them."""

    def __init__(self, quads: np.ndarray) -> None:
        self.quads = np.asarray(quads, np.float32).reshape(-1, 4, 2)

    def find(self, image: np.ndarray) -> Candidates:
        return Candidates([], self.quads.copy())

    def look_again(self, image: np.ndarray) -> np.ndarray:
        return np.zeros((0, 4, 2), np.float32)


def test_a_second_candidate_source_plugs_in_beside_opencvs_contour_search():
    img, truth = scenes.printed_scene(marker_id=7, size=0.05, angle=20.0, roll=10.0)
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    det = MarkerDetector(params=RecognitionParams(candidates="opencv"), binary_input=False)
    alone = det.detect(grey)
    assert [d.id for d in alone] == [7]
    # its quad alone, undecoded and 0.6 px off (counter-clockwise from another corner): decoded
    # by the escalation's direct read, refined onto the outline
    quad = (truth.corners + 0.6)[[2, 1, 0, 3]]
    det.sources = (_FixedQuads(quad),)
    own = det.detect(grey)
    assert [d.id for d in own] == [7]
    assert scenes.corner_error(own[0].corners, truth.corners) < 0.5
    # both sources: the same marker once, where OpenCV's decode put it
    det.sources = (det.opencv, _FixedQuads(quad))
    both = det.detect(grey)
    assert [d.id for d in both] == [7]
    np.testing.assert_array_equal(both[0].corners, alone[0].corners)
    det.sources = ()
    assert det.detect(grey) == []  # no source: nothing found, an empty result


def test_a_marker_of_another_dictionary_is_not_read_as_a_dense_dictionarys_code():
    # a simulated 70 px ARUCO_ORIGINAL marker (id 10) under sensor noise of 12 grey levels that
    # OpenCV's own read takes for 4X4_1000 id 999: a dense dictionary's decodes need an exact
    # direct read at every size
    from imarker.sim import make_scene, render_frame

    sc = make_scene("printed", "visible", width=640, height=480, markers=1, background="net")
    grey = cv2.cvtColor(render_frame(sc, rng=1)[0], cv2.COLOR_BGR2GRAY)
    grey = np.clip(grey + np.random.default_rng(1).normal(0, 12, grey.shape), 0, 255).astype(np.uint8)
    det = MarkerDetector(MarkerParams(dictionary="DICT_4X4_1000", allow_mirrored=True), binary_input=False)
    assert 999 in [i for i, _ in det.opencv.find(grey).decoded]  # OpenCV's search and read alone
    assert det.detect(grey) == []
    own = MarkerDetector(MarkerParams(dictionary="DICT_ARUCO_ORIGINAL"), binary_input=False)
    assert [d.id for d in own.detect(grey)] == [10]
