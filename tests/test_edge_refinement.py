"""imarker.recognition.refine_corners_by_edges: the edge-line corner refinement."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import scenes as S
from imarker.recognition import refine_corners_by_edges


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
