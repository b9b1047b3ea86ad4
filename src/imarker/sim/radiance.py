"""Radiance on the canvas: the photon rates of ambient light and a coaxial torch, the diffuse
albedo's signal, each iMarker's CSR/glue/sheet return and its real-capture layers (glitter,
frost, cut-edge glow, glare), occluders and specular glints."""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..geometry import rvec_to_matrix
from . import optics
from .analyzers import View
from .scene import CameraSpec, Effects, Lighting, MarkerSpec

__all__ = ["photometry", "torch_maps", "diffuse_signal", "add_imarker", "add_occluders", "add_glints"]


def photometry(cam: CameraSpec, lt: Lighting) -> tuple[np.ndarray, np.ndarray]:
    """Ambient and torch-at-1-m weights ``(C, 5)``: e-/s per pixel per unit reflectance factor."""
    area = (cam.pixel_pitch_um * 1e-6) ** 2
    optics_k = area / (4.0 * cam.f_number**2)
    qe = optics.QE[cam.kind]
    w_amb0 = qe * (optics.ambient_photon_flux(lt.lux, lt.illuminant) * optics_k)[None, :]
    w_torch0 = qe * (optics.torch_photon_flux(lt.torch, lt.torch_power_w, lt.torch_half_angle_deg) * optics_k)[None, :]
    return w_amb0, w_torch0


def torch_maps(kc: np.ndarray, cw: int, ch: int, half: float, bg_distance: float, rot: np.ndarray, boards):
    """(profile, lambert) canvas maps: beam profile, and profile * cos(incidence) / d^2.

    ``half``: the torch's half angle (deg); ``boards``: ``(board, r, alpha, t)`` per board."""
    kinv = np.linalg.inv(kc)
    xs, ys = np.meshgrid(np.arange(cw, dtype=np.float32), np.arange(ch, dtype=np.float32))
    rays = np.stack([xs, ys, np.ones_like(xs)], -1) @ kinv.T.astype(np.float32)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    theta = np.degrees(np.arccos(np.clip(rays[..., 2], -1, 1)))
    prof = (1.0 / (1.0 + (theta / half) ** 6)).astype(np.float32)
    # background plane facing the (unjittered) camera at distance D
    dist = bg_distance
    n = rot @ np.array([0.0, 0.0, -1.0])
    p0 = rot @ np.array([0.0, 0.0, dist])
    lam = _plane_lambert(rays, n, p0)
    for board, _, alpha, _ in boards:
        r = rot @ rvec_to_matrix(board.rvec)
        t = rot @ np.asarray(board.tvec, float)
        lb = _plane_lambert(rays, r[:, 2], t)
        lam = lam * (1 - alpha) + lb * alpha
    return prof, (prof * lam).astype(np.float32)


def _plane_lambert(rays: np.ndarray, n: np.ndarray, p0: np.ndarray) -> np.ndarray:
    nr = rays @ n.astype(np.float32)
    nr = np.where(np.abs(nr) < 1e-3, -1e-3, nr)
    d = float(np.dot(n, p0)) / nr  # distance along the ray
    d = np.clip(np.abs(d), 0.05, 1e3)
    return (np.abs(nr) / d**2).astype(np.float32)


def diffuse_signal(alb: np.ndarray, view: View, lam: np.ndarray | None) -> np.ndarray:
    """Photo-electron rate ``(ch, cw, C)`` e-/s of the diffuse albedo ``(ch, cw, 5)`` after the
    view's analyzer: ambient, plus the torch's Lambertian term where ``lam`` is given."""
    ch, cw = alb.shape[:2]
    a = view.analyzer
    flat = alb.reshape(-1, 5)
    w_amb = (view.w_amb * a.t_u[None, :]).astype(np.float32)  # (C, 5)
    sig = (flat @ w_amb.T).reshape(ch, cw, -1)
    if lam is not None:
        w_t = (view.w_torch * a.t_u[None, :]).astype(np.float32)
        sig += (flat @ w_t.T).reshape(ch, cw, -1) * lam[..., None]
    return sig


def add_imarker(sig, alb, view: View, m: MarkerSpec, r, t, cov, bb, prof, lam, glass_reflection: float, ef: Effects) -> None:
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
    gr = glass_reflection
    veil = a.t_u * 0.5 * gr
    const = c * (a_self + veil) + g * (a_haze + veil) + s * (a_haze + veil)  # (h, w, 5)
    perrho = c * (a_sub - a.t_u) + g * (a_glue - a.t_u) + s * (a_glue - a.t_u)
    amb = const + rho * perrho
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


def add_occluders(sig: np.ndarray, view: View, lam: np.ndarray | None, occluders, ox: float, oy: float) -> None:
    """Paint the occluders (image-pixel polygons, shifted by the canvas offset ``(ox, oy)``) over ``sig``, in place."""
    ch, cw = sig.shape[:2]
    a = view.analyzer
    for oc in occluders:
        mask = np.zeros((ch, cw), np.uint8)
        pts = np.asarray(oc.points_px, float) + np.array([ox, oy])
        cv2.fillPoly(mask, [np.round(pts * 16).astype(np.int32)], 255, cv2.LINE_AA, shift=4)
        al = (mask.astype(np.float32) / 255.0)[..., None]
        col = np.asarray(oc.albedo, np.float32)
        val = view.w_amb @ (a.t_u * col)
        occ = np.broadcast_to(val.astype(np.float32), sig.shape)
        if lam is not None:
            occ = occ + (view.w_torch @ (a.t_u * col)).astype(np.float32) * lam[..., None]
        sig *= 1 - al
        sig += al * occ


def add_glints(sig: np.ndarray, view: View, glints) -> None:
    """Add specular glints ``(x, y, radius, peak)`` (canvas pixels) to ``sig``, in place."""
    if not glints:
        return
    ch, cw = sig.shape[:2]
    a = view.analyzer
    yy, xx = np.mgrid[0:ch, 0:cw].astype(np.float32)
    tot = np.zeros((ch, cw), np.float32)
    for gx, gy, rad, peak in glints:
        tot += peak * np.exp(-((xx - gx) ** 2 + (yy - gy) ** 2) / (2 * rad**2))
    # glints are the illuminant reflected: white, and linear polarization passes at 1/2
    val = view.w_amb @ (a.t_u * np.ones(5))
    sig += tot[..., None] * val.astype(np.float32)
