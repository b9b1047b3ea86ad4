"""The masking range test's tile pass (``reveal.masking.coarse_tile``, :func:`outside_range_tiled`):
what it computes exactly, what it may miss, and that detections do not change."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import REAL_DIR
from imarker.config import MaskingParams, PipelineConfig
from imarker.pipeline import Pipeline
from imarker.reveal.masking import outside_range, outside_range_tiled
from imarker.sim import make_scene, render_sequence
from imarker.types import Frame, ImarkerError

_K3 = np.ones((3, 3), np.uint8)
_GREEN = ((35, 50, 60), (95, 255, 255))


def _open(mask: np.ndarray) -> np.ndarray:
    return cv2.morphologyEx(mask, cv2.MORPH_OPEN, _K3)


def _blocks(mask: np.ndarray, value: int) -> np.ndarray:
    """Centres of the 3 x 3 blocks (the image border counting as either side) all of ``value``."""
    side = mask if value == 255 else 255 - mask
    return cv2.erode(side, _K3, borderType=cv2.BORDER_CONSTANT, borderValue=255) == 255


def _per_pixel(state: np.ndarray, tile: int, shape: tuple[int, int]) -> np.ndarray:
    return np.kron(state, np.ones((tile, tile), np.uint8))[: shape[0], : shape[1]]


def _structured(rng, h: int, w: int) -> np.ndarray:
    """A board or a grey background with random rectangles, thin lines and specks of any colour."""
    img = np.empty((h, w, 3), np.uint8)
    img[:] = (40, 160, 40) if rng.random() < 0.5 else (200, 200, 200)
    for _ in range(int(rng.integers(0, 12))):
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        img[y : y + int(rng.integers(1, 12)), x : x + int(rng.integers(1, 12))] = rng.integers(0, 256, 3)
    specks = rng.random((h, w)) < 0.05 * rng.random()
    img[specks] = rng.integers(0, 256, (int(specks.sum()), 3))
    return img


def _claims(image: np.ndarray, lower, upper, tile: int) -> tuple[int, float]:
    """Assert the tile pass's claims on ``image``; returns the opened masks' differing pixels and the
    tested fraction."""
    full, value = outside_range(image, lower, upper)
    mask, tiled_value, state = outside_range_tiled(image, lower, upper, tile)
    h, w = full.shape
    px = _per_pixel(state, tile, (h, w))
    sampled = [y for y in range(h) if y % 3 == 0 or y == h - 1]
    assert np.array_equal(tiled_value, value)  # V: every pixel's
    assert np.array_equal(mask[sampled], full[sampled])  # every third row and the last: exact
    assert np.array_equal(mask[px == 2], full[px == 2])  # tested tiles: exact
    assert np.all(mask[px == 0] == 0) and np.all(mask[px == 1] == 255)  # filled tiles: one side
    # a filled tile holds no 3 x 3 block of the other side (any block lies on a sampled row)
    assert not np.any(_blocks(full, 255) & (px == 0))
    assert not np.any(_blocks(full, 0) & (px == 1))
    # after the despeckle opening, a 0-filled (board) tile and its 2 px surround are exact; only
    # near a 255-filled tile may the opened masks differ, by thin inside-range features
    near_255 = cv2.dilate((px == 1).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    differ = _open(mask) != _open(full)
    assert not np.any(differ & ~near_255)
    return int(differ.sum()), float(np.mean(state == 2))


def test_tile_pass_claims_hold_on_random_images_of_every_tile_size():
    rng = np.random.default_rng(29)
    for _ in range(300):
        h, w = int(rng.integers(8, 90)), int(rng.integers(8, 120))
        _claims(_structured(rng, h, w), *_GREEN, tile=int(rng.choice([4, 8, 16, 32, 64])))


def test_tile_pass_claims_hold_on_simulated_masking_frames():
    tested = []
    for background in ("plain", "texture", "clutter", "board"):
        scene = make_scene("static", "visible", width=640, height=480, distance=0.5, size=0.07, background=background)
        for r in render_sequence(scene, 2, rng=1):
            _, fraction = _claims(r.image, *_GREEN, tile=32)
            tested.append(fraction)
    assert min(tested) < 0.5  # the pass skips most of some frames (else it would be no saving)


@pytest.mark.skipif(not REAL_DIR.is_dir(), reason=f"real captures not found at {REAL_DIR}")
def test_tile_pass_claims_hold_on_the_real_images():
    printed = Path(REAL_DIR).parent / "real-printed"
    paths = sorted(REAL_DIR.glob("*.png")) + sorted(REAL_DIR.glob("*.jpg")) + sorted(printed.rglob("*.JPG"))[:6]
    seen = 0
    for path in paths:
        flags = cv2.IMREAD_COLOR if path.parent == REAL_DIR else cv2.IMREAD_REDUCED_COLOR_4
        image = cv2.imread(str(path), flags)
        for lower, upper in (_GREEN, ((170, 30, 20), (25, 220, 240)), ((0, 0, 0), (179, 60, 140))):
            _claims(image, lower, upper, tile=32)
        seen += 1
    assert seen >= 8


def test_masking_detections_are_the_same_with_the_tile_pass_and_without():
    found = 0
    for background in ("plain", "texture", "clutter"):
        scene = make_scene("static", "visible", width=1024, height=768, distance=0.5, size=0.07, background=background)
        frames = [r.image for r in render_sequence(scene, 4, rng=2)]
        runs = []
        for tile in (32, 0):
            pipe = Pipeline(PipelineConfig(mode="masking", reveal={"masking": {"coarse_tile": tile}}))
            runs.append([pipe.process(Frame(f, index=k)).detections for k, f in enumerate(frames)])
        for tiled, full in zip(*runs):
            assert [d.id for d in tiled] == [d.id for d in full]
            for a, b in zip(tiled, full):
                np.testing.assert_allclose(a.corners, b.corners, atol=1e-9)
            found += len(full)
    assert found >= 6


def test_tile_size_must_be_a_multiple_of_4():
    with pytest.raises(ValueError, match="multiple of 4"):
        MaskingParams(coarse_tile=30)
    assert MaskingParams(coarse_tile=0).coarse_tile == 0
    image = np.zeros((8, 8, 3), np.uint8)
    for bad in (0, 6, -4, 2.0, True):
        with pytest.raises(ImarkerError, match="tile must be a positive multiple of 4"):
            outside_range_tiled(image, *_GREEN, tile=bad)


@pytest.mark.skipif(not REAL_DIR.is_dir(), reason=f"real captures not found at {REAL_DIR}")
@pytest.mark.parametrize("dictionary", ["DICT_ARUCO_ORIGINAL", "DICT_4X4_1000,DICT_APRILTAG_36H11"])
def test_masking_mode_reports_no_marker_in_marker_free_real_colour_scenes(dictionary):
    """The real marker-free scenes of test_real_photos (a window view, a cluttered lab with green
    objects, a corridor, a hand), in colour, masked with every colour preset: nothing is reported,
    with the tile pass or without it."""
    def real(name):
        return cv2.imread(str(REAL_DIR / name), cv2.IMREAD_COLOR)

    corridor = real("invisible_marker.jpg")
    scenes = [real("uv-marker-on-glass.png")[:, 515:], real("uv-marker-on-glass.png")[430:, :510], real("marker-detected-4.png"),
              corridor[:, :850], corridor[:185, 850:], corridor[255:, 850:], real("ir-marker-in-hand.jpg")]
    for color in ("green", "blue", "red", "yellow", "cyan", "magenta"):
        for tile in (32, 0):
            cfg = {"mode": "masking", "reveal": {"masking": {"color": color, "coarse_tile": tile}},
                   "marker": {"dictionary": dictionary, "allow_mirrored": True}}
            pipe = Pipeline(PipelineConfig(**cfg))
            for k, image in enumerate(scenes):
                assert pipe.process(Frame(np.ascontiguousarray(image), index=k)).detections == [], (color, tile, k)
