"""imarker.postprocess filters: Otsu from a subsampled histogram, median filtering and despeckling."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from imarker.config import PostprocessParams
from imarker.postprocess import median_filter, otsu_level, postprocess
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
    with pytest.raises(ImarkerError, match=r"image must be a single-channel \(H, W\) grey image"):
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
