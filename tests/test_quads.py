"""imarker's own candidate quad search (imarker.recognition.quads) and its place in the detector.

Every image is made here: a code drawn by OpenCV, squeezed to a stated contrast over a mid-grey,
with sensor noise, glitter specks, a glowing cut edge, inverted or mirrored; the truth is where it
was drawn.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from imarker.config import MarkerParams, RecognitionParams
from imarker.recognition import MarkerDetector
from imarker.recognition.quads import _clusters, binarize_tiles, find_quads
from imarker.types import ImarkerError

DICT = "DICT_APRILTAG_36H11"
CELLS = 8


def _scene(side=96, levels=30, noise=2.0, invert=False, glow=0.0, specks=0.0, seed=0, size=(240, 320), at=(100, 60), marker_id=5):
    """A faint code on a mid-grey patch (one cell of quiet zone) on a brighter page: (image, truth
    corners (4, 2) clockwise from the top left)."""
    rng = np.random.default_rng(seed)
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36H11)
    code = cv2.aruco.generateImageMarker(d, marker_id, side).astype(np.float64) / 255.0
    if invert:
        code = 1.0 - code
    cell = side / CELLS
    m = int(round(cell))
    patch = np.pad(code, m, constant_values=0.0 if invert else 1.0)
    black = 128 - levels // 2
    img = np.full(size, 200.0)
    x, y = at
    img[y - m : y - m + patch.shape[0], x - m : x - m + patch.shape[1]] = black + levels * patch
    if glow:
        g = int(round(0.75 * cell))
        cv2.rectangle(img, (x - g, y - g), (x + side - 1 + g, y + side - 1 + g), black + levels + glow, 1)
    if specks:
        ys, xs = np.nonzero(np.ones((patch.shape[0], patch.shape[1])))
        pick = rng.random(len(ys)) < specks
        img[ys[pick] + y - m, xs[pick] + x - m] = black + levels + 60
    img += rng.normal(0.0, noise, img.shape)
    truth = np.array([[x, y], [x + side, y], [x + side, y + side], [x, y + side]], np.float64) - 0.5
    return np.clip(img, 0, 255).astype(np.uint8), truth


def _nearest(quads: np.ndarray, truth: np.ndarray) -> float:
    """Largest corner distance of the quad nearest ``truth`` (any starting corner), px."""
    if not len(quads):
        return np.inf
    return float(min(np.abs(quads - np.roll(truth, r, axis=0)[None]).max(axis=(1, 2)).min() for r in range(4)))


def test_finds_a_code_only_12_grey_levels_deep_over_noise_of_2():
    img, truth = _scene(levels=12, noise=2.0)
    assert _nearest(find_quads(img).corners, truth) < 1.5


def test_an_outline_stays_whole_under_glitter_specks():
    img, truth = _scene(levels=30, specks=0.02, seed=3)
    assert _nearest(find_quads(img).corners, truth) < 1.5


def test_takes_the_codes_own_outline_not_a_glowing_cut_edge_just_outside():
    img, truth = _scene(levels=30, glow=25.0)
    quads = find_quads(img).corners
    assert _nearest(quads, truth) < 1.5
    glow = truth + np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * 0.75 * 96 / CELLS
    assert _nearest(quads, truth) < _nearest(quads, glow)


def test_both_polarities_come_from_one_segmentation():
    plain, truth = _scene(levels=30)
    inverted, _ = _scene(levels=30, invert=True)
    for img, bright in ((plain, False), (inverted, True)):
        found = find_quads(img)
        k = int(np.argmin([np.abs(q - truth).max() if True else 0 for q in found.corners]))
        assert _nearest(found.corners[k : k + 1], truth) < 1.5
        assert bool(found.bright_border[k]) is bright


@pytest.mark.parametrize("side", [8, 10, 12])
def test_finds_tags_down_to_8_px_sides_without_the_median(side):
    # (the 3 x 3 median against glitter erases cells of 1-1.5 px, codes too small to read anyway)
    img, truth = _scene(side=side, levels=60, noise=1.0, size=(60, 80), at=(30, 20))
    found = find_quads(img, min_side_px=8, median=False).corners
    assert _nearest(found, truth) < 1.0


def test_the_detector_decodes_faint_mirrored_inverted_codes_from_its_own_candidates_where_opencvs_search_does_not():
    img, truth = _scene(levels=14, invert=True, specks=0.01, glow=25.0, seed=2, marker_id=11)
    img = np.ascontiguousarray(img[:, ::-1])
    marker = MarkerParams(dictionary=DICT, allow_mirrored=True)
    opencv = MarkerDetector(marker, RecognitionParams(candidates="opencv"), binary_input=False).detect(img)
    own = MarkerDetector(marker, RecognitionParams(candidates="own"), binary_input=False).detect(img)
    assert opencv == []
    assert [(d.id, d.mirrored, d.inverted) for d in own] == [(11, True, True)]
    mirrored_truth = truth.copy()
    mirrored_truth[:, 0] = img.shape[1] - 1 - mirrored_truth[:, 0]
    assert _nearest(own[0].corners[None].astype(np.float64), mirrored_truth) < 1.0
    assert own[0].hamming == 0


def _own_search_calls(det: MarkerDetector) -> list[int]:
    """Count the detector's own-search runs (a spy around the bound method)."""
    calls: list[int] = []
    run = det._own_search

    def spy(grey, outlines=()):
        calls.append(1)
        return run(grey, outlines)

    det._own_search = spy
    return calls


