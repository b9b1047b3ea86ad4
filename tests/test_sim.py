"""Physics tests of the simulator: they assert optics, photometry and geometry, not pixels."""

from __future__ import annotations

import ast
import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from imarker.sim import (
    Scene,
    bgr_to_lab,
    camouflage_delta_e,
    delta_e_2000,
    make_scene,
    render_frame,
    render_labels,
    render_pair,
    render_planar,
    render_sequence,
)
from imarker.sim import optics
from imarker.sim.source import open_sim_source
from imarker.sources import open_source
from imarker.types import CameraIntrinsics, ImarkerError, Polarization

SIM_DIR = Path(__file__).resolve().parents[1] / "src" / "imarker" / "sim"
FORBIDDEN = ("imarker.pipeline", "imarker.reveal", "imarker.postprocess", "imarker.recognition", "imarker.pose")


def small(setup="static", variant="visible", **kw) -> Scene:
    kw.setdefault("width", 320)
    kw.setdefault("height", 240)
    kw.setdefault("distance", 0.35)
    return make_scene(setup, variant, **kw)


def region_means(img: np.ndarray, lab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k = np.ones((3, 3), np.uint8)
    m2 = cv2.erode((lab == 2).astype(np.uint8), k) > 0
    m1 = cv2.erode((lab == 1).astype(np.uint8), k) > 0
    f = img.astype(np.float64)
    return f[m2].mean(axis=0), f[m1].mean(axis=0)


# ------------------------------------------------------------------ contracts


def test_sim_never_imports_the_pipeline_modules():
    for path in SIM_DIR.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                mod = node.module or ""
                if node.level:  # relative: imarker.sim.<...> or imarker.<...>
                    mod = ("imarker." if node.level == 2 else "imarker.sim.") + mod
                names = [mod] + [f"{mod}.{a.name}" for a in node.names]
            for n in names:
                assert not n.startswith(FORBIDDEN), f"{path.name} imports {n}"


def test_same_seed_gives_same_bytes_and_other_seed_differs():
    sc = small(markers=2, motion=1.0)
    a = [r.image for r in render_sequence(sc, 2, rng=7)]
    b = [r.image for r in render_sequence(sc, 2, rng=7)]
    c = render_frame(sc, rng=8)[0]
    assert all(x.tobytes() == y.tobytes() for x, y in zip(a, b))
    assert c.tobytes() != a[0].tobytes()


def test_scene_round_trips_through_json():
    sc = small("dual", markers=3, occluders=1, highlights=2)
    back = Scene.from_json(sc.to_json())
    assert back == sc
    assert json.loads(back.to_json()) == json.loads(sc.to_json())


def test_scene_from_dict_rejects_unknown_keys():
    with pytest.raises(ImarkerError, match="valid keys"):
        Scene.from_dict({"camera": {}, "bogus": 1})


def test_make_scene_rejects_bad_values_naming_the_argument():
    with pytest.raises(ImarkerError, match="setup must be one of"):
        make_scene("hologram")
    with pytest.raises(ImarkerError, match="viewing angle"):
        make_scene(angle=95)
    with pytest.raises(ImarkerError, match="markers must be"):
        make_scene(markers=0)


def test_render_pair_requires_a_dual_setup():
    with pytest.raises(ImarkerError, match="dual setup"):
        render_pair(small("static"), rng=0)


# ------------------------------------------------------------------ geometry


def test_printed_marker_decodes_with_subpixel_corner_error():
    # a linear (gamma 1) camera: gamma encoding itself moves blurred edges ~0.2 px toward the dark
    # side, a real camera effect that is not a geometry error
    sc = make_scene("printed", width=640, height=480, distance=0.45, angle=25, roll=17, markers=1, background="plain")
    sc = sc.replace(camera=dataclasses.replace(sc.camera, gamma=1.0))
    img, truth = render_frame(sc, rng=0)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_ARUCO_ORIGINAL), params)
    corners, ids, _ = det.detectMarkers(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    assert ids is not None and ids.ravel().tolist() == [truth.markers[0].id]
    err = np.linalg.norm(corners[0].reshape(4, 2) - truth.markers[0].corners, axis=1)
    assert err.max() < 0.3, err


def test_rendered_edges_sit_exactly_at_the_projected_marker_border():
    sc = make_scene("printed", width=640, height=480, distance=0.45, markers=1, background="plain")
    sc = sc.replace(camera=dataclasses.replace(sc.camera, gamma=1.0, read_noise_e=0.0, exposure_ms=5.0, gain=1.0))
    img, truth = render_frame(sc, rng=0)
    c = truth.markers[0].corners
    row = img[int(round((c[0, 1] + c[3, 1]) / 2)), :, 1].astype(float)
    for x_true, sign in ((c[0, 0], 1), (c[1, 0], -1)):
        xi = int(x_true)
        outside, inside = row[xi - 6 * sign], row[xi + 4 * sign]
        mid = (outside + inside) / 2
        xs = np.arange(xi - 4, xi + 4)
        k = next(x for x in xs if (row[x] - mid) * (row[x + 1] - mid) <= 0)
        x_meas = k + (mid - row[k]) / (row[k + 1] - row[k])
        assert abs(x_meas - x_true) < 0.08, (x_meas, x_true)


def test_truth_corners_are_project_points_of_the_pose():
    sc = small(angle=40, roll=30, distortion=(-0.2, 0.05, 0.0, 0.0, 0.0))
    _, truth = render_frame(sc, rng=0)
    m = truth.markers[0]
    h = m.size / 2
    obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])
    k = sc.camera.intrinsics()
    ref, _ = cv2.projectPoints(obj, m.rvec, m.tvec, k.matrix, k.distortion)
    np.testing.assert_allclose(m.corners, ref.reshape(4, 2), atol=1e-9)
    assert abs(m.view_angle_deg - 40) < 1.0


