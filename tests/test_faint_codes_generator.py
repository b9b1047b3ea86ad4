"""The faint-code generator of benchmarks/faint_codes.py keeps its stated claims, on a synthetic tag.

The tag is a rendered 36h11 code (known outline) pasted with its quiet zone into a random texture, so
"untouched outside the patch" is checked against pixels that differ everywhere.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name: str):
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # faint_codes imports faint_patches by name
    spec.loader.exec_module(mod)
    return mod


_load("apriltag_peer")  # the benchmarks import it by name
_load("overrides")  # and their --set parser
fp = _load("faint_patches")
_load("real_photos")  # faint_codes reads the truth files with its reader
fc = _load("faint_codes")

CELL = 6  # px per cell
SIDE = 8 * CELL  # the outline: 6 data + 2 border cells
X0, Y0 = 70, 50  # outline's top-left corner


@pytest.fixture(scope="module")
def scene() -> tuple[np.ndarray, np.ndarray]:
    """(200, 240) uint8 photo: a texture, then a white quiet zone and the tag; and the tag's outline quad."""
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, size=(200, 240), dtype=np.uint8)
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36H11)
    tag = cv2.aruco.generateImageMarker(d, 5, SIDE)
    img[Y0 - 2 * CELL : Y0 + SIDE + 2 * CELL, X0 - 2 * CELL : X0 + SIDE + 2 * CELL] = 245
    img[Y0 : Y0 + SIDE, X0 : X0 + SIDE] = np.where(tag > 127, 245, 15)
    # outline corners through pixel edges: pixel centres are integers, so the outer edge is at -0.5
    quad = np.array([[X0, Y0], [X0 + SIDE, Y0], [X0 + SIDE, Y0 + SIDE], [X0, Y0 + SIDE]], np.float32) - 0.5
    return img, quad


def _code_pixels(faded, quad: np.ndarray) -> np.ndarray:
    """Patch pixels that are neither glitter nor the glow line (the code and its margin)."""
    outline_plus = fp.quad_mask(faded.image.shape, fp.grown_quad(quad, 0.5, 8))
    return faded.patch_mask & outline_plus & ~faded.speck_mask


@pytest.mark.parametrize("levels", [12, 20, 30, 40])
def test_patch_contrast_inside_is_the_stated_number_of_grey_levels(scene, levels):
    img, quad = scene
    faded = fp.fade_tags(img, [quad], fp.FadeParams(levels=levels), rng=0)
    v = faded.image[faded.patch_mask].astype(int)
    assert abs((v.max() - v.min()) - levels) <= 1
    assert abs(np.median([v.max(), v.min()]) - 128) <= 1  # centred on the mid-grey base
    # with glitter and glow on (no blur, no noise), the code pixels still span the stated levels
    faded = fp.fade_tags(img, [quad], fp.FadeParams(levels=levels, glitter=0.02, glow=25), rng=0)
    v = faded.image[_code_pixels(faded, quad)].astype(int)
    assert abs((v.max() - v.min()) - levels) <= 1


def test_patch_contrast_with_blur_and_noise_stays_near_the_stated_levels(scene):
    img, quad = scene
    faded = fp.fade_tags(img, [quad], fp.FadeParams(levels=20, blur_sigma=0.8, noise_sigma=2.0), rng=0)
    v = faded.image[faded.patch_mask].astype(float)
    lo, hi = np.percentile(v, (5, 95))
    assert 14 <= hi - lo <= 26, (lo, hi)


def test_polarity_flips_when_asked(scene):
    img, quad = scene
    mask = fp.quad_mask(img.shape, quad)  # the code itself
    corr = {}
    for invert in (0.0, 1.0):
        faded = fp.fade_tags(img, [quad], fp.FadeParams(levels=20, invert=invert), rng=0)
        assert faded.inverted == [invert == 1.0]
        corr[invert] = np.corrcoef(img[mask].astype(float), faded.image[mask].astype(float))[0, 1]
    assert corr[0.0] > 0.99 and corr[1.0] < -0.99
    flips = [fp.fade_tags(img, [quad], fp.FadeParams(levels=20, invert=0.5), rng=s).inverted[0] for s in range(40)]
    assert 8 <= sum(flips) <= 32  # random polarity: both occur


