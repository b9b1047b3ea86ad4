"""imarker's own candidate quad search, built for faint and speckled codes.

OpenCV's search (an adaptive threshold with a constant, then contours) needs a clean, closed dark
outline: at 20-30 grey levels of contrast the constant swallows the code, glitter specks break the
outline, and of two nested outlines (a glowing cut edge around the code) it keeps the outer one.
This search follows AprilTag 3's design instead:

1. an optional 3 x 3 median (isolated specks of CSR glitter up to 2 x 2 px vanish; the code's
   cells, several px wide, stay);
2. optionally a decimated copy (AprilTag's ``quad_decimate``; corners are mapped back to full
   resolution, where the edge-line fit refines them);
3. per tile the min and max grey level, spread over the 3 x 3 neighbouring tiles: a pixel is dark
   below their midpoint, bright above it, and unknown where the window holds less than
   ``min_contrast`` grey levels (no constant: a 12-level code is split as well as a 200-level one);
4. the connected dark and bright components (4-connected), and the boundary points between each
   dark and each bright component, one cluster per pair and side (dark inside or bright inside).
   A code's outline is the boundary between its border and its quiet zone only: it stays one
   cluster when the border merges with inner cells or the quiet zone with the page, a speck on it
   only notches it, and the two edges of a thin band (a glowing cut edge) are two clusters;
5. a quad fitted to each cluster ordered by angle (four extreme points, then one line per side
   with one round of outlier rejection), kept when each side is straight.

One segmentation gives both polarities (a dark-inside cluster is a normal border, a bright-inside
one an inverted border), and a mirror image is the same quad, read mirrored by the decoder. The
decoder decides which nested outline holds a code.
"""

from __future__ import annotations

from functools import lru_cache
from types import ModuleType
from typing import NamedTuple

import cv2
import numpy as np

from ..config import OwnQuadParams
from ..kernels import clockwise, quad_sides
from ..types import ImarkerError, check_image

__all__ = ["QuadCandidates", "OwnQuads", "find_quads", "binarize_tiles", "inset_quads", "open_side_quads", "new_quads"]


class QuadCandidates(NamedTuple):
    """Candidate quads of :func:`find_quads`."""

    corners: np.ndarray  #: (K, 4, 2) float64 px at full resolution, clockwise (OpenCV's order)
    bright_border: np.ndarray  #: (K,) bool: the outline is a bright region's (an inverted marker's border)
    open_side: np.ndarray  #: (K,) bool: three sides on an outline, the fourth along its straight edge


@lru_cache(maxsize=1)
def _compiled() -> ModuleType:
    from . import _quads_compiled

    return _quads_compiled


def warm_up() -> None:
    """Compile the own search's loops and the mask candidates' border following (or load them from
    the cache) now: one call of each with the argument types :func:`find_quads` and
    :func:`~imarker.recognition.candidates.mask_quads` pass."""
    jit = _compiled()
    b = np.full((8, 8), 127, np.uint8)
    lab = np.zeros((8, 8), np.int32)
    jit.boundary_clusters(b, lab, 1, lab, 1, 8, 64)
    jit.open_side_quads(lab, 1, 8.0, 2.5, 0.96, 4)
    jit.fit_quads(np.zeros((8, 2)), np.array([0, 8], np.int64), 0.06, 0.7, 0.1, np.zeros((1, 4, 2)))
    from ._contours_compiled import dark_borders  # (the mask candidates' border following)

    dark_borders(b, 4, 64)