def test_render_planar_chessboard_matches_projection_with_distortion():
    sq = 24
    board = (np.kron((np.indices((7, 10)).sum(0) % 2), np.ones((sq, sq))) * 255).astype(np.uint8)
    board = cv2.copyMakeBorder(board, sq, sq, sq, sq, cv2.BORDER_CONSTANT, value=255)
    k = CameraIntrinsics(np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]]), np.array([-0.25, 0.08, 0, 0, 0]), 640, 480)
    s = 0.025  # m per square
    size = (board.shape[1] / sq * s, board.shape[0] / sq * s)
    rvec, tvec = np.array([0.3, -0.2, 0.1]), np.array([0.0, 0.0, 0.55])
    img = render_planar(board, rvec, tvec, size, k)
    ok, pts = cv2.findChessboardCorners(img, (9, 6))
    assert ok
    pts = cv2.cornerSubPix(img, pts, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)).reshape(-1, 2)
    # inner corners in the plane frame (top-left of the texture at (-W/2, +H/2))
    xs = (np.arange(1, 10) + 1) * s - size[0] / 2
    ys = size[1] / 2 - (np.arange(1, 7) + 1) * s
    obj = np.array([[x, y, 0.0] for y in ys for x in xs])
    ref, _ = cv2.projectPoints(obj, rvec, tvec, k.matrix, k.distortion)
    ref = ref.reshape(-1, 2)
    # OpenCV may return the grid in either direction
    d = np.linalg.norm(pts[:, None, :] - ref[None, :, :], axis=2).min(axis=1)
    assert d.max() < 0.2, d.max()


def test_render_planar_rejects_bad_texture():
    with pytest.raises(ImarkerError, match="texture must be"):
        render_planar(np.zeros((4, 4), np.float32), (0, 0, 0), (0, 0, 1), (1, 1), CameraIntrinsics.from_fov(64, 48, 60))


def test_dual_homography_registers_the_views_to_subpixel():
    sc = small("dual", background="texture", width=480, height=360, distance=0.4)
    # printed markers are visible in both views, so both can be measured
    sc = sc.replace(markers=tuple(dataclasses.replace(m, kind="printed") for m in sc.markers))
    first, second, truth = render_pair(sc, rng=3)
    h = truth.homography
    reg = cv2.warpPerspective(second, h, (480, 360), flags=cv2.INTER_CUBIC)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_ARUCO_ORIGINAL), params)
    c1, ids1, _ = det.detectMarkers(first)
    c2, ids2, _ = det.detectMarkers(reg)
    assert ids1 is not None and ids2 is not None and sorted(ids1.ravel()) == sorted(ids2.ravel())
    by_id = {int(i): c.reshape(4, 2) for i, c in zip(ids2.ravel(), c2)}
    err = max(np.abs(c.reshape(4, 2) - by_id[int(i)]).max() for i, c in zip(ids1.ravel(), c1))
    assert err < 0.3, err
    # the raw second view is mirrored: nothing decodes there without the mirror flip
    _, raw_ids, _ = det.detectMarkers(second)
    assert raw_ids is None or truth.markers[0].id not in raw_ids.ravel()
    # and the truth corners of the second view map onto the first view's through H
    c2t = truth.markers[0].corners_second
    p = np.column_stack([c2t, np.ones(4)]) @ h.T
    np.testing.assert_allclose(p[:, :2] / p[:, 2:], truth.markers[0].corners, atol=1e-6)


