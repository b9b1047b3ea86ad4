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

Each step lives in its own module; this one holds one scene's precomputed state (canvas,
background, jitter path, exposure lock) and calls them in order:

- :mod:`~imarker.sim.canvas`: the distorted canvas, plane homographies, the dual rig's homography;
- :mod:`~imarker.sim.backgrounds`: background albedo images and the boards drawn on them;
- :mod:`~imarker.sim.textures`: marker coverage layers and their warp onto the canvas;
- :mod:`~imarker.sim.analyzers`: what each view of a setup passes (polarizer, LC, beamsplitter);
- :mod:`~imarker.sim.radiance`: photometry, torch maps, the iMarkers' return, occluders, glints;
- :mod:`~imarker.sim.sensor`: blur, auto-exposure, white balance, noise, the 8-bit stages;
- :mod:`~imarker.sim.truth`: each marker's true corners and pose.

Real-capture effects (``Scene.effects``, measured values in docs/simulator.md) enter as extra
marker texture layers (glitter specks, frost modulation, cut-edge glow band, sheen profile) and
as the thin-lens defocus.
"""

from __future__ import annotations

import math
from typing import Any, Iterator

import cv2
import numpy as np

from ..geometry import rvec_to_matrix
from ..types import CameraIntrinsics, ImarkerError, Polarization, check_image
from . import optics, radiance, sensor
from .analyzers import View, setup_views
from .backgrounds import background_albedo, canvas_albedo, smooth_noise
from .canvas import distorted_canvas, pair_homography, plane_homography, project_h, ss_affine
from .scene import Scene
from .textures import marker_coverage, paint_labels, paint_printed
from .truth import FrameTruth, MarkerTruth, Rendered, marker_corners, truth_markers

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


class _Renderer:
    """Precomputed state of one scene + seed: canvas, background, jitter path, exposure lock."""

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
        self.w_amb0, self.w_torch0 = radiance.photometry(cam, scene.lighting)
        self.has_torch = bool(np.any(self.w_torch0 > 0))
        self._maps: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.exposure_s, self.gain = self._auto_exposure()
        self.wb = sensor.white_balance(self.w_amb0, self.views(0)[0].analyzer, self.c)

    # -- geometry -------------------------------------------------------------------------
    def _setup_canvas(self) -> None:
        k, p, und = self.intr.matrix, self.pad, None
        if self.intr.distortion.size and np.any(self.intr.distortion != 0):
            grid = np.stack(np.meshgrid(np.arange(-p, self.w + p, 8.0), np.arange(-p, self.h + p, 8.0)), -1).reshape(-1, 1, 2)
            und = cv2.undistortPoints(grid.astype(np.float64), k, self.intr.distortion, P=k).reshape(-1, 2)
        self.ox, self.oy, self.cw, self.ch, self.kc = distorted_canvas(k, self.w, self.h, und, p, 4, 3)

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
            pts = project_h(pair_homography(self.scene.setup, self.w), pts)
        mx = (pts[:, 0] + self.ox).reshape(self.h, self.w).astype(np.float32)
        my = (pts[:, 1] + self.oy).reshape(self.h, self.w).astype(np.float32)
        self._maps[which] = (mx, my)
        return mx, my

    def _is_identity_first(self) -> bool:
        d = self.intr.distortion
        return not (d.size and np.any(d != 0))

    def views(self, index: int, exposure_s: float | None = None) -> list[View]:
        exposure_s = self.exposure_s if exposure_s is None else exposure_s
        return setup_views(self.scene.setup, self.handed, self.view_name, index, exposure_s, self.w_amb0, self.w_torch0)

    # -- exposure -----------------------------------------------------------------------------
    def _auto_exposure(self) -> tuple[float, float]:
        cam = self.scene.camera
        t_max = sensor.exposure_limit(cam, self.scene.setup)
        if cam.exposure_ms is not None and cam.gain is not None:
            return cam.exposure_ms * 1e-3, float(cam.gain)
        if cam.ae_metering == "unpolarized":
            view = View(optics.open_analyzer(), self.w_amb0, self.w_torch0)
        else:
            view = self.views(0, exposure_s=t_max * 0.5)[0]
        lin = self._linear(view, 0.0, preview=True)
        return sensor.auto_exposure(cam, lin, t_max)

    # -- radiance -----------------------------------------------------------------------------
    def _linear(self, view: View, t_frames: float, preview: bool = False, labels: bool = False):
        """Noise-free photo-electron rate (ch, cw, C) e-/s on the canvas, or label image."""
        sc = self.scene
        rot = self.rotation_at(t_frames)
        alb, boards = canvas_albedo(self.background, self.bpad, self.kc, rot, sc.boards, self.grain, self.cw, self.ch)
        ss = 1 if preview else sc.camera.supersample
        label = np.zeros((self.ch, self.cw), np.uint8) if labels else None
        # printed markers go into the albedo (diffuse, unpolarized)
        imarkers = []
        for m in sc.markers:
            found = marker_coverage(m, rot, self.kc, ss, sc.effects, self.cw, self.ch)
            if found is None:
                continue
            r, t, cov, bb = found
            if label is not None:
                paint_labels(label, cov, bb)
            if m.kind == "printed":
                paint_printed(alb, cov, bb)
            else:
                imarkers.append((m, r, t, cov, bb))
        if label is not None:
            return label
        prof = lam = None
        if self.has_torch:
            half = sc.lighting.torch_half_angle_deg
            prof, lam = radiance.torch_maps(self.kc, self.cw, self.ch, half, sc.background.distance, rot, boards)
        sig = radiance.diffuse_signal(alb, view, lam)
        for m, r, t, cov, bb in imarkers:
            radiance.add_imarker(sig, alb, view, m, r, t, cov, bb, prof, lam, sc.lighting.glass_reflection, sc.effects)
        radiance.add_occluders(sig, view, lam, sc.occluders, self.ox, self.oy)
        radiance.add_glints(sig, view, self.glints)
        return sig

    # -- sensor -------------------------------------------------------------------------------
    def _blur(self, lin: np.ndarray, t_frames: float) -> np.ndarray:
        """Motion blur (the jitter over the exposure, at the canvas centre) and defocus of ``lin``."""
        sc = self.scene
        v = None
        if sc.setup.motion_px > 0 and sc.motion_blur:
            r0 = self.rotation_at(t_frames)
            r1 = self.rotation_at(t_frames + 1.0)
            c = np.array([self.kc[0, 2], self.kc[1, 2], 1.0])
            ray = np.linalg.inv(self.kc) @ c
            p0 = self.kc @ (r0 @ ray)
            p1 = self.kc @ (r1 @ ray)
            v = (p1[:2] / p1[2] - p0[:2] / p0[2]) * self.exposure_s * sc.setup.fps
        # the fixed-focus lens's blur at the first marker's (or the background's) distance
        d = float(np.linalg.norm(sc.markers[0].tvec)) if sc.markers else sc.background.distance
        sigma = math.hypot(sc.defocus_px, sensor.defocus_rad(sc.effects, d) * self.intr.fx)
        return sensor.blur(lin, v, sigma)

    def _resample(self, lin: np.ndarray, which: str) -> np.ndarray:
        if which == "first" and self._is_identity_first():
            p_x, p_y = int(self.ox), int(self.oy)
            return lin[p_y : p_y + self.h, p_x : p_x + self.w]
        mx, my = self._out_map(which)
        out = cv2.remap(lin, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return out.reshape(self.h, self.w, -1)

    def _sensor(self, rate: np.ndarray, noise_rng: np.random.Generator) -> tuple[np.ndarray, float]:
        return sensor.expose(rate, self.exposure_s, self.gain, self.wb, self.scene.camera, noise_rng)

    def render(self, index: int) -> Rendered:
        if index < 0:
            raise ImarkerError(f"frame index must be >= 0, got {index}")
        sc = self.scene
        st = sc.setup
        views = self.views(index)
        period = 1.0 / st.fps
        noise = np.random.default_rng([self.seed, 3, index])
        lin = self._blur(self._linear(views[0], float(index)), float(index))
        img, mean_e = self._sensor(self._resample(lin, "first"), noise)
        second = None
        hom = None
        t2 = None
        if len(views) == 2:
            tf = index + st.sync_offset_frames
            lin2 = self._blur(self._linear(views[1], tf), tf)
            second, _ = self._sensor(self._resample(lin2, "second"), np.random.default_rng([self.seed, 4, index]))
            hom = pair_homography(st, self.w)
            t2 = (index + st.sync_offset_frames) * period
        truth = FrameTruth(
            index=index,
            timestamp=index * period,
            polarization=views[0].polarization if st.kind == "dynamic" and self.view_name == "sensor" else Polarization.UNKNOWN,
            lc_swap=views[0].lc_swap,
            exposure_ms=self.exposure_s * 1e3,
            gain=self.gain,
            markers=truth_markers(sc, self.intr, self.rotation_at, index, hom),
            homography=hom,
            second_timestamp=t2,
            view=self.view_name,
            mean_electrons=mean_e,
        )
        return Rendered(img, second, truth)

    def labels(self, index: int) -> np.ndarray:
        """Nearest-pixel label image ``(H, W) uint8`` of frame ``index``'s first view."""
        lab = self._linear(self.views(index)[0], float(index), labels=True)
        if self._is_identity_first():
            return np.ascontiguousarray(lab[int(self.oy) : int(self.oy) + self.h, int(self.ox) : int(self.ox) + self.w])
        mx, my = self._out_map("first")
        return cv2.remap(lab, mx, my, cv2.INTER_NEAREST)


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
    return _Renderer(scene, rng).labels(index)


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
    ox, oy, cw, chh, kc = distorted_canvas(k, w, h, None if und is None else und.reshape(-1, 2), 0, 2, 4)
    r = rvec_to_matrix(rvec)
    th, tw = tex.shape[:2]
    t_plane = np.array([[pw / tw, 0, (0.5 / tw - 0.5) * pw], [0, -ph / th, (0.5 - 0.5 / th) * ph], [0, 0, 1.0]])
    hm = plane_homography(kc, r, np.asarray(tvec, float)) @ t_plane
    ss = supersample
    a = ss_affine(0, 0, ss) @ hm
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