def test_auto_runs_the_own_search_only_where_opencvs_decodes_nothing_or_only_faint_codes():
    crisp, _ = _scene(levels=200, noise=1.0)
    faint, _ = _scene(levels=20, specks=0.01, glow=25.0, seed=4)
    det = MarkerDetector(MarkerParams(dictionary=DICT), RecognitionParams(), binary_input=False)
    calls = _own_search_calls(det)
    assert [d.id for d in det.detect(crisp)] == [5] and calls == []
    assert [d.id for d in det.detect(faint)] == [5] and calls == [1]
    off = MarkerDetector(MarkerParams(dictionary=DICT), RecognitionParams(candidates="opencv"), binary_input=False)
    assert off.detect(faint) == []
    # a faint code OpenCV reads (40 levels, clean) beside one it cannot (14 levels, specks, glow):
    # the faint decode sends the frame to the own search, which finds the other
    readable, _ = _scene(levels=40, noise=1.0, marker_id=7)
    hidden, _ = _scene(levels=14, specks=0.01, glow=25.0, seed=2, marker_id=11)
    pair = np.ascontiguousarray(np.hstack([readable, hidden]))
    assert [d.id for d in off.detect(pair)] == [7]
    assert sorted(d.id for d in det.detect(pair)) == [7, 11] and calls == [1, 1]
    only_empty = RecognitionParams().model_copy(update={"own": RecognitionParams().own.model_copy(update={"faint_spread": 0.0})})
    assert [d.id for d in MarkerDetector(MarkerParams(dictionary=DICT), only_empty, binary_input=False).detect(pair)] == [7]


def test_a_flat_or_noisy_image_gives_no_quads():
    rng = np.random.default_rng(0)
    assert len(find_quads(np.full((64, 64), 128, np.uint8)).corners) == 0
    noise = np.clip(rng.normal(128, 20, (120, 160)), 0, 255).astype(np.uint8)
    det = MarkerDetector(MarkerParams(dictionary=DICT, allow_mirrored=True), RecognitionParams(candidates="both"), binary_input=False)
    assert det.detect(noise) == []


def test_binarisation_marks_flat_neighbourhoods_unknown():
    img = np.full((32, 32), 100, np.uint8)
    img[:, 16:] = 104  # a 4-level step: below min_contrast 8
    assert set(np.unique(binarize_tiles(img, 2, 8))) == {127}
    img[:, 16:] = 140
    b = binarize_tiles(img, 2, 8)
    assert b[5, 15] == 0 and b[5, 16] == 255 and b[5, 2] == 127


@pytest.mark.parametrize(
    "kwargs,word",
    [({"grey": np.zeros((4, 4, 3), np.uint8)}, "grey"), ({"grey": np.zeros((8, 8), np.float32)}, "grey"), ({"decimate": 0.5}, "decimate")],
)
def test_bad_input_names_the_argument(kwargs, word):
    args = {"grey": np.zeros((16, 16), np.uint8), **kwargs}
    with pytest.raises(ImarkerError, match=word):
        find_quads(**args)


