"""imarker.reveal.masking's exposure-independent V bound (relative to the board's brightness)."""

from __future__ import annotations

import numpy as np
import pytest

import scenes as S
from imarker.config import COLOR_PRESETS
from imarker.reveal.masking import relative_lower_bound, reveal_color
from imarker.types import ImarkerError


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