# ------------------------------------------------------------------ polarization optics


def test_camouflage_holds_unpolarized_and_fails_through_the_blocking_polarizer():
    sc = small(markers=1, distance=0.3)
    lab = render_labels(sc, rng=0)
    unpol, _ = render_frame(sc, rng=0, view="unpolarized")
    pol, _ = render_frame(sc, rng=0)
    de_unpol = camouflage_delta_e(unpol, lab)
    de_pol = camouflage_delta_e(pol, lab)
    assert de_unpol < 2.0, de_unpol
    assert de_pol > 10.0, de_pol
    csr, glue = region_means(pol, lab)
    assert csr.mean() < 0.75 * glue.mean()  # CSR cells blocked: darker


def test_higher_extinction_gives_more_contrast():
    contrasts = []
    for er in (3.0, 30.0, 300.0):
        sc = small(markers=1, distance=0.3, extinction=er)
        img, _ = render_frame(sc, rng=0)
        csr, glue = region_means(img, render_labels(sc, rng=0))
        contrasts.append((glue[1] - csr[1]) / glue[1])
    assert contrasts[0] < contrasts[1] < contrasts[2]


def test_temporal_difference_is_strongest_between_opposite_states_and_vanishes_when_undefined():
    sc = small("dynamic", markers=1, distance=0.3)
    lab = render_labels(sc, rng=0)
    frames = list(render_sequence(sc, 4, rng=0))
    states = [r.truth.polarization for r in frames]
    assert states == [Polarization.ON, Polarization.OFF, Polarization.ON, Polarization.OFF]
    d_opp = [np.subtract(*region_means(frames[1].image, lab))[1] - np.subtract(*region_means(frames[0].image, lab))[1]]
    csr_on = region_means(frames[0].image, lab)[0][1]
    csr_off = region_means(frames[1].image, lab)[0][1]
    csr_on2 = region_means(frames[2].image, lab)[0][1]
    assert abs(csr_off - csr_on) > 10 * max(abs(csr_on2 - csr_on), 0.5)
    assert d_opp[0] > 20
    # slow relaxation at a high frame rate: OFF frames become undefined (partial polarization)
    slow = small("dynamic", markers=1, distance=0.3, fps=120, lc_tau_off_ms=4.0)
    seq = list(render_sequence(slow, 4, rng=0))
    und = [r for r in seq if r.truth.polarization is Polarization.UNDEFINED]
    assert und, [r.truth.lc_swap for r in seq]
    on = seq[0]
    c_on = np.subtract(*region_means(on.image, lab))[1]
    c_und = np.subtract(*region_means(und[0].image, lab))[1]
    assert abs(c_und - 0.0) < 0.6 * abs(c_on)  # the marker fades from an undefined frame
    # at mid-relaxation (swap ~ 1/2) both handednesses pass equally: no CSR contrast at all
    base = optics.polarizer_analyzer("left", np.full(5, 0.9), np.full(5, 100.0))
    a, swap = optics.lc_analyzer(base, np.full(8, 0.5), 550.0)
    assert abs(swap - 0.5) < 1e-9 and abs(a.t_r[1] - a.t_l[1]) < 1e-9


