"""Realism statistics (imarker.evaluation.realism), the simulator's calibrated effects, and the
realism check of every setup with a real reference capture in ../shared/real."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from imarker.cli.main import main
from imarker.evaluation import realism as R
from imarker.sim import make_scene, render_frame, render_labels
from imarker.sim.scene import CameraSpec, Effects, effects_for
from imarker.types import ImarkerError

REAL = Path(__file__).resolve().parents[2] / "shared" / "real"
needs_real = pytest.mark.skipif(not REAL.is_dir(), reason=f"real captures not found at {REAL}")


# ------------------------------------------------------------------ statistics on synthetic truth


def test_contrast_ratio_of_a_two_level_image_is_the_level_ratio_and_a_flat_box_is_an_error():
    img = np.full((40, 40), 50, np.uint8)
    img[:, 20:] = 150
    assert R.contrast_ratio(img, (0, 0, 40, 40)) == pytest.approx(3.0)
    with pytest.raises(ImarkerError, match="no two-level pattern"):
        R.contrast_ratio(np.full((40, 40), 9, np.uint8), (0, 0, 40, 40))
    with pytest.raises(ImarkerError, match="must lie inside"):
        R.contrast_ratio(img, (0, 0, 41, 40))


def test_speck_density_counts_isolated_specks_per_cm2():
    rng = np.random.default_rng(0)
    img = np.clip(120 + rng.normal(0, 1, (200, 200)), 0, 255).astype(np.uint8)
    img[:, :100] = 50  # the dark class (glue); specks sit on the bright class (CSR film)
    ys, xs = np.meshgrid(np.arange(10, 190, 20), np.arange(110, 190, 20))
    img[ys.ravel(), xs.ravel()] = 200  # 36 single-pixel specks
    s = R.speck_density(img, (0, 0, 200, 200), px_per_cm=20.0)
    assert s["count"] == 36
    assert s["density_per_cm2"] == pytest.approx(36 / s["area_cm2"])
    assert 0.85 < s["area_cm2"] / 50 <= 1.0 and s["contrast"] == pytest.approx(200 / 120, rel=0.03)
    with pytest.raises(ImarkerError, match="px_per_cm"):
        R.speck_density(img, (0, 0, 200, 200), px_per_cm=float("nan"))


@pytest.mark.parametrize("sigma", [1.0, 2.5])
def test_edge_profile_width_of_a_gaussian_edge_is_2_56_sigma(sigma):
    x = np.arange(60, dtype=np.float64)
    prof = 40 + 160 * 0.5 * (1 + np.vectorize(math.erf)((x - 30.3) / (sigma * math.sqrt(2))))
    img = np.repeat(prof[None, :], 20, 0).round().astype(np.uint8)
    assert R.edge_profile_width(img, (0, 0, 60, 20), axis=1) == pytest.approx(2.563 * sigma, abs=0.25)
    assert R.edge_profile_width(img.T.copy(), (0, 0, 20, 60), axis=0) == pytest.approx(2.563 * sigma, abs=0.25)
    with pytest.raises(ImarkerError, match="no edge"):
        R.edge_profile_width(np.full((20, 20), 80, np.uint8), (0, 0, 20, 20))


def test_noise_power_of_white_noise_is_flat_and_a_low_pass_lowers_the_high_band():
    rng = np.random.default_rng(1)
    img = np.clip(128 + rng.normal(0, 6, (128, 128)), 0, 255).astype(np.uint8)
    n = R.noise_power(img, (0, 0, 128, 128))
    assert n["low"] == pytest.approx(36, rel=0.2) and n["high"] == pytest.approx(36, rel=0.2)
    assert 0.8 < n["ratio"] < 1.25 and n["std"] == pytest.approx(6, rel=0.1)
    smooth = cv2.GaussianBlur(img, (0, 0), 0.8)
    # Gaussian transfer: |H(0.35)|^2 / |H(0.1)|^2 = exp(-4 pi^2 s^2 (0.35^2 - 0.1^2)) = 0.058 at s = 0.8
    assert R.noise_power(smooth, (0, 0, 128, 128))["ratio"] < 0.15
    with pytest.raises(ImarkerError, match="freqs"):
        R.noise_power(img, (0, 0, 128, 128), freqs=(0.3, 0.2))


def test_class_texture_and_edge_glow_measure_what_was_put_in():
    rng = np.random.default_rng(2)
    img = np.full((80, 80), 40, np.uint8)
    img[20:60, 20:60] = np.clip(150 * (1 + 0.1 * rng.standard_normal((40, 40))), 0, 255).astype(np.uint8)
    assert R.class_texture(img, (10, 10, 70, 70)) == pytest.approx(0.1, rel=0.25)
    glow = np.full((30, 40), 100, np.uint8)
    glow[:15] = 160
    glow[14:16] = 240  # a bright cut edge between the film and the surround
    assert R.edge_glow_ratio(glow, (0, 0, 40, 30), axis=0) == pytest.approx(240 / 160, rel=0.05)
    with pytest.raises(ImarkerError, match="axis"):
        R.edge_glow_ratio(glow, (0, 0, 40, 30), axis=2)


# ------------------------------------------------------------------ the effects in the renderer


def _clean_vs(effects: Effects, **kw):
    sc = make_scene("static", "visible", width=320, height=240, distance=0.3, background="board", realism="clean", **kw)
    return sc, sc.replace(effects=effects)


def test_effects_and_isp_reject_non_finite_or_out_of_range_values():
    with pytest.raises(ImarkerError, match="frost_contrast"):
        Effects(frost_contrast=float("nan"))
    with pytest.raises(ImarkerError, match="glitter_density_per_cm2"):
        Effects(glitter_density_per_cm2=1e9)
    with pytest.raises(ImarkerError, match="denoise_sigma_px"):
        CameraSpec(denoise_sigma_px=-1.0)
    with pytest.raises(ImarkerError, match="realism"):
        make_scene(realism="photo")


def test_calibrated_scenes_carry_the_measured_presets_and_clean_scenes_none():
    assert make_scene("static", "visible", width=64, height=48).effects == effects_for("static", "visible")
    assert make_scene("static", "visible", width=64, height=48, realism="clean").effects == Effects()
    assert make_scene("printed", "visible", width=64, height=48).effects.glitter_density_per_cm2 == 0  # paper has no CSRs
    assert make_scene("static", "visible", width=64, height=48, jpeg=70).camera.jpeg_quality == 70


def test_glitter_adds_specks_inside_the_csr_cells_only():
    clean, sparkly = _clean_vs(Effects(glitter_density_per_cm2=40.0, glitter_energy_mm2=0.02))
    a = render_frame(clean.unpolarized(), rng=1)[0].astype(int)
    b = render_frame(sparkly.unpolarized(), rng=1)[0].astype(int)
    lab = render_labels(clean, rng=1)
    diff = np.abs(b - a).max(axis=2)
    assert (diff[lab == 2] > 20).sum() >= 10  # specks on the CSR cells
    assert (diff[lab == 0] > 20).sum() == 0  # none on the board


def test_edge_glow_brightens_the_sheet_outline_and_glare_lowers_the_code_contrast():
    clean, glowing = _clean_vs(Effects(edge_glow=1.0, edge_glow_width_mm=1.5))
    a = cv2.cvtColor(render_frame(clean, rng=1)[0], cv2.COLOR_BGR2GRAY).astype(int)
    b = cv2.cvtColor(render_frame(glowing, rng=1)[0], cv2.COLOR_BGR2GRAY).astype(int)
    lab = render_labels(clean, rng=1)
    inside = cv2.dilate((lab > 0).astype(np.uint8), np.ones((25, 25), np.uint8)) > 0
    assert (b - a)[inside & (lab == 0)].max() > 30 and np.abs(b - a)[~inside].max() <= 2
    _, glare = _clean_vs(Effects(glare_peak=0.1, glare_radius_mm=60.0))
    tr = render_frame(clean, rng=1)[1].markers[0]
    box = R.simulated_regions(tr.corners, 7, 320, 240)[0].marker
    assert R.contrast_ratio(render_frame(glare, rng=1)[0], box) < 0.85 * R.contrast_ratio(render_frame(clean, rng=1)[0], box)


def test_defocus_blur_follows_the_thin_lens_law():
    widths = {}
    for d in (0.3, 0.6):
        sc = make_scene("printed", "visible", width=320, height=240, distance=d, background="board", realism="clean")
        sc = sc.replace(effects=Effects(blur_aperture_mm=1.5))
        img, tr = render_frame(sc, rng=1)
        reg = R.simulated_regions(tr.markers[0].corners, 7, 320, 240, sheet_cells=1.0)[0]
        widths[d] = R.edge_profile_width(img, reg.edge, 0)
    # sigma = 1.5 mm / d: 5 mrad (1.4 px at fx 279) at 0.3 m, half that at 0.6 m
    assert widths[0.3] == pytest.approx(2.56 * 1.5 / 0.3 * 1e-3 * 279.5, rel=0.3)
    assert widths[0.3] > 1.5 * widths[0.6]


def test_isp_denoise_removes_high_frequency_noise_and_sharpening_adds_it_back():
    sc = make_scene("printed", "visible", width=160, height=120, lux=100.0, background="plain", realism="clean")
    ratios = []
    for cam in ({}, {"denoise_sigma_px": 0.8}, {"denoise_sigma_px": 0.8, "sharpen_amount": 1.5}):
        s = sc.replace(camera=dataclasses.replace(sc.camera, **cam))
        ratios.append(R.noise_power(render_frame(s, rng=3)[0], (10, 10, 60, 60))["ratio"])
    assert ratios[1] < 0.3 * ratios[0] and ratios[2] > 1.5 * ratios[1]


# ------------------------------------------------------------------ realism against the real captures


@needs_real
@pytest.mark.parametrize("name", sorted(R.REFERENCES))
def test_calibrated_simulator_matches_the_real_capture_of_its_setup(name):
    ref = R.REFERENCES[name]
    rows = R.compare(R.real_statistics(ref, REAL), R.simulated_statistics(ref, seed=0), ref.tolerance)
    bad = [r for r in rows if not r["ok"]]
    assert not bad, bad


@needs_real
def test_clean_simulator_misses_the_real_contrast_and_noise_that_calibration_matches():
    # the reason for calibrating: the ideal marker is 30 % more contrasted than marker-detected-4.png
    ref = R.REFERENCES["static-visible"]
    real = R.real_statistics(ref, REAL)
    clean = R.simulated_statistics(ref, seed=0, realism="clean")
    assert clean["contrast_ratio"] > 1.25 * real["contrast_ratio"]
    assert clean["noise_ratio"] > 1.1 * real["noise_ratio"]


@needs_real
def test_cli_sim_check_prints_both_sides_and_fails_cleanly_on_a_bad_file(capsys, tmp_path):
    assert main(["sim-check", str(REAL / "marker-detected-3.png"), "--setup", "static-uv"]) == 0
    out = capsys.readouterr().out
    assert "contrast_ratio" in out and "edge_width_px" in out and "OUT" not in out
    bad = tmp_path / "x.png"
    bad.write_text("not an image")
    assert main(["sim-check", str(bad), "--setup", "static-uv"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: cannot read image")
    assert main(["sim-check", str(REAL / "marker-detected-3.png"), "--setup", "static-uv", "--flat", "1,2,3"]) == 2
    assert "X0,Y0,X1,Y1" in capsys.readouterr().err


def test_image_statistics_computes_what_the_regions_ask_for_and_needs_a_scale_for_specks():
    img = np.full((60, 60), 60, np.uint8)
    img[:, 30:] = 180
    out = R.image_statistics(img, R.Regions(marker=(0, 0, 60, 60), edge=(10, 0, 50, 60), edge_axis=1))
    assert set(out) == {"contrast_ratio", "edge_width_px"} and out["contrast_ratio"] == pytest.approx(3.0)
    with pytest.raises(ImarkerError, match="px_per_cm"):
        R.image_statistics(img, R.Regions(specks=(0, 0, 60, 60)))
    with pytest.raises(ImarkerError, match="uint8"):
        R.as_gray(np.zeros((4, 4), np.float32))
