"""The compiled inner loops (imarker.kernels) against independent ground truth."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from imarker.kernels import (
    EdgeFit, borders_bright, box_means, cell_levels, clockwise, code_read, edge_lines, inner_spread, otsu_split, quad_sides,
)
from imarker.types import ImarkerError


def _antialiased_square(corners: np.ndarray, size: int = 120, ss: int = 16) -> np.ndarray:
    """A dark quad on white, area-sampled from a 16x supersampled polygon (exact coverage to 1/256)."""
    big = np.full((size * ss, size * ss), 255, np.uint8)
    pts = np.rint(((corners + 0.5) * ss - 0.5) * 16).astype(np.int32)  # 4 fractional bits
    cv2.fillPoly(big, [pts], 0, lineType=cv2.LINE_8, shift=4)
    return cv2.resize(big, (size, size), interpolation=cv2.INTER_AREA)


def test_edge_lines_pull_a_contour_from_a_pixel_inside_to_a_tenth_of_a_pixel_of_the_true_outline():
    truth = np.array([[30.3, 25.6], [90.7, 28.2], [88.1, 91.4], [27.9, 87.8]])
    grey = cv2.GaussianBlur(_antialiased_square(truth), (0, 0), 1.0)  # a camera's blur
    start = truth + np.array([[1.0, 0.8], [-0.9, 1.1], [-1.0, -0.7], [0.8, -1.0]])  # a contour inside
    out, ok, dark = edge_lines(grey, start[None], np.array([60.0 / 7]), np.ones(1, bool), None)
    assert ok[0] and dark[0]  # dark inside, measured
    err = np.linalg.norm(out[0] - truth, axis=1)
    assert np.linalg.norm(start - truth, axis=1).min() > 1.2
    assert err.max() < 0.12, err


def test_edge_lines_on_a_strided_view_equal_those_on_a_copy():
    truth = np.array([[30.3, 25.6], [90.7, 28.2], [88.1, 91.4], [27.9, 87.8]])
    grey = _antialiased_square(truth)
    bgr = np.dstack([grey, 255 - grey, grey])  # the first channel: a strided view
    a = edge_lines(bgr[..., 0], truth[None] + 0.7, 8.6, True, None, gamma=1.6)
    b = edge_lines(grey.copy(), truth[None] + 0.7, 8.6, True, None, gamma=1.6)
    np.testing.assert_allclose(a[0], b[0], atol=1e-4)
    assert a[1][0] and b[1][0]


def test_cell_levels_match_opencvs_homography_and_remap():
    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:200, 0:200]
    grey = (127 + 60 * np.sin(xx / 9.0) + 50 * np.cos(yy / 7.0)).astype(np.uint8)  # smooth: remap's 1/32 px grid is negligible
    n, s, span = 6, 3, 0.5
    quads = np.array([[[40, 50], [120, 45], [130, 140], [35, 130]], [[150, 20], [190, 30], [185, 70], [145, 60]]], float)
    quads += rng.normal(0, 0.3, quads.shape)
    means, medians = cell_levels(grey, quads, n, s, span)
    assert means.shape == medians.shape == (2, n * n)
    sub = 0.5 + ((np.arange(s) + 0.5) / s - 0.5) * span
    for k, q in enumerate(quads):
        h = cv2.getPerspectiveTransform(np.float32([[0, 0], [n, 0], [n, n], [0, n]]), q.astype(np.float32))
        for cell in (0, 7, 35):
            r, c = divmod(cell, n)
            pts = np.array([[c + sub[b], r + sub[a]] for a in range(s) for b in range(s)], np.float32)
            img = cv2.perspectiveTransform(pts[None], h)[0]
            ref = cv2.remap(grey, img[:, 0].reshape(1, -1).copy(), img[:, 1].reshape(1, -1).copy(), cv2.INTER_LINEAR)[0]
            assert means[k, cell] == pytest.approx(ref.mean(), abs=1.5)
            assert medians[k, cell] == pytest.approx(np.median(ref), abs=1.5)


def test_inner_spread_is_zero_on_flat_quads_and_half_the_contrast_on_two_halves():
    grey = np.full((100, 100), 90, np.uint8)
    quad = np.array([[[20, 20], [80, 20], [80, 80], [20, 80]]], float)
    assert inner_spread(grey, quad, 0.6)[0] == pytest.approx(0.0, abs=1e-9)
    grey[:, 50:] = 210  # the quad's inner part: half 90, half 210 (the 8 x 8 samples split 4 / 4 columns)
    assert inner_spread(grey, quad, 0.6)[0] == pytest.approx(60.0, abs=1e-6)


def test_kernels_give_empty_results_for_no_quads():
    grey = np.zeros((10, 10), np.uint8)
    out, ok, dark = edge_lines(grey, np.zeros((0, 4, 2)), 5.0, True, None)
    assert out.shape == (0, 4, 2) and ok.shape == (0,) and dark.shape == (0,)
    assert cell_levels(grey, np.zeros((0, 4, 2)), 6, 3, 0.5)[0].shape == (0, 36)
    assert inner_spread(grey, np.zeros((0, 4, 2)), 0.6).shape == (0,)


@pytest.mark.parametrize("fn", [
    lambda g, q: edge_lines(g, q, 5.0, True, None),
    lambda g, q: cell_levels(g, q, 6, 3, 0.5),
    lambda g, q: inner_spread(g, q, 0.6),
])
def test_kernels_reject_colour_or_float_images_and_malformed_quads(fn):
    quad = np.array([[[2, 2], [8, 2], [8, 8], [2, 8]]], float)
    with pytest.raises(ImarkerError, match=r"grey must be a single-channel \(H, W\) grey image.*cvtColor"):
        fn(np.zeros((10, 10, 3), np.uint8), quad)
    with pytest.raises(ImarkerError, match="grey must be"):
        fn(np.zeros((10, 10), np.float32), quad)
    with pytest.raises(ImarkerError, match=r"must be \(K, 4, 2\)"):
        fn(np.zeros((10, 10), np.uint8), np.zeros((4, 2)))
    with pytest.raises(ImarkerError, match="must be finite"):
        fn(np.zeros((10, 10), np.uint8), np.where(quad > 5, np.nan, quad))


def test_quad_sides_and_clockwise_against_hand_computed_quads():
    square = np.array([[0, 0], [4, 0], [4, 4], [0, 4]], float)  # clockwise in the image (y down)
    ccw = square[[0, 3, 2, 1]]
    dart = np.array([[0, 0], [4, 0], [1, 1], [0, 4]], float)  # not convex
    mean_side, shortest, convex = quad_sides(np.stack([square, ccw, dart]))
    np.testing.assert_allclose(mean_side, [4.0, 4.0, (4 + np.hypot(3, 1) * 2 + 4) / 4])
    np.testing.assert_allclose(shortest, [4.0, 4.0, np.hypot(3, 1)])
    assert convex.tolist() == [True, True, False]
    np.testing.assert_array_equal(clockwise(np.stack([square, ccw])), np.stack([square, square]))
    with pytest.raises(ImarkerError, match=r"quads must be \(K, 4, 2\)"):
        quad_sides(np.zeros((3, 2)))
    with pytest.raises(ImarkerError, match=r"quads must be \(K, 4, 2\)"):
        clockwise(np.zeros((1, 3, 2)))


def test_edge_fit_comes_from_the_recognition_config_and_changes_the_fit():
    from dataclasses import replace

    from imarker.config import RecognitionParams
    from imarker.recognition import edge_fit

    assert edge_fit(RecognitionParams()) == replace(EdgeFit(), gamma=RecognitionParams().edge_gamma)
    truth = np.array([[30.3, 25.6], [90.7, 28.2], [88.1, 91.4], [27.9, 87.8]])
    grey = cv2.GaussianBlur(_antialiased_square(truth), (0, 0), 1.0)
    start = truth[None] + 0.8
    strict = edge_fit(RecognitionParams(edge_min_step=200.0, edge_gamma=1.0))  # no step of this blurred edge is that strong: no line
    assert not edge_lines(grey, start, 8.6, True, None, strict)[1][0]
    coarse = edge_lines(grey, start, 8.6, True, None, edge_fit(RecognitionParams(edge_step_px=1.0, edge_gamma=1.0)))[0][0]
    fine = edge_lines(grey, start, 8.6, True, None)[0][0]
    assert np.abs(coarse - fine).max() > 1e-3  # the sample spacing is used


def test_a_sigterm_during_the_first_compile_exits_143_without_a_traceback(tmp_path):
    # a cold cache (NUMBA_CACHE_DIR): the first call compiles for ~15 s; the CLI's SIGTERM handler
    # raises SystemExit, which inside LLVM's ctypes callbacks Python ignores, failing the compile
    # (a clean clone's CI run: exit 1 instead of 143)
    code = (
        "import os, signal, sys, threading, numpy as np\n"
        "def stop(signum, frame): raise SystemExit(128 + signum)\n"
        "signal.signal(signal.SIGTERM, stop)\n"
        "threading.Timer(3.0, lambda: os.kill(os.getpid(), signal.SIGTERM)).start()\n"
        "from imarker.kernels import quad_sides\n"
        "quad_sides(np.zeros((1, 4, 2)))\n"
        "import time; time.sleep(30)\n"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path), "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")}
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert run.returncode == 143, run.stderr
    assert "Traceback" not in run.stderr and "Exception ignored" not in run.stderr, run.stderr
    assert list(tmp_path.rglob("*.nbi")), "the compile was cut short"  # it finished (and was cached), then the signal stopped the run


def _clean_cells(code: np.ndarray, dark: float = 30.0, bright: float = 220.0) -> np.ndarray:
    """(n, n) cell levels of a marker: a dark border ring, the code's white cells bright."""
    return np.where(np.pad(code, 1) > 0, bright, dark)


