"""The aligned read (imarker.recognition.decode.CellReader.read_aligned): an unread own quad read at
a grid of small grid alignments, within the direct read's random-match bound.

Every image is made here (a code drawn by OpenCV, squeezed, blurred, speckled); the truth is where
it was drawn.
"""

from __future__ import annotations

from math import comb

import cv2
import numpy as np
import pytest
from test_quads import _nearest, _scene

from imarker.config import MarkerParams, RecognitionParams
from imarker.dictionaries import get_dictionary
from imarker.recognition import MarkerDetector
from imarker.kernels import clockwise
from imarker.recognition.decode import CellReader, alignments
from imarker.recognition.escalation import flip_x
from imarker.types import ImarkerError

DICT = "DICT_APRILTAG_36H11"


def _reader(dictionary: str = DICT) -> CellReader:
    return CellReader(MarkerParams(dictionary=dictionary), RecognitionParams())


def _small_code(dictionary=cv2.aruco.DICT_APRILTAG_36H11, marker_id=7, cell=3, levels=30, seed=0):
    """A faint code of ``cell`` px cells on a brighter page, blurred 0.8 px, noise 2: (grey, truth
    corners (4, 2), clockwise from the top left, px)."""
    d = cv2.aruco.getPredefinedDictionary(dictionary)
    n = d.markerSize + 2
    side = n * cell
    code = cv2.aruco.generateImageMarker(d, marker_id, side).astype(np.float64) / 255.0
    img = np.full((96, 96), 1.0)
    img[30 : 30 + side, 34 : 34 + side] = code
    img = 128 - levels / 2 + levels * img
    img = cv2.GaussianBlur(img, (0, 0), 0.8) + np.random.default_rng(seed).normal(0, 2.0, img.shape)
    truth = np.array([[34, 30], [34 + side, 30], [34 + side, 30 + side], [34, 30 + side]], np.float64) - 0.5
    return np.clip(img, 0, 255).astype(np.uint8), truth


def test_alignments_start_at_the_found_grid_and_span_the_configured_grow_and_shift():
    a = alignments(0.5, 0.25, 0.25)
    assert a.shape == (45, 3) and a[0].tolist() == [0.0, 0.0, 0.0]
    assert sorted(set(a[:, 0].tolist())) == [-0.5, -0.25, 0.0, 0.25, 0.5]
    assert sorted(set(a[:, 1].tolist())) == sorted(set(a[:, 2].tolist())) == [-0.25, 0.0, 0.25]
    assert len(np.unique(a, axis=0)) == 45
    assert alignments(0.0, 0.0, 0.25).shape == (0, 3)
    with pytest.raises(ImarkerError, match="step"):
        alignments(0.5, 0.25, 0.0)


def test_aligned_read_decodes_a_small_blurred_code_whose_outline_is_a_third_of_a_cell_off():
    grey, truth = _small_code(cell=3)
    r = _reader()
    centre = truth.mean(axis=0)
    off = centre + (truth - centre) * (1 + 2 * 0.4 / 8) + np.array([1.0, -0.9])  # grown 0.4 cells, shifted 1/3 cell
    assert r.read(grey, off[None]) == [None]
    got = r.read_aligned([grey], off[None], alignments(0.5, 0.25, 0.25))
    assert got[0] is not None and got[0][0] == 7
    assert _nearest(got[0][1][None].astype(np.float64), truth) < 0.35 * 3  # within a third of a cell
    # the unmoved grid is among the alignments: the truth itself reads there too
    assert r.read_aligned([grey], truth[None], alignments(0.5, 0.25, 0.25))[0][0] == 7


@pytest.mark.parametrize("dictionary", ["DICT_APRILTAG_36H11", "DICT_ARUCO_MIP_36H12", "DICT_6X6_250", "DICT_ARUCO_ORIGINAL",
                                        "DICT_5X5_100", "DICT_4X4_50"])
def test_aligned_read_corrects_only_bits_its_reads_per_quad_keep_within_the_random_match_bound(dictionary):
    r = _reader(dictionary)
    bound = RecognitionParams().escalation.max_random_match
    d = get_dictionary(dictionary)
    n, codes = d.markerSize**2, 4 * d.bytesList.shape[0]

    def chance(c: int) -> float:  # a random n-bit pattern within c bits of some code, any rotation
        return codes * sum(comb(n, e) for e in range(c + 1)) / 2.0**n

    reads = r.aligned_reads([None, None], alignments(0.5, 0.25, 0.25))
    assert reads == 90
    bits = r.aligned_bits(reads)
    if bits < 0:
        assert r.read_bits < 0 or reads * chance(0) > bound
    else:
        assert reads * chance(bits) <= bound and bits <= min(r.read_bits, 1)
        assert bits == min(r.read_bits, 1) or reads * chance(bits + 1) > bound
    assert {"DICT_APRILTAG_36H11": 1, "DICT_ARUCO_ORIGINAL": -1, "DICT_4X4_50": -1}.get(dictionary, bits) == bits


