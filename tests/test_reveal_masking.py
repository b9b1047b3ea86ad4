"""Unit tests of imarker.reveal.masking: HSV ranges, red wrap-around, presets, the revealer."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

import scenes
from conftest import REAL_DIR
from imarker.config import COLOR_PRESETS, MaskingParams
from imarker.reveal.masking import ColorRevealer, hsv_in_range, outside_range, relative_lower_bound, reveal_color
from imarker.types import Frame, ImarkerError


def _hsv_strip(hues, s=200, v=200) -> np.ndarray:
    """(8, len(hues), 3) HSV image, one column per hue."""
    hsv = np.zeros((8, len(hues), 3), np.uint8)
    hsv[..., 0] = np.asarray(hues, np.uint8)[None, :]
    hsv[..., 1] = s
    hsv[..., 2] = v
    return hsv


def test_hsv_in_range_is_inclusive():
    out = hsv_in_range(_hsv_strip([34, 35, 95, 96]), (35, 50, 40), (95, 255, 255))
    assert out[0].tolist() == [0, 255, 255, 0]


def test_hue_range_wrapping_around_red_selects_both_ends():
    hues = [0, 5, 10, 11, 90, 169, 170, 179]
    out = hsv_in_range(_hsv_strip(hues), (170, 70, 50), (10, 255, 255))
    assert out[0].tolist() == [255, 255, 255, 0, 0, 0, 255, 255]


def test_wrapped_range_still_applies_saturation_and_value_bounds():
    out = hsv_in_range(_hsv_strip([175, 5], s=30), (170, 70, 50), (10, 255, 255))
    assert not out.any()


@pytest.mark.parametrize(
    "lower, upper, match",
    [
        ((180, 0, 0), (10, 255, 255), "lower hue must be in 0-179"),
        ((0, 0, 0), (200, 255, 255), "upper hue must be in 0-179"),
        ((0, -1, 0), (10, 255, 255), "lower saturation/value must be in 0-255"),
        ((0, 0, 0), (10, 255, 256), "upper saturation/value must be in 0-255"),
        ((0, 0), (10, 255, 255), "lower must be three values H,S,V"),
        ((0, 200, 0), (10, 100, 255), "lower S,V must not exceed upper S,V"),
    ],
)
def test_hsv_bounds_outside_opencv_ranges_are_rejected(lower, upper, match):
    with pytest.raises(ImarkerError, match=match):
        hsv_in_range(_hsv_strip([0]), lower, upper)


@pytest.mark.parametrize(
    "name, bgr",
    [("green", (40, 160, 40)), ("blue", (200, 60, 20)), ("red", (20, 20, 200)), ("yellow", (30, 210, 220))],
)
def test_presets_classify_their_own_colour_as_board(name, bgr):
    img = np.zeros((8, 8, 3), np.uint8)
    img[:] = bgr
    lower, upper = COLOR_PRESETS[name]
    assert reveal_color(img, lower, upper).max() == 0  # board colour: nothing revealed
    dark = np.full((8, 8, 3), 15, np.uint8)
    assert reveal_color(dark, lower, upper).min() == 255  # blocked CSR cells: revealed


def test_reveal_color_recovers_the_csr_cells_of_a_rendered_scene():
    image, truth = scenes.masking_scene(noise=2.0)
    mask = reveal_color(image, *COLOR_PRESETS["green"])
    # ground truth: CSR (black) cells of the rendered code, warped the same way
    code, side, q = scenes.code_image("DICT_ARUCO_ORIGINAL", truth.id)
    layer, cov = scenes.warp_layer((code < 128).astype(np.float32), side, q, truth.corners)
    csr = (layer * cov) > 0.5
    sure = ((layer * cov) > 0.9) | ((layer * cov) < 0.1)  # ignore anti-aliased edge pixels
    agree = ((mask > 0) == csr)[sure].mean()
    assert agree > 0.995


def test_reveal_color_blank_board_gives_empty_mask():
    img = np.zeros((32, 32, 3), np.uint8)
    img[:] = (40, 120, 35)
    mask = reveal_color(img, *COLOR_PRESETS["green"])
    assert mask.shape == (32, 32) and mask.dtype == np.uint8 and not mask.any()


def test_reveal_color_needs_a_colour_uint8_image():
    with pytest.raises(ImarkerError, match=r"image must be a colour \(H, W, 3\) BGR image for masking; use mode thresholding"):
        reveal_color(np.zeros((16, 16), np.uint8), (0, 0, 0), (10, 255, 255))
    with pytest.raises(ImarkerError, match="image must be uint8"):
        reveal_color(np.zeros((16, 16, 3), np.float32), (0, 0, 0), (10, 255, 255))
    with pytest.raises(ImarkerError, match="image is too small"):
        reveal_color(np.zeros((4, 4, 3), np.uint8), (0, 0, 0), (10, 255, 255))


def test_color_revealer_explicit_bounds_override_the_preset():
    img = np.zeros((16, 16, 3), np.uint8)
    img[:] = (200, 60, 20)  # blue board
    green = ColorRevealer(MaskingParams(color="green"))
    explicit = ColorRevealer(MaskingParams(color="green", hsv_lower=(95, 60, 40), hsv_upper=(130, 255, 255)))
    frame = Frame(img)
    assert green.process(green.preprocess(frame)).image.min() == 255
    out = explicit.process(explicit.preprocess(frame))
    assert out.binary and out.image.max() == 0
    assert out.refine is not None and out.refine.shape == (16, 16)


def test_color_revealer_red_preset_wraps():
    rev = ColorRevealer(MaskingParams(color="red"))
    hsv = np.repeat(_hsv_strip([175, 3, 60], s=200, v=200), 4, axis=1)  # 8x12
    img = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)
    out = rev.process(rev.preprocess(Frame(img))).image
    assert out[0, ::4].tolist() == [0, 0, 255]


def test_color_revealer_rejects_grey_frames():
    rev = ColorRevealer()
    with pytest.raises(ImarkerError, match="frame must be a colour"):
        rev.preprocess(Frame(np.zeros((16, 16), np.uint8)))


# -- the compiled range test: bit-identical to OpenCV's conversion and inRange ------------------

def _opencv_outside(image: np.ndarray, lower, upper) -> np.ndarray:
    return cv2.bitwise_not(hsv_in_range(cv2.cvtColor(image, cv2.COLOR_BGR2HSV), lower, upper))


#: presets, red wrap-around, every hue, single values, edges of each channel, the raw hue's 150 seam
_EDGE_RANGES = [
    *COLOR_PRESETS.values(),
    ((0, 0, 0), (179, 255, 255)),
    ((0, 0, 0), (0, 0, 0)),
    ((179, 255, 255), (179, 255, 255)),
    ((10, 100, 0), (9, 255, 255)),
    ((175, 5, 200), (5, 250, 250)),
    ((149, 10, 10), (151, 200, 200)),
    ((150, 1, 1), (150, 254, 254)),
    ((151, 0, 0), (179, 255, 255)),
    ((0, 1, 0), (179, 1, 255)),
    ((30, 255, 0), (30, 255, 255)),
    ((0, 0, 255), (179, 255, 255)),
    ((90, 0, 1), (90, 255, 1)),
]


def test_outside_range_equals_opencv_on_every_colour():
    codes = np.arange(1 << 24, dtype=np.uint32)
    every = np.stack([(codes >> 16) & 255, (codes >> 8) & 255, codes & 255], -1).astype(np.uint8).reshape(4096, 4096, 3)
    hsv = cv2.cvtColor(every, cv2.COLOR_BGR2HSV)
    for lower, upper in _EDGE_RANGES:
        mask, value = outside_range(every, lower, upper)
        expected = cv2.bitwise_not(hsv_in_range(hsv, lower, upper))
        assert np.array_equal(mask, expected), (lower, upper, int(np.count_nonzero(mask != expected)))
        assert np.array_equal(value, hsv[:, :, 2])


def test_outside_range_equals_opencv_on_random_images_and_ranges():
    rng = np.random.default_rng(24)
    for _ in range(200):
        h, w = rng.integers(8, 40, 2)
        image = rng.integers(0, 256, (h, w, 3), np.uint8)
        image[rng.random((h, w)) < 0.2] = rng.choice([0, 1, 254, 255], 3)  # edge values, greys
        s, v = np.sort(rng.integers(0, 256, 2)), np.sort(rng.integers(0, 256, 2))
        hue = rng.integers(0, 180, 2)  # either order: lower > upper wraps around red
        lower, upper = (int(hue[0]), int(s[0]), int(v[0])), (int(hue[1]), int(s[1]), int(v[1]))
        mask, value = outside_range(image, lower, upper)
        assert np.array_equal(mask, _opencv_outside(image, lower, upper)), (lower, upper)
        assert np.array_equal(value, image.max(axis=2))


def _real_images():
    printed = Path(REAL_DIR).parent / "real-printed"
    paths = sorted(REAL_DIR.glob("*.png")) + sorted(printed.rglob("*.JPG")) + sorted(printed.rglob("*.png"))
    for path in paths:  # the printed photos at a quarter of their side (the same colours, fewer)
        flags = cv2.IMREAD_COLOR if path.parent == REAL_DIR else cv2.IMREAD_REDUCED_COLOR_4
        yield path.name, cv2.imread(str(path), flags)


@pytest.mark.skipif(not REAL_DIR.is_dir(), reason=f"real captures not found at {REAL_DIR}")
def test_outside_range_equals_opencv_on_the_real_images():
    ranges = [*COLOR_PRESETS.values(), ((170, 30, 20), (25, 220, 240)), ((60, 0, 0), (120, 40, 200))]
    seen = 0
    for name, image in _real_images():
        for lower, upper in ranges:
            mask, _ = outside_range(image, lower, upper)
            assert np.array_equal(mask, _opencv_outside(image, lower, upper)), (name, lower, upper)
        seen += 1
    assert seen >= 5


def test_color_revealer_equals_the_hsv_conversion_path():
    """The revealer's mask (tested at every pixel: ``coarse_tile`` 0), refine image and relative V
    bound are those of the HSV image's."""
    image, _ = scenes.masking_scene()
    params = MaskingParams(value_ratio=0.75, coarse_tile=0)
    rev = ColorRevealer(params)
    out = rev.process(rev.preprocess(Frame(image)))
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    lower = relative_lower_bound(hsv, *params.bounds, params.value_ratio)
    assert lower[2] > params.bounds[0][2]  # the bound was raised
    assert np.array_equal(out.image, cv2.bitwise_not(hsv_in_range(hsv, lower, params.bounds[1])))
    assert np.array_equal(out.refine, hsv[:, :, 2])


def test_color_revealer_refine_view_is_the_hsv_value_of_any_crop():
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (61, 97, 3), np.uint8)
    rev = ColorRevealer()
    for view in (img, img[5:40, 7:90], img[:, ::2]):  # contiguous, a crop, a strided view
        np.testing.assert_array_equal(rev.refine_view(view), cv2.cvtColor(np.ascontiguousarray(view), cv2.COLOR_BGR2HSV)[..., 2])