@pytest.mark.parametrize("fraction", [0.01, 0.02])
def test_glitter_specks_cover_the_stated_fraction_of_the_patch_and_are_bright(scene, fraction):
    img, quad = scene
    p = fp.FadeParams(levels=20, glitter=fraction)
    faded = fp.fade_tags(img, [quad], p, rng=3)
    n = faded.patch_mask.sum()
    assert abs(faded.speck_mask.sum() / n - fraction) <= 0.1 * fraction + 4 / n
    assert not (faded.speck_mask & ~faded.patch_mask).any()
    white = 128 - 10 + 20
    assert faded.image[faded.speck_mask].min() >= white + 30
    # what is bright beyond the code's white is exactly the specks
    assert np.array_equal((faded.image > white) & faded.patch_mask, faded.speck_mask)
    # specks are small: single pixels and 2x2 blobs, no component larger than 4 px
    _, _, stats, _ = cv2.connectedComponentsWithStats(faded.speck_mask.astype(np.uint8), connectivity=4)
    sizes = stats[1:, cv2.CC_STAT_AREA]
    assert (sizes == 1).any() and (sizes == 4).any()
    assert np.median(sizes) <= 4


def test_glow_is_a_bright_line_between_the_outline_and_the_patch_edge(scene):
    img, quad = scene
    p = fp.FadeParams(levels=20, glow=25)
    faded = fp.fade_tags(img, [quad], p, rng=0)
    glow = faded.patch_mask & (faded.image == 128 - 10 + 20 + 25)
    assert glow.sum() >= 4 * SIDE  # a closed outline around the code
    assert not (glow & fp.quad_mask(img.shape, fp.grown_quad(quad, 0.5, 8))).any()  # >= 0.5 cell outside
    assert not (glow & ~fp.quad_mask(img.shape, fp.grown_quad(quad, 1.0, 8))).any()  # within 1 cell


def test_same_seed_gives_the_same_photo_and_another_seed_another(scene):
    img, quad = scene
    p = fc.fade_params("all", 20)
    a = fp.fade_tags(img, [quad], p, rng=7)
    b = fp.fade_tags(img, [quad], p, rng=7)
    c = fp.fade_tags(img, [quad], p, rng=8)
    assert np.array_equal(a.image, b.image) and a.inverted == b.inverted and a.mirrored == b.mirrored
    assert not np.array_equal(a.image, c.image)


@pytest.mark.parametrize("mirror", [0.0, 1.0])
def test_pixels_outside_the_patch_are_unchanged(scene, mirror):
    img, quad = scene
    p = _all_degradations(mirror)
    faded = fp.fade_tags(img, [quad], p, rng=0)
    ref = img[:, ::-1] if mirror else img
    assert faded.mirrored == bool(mirror)
    outside = ~faded.patch_mask
    assert np.array_equal(faded.image[outside], ref[outside])
    # the patch is the outline grown by one cell, and the reported quad is where the code now is
    grown = fp.quad_mask(img.shape, fp.grown_quad(faded.quads[0], 1.0, 8))
    assert np.array_equal(faded.patch_mask, grown)
    assert (faded.image[faded.patch_mask] != ref[faded.patch_mask]).mean() > 0.9


def _all_degradations(mirror: float):
    return fp.FadeParams(levels=20, invert=0.5, glitter=0.015, glow=25, mirror=mirror, blur_sigma=0.8, noise_sigma=2.0)


def test_bad_levels_name_the_argument():
    with pytest.raises(ValueError, match="levels must be 2-255"):
        fp.FadeParams(levels=1)
    with pytest.raises(ValueError, match="variant must be one of"):
        fc.fade_params("sparkle", 20)


def test_score_counts_found_tags_and_every_detection_outside_a_truth_tag_of_its_id(scene):
    _, quad = scene
    other = quad + np.float32([100, 0])
    tags = [(5, quad), (9, other)]
    assert fc.score([(5, quad + 1), (5, quad)], tags, set()) == (1, 0)  # a second correct report is not false
    assert fc.score([(9, quad)], tags, set()) == (0, 1)  # right id elsewhere: false
    assert fc.score([(33, quad)], tags, set()) == (0, 1)  # id not in the photo: false
    far = quad + np.float32([0, 120])
    assert fc.score([(33, far)], tags, {33}) == (0, 0)  # a truth tag left crisp (not located): not scored
    assert fc.score([(33, quad)], tags, {33}) == (0, 1)  # ...but not on top of a faint one
    assert fc.score([(5, quad), (9, other)], tags, set()) == (2, 0)