def test_a_dark_square_on_a_bright_page_is_one_dark_inside_cluster_of_its_whole_outline_in_angle_order():
    binary = np.full((60, 80), 255, np.uint8)
    binary[10:40, 20:50] = 0  # 30 x 30 px: 4 x 30 boundary steps
    pts, starts, bright_inside = _clusters(binary, 8, 10_000)
    assert starts.tolist() == [0, 120] and bright_inside.tolist() == [False]
    assert pts[:, 0].min() == 19.5 and pts[:, 0].max() == 49.5 and pts[:, 1].min() == 9.5 and pts[:, 1].max() == 39.5
    ang = np.arctan2(pts[:, 1] - pts[:, 1].mean(), pts[:, 0] - pts[:, 0].mean())
    assert np.all(np.diff(ang) >= 0)


def test_the_two_edges_of_a_thin_bright_band_are_two_clusters_one_per_side():
    binary = np.zeros((80, 80), np.uint8)
    binary[10:70, 10:70] = 255
    binary[12:68, 12:68] = 0  # a 2 px bright frame between the dark page and a dark code
    _, starts, bright_inside = _clusters(binary, 8, 10_000)
    # outer page | frame: the bright frame is inside; frame | code: the dark code is inside
    assert len(starts) == 3 and sorted(bright_inside.tolist()) == [False, True]


def test_clusters_shorter_than_min_len_or_longer_than_max_len_are_left_out():
    binary = np.full((60, 80), 255, np.uint8)
    binary[10:40, 20:50] = 0
    binary[45:50, 60:65] = 0  # a 5 x 5 px blob: 20 boundary points, 5 px extent
    _, starts, _ = _clusters(binary, 8, 10_000)
    assert np.diff(starts).tolist() == [120, 20]
    _, starts, _ = _clusters(binary, 21, 10_000)
    assert np.diff(starts).tolist() == [120]
    _, starts, _ = _clusters(binary, 8, 100)
    assert np.diff(starts).tolist() == [20]


def _merged_side_scene(side=64, seed=0, marker_id=9):
    """An inverted (white-bordered) code on a dark wall whose right side touches a panel as bright as
    its border (a white border on a white surface's edge): no quiet zone there, so its border and the
    panel are one bright region. (image, truth corners)."""
    rng = np.random.default_rng(seed)
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36H11)
    code = 255 - cv2.aruco.generateImageMarker(d, marker_id, side)  # white border, inverted cells
    img = np.full((400, 260), 40.0)  # the panel's edge runs on far beyond the code, up and down
    x, y = 80, 160
    img[:, x + side :] = 160.0  # the panel, straight on from the code's right edge
    img[y : y + side, x : x + side] = 60 + code.astype(np.float64) * (160 - 60) / 255
    img += rng.normal(0.0, 2.0, img.shape)
    truth = np.array([[x, y], [x + side, y], [x + side, y + side], [x, y + side]], np.float64) - 0.5
    return np.clip(img, 0, 255).astype(np.uint8), truth


def test_a_code_whose_border_merges_with_a_panel_along_one_side_is_found_as_an_open_side_quad():
    img, truth = _merged_side_scene()
    found = find_quads(img, open_sides=True)
    opened = found.corners[found.open_side]
    k = int(np.argmin([_nearest(q[None], truth) for q in opened]))
    assert _nearest(opened[k : k + 1], truth) < 2.0  # (traced along the dark wall around the code)
    assert not find_quads(img, open_sides=False).open_side.any()
    (got,) = MarkerDetector(MarkerParams(dictionary=DICT), RecognitionParams(), binary_input=False).detect(img)
    assert (got.id, got.inverted) == (9, True) and _nearest(got.corners[None].astype(np.float64), truth) < 1.0
    # (on the real corridor capture only the open-side quad finds such a code: tests/test_real_photos.py)


def test_open_side_quads_need_the_outline_to_run_straight_on_beyond_the_fourth_side():
    from imarker.recognition.quads import open_side_quads

    # an L-shaped bright region: three sides of a square and then a turn away, not a straight edge
    binary = np.zeros((120, 120), np.uint8)
    binary[20:60, 20:60] = 255
    binary[20:100, 58:62] = 255  # a bar down from the square's right edge: straight on (kept)
    assert len(open_side_quads(binary, 16).corners) >= 1
    bent = np.zeros((120, 120), np.uint8)
    bent[20:60, 20:60] = 255
    bent[56:60, 58:110] = 255  # a bar turning away to the right at the bottom corner
    found = open_side_quads(bent, 16)
    assert not any(_nearest(q[None], np.array([[20, 20], [59, 20], [59, 59], [20, 59]], float)) < 3 for q in found.corners)