def test_aligned_read_is_off_where_even_exact_reads_would_match_random_patterns_too_often():
    # ARUCO_ORIGINAL: 1024 codes of 25 bits; 90 exact reads would match a random pattern with ~1 %
    grey, truth = _small_code(cv2.aruco.DICT_ARUCO_ORIGINAL, marker_id=3, cell=4, levels=60)
    r = _reader("DICT_ARUCO_ORIGINAL")
    assert r.read(grey, truth[None])[0][0] == 3
    assert r.read_aligned([grey], truth[None], alignments(0.5, 0.25, 0.25)) == [None]


def test_aligned_read_reads_no_code_in_noise_or_flat_quads():
    rng = np.random.default_rng(1)
    noise = np.clip(rng.normal(128, 30, (200, 200)), 0, 255).astype(np.uint8)
    smooth = cv2.GaussianBlur(noise, (0, 0), 1.5)
    centres = rng.uniform(40, 160, (60, 2))
    sides = rng.uniform(16, 40, 60)
    quads = centres[:, None] + sides[:, None, None] * np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])[None]
    r = _reader()
    for img in (noise, smooth, np.full((200, 200), 128, np.uint8)):
        assert r.read_aligned([img, cv2.medianBlur(img, 3)], quads, alignments(0.5, 0.25, 0.25)) == [None] * 60


def test_the_detector_reads_a_small_faint_speckled_code_through_the_aligned_read_that_its_other_reads_miss():
    img, truth = _scene(side=24, levels=30, noise=2.0, specks=0.015, glow=25.0, seed=11, size=(120, 160), at=(60, 40),
                        invert=True, marker_id=16)
    img = cv2.GaussianBlur(img, (0, 0), 0.8)
    marker = MarkerParams(dictionary=DICT, allow_mirrored=True)
    found = MarkerDetector(marker, RecognitionParams(candidates="own"), binary_input=False).detect(img)
    assert [(d.id, d.inverted, d.mirrored) for d in found] == [(16, True, False)]
    assert _nearest(found[0].corners[None].astype(np.float64), truth) < 1.0  # a third of a 3 px cell
    off = RecognitionParams(candidates="own", own={"align_grow": 0, "align_shift": 0})
    assert MarkerDetector(marker, off, binary_input=False).detect(img) == []


def test_a_mirror_image_read_from_the_same_samples_equals_the_read_of_the_flipped_image_mapped_back():
    grey, truth = _small_code(cell=4)
    w = grey.shape[1]
    seen = np.ascontiguousarray(grey[:, ::-1])  # the code as its mirror image
    quad = clockwise(flip_x(truth, w)[None].astype(np.float64))  # its outline there, clockwise
    back = clockwise(flip_x(quad, w).astype(np.float64))  # the same outline in the flipped (unmirrored) image
    centre = quad[0].mean(axis=0)
    off = centre + (quad - centre) * (1 + 2 * 0.3 / 8) + np.array([0.9, -0.8])  # an outline a fraction of a cell off
    off_back = clockwise(flip_x(off, w).astype(np.float64))
    r = _reader()
    plain, mirror = r.read_views(seen, quad, (False, True))
    want = r.read(grey, back)
    assert plain == [None] and mirror[0][0] == want[0][0] == 7
    assert np.abs(mirror[0][1] - flip_x(want[0][1], w)).max() < 1e-3  # the corners in the same order
    align = alignments(0.5, 0.25, 0.25)
    plain, mirror = r.read_aligned_views([seen, cv2.medianBlur(seen, 3)], off, align, (False, True))
    want = r.read_aligned([grey, cv2.medianBlur(grey, 3)], off_back, align)
    assert plain == [None] and mirror[0][0] == want[0][0] == 7
    assert np.abs(mirror[0][1] - flip_x(want[0][1], w)).max() < 1e-3


def test_the_detector_reads_a_faint_mirrored_code_on_an_own_quad_as_the_flipped_image_reads_the_code():
    img, truth = _scene(side=24, levels=30, noise=2.0, specks=0.015, glow=25.0, seed=11, size=(120, 160), at=(60, 40),
                        invert=True, marker_id=16)
    img = cv2.GaussianBlur(img, (0, 0), 0.8)
    seen = np.ascontiguousarray(img[:, ::-1])
    params = RecognitionParams(candidates="own")
    found = MarkerDetector(MarkerParams(dictionary=DICT, allow_mirrored=True), params, binary_input=False).detect(seen)
    plain = MarkerDetector(MarkerParams(dictionary=DICT), params, binary_input=False).detect(img)
    assert [(d.id, d.mirrored) for d in found] == [(16, True)] and [d.id for d in plain] == [16]
    assert np.abs(found[0].corners - flip_x(plain[0].corners, img.shape[1])).max() < 0.05