def test_code_read_counts_the_cells_painted_wrong_in_either_polarity():
    rng = np.random.default_rng(3)
    code = rng.integers(0, 2, (5, 5)).astype(np.uint8)
    code[0, 0], code[0, 1] = 1, 0
    clean = _clean_cells(code)
    wrong = clean.copy()
    wrong[1, 1], wrong[1, 2] = 30.0, 220.0  # two inner cells the other way
    ring = clean.copy()
    ring[0, 3] = 220.0  # one border cell bright
    cells = np.stack([clean, wrong, ring, 250.0 - clean])  # the last: white on black
    out = code_read(cells, np.stack([code] * 4))
    assert out[:, 0].tolist() == [0, 0, 1, 0]  # border errors
    assert out[:, 1].tolist() == [0, 2, 0, 0]  # code errors
    assert out[:, 2].tolist() == [0, 2, 0, 0]  # hamming
    assert out[0, 3] == pytest.approx(1.0) and out[1, 3] == 0.0 and out[3, 3] == pytest.approx(1.0)


def test_code_read_of_a_flat_quad_counts_every_cell_and_has_no_margin():
    code = np.eye(5, dtype=np.uint8)
    # contrast under 8 grey levels: no code (every border cell and every cell of the grid count)
    low = code_read(np.full((1, 7, 7), 120.0) + np.arange(49).reshape(1, 7, 7) * 0.1, code[None])
    assert low[0, :2].tolist() == [24, 49]
    # no contrast at all: no cell reads either way (hamming counts every inner cell) and no margin
    flat = code_read(np.full((1, 7, 7), 120.0), code[None])
    assert flat[0].tolist() == [24, 49, 25, 0.0]


