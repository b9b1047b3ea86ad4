"""Unit tests of imarker.reveal.thresholding: channel selection, fixed range, automatic thresholds."""

from __future__ import annotations

import numpy as np
import pytest

import scenes
from imarker.config import MarkerParams, RecognitionParams, ThresholdingParams
from imarker.recognition import MarkerDetector
from imarker.reveal.thresholding import RangeRevealer, auto_block_size, auto_threshold, reveal_range, select_channel
from imarker.types import Frame, ImarkerError


@pytest.fixture(scope="module")
def detector():
    # the reveal under test alone: OpenCV's search of the revealed mask (the own quad search would
    # find the codes in the grey image whatever the threshold)
    return MarkerDetector(MarkerParams(), RecognitionParams(candidates="opencv"))


def _bgr() -> np.ndarray:
    img = np.zeros((8, 8, 3), np.uint8)
    img[..., 0], img[..., 1], img[..., 2] = 10, 20, 30
    return img


@pytest.mark.parametrize(
    "channel, value", [("blue", 10), ("green", 20), ("red", 30), ("gray", round(0.114 * 10 + 0.587 * 20 + 0.299 * 30))]
)
def test_select_channel_picks_the_bgr_channel(channel, value):
    out = select_channel(_bgr(), channel)
    assert out.shape == (8, 8) and out.dtype == np.uint8 and int(out[0, 0]) == value


@pytest.mark.parametrize("channel", ["gray", "blue", "red"])
def test_select_channel_passes_mono_frames_through(channel):
    mono = np.arange(64, dtype=np.uint8).reshape(8, 8)
    out = select_channel(mono, channel)
    assert out is mono or np.array_equal(out, mono)
    np.testing.assert_array_equal(select_channel(mono[..., None], channel), mono)


def test_select_channel_rejects_unknown_channel_and_bad_images():
    with pytest.raises(ImarkerError, match="channel must be gray, blue, green or red, got 'uv'"):
        select_channel(_bgr(), "uv")
    with pytest.raises(ImarkerError, match="image must be uint8"):
        select_channel(_bgr().astype(np.float64), "gray")
    with pytest.raises(ImarkerError, match=r"image must be \(H, W\) or \(H, W, 3\)"):
        select_channel(np.zeros((8, 8, 4), np.uint8), "gray")


def test_reveal_range_is_inclusive_at_both_ends():
    gray = np.tile(np.arange(8, dtype=np.uint8) + 98, (8, 1))  # 98..105
    out = reveal_range(gray, 100, 103)
    assert out[0].tolist() == [0, 0, 255, 255, 255, 255, 0, 0]


@pytest.mark.parametrize("low, high", [(-1, 10), (10, 256), (50, 40)])
def test_reveal_range_rejects_bad_ranges(low, high):
    with pytest.raises(ImarkerError, match=rf"range must satisfy 0 <= low <= high <= 255, got {low},{high}"):
        reveal_range(np.zeros((8, 8), np.uint8), low, high)


def test_reveal_range_needs_a_grey_image():
    with pytest.raises(ImarkerError, match=r"gray must be a single-channel \(H, W\) grey image"):
        reveal_range(_bgr(), 0, 10)


def test_auto_block_size_is_odd_and_about_a_twelfth_of_the_short_side():
    assert auto_block_size((480, 640)) == 41
    assert auto_block_size((100, 100)) == 15
    assert all(auto_block_size((h, 999)) % 2 == 1 for h in (120, 240, 360, 1080))


def test_auto_threshold_rejects_bad_method_and_block():
    g = np.zeros((16, 16), np.uint8)
    with pytest.raises(ImarkerError, match="method must be 'adaptive' or 'otsu', got 'mean'"):
        auto_threshold(g, "mean")
    with pytest.raises(ImarkerError, match="block_size must be odd and >= 3"):
        auto_threshold(g, "adaptive", block_size=4)


def test_auto_threshold_blank_image_gives_no_detections(detector):
    g = np.full((64, 64), 90, np.uint8)
    for method in ("adaptive", "otsu"):
        out = auto_threshold(g, method)
        assert out.shape == g.shape and out.dtype == np.uint8
        assert detector.detect(out, g) == []


@pytest.mark.parametrize("method", ["adaptive", "otsu"])
def test_auto_threshold_decodes_the_uv_scene_with_a_hot_spot(detector, method):
    img, truth = scenes.uv_scene(hotspot=True)
    dets = detector.detect(auto_threshold(img, method), img)
    assert [d.id for d in dets] == [truth.id]
    assert scenes.corner_error(dets[0].corners, truth.corners) < 0.5


def test_adaptive_threshold_copes_with_a_hot_spot_where_no_global_threshold_does(detector):
    # uv_scene's hot spot is wide enough that Otsu also decodes its single marker (measured), so
    # the contrast needs two markers at very different illumination.
    img, truths = scenes.uv_two_marker_scene(seed=0)
    want = sorted(t.id for t in truths)
    assert sorted(d.id for d in detector.detect(auto_threshold(img, "adaptive"), img)) == want
    assert sorted(d.id for d in detector.detect(auto_threshold(img, "otsu"), img)) != want
    both = [t for t in range(0, 256, 2) if sorted(d.id for d in detector.detect(reveal_range(img, t + 1, 255), img)) == want]
    assert both == []


def test_range_revealer_fixed_range_and_automatic():
    img, truth = scenes.uv_scene(hotspot=False)
    fixed = RangeRevealer(ThresholdingParams(range=(60, 255)))
    out = fixed.process(fixed.preprocess(Frame(img)))
    assert out.binary and out.refine is img
    np.testing.assert_array_equal(out.image, reveal_range(img, 60, 255))
    auto = RangeRevealer(ThresholdingParams(method="otsu"))
    np.testing.assert_array_equal(auto.process(auto.preprocess(Frame(img))).image, auto_threshold(img, "otsu"))


def test_range_revealer_uses_the_configured_channel():
    img = np.zeros((16, 16, 3), np.uint8)
    img[..., 2] = 200  # only red is bright
    rev = RangeRevealer(ThresholdingParams(channel="red", range=(100, 255)))
    assert rev.process(rev.preprocess(Frame(img))).image.min() == 255
    rev_b = RangeRevealer(ThresholdingParams(channel="blue", range=(100, 255)))
    assert rev_b.process(rev_b.preprocess(Frame(img))).image.max() == 0
