"""Unit tests of imarker.reveal.spatial: homography estimation, mirroring, caching, gain."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import scenes
from imarker.config import SpatialParams
from imarker.reveal.spatial import (
    SpatialRevealer,
    align_second_view,
    apply_gain,
    estimate_gain_ratio,
    estimate_homography,
    mirror_matrix,
    registration_quality,
    spatial_difference,
)
from imarker import kernels
from imarker.reveal.base import ecc_warp
from imarker.rig import RigCalibration
from imarker.types import Frame, ImarkerError


def _gray(img):
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def _grid_error(h, h_true) -> float:
    """Mean distance between a 12x9 grid of second-view points mapped by h and by h_true, px."""
    xs, ys = np.meshgrid(np.linspace(20, scenes.W - 21, 12), np.linspace(20, scenes.H - 21, 9))
    p = np.stack([xs.ravel(), ys.ravel()], axis=1).reshape(-1, 1, 2)
    return float(np.linalg.norm(cv2.perspectiveTransform(p, h) - cv2.perspectiveTransform(p, h_true), axis=2).mean())


@pytest.fixture(scope="module", params=[True, False], ids=["mirrored", "unmirrored"])
def pair(request):
    first, second, truth, h = scenes.dual_pair(mirrored=request.param)
    return request.param, first, second, truth, h


def test_estimate_homography_recovers_the_known_homography_sub_pixel(pair):
    mirrored, first, second, _, h_true = pair
    est = estimate_homography(_gray(first), _gray(second))
    err = _grid_error(est.homography, h_true)
    assert err < 0.25, err  # measured ~0.03 px on both hypotheses
    assert est.mirrored is mirrored
    assert est.inliers > 100 and est.quality > 0.8


def test_estimate_homography_with_the_wrong_forced_hypothesis_registers_worse(pair):
    mirrored, first, second, _, _ = pair
    right = estimate_homography(_gray(first), _gray(second), mirrored="yes" if mirrored else "no")
    try:
        wrong = estimate_homography(_gray(first), _gray(second), mirrored="no" if mirrored else "yes")
    except ImarkerError:
        return  # no consistent matches at all under the wrong hypothesis
    assert wrong.quality < right.quality - 0.2


def test_estimate_homography_rejects_bad_arguments():
    g = np.zeros((64, 64), np.uint8)
    with pytest.raises(ImarkerError, match="mirrored must be 'auto', 'yes' or 'no', got 'maybe'"):
        estimate_homography(g, g, mirrored="maybe")
    with pytest.raises(ImarkerError, match="first must be a single-channel"):
        estimate_homography(np.zeros((64, 64, 3), np.uint8), g)


def test_estimate_homography_on_a_textureless_pair_says_how_to_fix_it():
    g = np.full((120, 160), 128, np.uint8)
    with pytest.raises(ImarkerError, match="could not register the two views.*imarker calibrate rig"):
        estimate_homography(g, g)


def test_mirror_matrix_flips_x_about_the_image_centre():
    m = mirror_matrix(640)
    p = m @ np.array([0.0, 5.0, 1.0])
    assert tuple(p) == (639.0, 5.0, 1.0)
    np.testing.assert_allclose(m @ m, np.eye(3))


def test_registration_quality_is_one_for_identical_views_and_lower_when_misregistered():
    g = _gray(scenes.dual_pair()[0])
    assert registration_quality(g, g, np.eye(3)) == pytest.approx(1.0, abs=1e-6)
    shifted = np.array([[1.0, 0, 12], [0, 1, 0], [0, 0, 1]])
    assert registration_quality(g, g, shifted) < 0.9


def test_gain_ratio_matches_the_known_gain_within_three_percent(pair):
    _, first, second, _, h_true = pair
    aligned = align_second_view(_gray(second), h_true, (scenes.W, scenes.H))
    assert estimate_gain_ratio(_gray(first), aligned) == pytest.approx(1.15, rel=0.03)


def test_spatial_difference_reveals_the_csr_cells():
    first, second, truth, h = scenes.dual_pair()
    aligned = align_second_view(_gray(second), h, (scenes.W, scenes.H))
    diff = spatial_difference(_gray(first), aligned)
    layer, _ = scenes.polarized_pair_layers(truth.id, "DICT_ARUCO_ORIGINAL", truth.size, 0.5, 0.0)
    assert diff[layer > 0.9].mean() > 100 and diff[layer < 0.1].mean() < 25


def test_spatial_difference_rejects_different_sizes():
    with pytest.raises(ImarkerError, match="views differ in size"):
        spatial_difference(np.zeros((16, 16), np.uint8), np.zeros((16, 24), np.uint8))


def _process(rev, first, second):
    return rev.process(rev.preprocess(Frame(first, second=second)))


def test_spatial_revealer_reuses_the_cached_homography():
    first, second, _, h_true = scenes.dual_pair()
    rev = SpatialRevealer(SpatialParams(check_every=1))
    outs = [_process(rev, first, second) for _ in range(4)]
    assert rev.estimates == 1
    assert "estimated" in outs[0].info and all("estimated" not in o.info for o in outs[1:])
    assert _grid_error(rev.homography, h_true) < 0.25


def test_spatial_revealer_re_estimates_when_the_second_camera_moves():
    first, second, _, h_true = scenes.dual_pair()
    rev = SpatialRevealer(SpatialParams(check_every=1))
    _process(rev, first, second)
    bump = np.float32([[1, 0, 14], [0, 1, -9]])  # the second camera was knocked: a new registration
    moved = cv2.warpAffine(second, bump, (scenes.W, scenes.H), borderMode=cv2.BORDER_REFLECT)
    out = _process(rev, first, moved)
    assert out.info.get("reestimated") is True and rev.estimates == 2
    h_moved = h_true @ np.linalg.inv(np.vstack([bump, [0, 0, 1]]))
    assert _grid_error(rev.homography, h_moved) < 0.5


def test_spatial_revealer_normalises_a_known_gain():
    first, second, _, _ = scenes.dual_pair(gain=1.3)
    rev = SpatialRevealer()
    out = _process(rev, first, second)
    assert out.info["gain_ratio"] == pytest.approx(1.3, rel=0.03)


def test_spatial_revealer_uses_a_rig_without_estimating():
    first, second, _, h_true = scenes.dual_pair()
    rig = RigCalibration(h_true, (scenes.W, scenes.H), (scenes.W, scenes.H), mirrored=True, gain_ratio=1.15)
    rev = SpatialRevealer(rig=rig)
    out = _process(rev, first, second)
    assert rev.estimates == 0 and out.image is not None and out.image.shape == (scenes.H, scenes.W)


def test_spatial_pair_with_different_sizes_is_an_error_or_resized_on_request():
    first, second, _, _ = scenes.dual_pair()
    small = cv2.resize(second, (320, 240))
    with pytest.raises(ImarkerError, match=r"the two views differ in size \(640x480 vs 320x240\).*resize_second"):
        SpatialRevealer().preprocess(Frame(first, second=small))
    g1, g2 = SpatialRevealer(SpatialParams(resize_second=True)).preprocess(Frame(first, second=small))
    assert g1.shape == g2.shape == (scenes.H, scenes.W)


def test_spatial_revealer_needs_a_second_view():
    with pytest.raises(ImarkerError, match="spatial mode needs a pair of views"):
        SpatialRevealer().preprocess(Frame(np.zeros((32, 32), np.uint8)))


def test_spatial_revealer_rig_size_mismatch_is_an_error():
    rig = RigCalibration(np.eye(3), (320, 240), (320, 240))
    with pytest.raises(ImarkerError, match="rig file is valid for 320x240"):
        SpatialRevealer(rig=rig).preprocess(Frame(np.zeros((48, 64), np.uint8), second=np.zeros((48, 64), np.uint8)))


def test_apply_gain_scales_once_and_skips_gains_within_the_tolerance():
    img = np.full((16, 16), 100, np.uint8)
    assert (apply_gain(img, 1.3) == 130).all()
    assert apply_gain(img, 1.004, tolerance=0.005) is img
    assert (apply_gain(np.full((16, 16), 250, np.uint8), 1.3) == 255).all()  # saturates
    with pytest.raises(ImarkerError, match="gain must be > 0"):
        apply_gain(img, 0.0)


def test_spatial_difference_is_zero_outside_the_valid_region():
    a = np.full((16, 16), 200, np.uint8)
    b = np.full((16, 16), 50, np.uint8)
    valid = np.zeros((16, 16), np.uint8)
    valid[:, :8] = 255
    d = spatial_difference(a, b, valid)
    assert (d[:, :8] == 150).all() and (d[:, 8:] == 0).all()
    with pytest.raises(ImarkerError, match="valid mask differs in size"):
        spatial_difference(a, b, valid[:8])


def test_spatial_revealer_output_is_its_public_functions_composed():
    first, second, _, _ = scenes.dual_pair(gain=1.3)
    rev = SpatialRevealer()
    g1, g2 = rev.preprocess(Frame(first, second=second))
    out = rev.process((g1, g2))
    aligned = apply_gain(align_second_view(g2, rev.homography, (scenes.W, scenes.H)), out.info["gain_ratio"])
    valid = align_second_view(np.full_like(g2, 255), rev.homography, (scenes.W, scenes.H))
    expected = spatial_difference(g1, aligned, np.where(valid > 0, 255, 0).astype(np.uint8))
    assert np.mean(np.abs(out.image.astype(int) - expected.astype(int))) < 0.5


def test_ecc_warp_recovers_a_known_translation_and_reports_failure():
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (120, 160)).astype(np.float32), (0, 0), 3)
    moved = cv2.warpAffine(img, np.float32([[1, 0, 2.5], [0, 1, -1.5]]), (160, 120), borderMode=cv2.BORDER_REFLECT)
    warp, rho = ecc_warp(img, moved, "translation")
    assert warp is not None and rho > 0.7  # reflected borders do not match
    np.testing.assert_allclose(warp[:, 2], [2.5, -1.5], atol=0.1)
    assert ecc_warp(np.zeros((32, 32), np.float32), np.zeros((32, 32), np.float32)) == (None, 0.0)
    with pytest.raises(ImarkerError, match="motion must be one of"):
        ecc_warp(img, moved, "projective")


def test_spatial_revealer_does_not_retry_a_failed_re_estimation_at_every_check():
    first, second, _, h_true = scenes.dual_pair()
    rig = RigCalibration(h_true, (scenes.W, scenes.H), (scenes.W, scenes.H), mirrored=True)
    rev = SpatialRevealer(SpatialParams(check_every=1), rig=rig)
    _process(rev, first, second)
    flat = np.full_like(second, 128)  # the second view goes blank: nothing to register on
    out = _process(rev, first, flat)
    assert "reestimate_failed" in out.info and rev.estimates == 0
    later = [_process(rev, first, flat) for _ in range(2)]
    # the same (low) quality again is no new fall: the rig is kept, no ~2 s estimate attempt per check
    assert all("reestimate_failed" not in o.info and "registration_quality" in o.info for o in later)
    np.testing.assert_allclose(rev.homography, h_true)


def test_spatial_revealer_windowed_crop_is_the_whole_difference_there():
    first, second, _, h_true = scenes.dual_pair()
    rig = RigCalibration(h_true, (scenes.W, scenes.H), (scenes.W, scenes.H), mirrored=True)
    whole, windowed = SpatialRevealer(rig=rig), SpatialRevealer(rig=rig)
    a = _process(whole, first, second)
    _process(windowed, first, second)  # the first frame registers and qualifies on the whole frame
    prepared = windowed.preprocess(Frame(first, second=second))
    b = windowed.process_windowed(prepared)
    assert b.image is None and b.crop is not None
    covered = []
    for x0, y0, x1, y1 in ((16, 8, scenes.W // 2, scenes.H // 2), (100, 80, 164, 144), (0, 0, 48, 40),
                           (scenes.W - 64, scenes.H - 48, scenes.W, scenes.H)):
        # the fused pass samples each pixel as the whole frame's does, wherever its window starts
        np.testing.assert_array_equal(b.crop(x0, y0, x1, y1), a.image[y0:y1, x0:x1], err_msg=str((x0, y0, x1, y1)))
        covered.append(bool(windowed._valid[y0:y1, x0:x1].all()))
        # where the second view does not reach, the difference is 0 as in the whole frame's
        assert not b.crop(x0, y0, x1, y1)[windowed._valid[y0:y1, x0:x1] == 0].any()
    assert True in covered and False in covered  # windows differenced with and without the mask


def test_view_pair_converts_only_the_regions_asked_and_unpacks_as_the_grey_pair():
    from imarker.reveal.spatial import ViewPair

    first, second, _, h_true = scenes.dual_pair()
    rev = SpatialRevealer(rig=RigCalibration(h_true, (scenes.W, scenes.H), (scenes.W, scenes.H), mirrored=True))
    pair = rev.preprocess_windowed(Frame(first, second=second))
    assert isinstance(pair, ViewPair) and pair.shape == (scenes.H, scenes.W)
    g1, g2 = rev.preprocess(Frame(first, second=second))
    np.testing.assert_array_equal(pair.first_grey(10, 20, 90, 70), g1[20:70, 10:90])
    np.testing.assert_array_equal(pair.second_grey(0, 0, 64, 32), g2[:32, :64])
    a, b = pair
    np.testing.assert_array_equal(a, g1)
    np.testing.assert_array_equal(b, g2)
    with pytest.raises(ImarkerError, match="views differ in size"):
        ViewPair(first, second[:100])


# -- the fused difference (imarker.kernels.warp_difference) against OpenCV's calls -----------------
def _opencv_path(first, second, h, gain):
    """What SpatialRevealer did with OpenCV: warp, gain, absdiff and the coverage mask."""
    size = (first.shape[1], first.shape[0])
    valid = cv2.warpPerspective(np.full(second.shape, 255, np.uint8), h, size, flags=cv2.INTER_NEAREST)
    aligned = align_second_view(second, h, size)
    if gain != 1.0:
        aligned = apply_gain(aligned, gain)
    return aligned, spatial_difference(first, aligned, valid), valid


def _fused(first, second, h, gain, valid):
    inv = np.linalg.inv(h)
    inv /= inv[2, 2]
    seg = kernels.warp_segment(inv, first.shape[1], first.shape[0])
    assert seg > 0
    return kernels.warp_difference(first, second, inv, gain, valid, seg, first.shape[1], histogram=True)


def _levels_apart(a, b) -> tuple[int, float]:
    d = np.abs(a.astype(int) - b)
    return int(d.max()), float(np.count_nonzero(d)) / d.size


def _random_rig(rng, w: int, h: int) -> np.ndarray:
    """A dual rig's homography: rotation within 10 degrees, scale 0.9-1.1, a shift, perspective
    terms, mirrored half of the time."""
    a, s = rng.uniform(-0.17, 0.17), rng.uniform(0.9, 1.1)
    p = rng.uniform(-0.01, 0.01, 2) / max(w, h)  # (the benchmark rig: 0.002)
    m = np.array([[s * np.cos(a), -s * np.sin(a), rng.uniform(-8, 8)], [s * np.sin(a), s * np.cos(a), rng.uniform(-8, 8)],
                  [p[0], p[1], 1.0]])
    return m @ mirror_matrix(w) if rng.random() < 0.5 else m


def test_fused_difference_is_opencvs_within_three_levels_on_random_images_and_rigs():
    # sample positions within WARP_POSITION_TOLERANCE (1/64 px) of OpenCV's: at most
    # 255 * sqrt(2) / 64 levels on a pixel-noise image in theory, three measured (one of them the
    # gain's rounding); a few per cent of a smooth image's pixels differ at all
    rng = np.random.default_rng(3)
    for k in range(24):
        w, h = (int(v) for v in rng.integers(24, 160, 2))
        second = rng.integers(0, 256, (h, w), dtype=np.uint8)
        smooth = k % 2 == 0
        if smooth:
            second = cv2.normalize(cv2.GaussianBlur(second, (0, 0), 2.0), None, 0, 255, cv2.NORM_MINMAX)
        first = rng.integers(0, 256, (h, w), dtype=np.uint8)
        rig, gain = _random_rig(rng, w, h), float(rng.choice([1.0, 1.2, 0.85]))
        aligned0, diff0, valid = _opencv_path(first, second, rig, gain)
        aligned, diff, _ = _fused(first, second, rig, gain, valid)
        for name, got, want in (("aligned", aligned, aligned0), ("difference", diff, diff0)):
            most, share = _levels_apart(got, want)
            assert most <= 3, (k, name, most)
            if smooth:
                assert share < 0.05, (k, name, share)
        assert not diff[valid == 0].any()


def test_fused_difference_with_exact_sample_positions_is_opencvs_bit_for_bit():
    # an integer shift puts every sample on a pixel: what remains is the arithmetic (bilinear
    # weights, rounding, the gain's saturation, the mask, the border's 0)
    rng = np.random.default_rng(5)
    second = rng.integers(0, 256, (61, 83), dtype=np.uint8)
    first = rng.integers(0, 256, (61, 83), dtype=np.uint8)
    for rig in (np.eye(3), np.array([[1.0, 0, 3], [0, 1, -2], [0, 0, 1]]), mirror_matrix(83)):
        for gain in (1.0, 1.37, 0.8):
            aligned0, diff0, valid = _opencv_path(first, second, rig, gain)
            aligned, diff, _ = _fused(first, second, rig, gain, valid)
            np.testing.assert_array_equal(aligned, aligned0)
            np.testing.assert_array_equal(diff, diff0)


def test_fused_difference_is_opencvs_within_two_levels_on_the_benchmark_rig():
    from imarker.sim import make_scene, pair_homography, render_sequence

    scene = make_scene("dual", "visible", width=1024, height=768, distance=0.5, size=0.07)
    r = next(iter(render_sequence(scene, 1, rng=0)))
    first, second = _gray(r.image), _gray(r.second)
    rig = pair_homography(scene.setup, 1024)
    aligned0, diff0, valid = _opencv_path(first, second, rig, 1.03)
    aligned, diff, _ = _fused(first, second, rig, 1.03, valid)
    for got, want in ((aligned, aligned0), (diff, diff0)):
        most, share = _levels_apart(got, want)
        assert most <= 2 and share < 0.01, (most, share)  # measured 2 levels, 0.46 %


def test_fused_difference_histogram_is_the_one_postprocessing_samples():
    from imarker.postprocess import otsu_level, sample_histogram

    first, second, _, h_true = scenes.dual_pair()
    g1, g2 = _gray(first), _gray(second)
    _, _, valid = _opencv_path(g1, g2, h_true, 1.0)
    _, diff, hist = _fused(g1, g2, h_true, 1.15, valid)
    np.testing.assert_array_equal(hist, sample_histogram(diff))
    small = _fused(g1[:40, :60], g2, h_true, 1.15, valid[:40, :60])  # below 4096 px: every pixel
    np.testing.assert_array_equal(small[2], sample_histogram(small[1]))
    rev = SpatialRevealer(rig=RigCalibration(h_true, (scenes.W, scenes.H), (scenes.W, scenes.H), mirrored=True))
    _process(rev, first, second)  # (a check frame: the gain measured, then applied by OpenCV's call)
    out = _process(rev, first, second)
    assert out.level is not None and out.level == otsu_level(out.image)


def test_warp_segment_declines_homographies_beyond_the_fused_pass():
    w, h = 320, 240
    assert kernels.warp_segment(np.eye(3), w, h) == w  # no perspective: one segment a row
    turned = cv2.getRotationMatrix2D((160, 120), 40, 1.0)
    assert kernels.warp_segment(np.vstack([turned, [0, 0, 1]]), w, h) == 0  # rows cross source rows
    assert kernels.warp_segment(np.diag([2.0, 2.0, 1.0]), w, h) == 0  # two source px a pixel
    assert kernels.warp_segment(np.array([[1.0, 0, 0], [0, 1, 0], [-1 / 200, 0, 1]]), w, h) == 0  # horizon in view
    seg = kernels.warp_segment(np.array([[1.0, 0, 0], [0, 1, 0], [1e-4, 0, 1]]), w, h)
    assert 16 <= seg < w  # perspective: segments short enough for the tolerance


def test_spatial_revealer_uses_opencvs_warp_for_a_rig_beyond_the_fused_pass():
    first, second, _, _ = scenes.dual_pair()
    rig = np.vstack([cv2.getRotationMatrix2D((scenes.W / 2, scenes.H / 2), 35, 1.0), [0, 0, 1]])
    rev = SpatialRevealer(SpatialParams(gain_normalize=False), rig=RigCalibration(rig, (scenes.W, scenes.H), (scenes.W, scenes.H)))
    g1, g2 = rev.preprocess(Frame(first, second=second))
    out = rev.process((g1, g2))
    _, expected, _ = _opencv_path(g1, g2, rig, 1.0)
    np.testing.assert_array_equal(out.image, expected)
    assert out.level is None
