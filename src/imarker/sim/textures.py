"""iMarker and printed-marker textures: coverage layers per texel, and their warp onto the canvas."""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

from ..dictionaries import get_dictionary
from .backgrounds import smooth_noise
from .canvas import bbox, plane_homography, project_h, ss_affine, texture_to_plane
from .truth import object_corners
from .scene import ALBEDO, Effects, MarkerSpec

__all__ = ["marker_layers", "marker_coverage", "paint_printed", "paint_labels"]


@lru_cache(maxsize=256)
def marker_layers(dictionary: str, marker_id: int, cell_px: int, csr_cells: str, kind: str, sheet_cells: float,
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


def marker_coverage(m: MarkerSpec, rot: np.ndarray, kc: np.ndarray, ss: int, effects: Effects, cw: int, ch: int):
    """Marker ``m``'s texture layers area-averaged onto its canvas box: ``(r, t, cov, bb)``
    (pose after the camera rotation ``rot``, ``cov`` (h, w, L) float32, ``bb`` = (x0, y0, x1, y1)),
    or None when the marker is behind the camera or off the ``cw x ch`` canvas."""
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
    ef = effects if kind == "imarker" else None
    layers, margin, side = marker_layers(m.dictionary, m.id, cell_px, m.csr_cells, kind, m.sheet_margin_cells, m.size, ef)
    h_tex = plane_homography(kc, r, t) @ texture_to_plane(margin, side, m.size)
    tw = layers.shape[2]
    tex_c = project_h(h_tex, np.array([[-0.5, -0.5], [tw - 0.5, -0.5], [tw - 0.5, tw - 0.5], [-0.5, tw - 0.5]]))
    bb = bbox(tex_c, cw, ch)
    if bb is None:
        return None
    cov = _warp_layers(layers, h_tex, bb, ss)
    if ss > 1:
        cov = cv2.resize(cov, (bb[2] - bb[0], bb[3] - bb[1]), interpolation=cv2.INTER_AREA)
    cov = cov.reshape(bb[3] - bb[1], bb[2] - bb[0], layers.shape[0])
    return r, t, cov, bb


def _warp_layers(layers: np.ndarray, h_tex: np.ndarray, bb, ss: int) -> np.ndarray:
    x0, y0, x1, y1 = bb
    a = ss_affine(x0, y0, ss) @ h_tex
    size = ((x1 - x0) * ss, (y1 - y0) * ss)
    stack = np.ascontiguousarray(np.moveaxis(layers, 0, -1))
    out = cv2.warpPerspective(stack, a, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out.reshape(size[1], size[0], -1)


def paint_printed(alb: np.ndarray, cov: np.ndarray, bb) -> None:
    """Composite a printed marker's ink and paper coverage into the canvas albedo, in place."""
    ink = np.asarray(ALBEDO["black_ink"], np.float32)
    paper = np.asarray(ALBEDO["white_paper"], np.float32)
    region = alb[bb[1] : bb[3], bb[0] : bb[2]]
    tot = (cov[..., 0] + cov[..., 1])[..., None]
    region[:] = region * (1 - tot) + ink * cov[..., 0:1] + paper * cov[..., 1:2]


def paint_labels(label: np.ndarray, cov: np.ndarray, bb) -> None:
    """Mark a marker's glue/paper (1) and CSR/ink (2) pixels in the canvas label image, in place."""
    sub = label[bb[1] : bb[3], bb[0] : bb[2]]
    sub[(cov[..., 0] + cov[..., 1]) > 0.5] = 1
    sub[cov[..., 0] > 0.5] = 2