def binarize_tiles(grey: np.ndarray, tile: int = 4, min_contrast: float = 8.0) -> np.ndarray:
    """The tile min/max binarisation of :func:`find_quads`: (H, W) uint8 with 0 (dark), 255
    (bright) and 127 (less than ``min_contrast`` grey levels in the pixel's 3 x 3 tiles)."""
    grey = check_image(grey, "grey", color=False)
    if not 1 <= int(tile) <= 64:
        raise ImarkerError(f"tile must be 1..64 px, got {tile}")
    win = 3 * int(tile)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (win, win))
    lo = cv2.erode(grey, kernel, borderType=cv2.BORDER_REPLICATE)
    hi = cv2.dilate(grey, kernel, borderType=cv2.BORDER_REPLICATE)
    flat = cv2.compare(cv2.subtract(hi, lo), float(min_contrast), cv2.CMP_LT)
    out = cv2.compare(grey, cv2.addWeighted(lo, 0.5, hi, 0.5, 0.0), cv2.CMP_GT)
    np.copyto(out, np.uint8(127), where=flat.view(bool))
    return out


def _labels(binary: np.ndarray) -> tuple[int, np.ndarray, int, np.ndarray]:
    """The 4-connected dark and bright components of a ternary image: (n_dark, dark, n_bright,
    bright), int32 labels (0 = none)."""
    # (Wu's labelling: the same labels as the default, in raster order, ~12 % faster at 4-connectivity)
    n_dark, dark = cv2.connectedComponentsWithAlgorithm((binary == 0).view(np.uint8), 4, cv2.CV_32S, cv2.CCL_WU)
    n_bright, bright = cv2.connectedComponentsWithAlgorithm((binary == 255).view(np.uint8), 4, cv2.CV_32S, cv2.CCL_WU)
    return n_dark, dark, n_bright, bright


