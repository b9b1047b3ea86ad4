"""The simulator's backgrounds: flat, pattern, texture, lines and clutter albedo images (5 bands),
and the canvas albedo of the background seen through a rotated camera with the boards drawn on it."""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..geometry import rvec_to_matrix
from ..types import ImarkerError
from .canvas import bbox
from .scene import Background, BoardSpec

__all__ = ["background_albedo", "smooth_noise", "canvas_albedo"]


def smooth_noise(rng: np.random.Generator, h: int, w: int, scale: float) -> np.ndarray:
    sh, sw = max(2, int(h / scale) + 2), max(2, int(w / scale) + 2)
    small = rng.standard_normal((sh, sw)).astype(np.float32)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)


def _fractal(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    out = np.zeros((h, w), np.float32)
    amp = 1.0
    for scale in (160, 64, 24, 8, 3):
        out += amp * smooth_noise(rng, h, w, scale)
        amp *= 0.55
    out -= out.mean()
    return out / (out.std() + 1e-6)


def _random_albedo(rng: np.random.Generator) -> np.ndarray:
    vis = rng.uniform(0.03, 0.8, 3)
    return np.array([vis[0], vis[1], vis[2], rng.uniform(0.03, 0.3), rng.uniform(0.3, 0.8)], np.float32)


def _bg_flat(bg: Background, out: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``board`` (with grain) and ``plain``: the background's own albedo."""
    h, w = out.shape[:2]
    out[:] = np.asarray(bg.albedo, np.float32)
    if bg.kind == "board" and bg.grain > 0:
        g = 1.0 + bg.grain * (0.6 * rng.standard_normal((h, w)).astype(np.float32) + 0.8 * smooth_noise(rng, h, w, 6))
        out *= g[..., None]
    return out


def _bg_pattern(bg: Background, out: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Stripes and dots of random colours, with folds."""
    h, w = out.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    c1, c2, c3 = _random_albedo(rng), _random_albedo(rng), _random_albedo(rng)
    ang = rng.uniform(0, math.pi)
    period = rng.uniform(25, 60)
    u = xx * math.cos(ang) + yy * math.sin(ang)
    stripes = 0.5 + 0.5 * np.sin(2 * math.pi * u / period)
    out[:] = c1 * stripes[..., None] + c2 * (1 - stripes[..., None])
    pd = rng.uniform(18, 40)
    dots = ((np.mod(xx, pd) - pd / 2) ** 2 + (np.mod(yy, pd) - pd / 2) ** 2) < (pd * 0.2) ** 2
    out[dots] = c3
    out *= (1.0 + 0.15 * smooth_noise(rng, h, w, 120))[..., None]  # folds / shading
    return out


def _bg_texture(bg: Background, out: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Fractal mix of two random colours."""
    h, w = out.shape[:2]
    c1, c2 = _random_albedo(rng), _random_albedo(rng)
    f = np.clip(0.5 + 0.25 * _fractal(rng, h, w), 0, 1)
    out[:] = c1 * f[..., None] + c2 * (1 - f[..., None])
    return out


def _bg_lines(bg: Background, out: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``grid`` (lines and filled cells that look like marker borders) and ``net`` (diagonals)."""
    h, w = out.shape[:2]
    out[:] = np.asarray((0.82, 0.84, 0.85, 0.3, 0.85), np.float32)
    ink = np.asarray((0.05, 0.05, 0.05, 0.05, 0.08), np.float32)
    lines = np.zeros((h, w), np.uint8)
    period = int(rng.integers(16, 34))
    thick = int(rng.integers(2, 5))
    if bg.kind == "grid":
        for x in range(int(rng.integers(0, period)), w, period):
            cv2.line(lines, (x, 0), (x, h - 1), 255, thick, cv2.LINE_AA)
        for y in range(int(rng.integers(0, period)), h, period):
            cv2.line(lines, (0, y), (w - 1, y), 255, thick, cv2.LINE_AA)
        # a few filled cells: checkered blobs that look like marker borders
        for _ in range(int(rng.integers(8, 20))):
            cx, cy = int(rng.integers(0, max(w // period, 1))), int(rng.integers(0, max(h // period, 1)))
            cv2.rectangle(lines, (cx * period, cy * period), (cx * period + period, cy * period + period), 255, -1)
    else:
        diag = h + w
        for k in range(-diag, diag, period):
            cv2.line(lines, (k, 0), (k + h, h), 255, thick, cv2.LINE_AA)
            cv2.line(lines, (k, 0), (k - h, h), 255, thick, cv2.LINE_AA)
    a = (lines.astype(np.float32) / 255.0)[..., None]
    out = out * (1 - a) + ink * a
    out *= (1.0 + 0.05 * smooth_noise(rng, h, w, 80))[..., None]
    return out


def _clutter_colour(bg: Background, i: int, rng: np.random.Generator) -> np.ndarray:
    choice = i % 5
    if choice == 0:
        return np.asarray(bg.albedo, np.float32)  # objects of the marker's colour
    if choice == 1:
        return np.asarray((0.05, 0.05, 0.05, 0.05, 0.2), np.float32)  # dark objects
    if choice == 2:
        return np.asarray((0.8, 0.82, 0.82, 0.3, 0.8), np.float32)  # white objects
    return _random_albedo(rng)


def _bg_clutter(bg: Background, out: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A tiled floor with rectangles, ellipses and strokes, some of the marker's colour."""
    h, w = out.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    out[:] = np.asarray((0.42, 0.45, 0.47, 0.2, 0.5), np.float32)
    tile = int(rng.integers(60, 110))
    tiles = ((xx // tile + yy // tile) % 2 == 0)
    out[tiles] *= 0.9
    shapes = int(rng.integers(14, 26))
    for i in range(shapes):
        mask = np.zeros((h, w), np.uint8)
        col = _clutter_colour(bg, i, rng)
        x, y = int(rng.integers(-50, w)), int(rng.integers(-50, h))
        # small frames (16-92 px, 16 is sim:'s minimum) get the smallest shapes; larger ones draw as before
        sw, shh = int(rng.integers(30, max(w // 3, 31))), int(rng.integers(20, max(h // 3, 21)))
        kind = rng.integers(0, 3)
        if kind == 0:
            cv2.rectangle(mask, (x, y), (x + sw, y + shh), 255, -1, cv2.LINE_AA)
        elif kind == 1:
            cv2.ellipse(mask, (x, y), (sw // 2, shh // 2), float(rng.uniform(0, 180)), 0, 360, 255, -1, cv2.LINE_AA)
        else:
            pts = np.array([[x, y], [x + sw, y + int(rng.integers(-40, 40))]], np.int32)
            cv2.polylines(mask, [pts], False, 255, int(rng.integers(3, 12)), cv2.LINE_AA)
        a = (mask.astype(np.float32) / 255.0)[..., None]
        out = out * (1 - a) + col * a
    out *= (1.0 + 0.2 * smooth_noise(rng, h, w, 200))[..., None]  # shading
    return out


#: background kind -> painter of its per-band albedo
_BACKGROUNDS = {
    "board": _bg_flat, "plain": _bg_flat, "pattern": _bg_pattern, "texture": _bg_texture,
    "grid": _bg_lines, "net": _bg_lines, "clutter": _bg_clutter,
}


def background_albedo(bg: Background, h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    """Per-band albedo image (h, w, 5) float32 of a background kind."""
    paint = _BACKGROUNDS.get(bg.kind)
    if paint is None:
        raise ImarkerError(f"unknown background kind {bg.kind!r}")
    return np.clip(paint(bg, np.empty((h, w, 5), np.float32), rng), 0, 1)


def canvas_albedo(background: np.ndarray, bpad: int, kc: np.ndarray, rot: np.ndarray, boards: tuple[BoardSpec, ...],
                  grain: np.ndarray, cw: int, ch: int):
    """Canvas albedo ``(ch, cw, 5)`` of the background and boards seen by the camera rotated by
    ``rot``, and ``(board, r, alpha, t)`` per board (far to near; ``alpha`` its (ch, cw) coverage).

    ``background``: the background albedo, ``bpad`` px larger than the canvas on every side;
    ``kc``: the canvas camera matrix; ``grain``: the (ch, cw) board grain texture."""
    bp = bpad
    if np.allclose(rot, np.eye(3)):
        alb = background[bp : bp + ch, bp : bp + cw].copy()
    else:
        # a distant plane under a camera rotation moves by the homography K R K^-1
        shift = np.array([[1, 0, bp], [0, 1, bp], [0, 0, 1.0]])
        hm = kc @ rot @ np.linalg.inv(kc)
        m = np.linalg.inv(hm)
        m = shift @ m
        alb = cv2.warpPerspective(background, m, (cw, ch), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                  borderMode=cv2.BORDER_REFLECT)
    out = []
    for b in sorted(boards, key=lambda b: -float(np.linalg.norm(b.tvec))):
        r = rot @ rvec_to_matrix(b.rvec)
        t = rot @ np.asarray(b.tvec, float)
        hx, hy = b.width / 2, b.height / 2
        pts3 = np.array([[-hx, hy, 0], [hx, hy, 0], [hx, -hy, 0], [-hx, -hy, 0]])
        cam_pts = pts3 @ r.T + t
        if np.any(cam_pts[:, 2] <= 0.01):
            raise ImarkerError("a board crosses the camera plane; move it further away")
        proj = cam_pts @ kc.T
        px = proj[:, :2] / proj[:, 2:3]
        mask = np.zeros((ch, cw), np.uint8)
        cv2.fillConvexPoly(mask, np.round(px * 16).astype(np.int32), 255, cv2.LINE_AA, shift=4)
        alpha = (mask.astype(np.float32) / 255.0)
        bb = bbox(px, cw, ch)
        if bb is not None:
            x0, y0, x1, y1 = bb
            col = np.asarray(b.albedo, np.float32)
            g = 1.0 + np.float32(b.grain) * (grain[y0:y1, x0:x1] - 1.0)
            a3 = alpha[y0:y1, x0:x1, None]
            sub = alb[y0:y1, x0:x1]
            sub *= 1 - a3
            sub += (col[None, None, :] * g[..., None]) * a3
        out.append((b, r, alpha, t))
    return alb, out