def test_lc_switches_on_fast_and_relaxes_off_slowly():
    t = np.array([0.002, 0.012])
    on = optics.lc_retardance_fraction(t, np.array([0.0]), np.array([True]), 0.5e-3, 4e-3)
    off = optics.lc_retardance_fraction(t + 0.02, np.array([0.0, 0.02]), np.array([True, False]), 0.5e-3, 4e-3)
    assert on[0] < 0.02  # 2 ms after ON: fully switched
    assert 0.3 < off[0] < 0.5 and off[1] > 0.9  # 2 ms after OFF: still relaxing
    with pytest.raises(ImarkerError, match="time constants"):
        optics.lc_retardance_fraction(t, np.array([0.0]), np.array([True]), 0.0, 1.0)


def test_split_ratio_error_changes_the_views_brightness_in_the_expected_direction():
    lab = render_labels(small("dual", markers=1, distance=0.3), rng=0)
    ratios = []
    for split in (0.5, 0.6):
        sc = small("dual", markers=1, distance=0.3, split_ratio=split)
        first, second, _ = render_pair(sc, rng=0)
        m = lab == 0
        ratios.append(first[m].mean() / second[np.fliplr(m)].mean())
    assert ratios[1] > ratios[0] * 1.05


def test_reflection_inverts_handedness_so_csr_is_bright_in_one_view_and_blocked_in_the_other():
    sc = small("dual", markers=1, distance=0.3)
    first, second, truth = render_pair(sc, rng=0)
    lab = render_labels(sc, rng=0)
    reg = cv2.warpPerspective(second, truth.homography, (320, 240))
    c1, g1 = region_means(first, lab)
    c2, g2 = region_means(reg, lab)
    assert c1[1] > g1[1] and c2[1] < 0.7 * g2[1]


# ------------------------------------------------------------------ sensor photometry


def _flat_scene(lux: float) -> Scene:
    # the sensor model alone: no ISP denoise (tests/test_realism.py covers the calibrated camera)
    sc = make_scene("printed", width=160, height=120, lux=lux, background="plain", distance=3.0, markers=1, size=0.02,
                    realism="clean")
    cam = dataclasses.replace(sc.camera, exposure_ms=2.0, gain=4.0, gamma=1.0, read_noise_e=0.0)
    return sc.replace(camera=cam)


def test_lower_lux_raises_relative_noise_as_shot_noise_predicts():
    snr2 = []
    for lux in (400.0, 100.0):
        sc = _flat_scene(lux)
        a = render_frame(sc, rng=1)[0][5:50, 5:50, 1].astype(np.float64)
        b = render_frame(sc, rng=2)[0][5:50, 5:50, 1].astype(np.float64)
        var = np.var(a - b) / 2
        snr2.append(a.mean() ** 2 / var)
    # shot noise: SNR^2 = electrons, proportional to illuminance (4x here)
    assert 3.0 < snr2[0] / snr2[1] < 5.3, snr2


def test_low_light_collapses_rgb_contrast_to_noise_while_the_ir_torch_view_stays_usable():
    def cnr(img, lab):
        k = np.ones((3, 3), np.uint8)
        g = img if img.ndim == 2 else img[..., 1]
        a = g[cv2.erode((lab == 2).astype(np.uint8), k) > 0].astype(float)
        b = g[cv2.erode((lab == 1).astype(np.uint8), k) > 0].astype(float)
        return abs(a.mean() - b.mean()) / np.sqrt(0.5 * (a.var() + b.var()) + 1e-9)

    out = {}
    for name, setup, variant in (("rgb", "printed", "visible"), ("ir", "static", "ir")):
        for lux in (300.0, 2.0):
            # photometry alone: no ISP, no film texture (tests/test_realism.py covers those)
            sc = small(setup, variant, lux=lux, distance=1.0, size=0.06, width=480, height=360, markers=1, realism="clean")
            img, tr = render_frame(sc, rng=0)
            out[(name, lux)] = (cnr(img, render_labels(sc, rng=0)), tr)
    assert out[("rgb", 2.0)][0] < 0.35 * out[("rgb", 300.0)][0]
    assert out[("rgb", 2.0)][1].gain > 4  # auto-exposure ran out of exposure time and gain
    assert out[("ir", 2.0)][0] > 0.7 * out[("ir", 300.0)][0]
    assert out[("ir", 2.0)][0] > 2 * out[("rgb", 2.0)][0]