def _clusters(binary: np.ndarray, min_len: int, max_len: int, labels: tuple | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The boundary points between each dark and each bright component, one cluster per pair and
    side (dark inside or bright inside: the two edges of a thin band are two clusters), each
    ordered by angle about its centroid: (points (P, 2) float64, starts (K + 1,) int64,
    bright_inside (K,) bool)."""
    n_dark, dark, n_bright, bright = _labels(binary) if labels is None else labels
    return _compiled().boundary_clusters(binary, dark, n_dark, bright, n_bright, min_len, max_len)


def open_side_quads(
    binary: np.ndarray, min_side_px: float, eps: float = 2.5, turn_deg: float = 15.0, max_quads: int = 200, labels: tuple | None = None
) -> QuadCandidates:
    """Quads of codes whose border merges with their surround along one side (a white border beside
    a brighter surface, a dark border on a dark object's edge; no closed outline for
    :func:`find_quads`' clusters): three sides on one component's outer boundary, the fourth along
    its straight continuation (:func:`._quads_compiled.open_side_quads`: ``eps`` px outline
    simplification, ``turn_deg`` the largest turn beyond the fourth side's ends, at most
    ``max_quads`` per class), in px of ``binary``, with the border's class (a bright component's
    quad has a bright border)."""
    n_dark, dark, n_bright, bright = _labels(binary) if labels is None else labels
    jit = _compiled()
    side = max(8.0, float(min_side_px))
    cos_turn = float(np.cos(np.radians(turn_deg)))
    got = [jit.open_side_quads(lab, n, side, float(eps), cos_turn, int(max_quads)) for n, lab in ((n_dark, dark), (n_bright, bright))]
    n = len(got[0]) + len(got[1])
    return QuadCandidates(np.concatenate(got).reshape(-1, 4, 2), np.r_[np.zeros(len(got[0]), bool), np.ones(len(got[1]), bool)],
                          np.ones(n, bool))


def find_quads(
    grey: np.ndarray,
    min_side_px: float = 8.0,
    decimate: float = 1.0,
    tile: int = 4,
    min_contrast: float = 8.0,
    median: bool = True,
    max_rms: float = 0.06,
    open_sides: bool = False,
    open_side: tuple[float, float, int] = (2.5, 15.0, 200),
) -> QuadCandidates:
    """Candidate quads in a grey image, both polarities from one segmentation.

    Parameters
    ----------
    grey : (H, W) uint8
    min_side_px : smallest mean side kept, px at full resolution.
    decimate : search a copy shrunk by this factor (>= 1); corners are returned at full resolution.
    tile : binarisation tile, px of the searched image.
    min_contrast : grey levels a neighbourhood must span to be split into dark and bright.
    median : a 3 x 3 median first (against isolated bright specks).
    max_rms : a side's rms distance from its fitted line may be this fraction of the mean side (+0.7 px).
    open_sides : also the quads of codes whose border merges with their surround along one side
        (:func:`open_side_quads`), with ``open_side`` = (eps px, turn degrees, max quads).

    Returns
    -------
    QuadCandidates; empty arrays when nothing is quad-like.
    """
    grey = check_image(grey, "grey", color=False)
    if not decimate >= 1.0:
        raise ImarkerError(f"decimate must be >= 1, got {decimate}")
    img = cv2.medianBlur(grey, 3) if median else grey
    if decimate > 1.0:
        img = cv2.resize(img, None, fx=1.0 / decimate, fy=1.0 / decimate, interpolation=cv2.INTER_AREA)
    binary = binarize_tiles(img, tile, min_contrast)
    scale = np.array([grey.shape[1] / img.shape[1], grey.shape[0] / img.shape[0]])
    min_len = max(8, int(3.2 * min_side_px / scale.max()))
    max_len = 4 * (img.shape[0] + img.shape[1])
    labels = _labels(binary)
    pts, starts, is_bright_all = _clusters(binary, min_len, max_len, labels)
    k_n = len(starts) - 1
    out = np.zeros((k_n, 4, 2))
    ok = _compiled().fit_quads(pts, starts, float(max_rms), 0.7, 0.1, out) if k_n else np.zeros(0, bool)
    # boundary points sit between pixel centres; back to full-resolution px
    quads = (out[ok] + 0.5) * scale - 0.5
    is_bright = is_bright_all[ok]
    is_open = np.zeros(len(quads), bool)
    if open_sides:
        # (corners on boundary pixels' centres)
        extra = open_side_quads(binary, min_side_px / scale.max(), *open_side, labels=labels)
        quads = np.concatenate([quads, extra.corners * scale + 0.5 * (scale - 1.0)])
        is_bright = np.r_[is_bright, extra.bright_border]
        is_open = np.r_[is_open, extra.open_side]
    if len(quads) == 0:
        return QuadCandidates(np.zeros((0, 4, 2)), np.zeros(0, bool), np.zeros(0, bool))
    quads = clockwise(quads)
    mean_side, shortest, convex = quad_sides(quads)
    # a little under the smallest side (as OpenCV's candidates): the edge fit may grow them
    keep = convex & (mean_side >= 0.9 * min_side_px) & (shortest >= 0.3 * mean_side)
    return QuadCandidates(quads[keep], is_bright[keep], is_open[keep])


def new_quads(quads: np.ndarray, known: np.ndarray, cells: int = 8) -> np.ndarray:
    """The clockwise ``quads`` (K, 4, 2) none of whose corners is nearer than half a cell (of a
    grid of ``cells`` across the quad) to the same corner of a clockwise ``known`` quad (M, 4, 2),
    in any of its four starting corners: what a second search adds. (K', 4, 2) float64."""
    q = np.asarray(quads, np.float64).reshape(-1, 4, 2)
    k = np.asarray(known, np.float64).reshape(-1, 4, 2)
    if not len(q) or not len(k):
        return q.copy()
    tol = 0.5 * quad_sides(q)[0] / cells  # (K,)
    dup = np.zeros(len(q), bool)
    for r in range(4):
        d = np.linalg.norm(q[:, None] - np.roll(k, r, axis=1)[None], axis=3).max(axis=2)  # (K, M)
        dup |= (d < tol[:, None]).any(axis=1)
    return q[~dup]


def inset_quads(quads: np.ndarray, cells: int, margin: float) -> np.ndarray:
    """The quads ``margin`` cells inside each of ``quads`` (K, 4, 2), the outer quad taken as a
    grid of ``cells + 2 margin`` cells (perspective-correct, through each quad's homography):
    the code inside a found quiet-zone or laminate outline. (K, 4, 2) float64, same corner order."""
    q = np.asarray(quads, np.float64).reshape(-1, 4, 2)
    if not len(q):
        return q.copy()
    n = cells + 2.0 * margin
    u = np.array([0.0, 1.0, 1.0, 0.0])
    v = np.array([0.0, 0.0, 1.0, 1.0])
    # the homography unit square -> quad, all quads at once (8 x 8 linear systems)
    x, y = q[..., 0], q[..., 1]
    k_n = len(q)
    a = np.zeros((k_n, 8, 8))
    a[:, 0::2, 0], a[:, 0::2, 1], a[:, 0::2, 2] = u, v, 1.0
    a[:, 1::2, 3], a[:, 1::2, 4], a[:, 1::2, 5] = u, v, 1.0
    a[:, 0::2, 6], a[:, 0::2, 7] = -u * x, -v * x
    a[:, 1::2, 6], a[:, 1::2, 7] = -u * y, -v * y
    b = np.stack([x, y], axis=2).reshape(k_n, 8)
    h = np.linalg.solve(a, b[..., None])[..., 0]
    t = margin / n
    iu = np.array([t, 1 - t, 1 - t, t])
    iv = np.array([t, t, 1 - t, 1 - t])
    w = h[:, 6:7] * iu + h[:, 7:8] * iv + 1.0
    ox = (h[:, 0:1] * iu + h[:, 1:2] * iv + h[:, 2:3]) / w
    oy = (h[:, 3:4] * iu + h[:, 4:5] * iv + h[:, 5:6]) / w
    return np.stack([ox, oy], axis=2)


class OwnQuads:
    """The own search of one detector, with its validated parameters.

    Parameters
    ----------
    params : OwnQuadParams
        Tile, contrast, median, decimation, straightness.
    min_side_px : float
        Smallest mean side kept, px.
    """

    def __init__(self, params: OwnQuadParams, min_side_px: float) -> None:
        self.params = params
        self.min_side_px = float(min_side_px)

    def find(self, grey: np.ndarray, cells: tuple[int, ...] = ()) -> np.ndarray:
        """(K, 4, 2) float64 candidate quads of ``grey``, clockwise, both polarities: the open-side
        quads first (:meth:`find_all` says how many)."""
        return self.find_all(grey, cells)[0]

    def find_all(self, grey: np.ndarray, cells: tuple[int, ...] = ()) -> tuple[np.ndarray, int]:
        """The candidate quads of ``grey`` (K, 4, 2) float64, clockwise, both polarities, and how
        many of them, first, are open-side quads (``open_sides``); then the closed outlines (with the
        half-resolution search's that the first did not find, ``coarse_decimate``), and
        each of those ``inset_cells`` inside for every grid of ``cells`` cells (a marker's, its
        border included): where a faint quiet zone merged with the border next to a bright page,
        the outline found is the patch's."""
        p = self.params
        found = find_quads(grey, self.min_side_px, p.decimate, p.tile, p.min_contrast, p.median, p.max_rms, p.open_sides,
                           (p.open_side_eps, p.open_side_turn, p.open_side_max))
        opened, quads = found.corners[found.open_side], found.corners[~found.open_side]
        if p.coarse_decimate > 0:
            coarse = find_quads(grey, max(self.min_side_px, p.coarse_min_side_px), p.decimate * p.coarse_decimate, p.tile,
                                p.min_contrast, p.median, p.max_rms)
            quads = np.concatenate([quads, new_quads(coarse.corners, quads, max(cells, default=8))])
        if p.inset_cells > 0 and len(quads) and cells:
            quads = np.concatenate([quads, *(inset_quads(quads, n, p.inset_cells) for n in cells)])
        return np.concatenate([opened, quads]), len(opened)
