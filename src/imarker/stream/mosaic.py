"""The search mosaic of a stream: a frame's searched windows pasted into one image, so the reveal,
the post-processing and the marker detector run once per frame instead of once per window (their
per-call cost, 1-3 ms in Python and OpenCV set-up, is what a window saves in pixels).

:meth:`Mosaic.layout` places the windows, :meth:`Mosaic.paste` cuts them from a frame (or from a
windowed reveal), :meth:`Mosaic.tiles_only` and :meth:`Mosaic.blank` clean a binary mosaic, and
:meth:`Mosaic.to_frame` moves the detections back to full-frame px.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..types import Detection
from .windows import Window, pack_tiles

__all__ = ["GAP", "Mosaic", "whole_blocks"]

#: px between the windows pasted into one search mosaic (each tile's edge pixels continue into
#: half of it; masks are blanked there)
GAP = 8


def whole_blocks(win: Window) -> Window:
    """``win`` cut to a multiple of its (power-of-two) reduction factor, so ``INTER_AREA`` averages
    whole pixel blocks (its fast path: 0.3 ms where an odd size took 4 ms)."""
    f = max(1, round(1.0 / win.scale))
    return Window(win.x0, win.y0, win.x0 + (win.width // f) * f, win.y0 + (win.height // f) * f, win.scale)


@dataclass(frozen=True)
class Mosaic:
    """Where a frame's searched windows sit in one search mosaic: each window ``wins[k]``
    reduced to ``sizes[k]`` (w, h), turned a quarter clockwise when ``turned[k]`` (then
    ``packed[k]`` is its (w, h) in the mosaic), its top-left at ``pos[k]``; ``shape`` (h, w)."""

    wins: list[Window]
    pos: list[tuple[int, int]]
    sizes: list[tuple[int, int]]
    packed: list[tuple[int, int]]
    turned: list[bool]
    shape: tuple[int, int]
    #: per tile, px of its own replicated edge added (left, top, right, bottom) where its window
    #: meets the image border (as the image border continues a frame for the edge-line fit)
    pads: list[tuple[int, int, int, int]] | None = None

    @classmethod
    def layout(cls, wins: list[Window], shape: tuple[int, ...], turn_strips: bool = False, pad_cells: float = 0.0,
               cells: int = 7) -> "Mosaic | None":
        """Where ``wins`` of a frame of ``shape`` go in one mosaic (:func:`pack_tiles`, at most the
        frame's width wide), each reduced to its scale; None when no window is 16 px or more
        across at its scale (nothing to search).

        ``turn_strips``: a tall window (a side border strip) is pasted turned a quarter clockwise
        (the side strips then share one shelf with the top or bottom one: a mosaic about 3x
        smaller than with them upright, and the reveal and the detector cost by the pixel; a
        turn keeps corner order). ``pad_cells``: a full-resolution upright window on the image
        border gets its edge replicated beyond the gap, as far as the edge-line fit looks outside
        a marker (``pad_cells`` cells, a cell taken as the window's short side over ``cells``):
        a marker touching the image edge is refined as in a full search, not against the blank
        fill."""
        wins = [w if w.scale >= 1 else whole_blocks(w) for w in wins]
        sizes = [(max(1, round(w.width * w.scale)), max(1, round(w.height * w.scale))) for w in wins]
        keep = [i for i, (sw, sh) in enumerate(sizes) if min(sw, sh) >= 16]
        if not keep:
            return None
        wins = [wins[i] for i in keep]
        sizes = [sizes[i] for i in keep]
        turned = [turn_strips and sh > 2 * sw for sw, sh in sizes]
        packed = [(sh, sw) if t else (sw, sh) for t, (sw, sh) in zip(turned, sizes)]
        hh, ww = shape[:2]
        pads = []
        for win, turn in zip(wins, turned):
            p = 0 if pad_cells == 0 or turn or win.scale < 1 else math.ceil(pad_cells * min(win.width, win.height) / cells)
            pads.append((p * (win.x0 == 0), p * (win.y0 == 0), p * (win.x1 == ww), p * (win.y1 == hh)))
        pos, (aw, ah) = pack_tiles([(pw + a + c, ph + b + d) for (pw, ph), (a, b, c, d) in zip(packed, pads)], ww, gap=GAP)
        pos = [(x + a, y + b) for (x, y), (a, b, _, _) in zip(pos, pads)]
        return cls(wins, pos, sizes, packed, turned, (ah, aw), pads)

    def paste(self, img: np.ndarray | None, cut=None) -> np.ndarray:
        """The windows of ``img`` (or the regions ``cut`` reveals) pasted into the mosaic, each
        tile continued by its own edge pixels into the gap (as the image edge ends a marker in a
        full search: a dark marker at a tile edge must not merge with a dark fill)."""
        g = GAP // 2
        atlas = None
        pads = self.pads or [(0, 0, 0, 0)] * len(self.wins)
        for win, (x, y), (sw, sh), turn, (pl, pt, pr, pb) in zip(self.wins, self.pos, self.sizes, self.turned, pads):
            if cut is not None:  # a windowed reveal reduces its inputs before comparing them
                sub = cut(win.x0, win.y0, win.x1, win.y1, (sw, sh) if win.scale < 1 else None)
            else:
                sub = img[win.y0 : win.y1, win.x0 : win.x1]
                if win.scale < 1:
                    sub = cv2.resize(sub, (sw, sh), interpolation=cv2.INTER_AREA)
            if atlas is None:
                atlas = np.zeros(self.shape + sub.shape[2:], np.uint8)
            if turn:
                sub = cv2.rotate(sub, cv2.ROTATE_90_CLOCKWISE)
                sw, sh = sh, sw
            atlas[y - g - pt : y + sh + g + pb, x - g - pl : x + sw + g + pr] = cv2.copyMakeBorder(
                sub, g + pt, g + pb, g + pl, g + pr, cv2.BORDER_REPLICATE)
        return atlas

    def tiles_only(self, binary: np.ndarray) -> np.ndarray:
        """``binary`` blanked in the gaps between tiles (tiles separated by background)."""
        tiles = np.zeros(binary.shape, np.uint8)
        for (x, y), (pw, ph) in zip(self.pos, self.packed):
            tiles[y : y + ph, x : x + pw] = 255
        return cv2.bitwise_and(binary, tiles)

    def blank(self, binary: np.ndarray, quads: list[np.ndarray], cells: int) -> None:
        """Clear in ``binary`` (the mosaic's) each full-frame quad of ``quads`` grown by one
        marker cell plus 2 px (the marker and its quiet zone), in every tile it falls in (drawn
        clipped to the tile)."""
        # plain floats: a handful of points, where each numpy call costs more than the arithmetic
        x0 = min(w.x0 for w in self.wins)
        y0 = min(w.y0 for w in self.wins)
        x1 = max(w.x1 for w in self.wins)
        y1 = max(w.y1 for w in self.wins)
        grown = []
        for c in quads:
            pts = np.asarray(c, np.float64).reshape(4, 2).tolist()
            xs, ys = [p[0] for p in pts], [p[1] for p in pts]
            # far from every tile, even grown (below: a corner moves out by about 1.4 cells + 3 px): skipped
            reach = 2.0 * (max(xs) - min(xs) + max(ys) - min(ys)) / cells + 4.0
            if max(xs) + reach < x0 or max(ys) + reach < y0 or min(xs) - reach >= x1 or min(ys) - reach >= y1:
                continue
            cx, cy = sum(xs) / 4.0, sum(ys) / 4.0
            side = sum(math.dist(pts[k], pts[k - 1]) for k in range(4)) / 4.0
            f = 1.0 + (2.0 * side / cells + 4.0) / max(side, 1.0)
            grown.append([(cx + (px - cx) * f, cy + (py - cy) * f) for px, py in pts])
        for win, (x, y), (sw, sh), (pw, ph), turn in zip(self.wins, self.pos, self.sizes, self.packed, self.turned):
            fx, fy = sw / win.width, sh / win.height
            tile = None
            for g in grown:
                if max(p[0] for p in g) < win.x0 or max(p[1] for p in g) < win.y0 or min(p[0] for p in g) >= win.x1 \
                        or min(p[1] for p in g) >= win.y1:
                    continue
                uv = [((px - win.x0 + 0.5) * fx - 0.5, (py - win.y0 + 0.5) * fy - 0.5) for px, py in g]
                if turn:  # the clockwise quarter turn: (u, v) upright is (sh - 1 - v, u) turned
                    uv = [(sh - 1 - v, u) for u, v in uv]
                if tile is None:
                    tile = binary[y : y + ph, x : x + pw]
                cv2.fillConvexPoly(tile, np.rint(uv).astype(np.int32), 0)

    def to_frame(self, dets: list[Detection]) -> list[tuple[Detection, Window]]:
        """Each detection in the mosaic moved to full-frame px, with the window it was found in."""
        found: list[tuple[Detection, Window]] = []
        for d in dets:
            c = d.corners
            for win, (x, y), (sw, sh), (pw, ph), turn in zip(self.wins, self.pos, self.sizes, self.packed, self.turned):
                # a detection belongs to the tile that holds all of its corners (none spans a gap)
                if c[:, 0].min() >= x - 1 and c[:, 1].min() >= y - 1 and c[:, 0].max() <= x + pw and c[:, 1].max() <= y + ph:
                    f = np.array([win.width / sw, win.height / sh], np.float32)
                    local = c - np.array([x, y], np.float32)
                    if turn:  # the clockwise quarter turn undone: (u, v) in the turned tile was (v, sh - 1 - u)
                        local = np.stack([local[:, 1], sh - 1 - local[:, 0]], axis=1)
                    local = (local + 0.5) * f - 0.5
                    found.append((replace(d, corners=local + np.array([win.x0, win.y0], np.float32)), win))
                    break
        return found