def test_the_image_edge_is_never_an_open_side_quads_fourth_side():
    from imarker.recognition.quads import open_side_quads

    # a bright square on the top edge, joined to a 1 px line along it: the traced outline runs
    # straight on along the edge beyond the square's top, but the code may continue past the frame
    binary = np.zeros((120, 160), np.uint8)
    binary[0:40, 40:80] = 255
    binary[0, :] = 255
    assert len(open_side_quads(binary, 16).corners) == 0
    # the same 20 px inside the frame: the line is a straight edge beside the code, a fourth side
    inside = np.zeros((120, 160), np.uint8)
    inside[20:60, 40:80] = 255
    inside[20, 5:155] = 255
    square = np.array([[40, 20], [79, 20], [79, 59], [40, 59]], np.float64)
    assert any(_nearest(q[None], square) <= 1.0 for q in open_side_quads(inside, 16).corners)


def test_new_quads_leaves_out_quads_within_half_a_cell_of_a_known_one_in_any_starting_corner():
    from imarker.recognition.quads import new_quads

    known = np.array([[[10.0, 10.0], [90.0, 10.0], [90.0, 90.0], [10.0, 90.0]]])  # 80 px: 10 px cells
    same = np.roll(known[0] + 3.0, 2, axis=0)  # 4.2 px off, starting at another corner
    apart = known[0] + 4.0  # 5.7 px off: more than half a cell
    small = known[0] * 0.5 + 20.0
    got = new_quads(np.stack([same, apart, small]), known, cells=8)
    assert np.array_equal(got, np.stack([apart, small]))
    assert new_quads(np.zeros((0, 4, 2)), known).shape == (0, 4, 2)
    assert np.array_equal(new_quads(known, np.zeros((0, 4, 2))), known)


def test_the_half_resolution_search_finds_a_large_code_at_full_resolution_px_and_adds_no_duplicate_of_the_first_search():
    from imarker.config import OwnQuadParams
    from imarker.recognition.quads import OwnQuads

    img, truth = _scene(side=128, levels=30, glow=25.0, specks=0.01, size=(260, 320), at=(100, 60))
    assert _nearest(find_quads(img, tile=2, decimate=2.0).corners, truth) < 1.5

    def near(quads: np.ndarray) -> int:  # quads within half a cell of the truth
        return int(sum(np.abs(q - np.roll(truth, r, axis=0)).max() < 0.5 * 128 / CELLS for q in quads for r in range(4)))

    fine = OwnQuads(OwnQuadParams(coarse_decimate=0, inset_cells=0), 8.0).find(img, (CELLS,))
    both = OwnQuads(OwnQuadParams(inset_cells=0), 8.0).find(img, (CELLS,))
    assert near(fine) >= 1 and near(both) == near(fine)


def test_own_quad_params_refuse_a_coarse_decimate_between_0_and_1_with_the_fix():
    from imarker.config import OwnQuadParams

    with pytest.raises(ValueError, match="coarse_decimate .* must be 0 .off. or > 1"):
        OwnQuadParams(coarse_decimate=1.0)
    assert OwnQuadParams(coarse_decimate=0).coarse_decimate == 0


@pytest.mark.parametrize("kind", ["grid", "net", "clutter", "texture", "pattern"])
def test_no_code_is_read_on_faint_or_noisy_simulated_backgrounds_with_every_read_on(kind):
    """Marker-free backgrounds (the simulator's false-positive sources) as they are and squeezed to
    30 grey levels as a faint code would be, both candidate sources, mirrored codes allowed."""
    from imarker.sim.backgrounds import background_albedo
    from imarker.sim.scene import Background

    dets = [MarkerDetector(MarkerParams(dictionary=d, allow_mirrored=True), RecognitionParams(candidates="both"), binary_input=False)
            for d in (DICT, "DICT_ARUCO_MIP_36H12", "DICT_6X6_250")]
    for seed in range(2):
        rng = np.random.default_rng(seed)
        base = background_albedo(Background(kind=kind), 240, 320, rng)[..., 1] * 255.0
        faint = 128 + (base - base.mean()) * 30 / max(1.0, np.percentile(base, 98) - np.percentile(base, 2))
        for img in (base + rng.normal(0, 12, base.shape), faint + rng.normal(0, 2, base.shape)):
            grey = np.clip(img, 0, 255).astype(np.uint8)
            for det in dets:
                assert det.detect(grey) == [], (kind, seed)
