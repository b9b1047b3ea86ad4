"""Unit tests of imarker.reveal.temporal: absolute differences, undefined frames, flags, motion."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import scenes
from imarker.config import PipelineConfig, TemporalParams, with_overrides
from imarker.reveal.temporal import TemporalRevealer, difference_signal, estimate_shift, temporal_difference
from imarker.types import Frame, ImarkerError, Polarization


def _gray(frames):
    return [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames]


def _run(revealer, frames, states=None):
    states = states or [Polarization.UNKNOWN] * len(frames)
    return [revealer.process(revealer.preprocess(Frame(f, index=i, polarization=s))) for i, (f, s) in enumerate(zip(frames, states))]


def _csr_mask(truth):
    layer, _ = scenes.polarized_pair_layers(truth.id, "DICT_ARUCO_ORIGINAL", truth.size, 0.5, 0.0)
    return layer > 0.9


def test_absdiff_gives_equal_signal_for_on_off_and_off_on_where_saturating_subtract_loses_every_other_pair():
    frames, _ = scenes.temporal_frames(n=6)
    g = _gray(frames)
    absd = [difference_signal(temporal_difference(g[i], g[i + 1])) for i in range(5)]
    sub = [difference_signal(cv2.subtract(g[i + 1], g[i])) for i in range(5)]  # the reference's f_t - f_{t-1}
    assert max(absd) - min(absd) <= 0.05 * max(absd)  # ON->OFF and OFF->ON alike
    assert min(absd) > 100
    # the saturating subtraction keeps signal only on OFF->ON pairs (odd i -> even i+1)
    assert all(sub[i] < 0.15 * absd[i] for i in (0, 2, 4))
    assert all(sub[i] > 0.9 * absd[i] for i in (1, 3))


def test_temporal_difference_is_symmetric_and_marks_the_csr_cells():
    frames, truth = scenes.temporal_frames(n=2)
    g = _gray(frames)
    d = temporal_difference(g[0], g[1])
    np.testing.assert_array_equal(d, temporal_difference(g[1], g[0]))
    csr = _csr_mask(truth)
    assert d[csr].mean() > 100 and d[~csr].mean() < 5


def test_temporal_difference_rejects_size_mismatch_and_colour():
    a = np.zeros((16, 16), np.uint8)
    with pytest.raises(ImarkerError, match="frames differ in size"):
        temporal_difference(a, np.zeros((16, 20), np.uint8))
    with pytest.raises(ImarkerError, match="previous must be a single-channel"):
        temporal_difference(np.zeros((16, 16, 3), np.uint8), a)


def test_difference_signal_is_the_high_percentile_above_the_median():
    d = np.zeros((100, 100), np.uint8)
    assert difference_signal(d) == 0.0
    d[:10, :10] = 120  # 1 % of the pixels
    assert difference_signal(d) == 120.0


def test_temporal_revealer_skips_the_first_frame_with_a_reason():
    frames, _ = scenes.temporal_frames(n=1)
    (out,) = _run(TemporalRevealer(), frames)
    assert out.image is None and out.skipped.startswith("first frame")


def test_temporal_revealer_outputs_the_difference_of_consecutive_frames():
    frames, _ = scenes.temporal_frames(n=3)
    outs = _run(TemporalRevealer(TemporalParams(align="off")), frames)
    g = _gray(frames)
    np.testing.assert_array_equal(outs[1].image, cv2.absdiff(g[0], g[1]))
    np.testing.assert_array_equal(outs[2].image, cv2.absdiff(g[1], g[2]))
    assert outs[2].info["signal"] > 100 and outs[2].skipped == ""


def test_temporal_revealer_skips_undefined_frames_and_pairs_the_next_with_the_last_good_one():
    good, _ = scenes.temporal_frames(n=8)
    half, _ = scenes.temporal_frames(n=8, undefined=(4,))
    seq = good[:4] + [half[4]] + good[4:]  # ON OFF ON OFF (half-way) ON OFF ...
    outs = _run(TemporalRevealer(TemporalParams(align="off")), seq)
    assert outs[4].image is None and outs[4].skipped.startswith("undefined polarization: weak difference")
    assert all(o.image is not None for o in outs[1:4] + outs[5:])
    g = _gray(seq)
    np.testing.assert_array_equal(outs[5].image, cv2.absdiff(g[3], g[5]))  # paired with frame 3


def test_temporal_revealer_respects_source_polarization_flags():
    frames, _ = scenes.temporal_frames(n=4)
    states = [Polarization.ON, Polarization.UNDEFINED, Polarization.OFF, Polarization.OFF]
    outs = _run(TemporalRevealer(TemporalParams(align="off")), frames[:1] + frames[:1] + frames[1:3], states)
    assert outs[1].skipped == "undefined polarization (flagged by the source)"
    assert outs[2].image is not None  # ON -> OFF
    assert outs[3].skipped == "same polarization as the previous frame"


def test_temporal_revealer_skips_a_flagged_undefined_first_frame():
    frames, _ = scenes.temporal_frames(n=2)
    outs = _run(TemporalRevealer(), frames, [Polarization.UNDEFINED, Polarization.ON])
    assert outs[0].skipped == "undefined polarization (flagged by the source)"
    assert outs[1].skipped.startswith("first frame")


def test_temporal_revealer_ignores_flags_when_told_to():
    frames, _ = scenes.temporal_frames(n=2)
    outs = _run(TemporalRevealer(TemporalParams(use_polarization_flags=False)), frames, [Polarization.ON, Polarization.ON])
    assert outs[1].image is not None


def test_temporal_revealer_reset_forgets_the_reference():
    frames, _ = scenes.temporal_frames(n=2)
    rev = TemporalRevealer()
    _run(rev, frames)
    assert rev.typical_signal > 100
    rev.reset()
    assert rev.typical_signal == 0.0
    assert _run(rev, frames[:1])[0].skipped.startswith("first frame")


def test_temporal_revealer_rejects_a_size_change():
    rev = TemporalRevealer()
    rev.process(rev.preprocess(Frame(np.zeros((32, 32), np.uint8))))
    with pytest.raises(ImarkerError, match="frame size changed"):
        rev.process(rev.preprocess(Frame(np.zeros((32, 48), np.uint8))))


def test_estimate_shift_recovers_a_known_background_shift_within_half_a_pixel():
    bg = np.clip(scenes.textured_background(0), 0, 255)
    for dx, dy in ((8.0, -4.0), (2.6, -1.7), (-1.25, 3.5)):
        moved = cv2.warpAffine(bg, np.float32([[1, 0, dx], [0, 1, dy]]), (scenes.W, scenes.H), borderMode=cv2.BORDER_REFLECT)
        s = estimate_shift(bg.astype(np.uint8), moved.astype(np.uint8))
        assert np.hypot(s.dx - dx, s.dy - dy) < 0.5, (dx, dy, s)


def test_estimate_shift_rejects_colour_frames():
    with pytest.raises(ImarkerError, match="current must be a single-channel"):
        estimate_shift(np.zeros((16, 16), np.uint8), np.zeros((16, 16, 3), np.uint8))


@pytest.mark.parametrize("align", ["auto", "ecc"])
def test_motion_compensation_recovers_a_known_shift_within_half_a_pixel(align):
    shift = (2.6, -1.7)
    frames, truth = scenes.temporal_frames(n=4, shift=shift)
    outs = _run(TemporalRevealer(TemporalParams(align=align)), frames)
    for o in outs[1:]:
        dx, dy = o.info["shift_px"]
        assert np.hypot(dx - shift[0], dy - shift[1]) < 0.5, (align, o.info)
        assert o.info.get("aligned") is True


def test_motion_compensation_cleans_the_background_of_the_difference():
    frames, truth = scenes.temporal_frames(n=3, shift=(2.6, -1.7))
    aligned = _run(TemporalRevealer(TemporalParams(align="auto")), frames)[2].image
    raw = _run(TemporalRevealer(TemporalParams(align="off")), frames)[2].image
    csr = _csr_mask(truth)
    assert aligned[~csr].mean() < 0.5 * raw[~csr].mean()


@pytest.mark.parametrize("align", ["auto", "ecc"])
def test_motion_compensation_is_not_applied_without_motion(align):
    frames, _ = scenes.temporal_frames(n=4)
    outs = _run(TemporalRevealer(TemporalParams(align=align)), frames)
    g = _gray(frames)
    for i, o in enumerate(outs[1:], start=1):
        assert "aligned" not in o.info
        np.testing.assert_array_equal(o.image, cv2.absdiff(g[i - 1], g[i]))


def test_estimate_shift_euclidean_recovers_a_small_rotation_and_rejects_other_motions():
    bg = np.clip(scenes.textured_background(0), 0, 255).astype(np.uint8)
    rot = cv2.getRotationMatrix2D((scenes.W / 2, scenes.H / 2), 1.0, 1.0)
    moved = cv2.warpAffine(bg, rot, (scenes.W, scenes.H), borderMode=cv2.BORDER_REFLECT)
    s = estimate_shift(bg, moved, "euclidean")
    assert s.converged and s.response > 0.8
    angle = np.degrees(np.arctan2(s.warp[1, 0], s.warp[0, 0]))
    assert abs(abs(angle) - 1.0) < 0.2, angle
    with pytest.raises(ImarkerError, match="motion must be 'translation' or 'euclidean'"):
        estimate_shift(bg, moved, "homography")


def test_temporal_revealer_output_is_temporal_difference_of_the_aligned_reference():
    frames, _ = scenes.temporal_frames(n=3, shift=(2.6, -1.7))
    outs = _run(TemporalRevealer(TemporalParams(align="auto")), frames)
    g = _gray(frames)
    s = estimate_shift(g[1], g[2])
    ref = cv2.warpAffine(g[1], s.warp, (scenes.W, scenes.H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    np.testing.assert_array_equal(outs[2].image, temporal_difference(ref, g[2]))


def test_each_frames_motion_image_is_built_once_and_the_output_is_unchanged(monkeypatch):
    import imarker.reveal.temporal as T

    frames, _ = scenes.temporal_frames(n=5, shift=(2.6, -1.7))
    fresh = []
    for k in range(1, 5):  # each pair on its own revealer: both frames reduced from scratch
        fresh.append(_run(TemporalRevealer(TemporalParams(align="auto")), frames[k - 1 : k + 1])[1].image)
    calls = []
    small = T.alignment_image
    monkeypatch.setattr(T, "alignment_image", lambda g: calls.append(1) or small(g))
    outs = _run(TemporalRevealer(TemporalParams(align="auto")), frames)
    assert len(calls) == 5  # the reference's reduced image is kept from when it was the current frame
    for o, f in zip(outs[1:], fresh):
        np.testing.assert_array_equal(o.image, f)


def test_a_still_cameras_alignment_stops_after_eccs_first_iteration(monkeypatch):
    import imarker.reveal.temporal as T

    calls = []
    ecc, first = T.ecc_warp, T.ecc_first_step

    def spy_ecc(*a, **k):
        calls.append(("ecc", k.get("iterations")))
        return ecc(*a, **k)

    def spy_first(*a, **k):
        calls.append(("first step", None))
        return first(*a, **k)

    monkeypatch.setattr(T, "ecc_warp", spy_ecc)
    monkeypatch.setattr(T, "ecc_first_step", spy_first)
    still, _ = scenes.temporal_frames(n=3)
    moving, _ = scenes.temporal_frames(n=3, shift=(2.6, -1.7))
    cases = (
        ("auto", still, [("first step", None)], False),
        ("auto", moving, [("first step", None), ("ecc", 20)], True),  # it moved: ECC to convergence
        ("ecc", still, [("ecc", 1)], False),  # rotation too: OpenCV's own first iteration
        ("ecc", moving, [("ecc", 1), ("ecc", 19)], True),
    )
    for align, frames, expected, aligned in cases:
        calls.clear()
        outs = _run(TemporalRevealer(TemporalParams(align=align)), frames)
        assert calls[-len(expected):] == expected, (align, calls)  # the last pair's calls
        assert ("aligned" in outs[2].info) is aligned
        # the same difference image as with ECC iterated to convergence every time
        ref = _run(TemporalRevealer(TemporalParams(align=align, still_px=0.0)), frames)
        np.testing.assert_array_equal(outs[2].image, ref[2].image)
        d_full = np.array(ref[2].info["shift_px"])
        assert np.hypot(*(np.array(outs[2].info["shift_px"]) - d_full)) < 0.05
    with pytest.raises(ImarkerError, match="reveal.temporal.still_px"):
        with_overrides(PipelineConfig(), {"reveal.temporal.still_px": 0.5})


def test_ecc_first_step_is_opencvs_first_iteration():
    from imarker.reveal.base import ecc_first_step
    from imarker.reveal.temporal import alignment_image

    bg = np.clip(scenes.textured_background(0), 0, 255).astype(np.uint8)
    small_ref = alignment_image(bg)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1, 1e-3)
    for dx, dy in ((0.0, 0.0), (0.4, -0.2), (2.0, 1.0), (-6.0, 3.0)):
        moved = cv2.warpAffine(bg, np.float32([[1, 0, dx], [0, 1, dy]]), (scenes.W, scenes.H), borderMode=cv2.BORDER_REFLECT)
        small = alignment_image(moved)
        rho, w = cv2.findTransformECC(small_ref, small, np.eye(2, 3, dtype=np.float32), cv2.MOTION_TRANSLATION, crit, None, 3)
        sx, sy, r = ecc_first_step(small_ref, small)
        assert abs(sx - w[0, 2]) < 1e-3 and abs(sy - w[1, 2]) < 1e-3, (dx, dy, (sx, sy), w[:, 2])
        assert abs(r - rho) < 1e-4
    assert ecc_first_step(np.full((48, 64), 7, np.float32), small_ref[:48, :64]) is None  # flat: no step
    with pytest.raises(ImarkerError, match="same-size grey images"):
        ecc_first_step(small_ref, small_ref[:10])


def test_the_temporal_revealer_hands_on_the_otsu_level_of_its_difference():
    from imarker.postprocess import otsu_level

    frames, _ = scenes.temporal_frames(n=4)
    for o in _run(TemporalRevealer(TemporalParams()), frames)[1:]:
        assert o.level == otsu_level(o.image)
