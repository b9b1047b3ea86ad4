"""Unit tests of imarker.postprocess: thresholds, morphology, blur, ROI and the chained stage."""

from __future__ import annotations

import numpy as np
import pytest

from imarker.config import PostprocessParams, RoiParams
from imarker.postprocess import apply_roi, erode, gaussian_blur, morphology, postprocess, threshold_image
from imarker.types import ImarkerError


def _square(size=40, side=20, value=255) -> np.ndarray:
    img = np.zeros((size, size), np.uint8)
    a = (size - side) // 2
    img[a : a + side, a : a + side] = value
    return img


def test_threshold_binary_is_strictly_greater_than_value():
    img = np.array([[39, 40, 41, 200]] * 8, np.uint8)
    out = threshold_image(img, "binary", value=40)
    assert out[0].tolist() == [0, 0, 255, 255]


def test_threshold_otsu_splits_a_bimodal_image():
    rng = np.random.default_rng(0)
    img = np.where(_square() > 0, 180, 60).astype(np.float64) + rng.normal(0, 5, (40, 40))
    img = np.clip(img, 0, 255).astype(np.uint8)
    np.testing.assert_array_equal(threshold_image(img, "otsu"), _square())


def test_threshold_adaptive_marks_locally_bright_pixels():
    img = np.full((40, 40), 100, np.uint8)
    img[20, 20] = 130
    out = threshold_image(img, "adaptive", block_size=7, c=-5.0)
    assert out[20, 20] == 255 and np.count_nonzero(out) == 1


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"method": "median"}, "threshold method must be binary, otsu or adaptive, got 'median'"),
        ({"method": "binary", "value": 300}, "threshold value must be in 0-255, got 300"),
        ({"method": "adaptive", "block_size": 4}, "adaptive_block_size must be an odd integer >= 1, got 4"),
        ({"method": "adaptive", "block_size": 1}, "adaptive_block_size must be >= 3, got 1"),
    ],
)
def test_threshold_image_rejects_bad_parameters(kw, match):
    with pytest.raises(ImarkerError, match=match):
        threshold_image(_square(), **kw)


@pytest.mark.parametrize("bad", [np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8), np.float32), [[0, 1]]])
def test_postprocess_functions_require_grey_uint8(bad):
    calls = (lambda: threshold_image(bad, "otsu"), lambda: erode(bad, 3), lambda: gaussian_blur(bad, 3),
             lambda: morphology(bad, "open", 3))
    for call in calls:
        with pytest.raises(ImarkerError, match=r"image must be (uint8|a single-channel \(H, W\) grey image|a numpy array)"):
            call()


def test_erode_shrinks_a_square_by_half_the_kernel_per_side():
    out = erode(_square(side=20), 5, iterations=1)
    assert np.count_nonzero(out) == 16 * 16
    out2 = erode(_square(side=20), 3, iterations=2)
    assert np.count_nonzero(out2) == 16 * 16


def test_morphology_open_removes_specks_and_close_fills_holes():
    img = _square()
    img[2, 2] = 255  # speck
    opened = morphology(img, "open", 3)
    assert opened[2, 2] == 0 and np.count_nonzero(opened) == 400
    holed = _square()
    holed[20, 20] = 0
    assert morphology(holed, "close", 3)[20, 20] == 255


@pytest.mark.parametrize("k", [0, 2, 4, -1, -3, 3.0, True])
def test_even_negative_or_non_integer_kernel_sizes_are_rejected(k):
    with pytest.raises(ImarkerError, match=r"kernel_size must be an odd integer >= 1, got"):
        erode(_square(), k)
    with pytest.raises(ImarkerError, match=r"kernel_size must be an odd integer >= 1, got"):
        gaussian_blur(_square(), k)
    with pytest.raises(ImarkerError, match=r"kernel_size must be an odd integer >= 1, got"):
        morphology(_square(), "open", k)


