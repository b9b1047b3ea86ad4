"""Tests of the core pieces added for robustness: Otsu from a subsampled histogram, median
filtering, despeckling, the exposure-independent masking bound and edge-based corner refinement."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import scenes as S
from imarker.config import COLOR_PRESETS, PostprocessParams
from imarker.postprocess import median_filter, otsu_level, postprocess
from imarker.recognition import refine_corners_by_edges
from imarker.reveal.masking import relative_lower_bound, reveal_color
from imarker.types import ImarkerError


def _bimodal(seed=0):
    rng = np.random.default_rng(seed)
    g = np.clip(rng.normal(60, 12, (240, 320)), 0, 255).astype(np.uint8)
    g[60:180, 80:240] = np.clip(rng.normal(180, 15, (120, 160)), 0, 255).astype(np.uint8)
    return g


def test_otsu_level_splits_like_opencv_on_bimodal_images():
    # between well-separated modes Otsu's criterion is flat, so compare the split, not the level
    for seed in range(4):
        g = _bimodal(seed)
        ours = g > otsu_level(g)
        ref = g > cv2.threshold(g, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)[0]
        assert np.mean(ours != ref) < 0.002
        assert 100 < otsu_level(g) < 140


def test_otsu_level_of_an_empty_histogram_and_bad_input():
    assert otsu_level(np.zeros((4, 4), np.uint8)) == 0
    with pytest.raises(ImarkerError, match=r"\(H, W\) uint8"):
        otsu_level(np.zeros((8, 8, 3), np.uint8))


def test_median_filter_removes_specks_of_both_polarities():
    img = np.zeros((40, 40), np.uint8)
    img[10:30, 10:30] = 255
    img[5, 5] = 255  # white speck on black
    img[20, 20] = 0  # black speck on white
    out = median_filter(img, 3)
    assert out[5, 5] == 0 and out[20, 20] == 255
    with pytest.raises(ImarkerError, match="kernel_size must be an odd integer"):
        median_filter(img, 4)


def test_despeckle_cleans_binary_masks_only():
    rng = np.random.default_rng(1)
    mask = np.zeros((60, 60), np.uint8)
    mask[20:40, 20:40] = 255
    specks = rng.random(mask.shape) < 0.02
    noisy = mask.copy()
    noisy[specks & (mask == 0)] = 255
    params = PostprocessParams()
    cleaned = postprocess(noisy, params, "none", input_binary=True)
    assert np.count_nonzero(cleaned[mask == 0]) < 0.2 * np.count_nonzero(noisy[mask == 0])
    assert np.all(cleaned[22:38, 22:38] == 255)  # the block itself survives
    # a grey image is not touched by despeckling
    grey = (rng.random((60, 60)) * 255).astype(np.uint8)
    assert np.array_equal(postprocess(grey, params, "none", input_binary=False), grey)


def test_relative_lower_bound_follows_the_board_brightness():
    lo, hi = COLOR_PRESETS["green"]
    for board_v in (70, 140, 220):
        hsv = np.zeros((64, 64, 3), np.uint8)
        hsv[:] = (60, 200, board_v)
        bound = relative_lower_bound(hsv, lo, hi, 0.75)
        assert bound[:2] == lo[:2]
        assert abs(bound[2] - 0.75 * board_v) <= 1
    assert relative_lower_bound(hsv, lo, hi, 0.0) == tuple(lo)


def test_relative_lower_bound_rejects_bad_ratio_and_keeps_bound_without_target_colour():
    lo, hi = COLOR_PRESETS["green"]
    red = np.zeros((32, 32, 3), np.uint8)
    red[:] = (0, 200, 200)
    assert relative_lower_bound(red, lo, hi, 0.75) == tuple(lo)
    with pytest.raises(ImarkerError, match="value_ratio must be in"):
        relative_lower_bound(red, lo, hi, 1.5)


def test_relative_bound_reveals_cells_at_any_exposure():
    lo, hi = COLOR_PRESETS["green"]
    for gain in (1.0, 1.8):  # a camera metering through the polarizer exposes brighter
        img, truth = S.masking_scene(distance=0.5)
        bright = np.clip(img.astype(np.float32) * gain, 0, 255).astype(np.uint8)
        mask = reveal_color(bright, lo, hi, 0.75)
        centre = truth.corners.mean(axis=0).astype(int)
        # the marker's border (CSR cells) is revealed, the board around it is not
        x0 = int(truth.corners[:, 0].min()) + 2
        assert mask[centre[1], x0] == 255
        assert mask[centre[1], int(truth.corners[:, 0].min()) - 25] == 0


@pytest.mark.parametrize("angle", [0, 35])
def test_edge_refinement_pulls_a_shrunken_quad_back_to_the_true_outline(angle):
    img, truth = S.printed_scene(distance=0.45, angle=angle, noise=1.0)
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    centre = truth.corners.mean(axis=0)
    cell = float(np.linalg.norm(truth.corners[0] - truth.corners[1])) / 7
    shrunk = centre + (truth.corners - centre) * (1 - 0.7 * cell / np.linalg.norm(truth.corners[0] - centre))
    assert S.corner_error(shrunk, truth.corners) > 2.0
    refined = refine_corners_by_edges(grey, shrunk.astype(np.float32), cell)
    assert refined is not None and refined.shape == (4, 2)
    assert S.corner_error(refined, truth.corners) < 0.35


def test_edge_refinement_handles_inverted_markers_and_gives_up_on_flat_images():
    img, truth = S.printed_scene(distance=0.45, angle=20, noise=1.0)
    grey = 255 - cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)  # white-on-black
    cell = float(np.linalg.norm(truth.corners[0] - truth.corners[1])) / 7
    refined = refine_corners_by_edges(grey, truth.corners.astype(np.float32) + 1.0, cell)
    assert refined is not None and S.corner_error(refined, truth.corners) < 0.35
    flat = np.full_like(grey, 120)
    assert refine_corners_by_edges(flat, truth.corners.astype(np.float32), cell) is None