def test_refine_corners_batch_names_a_cell_size_of_the_wrong_shape():
    from imarker.recognition import refine_corners_batch

    quads = np.array([[[2, 2], [8, 2], [8, 8], [2, 8]]] * 2, float)
    with pytest.raises(ImarkerError, match=r"cell_px must be one value or one per quad \(2\)"):
        refine_corners_batch(np.zeros((10, 10), np.uint8), quads, np.ones(3))
    with pytest.raises(ImarkerError, match="cell_px must be > 0"):
        refine_corners_batch(np.zeros((10, 10), np.uint8), quads, np.array([1.0, 0.0]))
    with pytest.raises(ImarkerError, match="must be finite"):
        refine_corners_batch(np.zeros((10, 10), np.uint8), np.where(quads > 5, np.inf, quads), 1.0)


def test_code_read_rejects_mismatched_shapes_and_nan_levels():
    code = np.zeros((1, 5, 5), np.uint8)
    with pytest.raises(ImarkerError, match=r"cells must be \(K, n, n\)"):
        code_read(np.zeros((1, 7, 6)), code)
    with pytest.raises(ImarkerError, match=r"codes \(K, n-2, n-2\)"):
        code_read(np.zeros((1, 7, 7)), np.zeros((1, 4, 4), np.uint8))
    with pytest.raises(ImarkerError, match="must be finite"):
        code_read(np.full((1, 7, 7), np.nan), code)
    assert code_read(np.zeros((0, 7, 7)), np.zeros((0, 5, 5), np.uint8)).shape == (0, 4)