def test_morphology_unknown_operation_and_erode_bad_iterations():
    with pytest.raises(ImarkerError, match="operation must be 'open' or 'close', got 'dilate'"):
        morphology(_square(), "dilate", 3)
    with pytest.raises(ImarkerError, match="iterations must be an integer >= 1, got 0"):
        erode(_square(), 3, iterations=0)


def test_gaussian_blur_preserves_mass_and_softens_edges():
    img = _square()
    out = gaussian_blur(img, 5)
    assert float(out.sum(dtype=np.int64)) == pytest.approx(float(img.sum(dtype=np.int64)), rel=0.01)
    assert 0 < out[10, 20] < 255  # the edge row became grey


def test_apply_roi_rect_and_circle_clear_outside():
    img = np.full((40, 40), 255, np.uint8)
    rect = apply_roi(img, RoiParams(shape="rect", x=5, y=10, width=8, height=4))
    assert np.count_nonzero(rect) == 32 and rect[10, 5] == 255 and rect[14, 5] == 0
    circ = apply_roi(img, RoiParams(shape="circle", x=20, y=20, radius=5))
    assert circ[20, 20] == 255 and circ[0, 0] == 0
    assert np.count_nonzero(circ) == pytest.approx(np.pi * 25, rel=0.25)


def test_postprocess_with_defaults_passes_a_mask_through():
    img = _square()
    np.testing.assert_array_equal(postprocess(img, PostprocessParams(), "none"), img)


def test_postprocess_auto_uses_the_modes_default_threshold():
    img = np.where(_square() > 0, 120, 20).astype(np.uint8)
    np.testing.assert_array_equal(postprocess(img, PostprocessParams(), "otsu"), _square())
    # explicit method overrides the mode default
    out = postprocess(img, PostprocessParams(threshold="binary", threshold_value=200), "otsu")
    assert not out.any()


def test_postprocess_chains_invert_erode_and_roi():
    p = PostprocessParams(invert=True, erode_kernel=3, roi=RoiParams(x=0, y=0, width=40, height=20))
    out = postprocess(_square(), p, "none")
    assert out[20:].max() == 0  # ROI cleared the lower half
    assert out[0, 0] == 255 and out[10, 20] == 0  # inverted, square (now dark) grown by erosion


def test_postprocess_blank_image_gives_blank_output():
    out = postprocess(np.zeros((32, 32), np.uint8), PostprocessParams(close_kernel=3, blur_kernel=3), "otsu")
    assert out.shape == (32, 32) and not out.any()


def test_postprocess_rejects_colour_input():
    with pytest.raises(ImarkerError, match=r"image must be (uint8|a single-channel \(H, W\) grey image|a numpy array)"):
        postprocess(np.zeros((8, 8, 3), np.uint8), PostprocessParams())


def test_otsu_of_the_sample_histogram_is_otsu_level_and_a_given_level_is_used():
    from imarker.postprocess import otsu_level, otsu_of_histogram, sample_histogram

    rng = np.random.default_rng(2)
    sq = _square(100, 50)
    img = np.where(sq > 0, 200, 40).astype(np.uint8) + rng.integers(0, 20, sq.shape).astype(np.uint8)
    hist = sample_histogram(img)
    assert hist.shape == (256,) and hist.sum() == 2500  # every second pixel of every second row
    assert sample_histogram(img[:40, :40]).sum() == 1600  # a small image whole
    assert otsu_of_histogram(hist) == otsu_level(img)
    np.testing.assert_array_equal(threshold_image(img, "otsu"), sq)  # the two clusters split
    np.testing.assert_array_equal(threshold_image(img, "otsu", level=otsu_level(img)), threshold_image(img, "otsu"))
    np.testing.assert_array_equal(threshold_image(img, "otsu", level=250), np.zeros_like(img))
    assert otsu_of_histogram(np.zeros(256)) == 0
    with pytest.raises(ImarkerError, match="hist must be 256 non-negative counts"):
        otsu_of_histogram(np.ones(10))
    with pytest.raises(ImarkerError, match="level must be in 0-255"):
        threshold_image(img, "otsu", level=300)
