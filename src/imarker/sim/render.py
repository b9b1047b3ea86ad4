"""The renderer: scene -> linear sensor signal -> noisy, quantized 8-bit frames + ground truth.

Pipeline for one view of one frame (all in float32, band axis last):

1. Geometry. The camera jitters by a small rotation per frame (``motion_px``); every plane
   (background, boards, markers) maps to the image by a homography ``K [r1 r2 t]``. Rendering
   happens on an undistorted *canvas* slightly larger than the image; lens distortion, the dual
   rig's mirror + misregistration homography, and cropping are one final ``cv2.remap``.
2. Albedo. Background, boards and printed markers are diffuse, unpolarizing surfaces: a
   per-band albedo image ``(H, W, 5)``. Planar objects are anti-aliased by supersampling their
   bounding box (``camera.supersample``) and area-averaging.
3. Radiance in the circular basis. Each iMarker adds, inside its bounding box, the difference
   between its CSR/glue/sheet return (see :mod:`imarker.sim.optics`) and the bare substrate,
   after the view's analyzer; a coaxial torch adds a Lambertian term (cosine, 1/d^2, beam
   profile) and the CSRs' retroreflection (no cosine, ``retro_gain``).
4. Sensor. Photon rate per pixel (e-/s) from the band photon fluxes, QE, pixel area and
   f-number; exposure and analog gain from a capped auto-exposure, locked on frame 0; motion and
   defocus blur; photon shot noise (Poisson, Gaussian approximation above 20 e-), read noise;
   white balance; gamma; 8-bit quantization; ISP denoise and sharpening; optional Bayer
   demosaicing and JPEG.

The ground truth (:mod:`~imarker.sim.truth`), the background albedo images
(:mod:`~imarker.sim.backgrounds`) and the camera's 8-bit stages (gamma table, ISP, Bayer;
:mod:`~imarker.sim.sensor`) live in their own modules; this one holds the geometry, the radiance
and the photon-to-8-bit exposure of one view.

Real-capture effects (``Scene.effects``, measured values in docs/simulator.md) enter as extra
marker texture layers (glitter specks, frost modulation, cut-edge glow band, sheen profile) and
as the thin-lens defocus.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Iterator

import cv2
import numpy as np

from ..dictionaries import get_dictionary
from ..geometry import matrix_to_rvec, rvec_to_matrix
from ..types import CameraIntrinsics, ImarkerError, Polarization, check_image
from . import optics
from .optics import Analyzer
from .scene import BoardSpec, Effects, MarkerSpec, Scene
from .truth import FrameTruth, MarkerTruth, Rendered, marker_corners, object_corners
from .backgrounds import smooth_noise, background_albedo
from .sensor import gamma_lut, apply_isp, bayer_roundtrip

__all__ = [
    "MarkerTruth",
    "FrameTruth",
    "Rendered",
    "render_frame",
    "render_pair",
    "render_sequence",
    "render_labels",
    "render_planar",
    "marker_corners",
    "pair_homography",
]

def pair_homography(setup, width: int) -> np.ndarray:
    """The dual rig's homography, ``x_first ~ H @ x_second``: mirror flip then misregistration."""
    flip = np.array([[-1.0, 0.0, width - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    a = math.radians(setup.second_rotation_deg)
    s = setup.second_scale
    c = (width - 1) / 2.0
    # rotation/scale about the image centre column, then shift, then a mild perspective term
    m = np.array(
        [
            [s * math.cos(a), -s * math.sin(a), setup.second_shift_px[0]],
            [s * math.sin(a), s * math.cos(a), setup.second_shift_px[1]],
            [setup.second_perspective[0], setup.second_perspective[1], 1.0],
        ]
    )
    t = np.array([[1.0, 0, -c], [0, 1.0, -c * 0.75], [0, 0, 1.0]])
    mis = np.linalg.inv(t) @ m @ t
    h = mis @ flip
    return h / h[2, 2]


# ----------------------------------------------------------------------------- textures


@lru_cache(maxsize=256)
def _marker_layers(dictionary: str, marker_id: int, cell_px: int, csr_cells: str, kind: str, sheet_cells: float,
                   size: float = 0.0, effects: Effects | None = None):
    """Coverage layers (L, N, N) float32 and (margin_px, side_px) of a marker texture.

    imarker: [csr, glue (non-CSR cells), sheet (transparent margin), glitter (reflectance factor
    of the specks, own handedness), frost (relative modulation of the film's return), edge (cut
    edge band coverage), glare (sheen profile, 0-1)].
    printed: [ink, paper, 0].
    """
    d = get_dictionary(dictionary)
    n = d.markerSize + 2
    side = n * cell_px
    code = cv2.aruco.generateImageMarker(d, marker_id, side)
    black = (code < 128).astype(np.float32)
    if kind == "printed":
        quiet = cell_px
        total = side + 2 * quiet
        ink = np.zeros((total, total), np.float32)
        ink[quiet : quiet + side, quiet : quiet + side] = black
        paper = 1.0 - ink
        return np.stack([ink, paper, np.zeros_like(ink)]), quiet, side
    ring = cell_px if csr_cells == "white" else 0
    sheet = int(round(sheet_cells * cell_px))
    margin = ring + sheet
    total = side + 2 * margin
    inside = np.zeros((total, total), np.float32)
    inside[sheet : total - sheet, sheet : total - sheet] = 1.0  # glue region (marker + ring)
    code_black = np.zeros((total, total), np.float32)
    code_black[margin : margin + side, margin : margin + side] = black
    if csr_cells == "black":
        csr = code_black
    else:
        csr = inside - code_black
    glue = inside - csr
    sheet_l = 1.0 - inside
    layers = [csr, glue, sheet_l]
    if effects is None or size <= 0:
        return np.stack(layers), margin, side
    ef = effects
    texel_mm = 1000.0 * size / side
    # the marker's own reflectors: fixed by its id (the same physical marker glitters the same)
    g = np.random.default_rng([7211, marker_id, cell_px])
    glit = np.zeros((total, total), np.float32)
    if ef.glitter_density_per_cm2 > 0 and ef.glitter_energy_mm2 > 0:
        area_cm2 = float(csr.sum()) * (texel_mm / 10.0) ** 2
        count = int(g.poisson(ef.glitter_density_per_cm2 * area_cm2))
        ys = g.integers(0, total, count)
        xs = g.integers(0, total, count)
        energy = ef.glitter_energy_mm2 * np.exp(ef.glitter_spread * g.standard_normal(count))
        keep = csr[ys, xs] > 0.5
        np.add.at(glit, (ys[keep], xs[keep]), (energy[keep] / texel_mm**2).astype(np.float32))
    frost = np.zeros((total, total), np.float32)
    if ef.frost_contrast > 0:
        f = smooth_noise(g, total, total, max(ef.frost_grain_mm / texel_mm, 1.0))
        frost = (ef.frost_contrast * f / (float(f.std()) + 1e-6) * inside).astype(np.float32)
    edge = np.zeros((total, total), np.float32)
    if ef.edge_glow > 0:
        wpx = max(1, int(round(ef.edge_glow_width_mm / texel_mm)))
        k = ef.edge_glow_directional

        def lit(normal_deg: float) -> float:
            return (1.0 - k) + k * max(0.0, math.cos(math.radians(normal_deg - ef.edge_glow_azimuth_deg)))

        # texture rows run top to bottom: the top edge's outward normal is +y of the marker (90 deg)
        edge[:, -wpx:] = np.maximum(edge[:, -wpx:], lit(0.0))
        edge[:wpx, :] = np.maximum(edge[:wpx, :], lit(90.0))
        edge[:, :wpx] = np.maximum(edge[:, :wpx], lit(180.0))
        edge[-wpx:, :] = np.maximum(edge[-wpx:, :], lit(270.0))
    glare = np.zeros((total, total), np.float32)
    if ef.glare_peak > 0:
        yy, xx = np.mgrid[0:total, 0:total].astype(np.float32)
        c = (total - 1) / 2.0
        rad = ef.glare_radius_mm / texel_mm
        glare = np.exp(-((xx - c) ** 2 + (yy - c) ** 2) / (2 * rad**2)).astype(np.float32)
    return np.stack(layers + [glit, frost, edge, glare]), margin, side


def _distorted_canvas(k: np.ndarray, w: int, h: int, und: np.ndarray | None, pad: int, margin: float, cap: int):
    """The undistorted canvas both renderers draw on before one remap applies the lens
    distortion: its offset ``(ox, oy)`` from the image, its size ``(cw, ch)`` and its camera
    matrix. ``und``: (N, 2) undistorted image points the canvas must hold (None: no
    distortion), ``pad`` px around the image, ``margin`` px beyond the points, at most ``cap``
    times the image size."""
    ox = oy = float(pad)
    cw, ch = w + 2 * pad, h + 2 * pad
    if und is not None:
        ox = float(max(pad, -und[:, 0].min() + margin))
        oy = float(max(pad, -und[:, 1].min() + margin))
        cw = min(int(math.ceil(max(w + pad, und[:, 0].max() + margin) + ox)), cap * w)
        ch = min(int(math.ceil(max(h + pad, und[:, 1].max() + margin) + oy)), cap * h)
    kc = k.copy()
    kc[0, 2] += ox
    kc[1, 2] += oy
    return ox, oy, cw, ch, kc


def _texture_to_plane(margin_px: int, side_px: int, size: float) -> np.ndarray:
    k = size / side_px
    o = 0.5 - margin_px - side_px / 2.0
    return np.array([[k, 0.0, o * k], [0.0, -k, -o * k], [0.0, 0.0, 1.0]])


def _plane_homography(k: np.ndarray, r: np.ndarray, t: np.ndarray) -> np.ndarray:
    return k @ np.column_stack([r[:, 0], r[:, 1], t])


def _ss_affine(x0: int, y0: int, ss: int) -> np.ndarray:
    o = (ss - 1) / 2.0
    return np.array([[ss, 0.0, -ss * x0 + o], [0.0, ss, -ss * y0 + o], [0.0, 0.0, 1.0]])


def _bbox(pts: np.ndarray, w: int, h: int, pad: int = 2) -> tuple[int, int, int, int] | None:
    x0 = max(int(math.floor(pts[:, 0].min())) - pad, 0)
    y0 = max(int(math.floor(pts[:, 1].min())) - pad, 0)
    x1 = min(int(math.ceil(pts[:, 0].max())) + pad + 1, w)
    y1 = min(int(math.ceil(pts[:, 1].max())) + pad + 1, h)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1


def _project_h(hm: np.ndarray, pts: np.ndarray) -> np.ndarray:
    p = np.column_stack([pts, np.ones(len(pts))]) @ hm.T
    return p[:, :2] / p[:, 2:3]


# ----------------------------------------------------------------------------- the renderer


@dataclass
class _View:
    analyzer: Analyzer
    w_amb: np.ndarray  # (C, 5) e-/s per unit reflectance factor, ambient
    w_torch: np.ndarray  # (C, 5) e-/s per unit reflectance factor, torch at 1 m on axis
    polarization: Polarization = Polarization.UNKNOWN
    lc_swap: float | None = None


class _Renderer:
    """Precomputed state of one scene + seed: background, jitter path, exposure lock."""

    def __init__(self, scene: Scene, rng: Any = None, view: str = "sensor") -> None:
        if not isinstance(scene, Scene):
            raise ImarkerError(f"scene must be an imarker.sim.Scene, got {type(scene).__name__}")
        if view not in ("sensor", "unpolarized"):
            raise ImarkerError(f"view must be 'sensor' or 'unpolarized', got {view!r}")
        self.scene = scene
        self.view_name = view
        gen = np.random.default_rng(rng)
        self.seed = int(gen.integers(0, 2**62))
        cam = scene.camera
        self.intr = cam.intrinsics()
        self.w, self.h = cam.width, cam.height
        self.c = cam.channels
        setup = scene.setup
        mot = setup.motion_px
        self.pad = int(16 + 6 * mot) if setup.kind == "dual" or mot > 0 else 4
        self._setup_canvas()
        bgrng = np.random.default_rng([self.seed, 1])
        bpad = int(8 + 10 * mot)
        self.bpad = bpad
        self.background = background_albedo(scene.background, self.ch + 2 * bpad, self.cw + 2 * bpad, bgrng)
        noise = bgrng.standard_normal((self.ch, self.cw)).astype(np.float32)
        self.grain = (1.0 + smooth_noise(bgrng, self.ch, self.cw, 5) * 0.6 + 0.5 * noise).astype(np.float32)
        # specular glints: fixed in the image (a lamp reflected by glossy surfaces)
        self.glints = [
            (float(bgrng.uniform(0, self.cw)), float(bgrng.uniform(0, self.ch)), float(bgrng.uniform(6, 30)), float(bgrng.uniform(1.5, 5)))
            for _ in range(scene.lighting.highlights)
        ]
        self.handed = scene.markers[0].material.handedness if scene.markers else "right"
        # photometry
        lt = scene.lighting
        area = (cam.pixel_pitch_um * 1e-6) ** 2
        optics_k = area / (4.0 * cam.f_number**2)
        qe = optics.QE[cam.kind]
        self.w_amb0 = qe * (optics.ambient_photon_flux(lt.lux, lt.illuminant) * optics_k)[None, :]
        self.w_torch0 = qe * (optics.torch_photon_flux(lt.torch, lt.torch_power_w, lt.torch_half_angle_deg) * optics_k)[None, :]
        self.has_torch = bool(np.any(self.w_torch0 > 0))
        self._maps: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.exposure_s, self.gain = self._auto_exposure()
        self.wb = self._white_balance()

    # -- geometry -------------------------------------------------------------------------
    def _setup_canvas(self) -> None:
        k, p, und = self.intr.matrix, self.pad, None
        if self.intr.distortion.size and np.any(self.intr.distortion != 0):
            grid = np.stack(np.meshgrid(np.arange(-p, self.w + p, 8.0), np.arange(-p, self.h + p, 8.0)), -1).reshape(-1, 1, 2)
            und = cv2.undistortPoints(grid.astype(np.float64), k, self.intr.distortion, P=k).reshape(-1, 2)
        self.ox, self.oy, self.cw, self.ch, self.kc = _distorted_canvas(k, self.w, self.h, und, p, 4, 3)

    def rotation_at(self, t_frames: float) -> np.ndarray:
        """Camera jitter rotation at (fractional) frame time: marker_cam = R @ marker_cam0."""
        mot = self.scene.setup.motion_px
        if mot <= 0:
            return np.eye(3)
        k0 = int(math.floor(t_frames))
        a = self._jitter(k0)
        b = self._jitter(k0 + 1)
        f = t_frames - k0
        v = (1 - f) * a + f * b
        return rvec_to_matrix(v)

    def _jitter(self, k: int) -> np.ndarray:
        """Mean-reverting random walk of small rotations (Rodrigues), ~motion_px per frame."""
        if k <= 0:
            return np.zeros(3)
        cache = self.__dict__.setdefault("_jit", [np.zeros(3)])
        sigma = self.scene.setup.motion_px / self.intr.fx
        while len(cache) <= k:
            j = len(cache)
            g = np.random.default_rng([self.seed, 2, j])
            step = g.standard_normal(3) * np.array([sigma, sigma, 0.2 * sigma])
            cache.append(0.8 * cache[-1] + step)
        return cache[k]

    def _out_map(self, which: str) -> tuple[np.ndarray, np.ndarray]:
        """remap() maps from output pixels to canvas pixels for view 'first' or 'second'."""
        if which in self._maps:
            return self._maps[which]
        xs, ys = np.meshgrid(np.arange(self.w, dtype=np.float64), np.arange(self.h, dtype=np.float64))
        pts = np.stack([xs, ys], -1).reshape(-1, 2)
        d = self.intr.distortion
        if d.size and np.any(d != 0):
            pts = cv2.undistortPoints(pts.reshape(-1, 1, 2), self.intr.matrix, d, P=self.intr.matrix).reshape(-1, 2)
        if which == "second":
            pts = _project_h(pair_homography(self.scene.setup, self.w), pts)
        mx = (pts[:, 0] + self.ox).reshape(self.h, self.w).astype(np.float32)
        my = (pts[:, 1] + self.oy).reshape(self.h, self.w).astype(np.float32)
        self._maps[which] = (mx, my)
        return mx, my

    def _is_identity_first(self) -> bool:
        d = self.intr.distortion
        return not (d.size and np.any(d != 0))

    # -- analyzers --------------------------------------------------------------------------
    def _polarizer(self, passes: str) -> Analyzer:
        st = self.scene.setup
        p_t, er = optics.POLARIZER_PRESETS[st.polarizer]
        p_t = st.pass_transmission or p_t
        er = st.extinction or er
        return optics.polarizer_analyzer(passes, np.asarray(p_t), np.asarray(er))

    def _opposite(self) -> str:
        return "left" if self.handed == "right" else "right"

    def views(self, index: int, exposure_s: float | None = None) -> list[_View]:
        st = self.scene.setup
        exposure_s = self.exposure_s if exposure_s is None else exposure_s
        if self.view_name == "unpolarized" or st.kind == "printed" or (st.analyzer == "none" and st.kind == "static"):
            return [_View(optics.open_analyzer(), self.w_amb0, self.w_torch0)]
        if st.kind in ("static", "printed"):
            passes = self._opposite() if st.analyzer == "block" else self.handed
            a = self._polarizer(passes)
            return [_View(a, self.w_amb0, self.w_torch0)]
        if st.kind == "dynamic":
            base = self._polarizer(self._opposite())
            period = 1.0 / st.fps
            t_end = (index + 1) * period
            t0 = t_end - exposure_s
            samples = np.linspace(t0, t_end, 24)
            n_events = index + 2
            ev = np.arange(n_events)
            ev = ev[ev % st.switch_every == 0]
            times = ev * period
            states = (ev // st.switch_every) % 2 == 0
            x = optics.lc_retardance_fraction(samples, times, states, st.lc_tau_on_ms * 1e-3, st.lc_tau_off_ms * 1e-3)
            a, swap = optics.lc_analyzer(base, x, st.lc_design_nm)
            pol = Polarization.ON if swap < 0.1 else Polarization.OFF if swap > 0.9 else Polarization.UNDEFINED
            return [_View(a, self.w_amb0, self.w_torch0, pol, swap)]
        if st.kind == "dual":
            a = self._polarizer(self.handed)
            first = _View(a.scaled(st.split_ratio), self.w_amb0, self.w_torch0)
            second = _View(a.swapped().scaled(1.0 - st.split_ratio), self.w_amb0 * st.second_gain, self.w_torch0 * st.second_gain)
            return [first, second]
        raise ImarkerError(f"unknown setup kind {st.kind!r}")

    # -- exposure -----------------------------------------------------------------------------
    def _auto_exposure(self) -> tuple[float, float]:
        cam = self.scene.camera
        period = 1.0 / self.scene.setup.fps
        t_max = min(cam.max_exposure_ms * 1e-3, period)
        if self.scene.setup.kind == "dynamic":
            # a synchronized switchable polarizer exposes only after the LC has settled (3 tau
            # of the slow relaxation); at high frame rates that is impossible and frames go
            # undefined, as the paper reports
            settle = 3.0 * self.scene.setup.lc_tau_off_ms * 1e-3
            t_max = min(t_max, max(period - settle, 0.5 * period))
        if cam.exposure_ms is not None and cam.gain is not None:
            return cam.exposure_ms * 1e-3, float(cam.gain)
        if cam.ae_metering == "unpolarized":
            view = _View(optics.open_analyzer(), self.w_amb0, self.w_torch0)
        else:
            view = self.views(0, exposure_s=t_max * 0.5)[0]
        lin = self._linear(view, 0.0, preview=True)
        mean_rate = float(np.mean(lin)) + 1e-9
        p99 = float(np.percentile(lin, 99.5)) + 1e-9
        need = cam.ae_target * cam.full_well_e / mean_rate  # seconds x gain
        need = min(need, 0.9 * cam.full_well_e / p99)  # highlight protection: the top 0.5 % unclipped
        if cam.exposure_ms is not None:
            t = cam.exposure_ms * 1e-3
            g = float(np.clip(need / t, 1.0, cam.max_gain))
            return t, g
        t = min(need, t_max)
        g = 1.0 if need <= t_max else min(need / t_max, cam.max_gain)
        if cam.gain is not None:
            g = float(cam.gain)
        return max(t, 20e-6), float(g)

    def _white_balance(self) -> np.ndarray:
        if self.c == 1:
            return np.ones(1, np.float32)
        a = self.views(0)[0].analyzer
        grey = self.w_amb0[:, :3] @ a.t_u[:3]
        return (grey[1] / np.maximum(grey, 1e-12)).astype(np.float32)

    # -- radiance -----------------------------------------------------------------------------
    def _torch_maps(self, rot: np.ndarray, boards: list[tuple[BoardSpec, np.ndarray, np.ndarray, np.ndarray]]):
        """(profile, lambert) canvas maps: beam profile, and profile * cos(incidence) / d^2."""
        kinv = np.linalg.inv(self.kc)
        xs, ys = np.meshgrid(np.arange(self.cw, dtype=np.float32), np.arange(self.ch, dtype=np.float32))
        rays = np.stack([xs, ys, np.ones_like(xs)], -1) @ kinv.T.astype(np.float32)
        rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
        theta = np.degrees(np.arccos(np.clip(rays[..., 2], -1, 1)))
        half = self.scene.lighting.torch_half_angle_deg
        prof = (1.0 / (1.0 + (theta / half) ** 6)).astype(np.float32)
        # background plane facing the (unjittered) camera at distance D
        dist = self.scene.background.distance
        n = rot @ np.array([0.0, 0.0, -1.0])
        p0 = rot @ np.array([0.0, 0.0, dist])
        lam = self._plane_lambert(rays, n, p0)
        for board, _, alpha, _ in boards:
            r = rot @ rvec_to_matrix(board.rvec)
            t = rot @ np.asarray(board.tvec, float)
            lb = self._plane_lambert(rays, r[:, 2], t)
            lam = lam * (1 - alpha) + lb * alpha
        return prof, (prof * lam).astype(np.float32)

    @staticmethod
    def _plane_lambert(rays: np.ndarray, n: np.ndarray, p0: np.ndarray) -> np.ndarray:
        nr = rays @ n.astype(np.float32)
        nr = np.where(np.abs(nr) < 1e-3, -1e-3, nr)
        d = float(np.dot(n, p0)) / nr  # distance along the ray
        d = np.clip(np.abs(d), 0.05, 1e3)
        return (np.abs(nr) / d**2).astype(np.float32)

    def _albedo(self, rot: np.ndarray):
        """Canvas albedo (ch, cw, 5) of background, boards and printed markers; board alphas."""
        bp = self.bpad
        if np.allclose(rot, np.eye(3)):
            alb = self.background[bp : bp + self.ch, bp : bp + self.cw].copy()
        else:
            # a distant plane under a camera rotation moves by the homography K R K^-1
            shift = np.array([[1, 0, bp], [0, 1, bp], [0, 0, 1.0]])
            hm = self.kc @ rot @ np.linalg.inv(self.kc)
            m = np.linalg.inv(hm)
            m = shift @ m
            alb = cv2.warpPerspective(self.background, m, (self.cw, self.ch), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                      borderMode=cv2.BORDER_REFLECT)
        boards = []
        for b in sorted(self.scene.boards, key=lambda b: -float(np.linalg.norm(b.tvec))):
            r = rot @ rvec_to_matrix(b.rvec)
            t = rot @ np.asarray(b.tvec, float)
            hx, hy = b.width / 2, b.height / 2
            pts3 = np.array([[-hx, hy, 0], [hx, hy, 0], [hx, -hy, 0], [-hx, -hy, 0]])
            cam_pts = pts3 @ r.T + t
            if np.any(cam_pts[:, 2] <= 0.01):
                raise ImarkerError("a board crosses the camera plane; move it further away")
            proj = cam_pts @ self.kc.T
            px = proj[:, :2] / proj[:, 2:3]
            mask = np.zeros((self.ch, self.cw), np.uint8)
            cv2.fillConvexPoly(mask, np.round(px * 16).astype(np.int32), 255, cv2.LINE_AA, shift=4)
            alpha = (mask.astype(np.float32) / 255.0)
            bb = _bbox(px, self.cw, self.ch)
            if bb is not None:
                x0, y0, x1, y1 = bb
                col = np.asarray(b.albedo, np.float32)
                g = 1.0 + np.float32(b.grain) * (self.grain[y0:y1, x0:x1] - 1.0)
                a3 = alpha[y0:y1, x0:x1, None]
                sub = alb[y0:y1, x0:x1]
                sub *= 1 - a3
                sub += (col[None, None, :] * g[..., None]) * a3
            boards.append((b, r, alpha, t))
        return alb, boards

    def _marker_geometry(self, m: MarkerSpec, rot: np.ndarray, kc: np.ndarray, ss: int):
        r = rot @ m.rotation
        t = rot @ np.asarray(m.tvec, float)
        kind = m.kind
        d = get_dictionary(m.dictionary)
        n = d.markerSize + 2
        corners = object_corners(m.size) @ r.T + t
        if np.any(corners[:, 2] <= 0.01):
            return None
        proj = corners @ kc.T
        px = proj[:, :2] / proj[:, 2:3]
        side_ss = max(np.linalg.norm(px - np.roll(px, 1, 0), axis=1).max(), 1.0) * ss
        cell_px = int(np.clip(math.ceil(side_ss / n), 3, 48))
        ef = self.scene.effects if kind == "imarker" else None
        layers, margin, side = _marker_layers(m.dictionary, m.id, cell_px, m.csr_cells, kind, m.sheet_margin_cells, m.size, ef)
        h_tex = _plane_homography(kc, r, t) @ _texture_to_plane(margin, side, m.size)
        tw = layers.shape[2]
        tex_c = _project_h(h_tex, np.array([[-0.5, -0.5], [tw - 0.5, -0.5], [tw - 0.5, tw - 0.5], [-0.5, tw - 0.5]]))
        bb = _bbox(tex_c, self.cw, self.ch)
        if bb is None:
            return None
        return r, t, layers, h_tex, bb

    def _warp_layers(self, layers: np.ndarray, h_tex: np.ndarray, bb, ss: int) -> np.ndarray:
        x0, y0, x1, y1 = bb
        a = _ss_affine(x0, y0, ss) @ h_tex
        size = ((x1 - x0) * ss, (y1 - y0) * ss)
        stack = np.ascontiguousarray(np.moveaxis(layers, 0, -1))
        out = cv2.warpPerspective(stack, a, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return out.reshape(size[1], size[0], -1)

    def _linear(self, view: _View, t_frames: float, preview: bool = False, labels: bool = False):
        """Noise-free photo-electron rate (ch, cw, C) e-/s on the canvas, or label image."""
        sc = self.scene
        rot = self.rotation_at(t_frames)
        alb, boards = self._albedo(rot)
        ss = 1 if preview else sc.camera.supersample
        label = np.zeros((self.ch, self.cw), np.uint8) if labels else None
        # printed markers go into the albedo (diffuse, unpolarized)
        imarkers = []
        for m in sc.markers:
            geo = self._marker_geometry(m, rot, self.kc, ss)
            if geo is None:
                continue
            r, t, layers, h_tex, bb = geo
            cov = self._warp_layers(layers, h_tex, bb, ss)
            if ss > 1:
                cov = cv2.resize(cov, (bb[2] - bb[0], bb[3] - bb[1]), interpolation=cv2.INTER_AREA)
            cov = cov.reshape(bb[3] - bb[1], bb[2] - bb[0], layers.shape[0])
            if label is not None:
                sub = label[bb[1] : bb[3], bb[0] : bb[2]]
                sub[(cov[..., 0] + cov[..., 1]) > 0.5] = 1
                sub[cov[..., 0] > 0.5] = 2
            if m.kind == "printed":
                ink = np.asarray(sc_albedo("black_ink"), np.float32)
                paper = np.asarray(sc_albedo("white_paper"), np.float32)
                region = alb[bb[1] : bb[3], bb[0] : bb[2]]
                tot = (cov[..., 0] + cov[..., 1])[..., None]
                region[:] = region * (1 - tot) + ink * cov[..., 0:1] + paper * cov[..., 1:2]
            else:
                imarkers.append((m, r, t, cov, bb))
        if label is not None:
            return label
        a = view.analyzer
        flat = alb.reshape(-1, 5)
        w_amb = (view.w_amb * a.t_u[None, :]).astype(np.float32)  # (C, 5)
        sig = (flat @ w_amb.T).reshape(self.ch, self.cw, -1)
        prof = lam = None
        if self.has_torch:
            prof, lam = self._torch_maps(rot, boards)
            w_t = (view.w_torch * a.t_u[None, :]).astype(np.float32)
            sig += (flat @ w_t.T).reshape(self.ch, self.cw, -1) * lam[..., None]
        for m, r, t, cov, bb in imarkers:
            self._add_imarker(sig, alb, view, m, r, t, cov, bb, prof, lam)
        self._add_occluders_and_glints(sig, view, lam)
        return sig

    def _add_imarker(self, sig, alb, view: _View, m: MarkerSpec, r, t, cov, bb, prof, lam) -> None:
        """Add (marker return - bare substrate) inside the marker's bbox, linear in coverage."""
        a = view.analyzer
        x0, y0, x1, y1 = bb
        rho = alb[y0:y1, x0:x1]  # (h, w, 5)
        c, g, s = cov[..., 0:1], cov[..., 1:2], cov[..., 2:3]
        los = -t / np.linalg.norm(t)
        cos_v = float(abs(np.dot(r[:, 2], los)))
        comp = optics.csr_components(m.material, m.glue_material, math.acos(min(cos_v, 1.0)))
        haze, kg = optics.glue_components(m.glue_material)

        def an(u, rr, ll):
            return a.t_u * u + a.t_r * rr + a.t_l * ll

        a_self = an(comp["self_u"], comp["self_r"], comp["self_l"])
        a_sub = an(comp["sub_u"], comp["sub_r"], comp["sub_l"])
        a_retro = an(0 * comp["retro_r"], comp["retro_r"], comp["retro_l"])
        a_glue = a.t_u * kg
        a_haze = a.t_u * haze
        gr = self.scene.lighting.glass_reflection
        veil = a.t_u * 0.5 * gr
        const = c * (a_self + veil) + g * (a_haze + veil) + s * (a_haze + veil)  # (h, w, 5)
        perrho = c * (a_sub - a.t_u) + g * (a_glue - a.t_u) + s * (a_glue - a.t_u)
        amb = const + rho * perrho
        ef = self.scene.effects
        extra = cov.shape[2] > 3
        if extra:
            glit, frost, edge, glare = cov[..., 3:4], cov[..., 4:5], cov[..., 5:6], cov[..., 6:7]
            # frost: the film's own return (marker return minus what the bare substrate gives)
            # modulated in place; glitter: specks in the CSR's own handedness, dimmed away from
            # normal illumination (ambient light: taken as arriving along the line of sight)
            film = amb + rho * a.t_u * (c + g + s)
            amb = amb + frost * film
            own = an(0.0, 1.0, 0.0) if m.material.handedness == "right" else an(0.0, 0.0, 1.0)
            ang_f = cos_v ** ef.glitter_angle_exp
            amb = amb + glit * (own * ang_f) + edge * (a.t_u * ef.edge_glow) + glare * (a.t_u * ef.glare_peak)
        shp = amb.shape
        d_sig = (amb.reshape(-1, 5) @ view.w_amb.T.astype(np.float32)).reshape(shp[0], shp[1], -1)
        if lam is not None:
            lam_b = lam[y0:y1, x0:x1, None]
            prof_b = prof[y0:y1, x0:x1, None]
            d = float(np.linalg.norm(t))
            retro = c * (m.material.retro_gain * a_retro) * (prof_b / d**2)
            tor = retro + (c * a_self - c * (a_retro) + g * a_haze + s * a_haze) * lam_b + rho * perrho * lam_b
            if extra:
                tor = tor + frost * (tor + rho * a.t_u * (c + g + s) * lam_b)
                tor = tor + glit * (own * ang_f * m.material.retro_gain) * (prof_b / d**2)
                tor = tor + (edge * (a.t_u * ef.edge_glow) + glare * (a.t_u * ef.glare_peak)) * lam_b
            d_sig += (tor.reshape(-1, 5) @ view.w_torch.T.astype(np.float32)).reshape(shp[0], shp[1], -1)
        sig[y0:y1, x0:x1] += d_sig

    def _add_occluders_and_glints(self, sig, view: _View, lam) -> None:
        a = view.analyzer
        for oc in self.scene.occluders:
            mask = np.zeros((self.ch, self.cw), np.uint8)
            pts = np.asarray(oc.points_px, float) + np.array([self.ox, self.oy])
            cv2.fillPoly(mask, [np.round(pts * 16).astype(np.int32)], 255, cv2.LINE_AA, shift=4)
            al = (mask.astype(np.float32) / 255.0)[..., None]
            col = np.asarray(oc.albedo, np.float32)
            val = view.w_amb @ (a.t_u * col)
            occ = np.broadcast_to(val.astype(np.float32), sig.shape)
            if lam is not None:
                occ = occ + (view.w_torch @ (a.t_u * col)).astype(np.float32) * lam[..., None]
            sig *= 1 - al
            sig += al * occ
        if self.glints:
            yy, xx = np.mgrid[0 : self.ch, 0 : self.cw].astype(np.float32)
            tot = np.zeros((self.ch, self.cw), np.float32)
            for gx, gy, rad, peak in self.glints:
                tot += peak * np.exp(-((xx - gx) ** 2 + (yy - gy) ** 2) / (2 * rad**2))
            # glints are the illuminant reflected: white, and linear polarization passes at 1/2
            val = view.w_amb @ (a.t_u * np.ones(5))
            sig += tot[..., None] * val.astype(np.float32)

    # -- sensor -------------------------------------------------------------------------------
    def _blur(self, lin: np.ndarray, t_frames: float) -> np.ndarray:
        shape = lin.shape  # OpenCV drops a single trailing channel: restore it after filtering
        lin = self._blur2d(lin, t_frames)
        return lin.reshape(shape)

    def _blur2d(self, lin: np.ndarray, t_frames: float) -> np.ndarray:
        sc = self.scene
        if sc.setup.motion_px > 0 and sc.motion_blur:
            r0 = self.rotation_at(t_frames)
            r1 = self.rotation_at(t_frames + 1.0)
            c = np.array([self.kc[0, 2], self.kc[1, 2], 1.0])
            ray = np.linalg.inv(self.kc) @ c
            p0 = self.kc @ (r0 @ ray)
            p1 = self.kc @ (r1 @ ray)
            v = (p1[:2] / p1[2] - p0[:2] / p0[2]) * self.exposure_s * sc.setup.fps
            length = float(np.hypot(*v))
            if length >= 0.75:
                ksz = int(math.ceil(length)) | 1
                ksz = max(ksz, 3)
                kern = np.zeros((ksz, ksz), np.float32)
                cc = ksz // 2
                ux, uy = v / length
                for s in np.linspace(-length / 2, length / 2, 4 * ksz):
                    xi, yi = cc + s * ux, cc + s * uy
                    ix, iy = int(round(xi)), int(round(yi))
                    if 0 <= ix < ksz and 0 <= iy < ksz:
                        kern[iy, ix] += 1
                kern /= kern.sum()
                lin = cv2.filter2D(lin, -1, kern, borderType=cv2.BORDER_REPLICATE)
        sigma = math.hypot(sc.defocus_px, self._defocus_rad() * self.intr.fx)
        if sigma > 0.05:
            lin = cv2.GaussianBlur(lin, (0, 0), sigma)
        return lin

    def _defocus_rad(self) -> float:
        """Blur sigma (rad) of the fixed-focus lens at the first marker's (or the background's) distance."""
        ef = self.scene.effects
        if ef.blur_aperture_mm <= 0:
            return 0.0
        sc = self.scene
        d = float(np.linalg.norm(sc.markers[0].tvec)) if sc.markers else sc.background.distance
        inv_f = 1.0 / ef.focus_distance_m if ef.focus_distance_m > 0 else 0.0
        return ef.blur_aperture_mm * 1e-3 * abs(1.0 / d - inv_f)

    def _resample(self, lin: np.ndarray, which: str) -> np.ndarray:
        if which == "first" and self._is_identity_first():
            p_x, p_y = int(self.ox), int(self.oy)
            return lin[p_y : p_y + self.h, p_x : p_x + self.w]
        mx, my = self._out_map(which)
        out = cv2.remap(lin, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return out.reshape(self.h, self.w, -1)

    def _sensor(self, rate: np.ndarray, gain: float, noise_rng: np.random.Generator) -> tuple[np.ndarray, float]:
        cam = self.scene.camera
        e = np.maximum(rate * np.float32(self.exposure_s), 0, dtype=np.float32)
        mean_e = float(e.mean())
        rn2 = np.float32(cam.read_noise_e**2)
        # shot + read noise: Gaussian with variance e + read^2 where the count is large, exact
        # Poisson (plus Gaussian read noise) where it is small
        sig = noise_rng.standard_normal(e.shape, dtype=np.float32)
        sig *= np.sqrt(e + rn2)
        sig += e
        low = e < 20
        if np.any(low):
            el = e[low]
            read = noise_rng.standard_normal(el.shape, dtype=np.float32) * np.float32(cam.read_noise_e)
            sig[low] = noise_rng.poisson(el).astype(np.float32) + read
        sig *= (np.float32(gain / cam.full_well_e) * self.wb).reshape(1, 1, -1)
        v = sig
        if cam.bayer and self.c == 3:
            v = bayer_roundtrip(v)
        q = np.clip(v * 4095.0, 0, 4095).astype(np.uint16)
        img = gamma_lut(cam.gamma)[q]
        if self.c == 1:
            img = img[..., 0]
        img = np.ascontiguousarray(img)
        if cam.denoise_sigma_px > 0 or cam.sharpen_amount > 0:
            img = apply_isp(img, cam.denoise_sigma_px, cam.sharpen_amount, cam.sharpen_sigma_px)
        if cam.jpeg_quality:
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(cam.jpeg_quality)])
            img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        return img, mean_e

    def render(self, index: int) -> Rendered:
        if index < 0:
            raise ImarkerError(f"frame index must be >= 0, got {index}")
        sc = self.scene
        st = sc.setup
        views = self.views(index)
        period = 1.0 / st.fps
        noise = np.random.default_rng([self.seed, 3, index])
        lin = self._blur(self._linear(views[0], float(index)), float(index))
        img, mean_e = self._sensor(self._resample(lin, "first"), self.gain, noise)
        second = None
        hom = None
        t2 = None
        if len(views) == 2:
            tf = index + st.sync_offset_frames
            lin2 = self._blur(self._linear(views[1], tf), tf)
            second, _ = self._sensor(self._resample(lin2, "second"), self.gain, np.random.default_rng([self.seed, 4, index]))
            hom = pair_homography(st, self.w)
            t2 = (index + st.sync_offset_frames) * period
        truth = FrameTruth(
            index=index,
            timestamp=index * period,
            polarization=views[0].polarization if st.kind == "dynamic" and self.view_name == "sensor" else Polarization.UNKNOWN,
            lc_swap=views[0].lc_swap,
            exposure_ms=self.exposure_s * 1e3,
            gain=self.gain,
            markers=self._truth_markers(index, hom),
            homography=hom,
            second_timestamp=t2,
            view=self.view_name,
            mean_electrons=mean_e,
        )
        return Rendered(img, second, truth)

    def _truth_markers(self, index: int, hom) -> tuple[MarkerTruth, ...]:
        rot = self.rotation_at(float(index))
        out = []
        occ = None
        if self.scene.occluders:
            occ = np.zeros((self.h, self.w), np.uint8)
            for oc in self.scene.occluders:
                cv2.fillPoly(occ, [np.round(np.asarray(oc.points_px) * 16).astype(np.int32)], 1, cv2.LINE_8, shift=4)
        for m in self.scene.markers:
            r = rot @ m.rotation
            t = rot @ np.asarray(m.tvec, float)
            rvec = matrix_to_rvec(r)
            corners = marker_corners(rvec, t, m.size, self.intr)
            # visible share of the marker area (inside the image, not occluded)
            poly = np.zeros((self.h, self.w), np.uint8)
            cv2.fillConvexPoly(poly, np.round(corners * 16).astype(np.int32), 1, cv2.LINE_8, shift=4)
            area_in = float(poly.sum())
            d1, d2 = corners[2] - corners[0], corners[3] - corners[1]
            area = 0.5 * abs(float(d1[0] * d2[1] - d1[1] * d2[0]))
            vis = area_in if occ is None else float((poly & (1 - occ)).sum())
            frac = 0.0 if area <= 0 else min(1.0, vis / area)
            los = -t / np.linalg.norm(t)
            ang = math.degrees(math.acos(min(1.0, abs(float(np.dot(r[:, 2], los))))))
            c2 = None
            if hom is not None:
                tf = index + self.scene.setup.sync_offset_frames
                rot2 = self.rotation_at(tf)
                r2 = rot2 @ m.rotation
                t2 = rot2 @ np.asarray(m.tvec, float)
                c1b = marker_corners(matrix_to_rvec(r2), t2, m.size, self.intr)
                c2 = _project_h(np.linalg.inv(hom), c1b)
            out.append(
                MarkerTruth(
                    id=m.id, dictionary=m.dictionary, size=m.size, corners=corners, rvec=rvec, tvec=t,
                    kind=m.kind, csr_cells=m.csr_cells, visible_fraction=frac, view_angle_deg=ang, corners_second=c2,
                )
            )
        return tuple(out)


def sc_albedo(name: str):
    from .scene import ALBEDO

    return ALBEDO[name]


# ----------------------------------------------------------------------------- public API


def render_frame(scene: Scene, rng: Any = None, *, index: int = 0, view: str = "sensor") -> tuple[np.ndarray, FrameTruth]:
    """Render frame ``index`` of ``scene``: ``(image, truth)``.

    ``image`` is ``(H, W, 3) uint8`` BGR for an RGB camera, ``(H, W) uint8`` for UV/IR; for a
    dual setup it is the first (transmitted) view (use :func:`render_pair` for both).
    ``view="unpolarized"`` renders what the same camera sees with no polarizer at all.
    The same ``rng`` seed gives the same bytes.

    >>> from imarker.sim import make_scene
    >>> img, truth = render_frame(make_scene(width=320, height=240), rng=1)
    >>> img.shape, truth.markers[0].id
    ((240, 320, 3), 10)
    """
    r = _Renderer(scene, rng, view)
    out = r.render(index)
    return out.image, out.truth


def render_pair(scene: Scene, rng: Any = None, *, index: int = 0) -> tuple[np.ndarray, np.ndarray, FrameTruth]:
    """Render one dual-vision pair: ``(first, second, truth)``, ``truth.homography`` maps second
    -> first pixels (``cv2.warpPerspective(second, H, (w, h))`` registers the views).

    Raises ImarkerError unless ``scene.setup.kind == "dual"``.
    """
    if scene.setup.kind != "dual":
        raise ImarkerError(f"render_pair needs a dual setup, got setup {scene.setup.kind!r}; use render_frame")
    out = _Renderer(scene, rng).render(index)
    return out.image, out.second, out.truth  # type: ignore[return-value]


def render_sequence(scene: Scene, n: int, rng: Any = None, *, start: int = 0, view: str = "sensor") -> Iterator[Rendered]:
    """Yield ``n`` consecutive frames ``Rendered(image, second, truth)`` from frame ``start``.

    The background, camera jitter path and the auto-exposure are shared by the whole sequence
    (exposure is locked on frame 0, as in a real capture with the polarizer switching).
    """
    if n < 0:
        raise ImarkerError(f"number of frames must be >= 0, got {n}")
    r = _Renderer(scene, rng, view)
    for k in range(start, start + n):
        yield r.render(k)


def render_labels(scene: Scene, rng: Any = None, *, index: int = 0) -> np.ndarray:
    """Ground-truth label image ``(H, W) uint8`` of the first view: 0 background/boards,
    1 marker glue or paper, 2 CSR cells (imarker) or ink (printed). Nearest-pixel (no blur)."""
    r = _Renderer(scene, rng)
    lab = r._linear(r.views(index)[0], float(index), labels=True)
    if r._is_identity_first():
        return np.ascontiguousarray(lab[int(r.oy) : int(r.oy) + r.h, int(r.ox) : int(r.ox) + r.w])
    mx, my = r._out_map("first")
    return cv2.remap(lab, mx, my, cv2.INTER_NEAREST)


def render_planar(
    texture: np.ndarray,
    rvec,
    tvec,
    plane_size: tuple[float, float],
    intrinsics: CameraIntrinsics,
    *,
    background: float | tuple[float, ...] = 128,
    supersample: int = 3,
    noise_sigma: float = 0.0,
    rng: Any = None,
) -> np.ndarray:
    """Render a flat textured rectangle through a pinhole camera with OpenCV distortion.

    For calibration tests: a chessboard or ChArUco image rendered with known intrinsics.

    Parameters
    ----------
    texture : (h, w) or (h, w, 3) uint8
        The plane's picture; its top-left pixel is the plane's (-W/2, +H/2) corner, x right,
        y up in the plane frame (z out of the face toward the camera, as for markers).
    rvec, tvec : (3,)
        Plane -> camera pose (OpenCV), metres.
    plane_size : (W, H)
        Physical size of the whole texture, metres.
    intrinsics : CameraIntrinsics
        Camera matrix, distortion and image size (width/height must be set).
    background : grey level or BGR triple of everything off the plane.
    supersample : anti-aliasing factor 1-4.
    noise_sigma : Gaussian noise, grey levels (uses ``rng``).

    Returns
    -------
    (H, W[, 3]) uint8 image; a plane point P appears exactly at ``cv2.projectPoints(P, ...)``.

    Example
    -------
    >>> board = np.kron((np.indices((7, 10)).sum(0) % 2) * 255, np.ones((20, 20))).astype(np.uint8)
    >>> cam = CameraIntrinsics.from_fov(320, 240, 60)
    >>> render_planar(board, (0, 0, 0), (0, 0, 0.6), (0.25, 0.175), cam).shape
    (240, 320)
    """
    tex = check_image(np.asarray(texture), "texture")
    if intrinsics.width <= 0 or intrinsics.height <= 0:
        raise ImarkerError("intrinsics must have width and height set to render an image")
    if not 1 <= supersample <= 4:
        raise ImarkerError(f"supersample must be 1-4, got {supersample}")
    pw, ph = plane_size
    if pw <= 0 or ph <= 0:
        raise ImarkerError(f"plane_size must be positive (W, H) metres, got {plane_size}")
    w, h = intrinsics.width, intrinsics.height
    k = intrinsics.matrix
    dist = intrinsics.distortion
    has_d = bool(dist.size and np.any(dist != 0))
    und = None
    if has_d:
        xs, ys = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        und = cv2.undistortPoints(np.stack([xs, ys], -1).reshape(-1, 1, 2), k, dist, P=k).reshape(h, w, 2)
    ox, oy, cw, chh, kc = _distorted_canvas(k, w, h, None if und is None else und.reshape(-1, 2), 0, 2, 4)
    r = rvec_to_matrix(rvec)
    th, tw = tex.shape[:2]
    t_plane = np.array([[pw / tw, 0, (0.5 / tw - 0.5) * pw], [0, -ph / th, (0.5 - 0.5 / th) * ph], [0, 0, 1.0]])
    hm = _plane_homography(kc, r, np.asarray(tvec, float)) @ t_plane
    ss = supersample
    a = _ss_affine(0, 0, ss) @ hm
    ch = 1 if tex.ndim == 2 else 3
    texf = tex.astype(np.float32)
    ones = np.ones((th, tw), np.float32)
    size = (cw * ss, chh * ss)
    warped = cv2.warpPerspective(texf, a, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    alpha = cv2.warpPerspective(ones, a, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    if ss > 1:
        warped = cv2.resize(warped, (cw, chh), interpolation=cv2.INTER_AREA)
        alpha = cv2.resize(alpha, (cw, chh), interpolation=cv2.INTER_AREA)
    bgv = np.broadcast_to(np.asarray(background, np.float32), (ch,))
    warped = warped.reshape(chh, cw, ch)
    img = warped + (1 - alpha)[..., None] * bgv
    if has_d:
        mx = (und[..., 0] + ox).astype(np.float32)
        my = (und[..., 1] + oy).astype(np.float32)
        img = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(h, w, ch)
    if noise_sigma > 0:
        img = img + np.random.default_rng(rng).standard_normal(img.shape).astype(np.float32) * np.float32(noise_sigma)
    out = np.clip(np.round(img), 0, 255).astype(np.uint8)
    return out[..., 0] if ch == 1 else out