def test_ambient_photon_flux_scales_with_lux_and_rejects_bad_input():
    a = optics.ambient_photon_flux(100, "led")
    b = optics.ambient_photon_flux(200, "led")
    np.testing.assert_allclose(b, 2 * a)
    assert optics.ambient_photon_flux(100, "daylight")[3] > 50 * a[3]  # sunlight brings near-UV
    with pytest.raises(ImarkerError, match="lux must be"):
        optics.ambient_photon_flux(-1, "led")
    with pytest.raises(ImarkerError, match="illuminant must be"):
        optics.ambient_photon_flux(1, "sodium")


def test_delta_e_2000_matches_the_published_reference_pairs():
    # Sharma, Wu, Dalal (2005), pairs 1, 7 and 17
    lab1 = np.array([[50, 2.6772, -79.7751], [50, 0, 0], [50, 2.5, 0]])
    lab2 = np.array([[50, 0, -82.7485], [50, -1, 2], [73, 25, -18]])
    np.testing.assert_allclose(delta_e_2000(lab1, lab2), [2.0425, 2.3669, 27.1492], atol=1e-4)
    assert bgr_to_lab(np.array([[255, 255, 255]], np.uint8))[0, 0] > 99


def test_camouflage_delta_e_rejects_a_grey_image():
    with pytest.raises(ImarkerError, match="BGR"):
        camouflage_delta_e(np.zeros((10, 10), np.uint8), np.zeros((10, 10), np.uint8))


def test_uv_marker_is_invisible_to_the_rgb_camera_and_visible_to_the_uv_camera():
    sc = small("static", "uv", markers=1, distance=0.3)
    lab = render_labels(sc, rng=0)
    uv, _ = render_frame(sc, rng=0)
    c, g = region_means(uv, lab)
    assert c < 0.8 * g  # dark CSR cells, grey glue (the real UV capture's look)
    rgb_scene = sc.replace(camera=dataclasses.replace(sc.camera, kind="rgb"), lighting=dataclasses.replace(sc.lighting, torch="none"))
    rgb, _ = render_frame(rgb_scene, rng=0, view="unpolarized")
    assert camouflage_delta_e(rgb, lab) < 1.5


# ------------------------------------------------------------------ source and CLI


def test_sim_source_alternates_polarization_and_carries_truth():
    src = open_source("sim:setup=dynamic,frames=3,width=160,height=120")
    frames = list(src)
    assert len(src) == 3 and src.intrinsics is not None
    assert [f.polarization for f in frames] == [Polarization.ON, Polarization.OFF, Polarization.ON]
    assert frames[1].timestamp == pytest.approx(1 / 30)
    assert frames[0].meta["truth"].markers[0].corners.shape == (4, 2)


def test_sim_source_dual_is_a_pair_and_mono_cameras_give_grey_frames():
    dual = open_sim_source("setup=dual,frames=1,width=160,height=120", {})
    f = next(iter(dual))
    assert dual.is_pair and f.second is not None and f.second.shape == f.image.shape
    ir = next(iter(open_sim_source("variant=ir,frames=1,width=160,height=120", {})))
    assert ir.image.ndim == 2 and ir.image.dtype == np.uint8


def test_sim_source_rejects_unknown_keys_listing_valid_ones():
    with pytest.raises(ImarkerError, match="valid keys: setup"):
        open_source("sim:colour=red")
    with pytest.raises(ImarkerError, match="setup must be one of"):
        open_source("sim:setup=hologram")


def test_cli_simulate_writes_frames_truth_and_camera(tmp_path):
    import argparse

    from imarker.camera import load_intrinsics
    from imarker.cli import simulate

    parser = argparse.ArgumentParser()
    simulate.register(parser.add_subparsers())
    args = parser.parse_args(["simulate", "--setup", "dual", "--frames", "2", "--out", str(tmp_path), "--width", "160", "--height", "120"])
    assert args.func(args) == 0
    assert sorted(p.name for p in (tmp_path / "second").iterdir()) == ["000000.png", "000001.png"]
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert len(truth["frames"]) == 2 and len(truth["frames"][0]["homography"]) == 3
    assert Scene.from_dict(truth["scene"]).setup.kind == "dual"
    k = load_intrinsics(tmp_path / "camera.yaml")
    assert k.width == 160 and k.fx > 0
    bad = parser.parse_args(["simulate", "--frames", "0", "--out", str(tmp_path)])
    with pytest.raises(ImarkerError, match="--frames"):
        bad.func(bad)

