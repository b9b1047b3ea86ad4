"""Image windows for streams: where a marker is searched, the border strips new markers enter
through, at what scale, and how windows are packed into one search mosaic (pure geometry, px).

Example
-------
>>> marker_window(np.array([[100, 100], [140, 100], [140, 140], [100, 140]]), (480, 640), 20)
Window(x0=72, y0=72, x1=168, y1=168, scale=1.0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..types import ImarkerError

__all__ = [
    "Window",
    "predict_corners",
    "marker_window",
    "merge_windows",
    "border_strips",
    "choose_scale",
    "inflow_edges",
    "quad_inside",
    "pack_tiles",
]

#: window sizes are rounded up to this many px, so the detector's per-shape objects are reused
ALIGN = 16

@dataclass(frozen=True)
class Window:
    """An axis-aligned image region ``[x0, x1) x [y0, y1)``, px, searched at ``scale``."""

    x0: int
    y0: int
    x1: int
    y1: int
    scale: float = 1.0

    @property
    def width(self) -> int:
        return self.x1 - self.x0

    @property
    def height(self) -> int:
        return self.y1 - self.y0

    @property
    def area(self) -> int:
        return self.width * self.height

    def overlaps(self, other: "Window") -> bool:
        return self.x0 < other.x1 and other.x0 < self.x1 and self.y0 < other.y1 and other.y0 < self.y1


def _check_shape(shape: tuple[int, ...]) -> tuple[int, int]:
    if len(shape) < 2 or int(shape[0]) < 8 or int(shape[1]) < 8:
        raise ImarkerError(f"shape must be (H, W[, C]) with H, W >= 8, got {tuple(shape)}")
    return int(shape[0]), int(shape[1])


def _check_corners(corners: np.ndarray) -> np.ndarray:
    c = np.asarray(corners, dtype=np.float64)
    if c.shape != (4, 2) or not np.all(np.isfinite(c)):
        raise ImarkerError(f"corners must be a finite (4, 2) array, got shape {c.shape}")
    return c


def predict_corners(corners: np.ndarray, velocity: np.ndarray, frames_ahead: float = 1.0) -> np.ndarray:
    """Corners moved by a constant image velocity: ``corners + velocity * frames_ahead``.

    ``corners`` (4, 2) px, ``velocity`` (2,) or (4, 2) px per frame. Returns (4, 2) float64.
    """
    c = _check_corners(corners)
    v = np.asarray(velocity, dtype=np.float64)
    if v.shape not in ((2,), (4, 2)):
        raise ImarkerError(f"velocity must be (2,) or (4, 2) px per frame, got shape {v.shape}")
    return c + v * float(frames_ahead)


def quad_inside(corners: np.ndarray, shape: tuple[int, ...], margin: float = 0.0) -> bool:
    """True when every corner lies at least ``margin`` px inside an image of ``shape``."""
    h, w = _check_shape(shape)
    c = _check_corners(corners)
    return bool(c[:, 0].min() >= margin and c[:, 1].min() >= margin and c[:, 0].max() <= w - 1 - margin and c[:, 1].max() <= h - 1 - margin)


def _fit(lo: float, hi: float, size: int, align: int) -> tuple[int, int]:
    """[lo, hi) widened to a multiple of ``align`` px and shifted (not cut) to lie in [0, size)."""
    lo_i, hi_i = math.floor(lo), math.ceil(hi)
    length = min(size, max(align, -(-(hi_i - lo_i) // align) * align))
    mid = 0.5 * (lo_i + hi_i)
    a = int(round(mid - length / 2))
    a = min(max(0, a), size - length)
    return a, a + length


def marker_window(corners: np.ndarray, shape: tuple[int, ...], margin_px: float, align: int = ALIGN) -> Window:
    """The padded window around a quad: its bounding box grown by ``margin_px`` on every side,
    rounded up to a multiple of ``align`` px and shifted to lie inside the image (a window is
    shifted rather than cut at the image edge, so its size, and the detector set up for it, stay
    the same from frame to frame).

    >>> marker_window(np.array([[100, 100], [140, 100], [140, 140], [100, 140]]), (480, 640), 20)
    Window(x0=72, y0=72, x1=168, y1=168, scale=1.0)
    """
    h, w = _check_shape(shape)
    c = _check_corners(corners)
    if margin_px < 0:
        raise ImarkerError(f"margin_px must be >= 0, got {margin_px}")
    if align < 1:
        raise ImarkerError(f"align must be >= 1 px, got {align}")
    return _window(c.min(axis=0), c.max(axis=0), (h, w), margin_px, align)


def _window(lo, hi, hw: tuple[int, int], margin: float, align: int = ALIGN) -> Window:
    x0, x1 = _fit(float(lo[0]) - margin, float(hi[0]) + 1 + margin, hw[1], align)
    y0, y1 = _fit(float(lo[1]) - margin, float(hi[1]) + 1 + margin, hw[0], align)
    return Window(x0, y0, x1, y1)


def merge_windows(windows: list[Window] | tuple[Window, ...]) -> list[Window]:
    """Overlapping windows replaced by their bounding box until none overlap (a marker seen in two
    windows would be decoded twice and a window edge could cut it)."""
    out = list(windows)
    merged = True
    while merged:
        merged = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                a, b = out[i], out[j]
                if a.overlaps(b):
                    out[i] = Window(min(a.x0, b.x0), min(a.y0, b.y0), max(a.x1, b.x1), max(a.y1, b.y1), min(a.scale, b.scale))
                    del out[j]
                    merged = True
                    break
            if merged:
                break
    return out


_EDGES = ("top", "bottom", "left", "right")
#: each edge's frame on the border search's grid (RoiTracker._due_edges)
_PHASE = {"top": 0, "bottom": 0, "left": 1, "right": 1}


def border_strips(shape: tuple[int, ...], width_px: float, scale: float = 1.0, edges: tuple[str, ...] = _EDGES) -> list[Window]:
    """The image border, ``width_px`` wide, along ``edges`` (any of top, bottom, left, right) as
    strips searched at ``scale``; empty when ``width_px`` is 0. The left and right strips run the
    full height, so a marker entering at a corner lies wholly inside one strip (top and side strips
    overlap in the corners). A strip as wide as half the image or more is the whole image."""
    h, w = _check_shape(shape)
    if width_px < 0:
        raise ImarkerError(f"width_px must be >= 0, got {width_px}")
    if not 0 < scale <= 1:
        raise ImarkerError(f"scale must be in (0, 1], got {scale}")
    bad = [e for e in edges if e not in _EDGES]
    if bad:
        raise ImarkerError(f"edges must be among {', '.join(_EDGES)}, got {bad}")
    b = int(np.ceil(width_px))
    if b == 0 or not edges:
        return []
    if 2 * b >= min(h, w):
        return [Window(0, 0, w, h, scale)]
    y0, y1 = 0, h
    out = []
    if "top" in edges:
        out.append(Window(0, 0, w, b, scale))
    if "bottom" in edges:
        out.append(Window(0, h - b, w, h, scale))
    if "left" in edges:
        out.append(Window(0, y0, b, y1, scale))
    if "right" in edges:
        out.append(Window(w - b, y0, w, y1, scale))
    return out


def inflow_edges(velocity: np.ndarray, still_px: float = 0.5) -> tuple[str, ...]:
    """The image edges new scene content enters through for an image motion ``velocity``
    (px/frame, (2,)): the scene moving right brings content in on the left, and so on; a
    component below ``still_px`` (jitter) counts both ways.

    >>> inflow_edges(np.array([3.0, 1.0]))
    ('top', 'left')
    """
    v = np.asarray(velocity, dtype=np.float64).reshape(-1)
    if v.shape != (2,):
        raise ImarkerError(f"velocity must be (vx, vy) px per frame, got shape {v.shape}")
    return _inflow(float(v[0]), float(v[1]), still_px)


def _inflow(vx: float, vy: float, still_px: float) -> tuple[str, ...]:
    out = []
    if vy >= -still_px:
        out.append("top")
    if vy <= still_px:
        out.append("bottom")
    if vx >= -still_px:
        out.append("left")
    if vx <= still_px:
        out.append("right")
    return tuple(out)


def choose_scale(sides_px: list[float] | np.ndarray, target_side_px: float, min_scale: float) -> float:
    """The smallest power-of-two scale (1, 1/2, 1/4, ...) at which the smallest marker side is
    still at least ``target_side_px``, and not below ``min_scale`` (ArUco 3's rule: downscale as
    far as the markers seen allow; powers of two keep ``INTER_AREA`` on its fast integer path,
    measured 0.3 ms against 2.2 ms for a 0.375x strip of a 1024x768 BGR frame). No sides: 1.

    >>> choose_scale([120.0, 200.0], 40.0, 0.25)
    0.5
    """
    if not target_side_px > 0:
        raise ImarkerError(f"target_side_px must be > 0, got {target_side_px}")
    if not 0 < min_scale <= 1:
        raise ImarkerError(f"min_scale must be in (0, 1], got {min_scale}")
    s = np.asarray(sides_px, dtype=np.float64).ravel()
    if s.size == 0:
        return 1.0
    if not np.all(s > 0):
        raise ImarkerError("marker sides must be > 0 px")
    halvings = int(np.floor(np.log2(max(1.0, float(s.min()) / target_side_px))))
    scale = 0.5**halvings
    while scale < min_scale:
        scale *= 2.0
    return float(min(1.0, scale))


def pack_tiles(sizes: list[tuple[int, int]], max_width: int, gap: int = 8) -> tuple[list[tuple[int, int]], tuple[int, int]]:
    """Shelf-pack rectangles ``(width, height)`` px into one image, ``gap`` px apart.

    The searched windows of a frame are pasted into one mosaic so that the reveal, the
    post-processing and the marker detector run once per frame instead of once per window (their
    per-call cost, 1-3 ms in Python and OpenCV set-up, is what a window saves in pixels).
    Returns each rectangle's top-left ``(x, y)`` in input order and the mosaic's ``(width,
    height)``; rows are filled tallest first, each at most ``max(max_width, widest)`` wide.

    >>> pack_tiles([(100, 50), (100, 80)], 256, gap=4)
    ([(108, 4), (4, 4)], (212, 88))
    """
    if gap < 0:
        raise ImarkerError(f"gap must be >= 0 px, got {gap}")
    for w, h in sizes:
        if w < 1 or h < 1:
            raise ImarkerError(f"tile sizes must be >= 1 px, got {w}x{h}")
    if not sizes:
        return [], (0, 0)
    limit = max(int(max_width), max(w for w, _ in sizes) + 2 * gap)
    order = sorted(range(len(sizes)), key=lambda i: -sizes[i][1])
    pos: list[tuple[int, int]] = [(0, 0)] * len(sizes)
    x = y = gap
    row_h = 0
    width = 0
    for i in order:
        w, h = sizes[i]
        if x + w + gap > limit and x > gap:
            y += row_h + gap
            x, row_h = gap, 0
        pos[i] = (x, y)
        x += w + gap
        row_h = max(row_h, h)
        width = max(width, x)
    return pos, (width, y + row_h + gap)
