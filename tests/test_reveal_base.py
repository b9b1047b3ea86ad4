"""reveal.base.Revealer: what each mode's revealer declares, and the base variants' fallbacks."""

from __future__ import annotations

import numpy as np
import pytest

from imarker.config import PipelineConfig
from imarker.reveal import REVEALERS, make_revealer
from imarker.reveal.base import RevealOutput, Revealer
from imarker.types import Frame, Mode

#: mode -> (stateless, difference image, default threshold)
DECLARED = {
    Mode.MASKING: (True, False, "none"),
    Mode.THRESHOLDING: (True, False, "none"),
    Mode.PRINTED: (True, False, "none"),
    Mode.TEMPORAL: (False, True, "otsu"),
    Mode.SPATIAL: (False, True, "otsu"),
}


def test_every_modes_revealer_declares_its_capabilities():
    assert set(REVEALERS) == set(DECLARED)
    for mode, (stateless, difference, threshold) in DECLARED.items():
        r = make_revealer(PipelineConfig(mode=mode))
        assert isinstance(r, Revealer)
        assert (r.stateless, r.difference, r.default_threshold) == (stateless, difference, threshold), mode


def test_stateless_revealers_have_a_refine_view_and_stateful_ones_a_windowed_reveal():
    img = np.random.default_rng(0).integers(0, 256, (48, 64, 3), np.uint8)
    for mode, (stateless, _, _) in DECLARED.items():
        r = make_revealer(PipelineConfig(mode=mode))
        if stateless:
            view = r.refine_view(img)
            assert view is not None and view.shape == img.shape[:2] and view.dtype == np.uint8
        else:
            assert type(r).process_windowed is not Revealer.process_windowed, mode


class _Minimal(Revealer):
    def preprocess(self, frame: Frame) -> np.ndarray:
        return frame.image

    def process(self, prepared: np.ndarray) -> RevealOutput:
        return RevealOutput(255 - prepared)


def test_the_base_variants_fall_back_to_the_whole_frame_reveal():
    r = _Minimal()
    img = np.arange(64 * 48, dtype=np.uint8).reshape(48, 64)
    frame = Frame(img)
    whole = r.process(r.preprocess(frame)).image
    assert (r.stateless, r.difference, r.default_threshold) == (False, False, "none")
    np.testing.assert_array_equal(r.process_crop(r.preprocess(frame)).image, whole)
    out = r.process_windowed(r.preprocess_windowed(frame), motion=(1.0, 0.0))
    assert out.crop is None
    np.testing.assert_array_equal(out.image, whole)
    assert r.refine_view(img) is None
    r.reset()  # nothing to forget


def test_a_revealer_without_preprocess_or_process_says_so():
    class Empty(Revealer):
        pass

    with pytest.raises(NotImplementedError, match="Empty must implement preprocess"):
        Empty().preprocess(Frame(np.zeros((8, 8), np.uint8)))
    with pytest.raises(NotImplementedError, match="Empty must implement process"):
        Empty().process(None)