def _borders_bright_numpy(image, corners, cells):
    """The vectorised formula the compiled pass replaced: the ring samples, nearest pixel, clamped."""
    c = np.asarray(corners, np.float64).reshape(-1, 4, 2)
    centre = c.mean(axis=1, keepdims=True)
    d = c - centre
    a = np.concatenate([centre + d * (1.0 - 1.0 / cells), centre + d * (1.0 + 0.5 / cells)], axis=1)
    nxt = np.array([1, 2, 3, 0, 5, 6, 7, 4])
    pts = a[:, :, None, :] + (a[:, nxt] - a)[:, :, None, :] * np.array([0.25, 0.5, 0.75])[None, None, :, None]
    h, w = image.shape
    xi = np.clip(np.rint(pts[..., 0]).astype(np.intp), 0, w - 1)
    yi = np.clip(np.rint(pts[..., 1]).astype(np.intp), 0, h - 1)
    vals = image[yi, xi].reshape(len(c), 2, -1).astype(np.float64)
    return vals[:, 0].mean(axis=1) > vals[:, 1].mean(axis=1)


def test_borders_bright_equals_the_ring_formula_and_reads_a_white_bordered_marker_as_bright():
    rng = np.random.default_rng(1)
    for _ in range(200):
        img = rng.integers(0, 256, (int(rng.integers(20, 120)), int(rng.integers(20, 120))), np.uint8)
        q = rng.uniform(-10, 130, (int(rng.integers(1, 6)), 4, 2)).astype(np.float32)
        cells = int(rng.integers(4, 10))
        np.testing.assert_array_equal(borders_bright(img, q, cells), _borders_bright_numpy(img, q, cells))
    img = np.zeros((100, 100), np.uint8)
    img[30:70, 30:70] = 255  # a white 40 px square (its border ring) on black
    square = np.array([[[30, 30], [69, 30], [69, 69], [30, 69]]], np.float64)
    assert borders_bright(img, square, 7).tolist() == [True]
    assert borders_bright(255 - img, square, 7).tolist() == [False]


def _otsu_numpy(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Otsu's split of each row as a formula: every split of the sorted levels scored, the first best."""
    v = np.sort(cells, axis=1)
    cs = np.cumsum(v, axis=1)
    m = v.shape[1]
    i = np.arange(1, m)
    lo = cs[:, :-1] / i
    hi = (cs[:, -1:] - cs[:, :-1]) / (m - i)
    j = np.argmax(i * (m - i) * (hi - lo) ** 2, axis=1)
    rows = np.arange(len(cells))
    return 0.5 * (v[rows, j] + v[rows, j + 1]), lo[rows, j], hi[rows, j]


def test_otsu_split_equals_the_formula_bit_for_bit_with_ties_and_flat_rows():
    rng = np.random.default_rng(3)
    rows = np.concatenate([rng.normal(128, 20, (50, 64)), np.round(rng.normal(128, 20, (50, 64))), np.full((2, 64), 90.0),
                           rng.choice([40.0, 200.0], (20, 64))])
    for got, want in zip(otsu_split(rows), _otsu_numpy(rows)):
        assert np.array_equal(got, want)
    thr, lo, hi = otsu_split(np.array([[10.0, 10, 10, 200, 200]]))
    assert thr[0] == 105.0 and lo[0] == 10.0 and hi[0] == 200.0
    with pytest.raises(ImarkerError, match="cells"):
        otsu_split(np.zeros((3, 1)))


def test_box_means_equal_the_integral_images_four_corner_sums_over_the_area():
    rng = np.random.default_rng(4)
    patch = rng.integers(0, 256, (20, 20), dtype=np.uint8)
    ii = cv2.integral(patch, sdepth=cv2.CV_64F)
    v0, u0 = rng.integers(0, 10, 30), rng.integers(0, 10, 30)
    v1, u1 = v0 + rng.integers(1, 10, 30), u0 + rng.integers(1, 10, 30)
    row = ii.shape[1]
    corners = np.stack([v1 * row + u1, v0 * row + u1, v1 * row + u0, v0 * row + u0]).astype(np.int64)
    area = ((v1 - v0) * (u1 - u0)).astype(np.float64)
    out = np.empty(30)
    box_means(ii.ravel(), corners, area, out)
    want = [patch[a:b, c:d].mean() for a, b, c, d in zip(v0, v1, u0, u1)]
    assert np.allclose(out, want, rtol=0, atol=1e-9)
    with pytest.raises(ImarkerError, match="corners"):
        box_means(ii.ravel(), corners[:3], area, out)
