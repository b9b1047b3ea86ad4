"""Corners and polarity: lines fitted to a marker's four outer edges, and which side is dark.

OpenCV's contour sits up to half a cell inside fronto-parallel or blurred markers, which a local
corner search cannot undo; the edge-line fit (compiled, :func:`imarker.kernels.edge_lines`) uses
the whole edge and knows which edge it wants. All markers of a frame are refined in one pass.
The fit's rules are one value, :class:`~imarker.kernels.EdgeFit`, built once from the
configuration by :func:`edge_fit`.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..config import RecognitionParams
from ..kernels import EdgeFit, borders_bright, quad_sides
from ..kernels import edge_lines as _edge_lines
from ..types import Detection, ImarkerError

__all__ = ["edge_fit", "own_edges", "stayed_near", "refine_corners_by_edges", "refine_corners_batch", "refine_detections"]

#: the plain fit (gamma 1), the default of the public refiners
_PLAIN = EdgeFit()


def edge_fit(params: RecognitionParams) -> EdgeFit:
    """The edge-line fit's rules from ``params`` (``edge_points`` ... ``edge_outlier_floor_px``;
    ``gamma`` is ``edge_gamma``, for a camera's grey levels: 1 for difference images)."""
    p = params
    return EdgeFit(p.edge_points, p.edge_search_in, p.edge_search_out, p.edge_gamma, p.edge_peak_px, p.edge_peak_floor,
                   p.edge_peak_cells, p.edge_step_px, p.edge_min_step, p.edge_weight_fraction, p.edge_min_points,
                   p.edge_outlier_medians, p.edge_outlier_floor_px)


def quads_ok(c: np.ndarray, min_side: float) -> np.ndarray:
    """(K,) True where a quad is convex, with a mean side >= ``min_side`` and every side >= 3 px."""
    mean_side, shortest, convex = quad_sides(np.asarray(c, np.float64).reshape(-1, 4, 2))
    return (mean_side >= min_side) & (shortest >= 3.0) & convex


def refine_corners_by_edges(
    grey: np.ndarray,
    corners: np.ndarray,
    cell_px: float,
    dark_inside: bool | None = None,
    clockwise: bool = True,
    fit: EdgeFit | None = None,
) -> np.ndarray | None:
    """Corners as intersections of lines fitted to the marker's four outer edges.

    Along each side, ``fit.points`` points are moved to the strongest grey-level step of the
    expected sign along the side's outward normal (dark border to bright quiet zone, or the reverse
    for an inverted marker; within ``-fit.search_in``..``+fit.search_out`` cell; sub-pixel at the
    centroid of the step's gradient, the contiguous samples within ``fit.peak_px`` above
    ``fit.peak_floor`` of its peak, on grey levels linearised as ``(v / 255) ** fit.gamma``: pass
    ``edge_fit(RecognitionParams())`` for camera frames; the default :class:`EdgeFit` is the plain
    fit, gamma 1), a line is fitted to them (one round of outlier rejection), and adjacent lines are
    intersected. Unlike a corner search this uses the whole edge and knows which edge it wants,
    so a quad that a contour placed half a cell inside the border (OpenCV's contours do this on
    fronto-parallel printed markers) is pulled back to the true outline, as AprilTag's quad
    refinement does. ``dark_inside=None`` decides the polarity from the image: the sign whose
    steps are stronger along the four sides (the outline is the only full-length step there).
    :class:`~imarker.recognition.MarkerDetector` runs the same computation on all markers of a
    frame at once.

    Returns the refined (4, 2) float32 corners, or None when an edge could not be found.
    """
    c = np.asarray(corners, dtype=np.float64)
    if c.shape not in ((4, 2), (4, 1, 2)):
        raise ImarkerError(f"corners must be (4, 2), got {c.shape}")
    out, ok = refine_corners_batch(grey, c.reshape(1, 4, 2), cell_px, dark_inside, clockwise, fit)
    return out[0] if ok[0] else None


def refine_corners_batch(
    grey: np.ndarray,
    corners: np.ndarray,
    cell_px: np.ndarray | float,
    dark_inside: np.ndarray | None = None,
    clockwise: np.ndarray | bool = True,
    fit: EdgeFit | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`refine_corners_by_edges` for K quads in one compiled pass (:mod:`imarker.kernels`).

    ``grey`` (H, W) uint8, ``corners`` (K, 4, 2) px, ``cell_px`` (K,) or one value (px per
    marker cell), ``dark_inside`` (K,) bool or None (measured per quad), ``clockwise`` (K,) or
    one bool; ``fit`` the fit's rules (:func:`edge_fit` of the ``RecognitionParams``; default
    :class:`EdgeFit`, gamma 1). Returns ``(refined (K, 4, 2) float32, ok (K,) bool)``;
    where ``ok`` is False no edge was found and the row holds no usable corners. K = 0 gives
    empty arrays.
    """
    if not isinstance(grey, np.ndarray) or grey.ndim != 2:
        raise ImarkerError(f"grey must be a (H, W) array, got {getattr(grey, 'shape', type(grey).__name__)}")
    c = np.asarray(corners, dtype=np.float64)
    if c.ndim != 3 or c.shape[1:] != (4, 2):
        raise ImarkerError(f"corners must be (K, 4, 2), got {c.shape}")
    if fit is not None and not isinstance(fit, EdgeFit):
        raise ImarkerError(f"fit must be an EdgeFit (imarker.recognition.edge_fit(params)), got {type(fit).__name__}")
    k_n = len(c)
    if k_n == 0:
        return np.zeros((0, 4, 2), np.float32), np.zeros(0, bool)
    cell = np.asarray(cell_px, np.float64)
    if cell.shape not in ((), (k_n,)):
        raise ImarkerError(f"cell_px must be one value or one per quad ({k_n}), got shape {cell.shape}")
    if not cell.min() > 0:
        raise ImarkerError("cell_px must be > 0 px")
    cw = clockwise if isinstance(clockwise, (bool, np.bool_)) else np.broadcast_to(np.asarray(clockwise, bool), (k_n,))
    dark = None if dark_inside is None else np.broadcast_to(np.asarray(dark_inside, bool), (k_n,))
    out, ok, _ = _edge_lines(grey, c, cell, cw, dark, fit or _PLAIN)
    return out, ok


def borders_are_bright(image: np.ndarray, corners: np.ndarray, cells: int) -> np.ndarray:
    """(K,) True where a marker's border cells are brighter than the quiet zone just outside: the
    middle of the border ring against a ring half a cell outside, 3 samples per side each
    (:func:`imarker.kernels.borders_bright`, one compiled pass)."""
    return borders_bright(image, np.asarray(corners, np.float64).reshape(-1, 4, 2), cells)


def refine_detections(
    grey: np.ndarray, image: np.ndarray, dets: list[Detection], pre: dict[int, tuple], fit: EdgeFit, cells: int,
    max_shift: float, gamma: float = 1.0,
) -> list[Detection]:
    """Edge-line corners for every detection (from the pass that found it, ``pre``: id(detection)
    -> (edge corners, ok, dark inside), else one batch now); cornerSubPix where an edge fails or
    moved a corner more than ``max_shift`` cells (at least 1.5 px). The polarity is measured once,
    on the outline. ``cells``: the marker's grid with its border (markerSize + 2)."""
    h, w = grey.shape[:2]
    corners = np.stack([d.corners for d in dets]).astype(np.float64)
    cell = quad_sides(corners)[0] / cells
    x0, y0 = (max(0, int(v) - int(cell.max()) - 6) for v in corners.reshape(-1, 2).min(axis=0))
    x1 = min(w, int(corners[..., 0].max()) + int(cell.max()) + 7)
    y1 = min(h, int(corners[..., 1].max()) + int(cell.max()) + 7)
    # the crop around all markers (a view; copied only where a C call needs it contiguous)
    crop = grey[y0:y1, x0:x1]
    offset = np.array([x0, y0], np.float32)
    local = (corners - offset).astype(np.float32)
    edged, ok, dark = _edges_of(crop, local, cell, dets, pre, offset, fit, gamma)
    ok &= stayed_near(edged, local, cell, max_shift)
    half = np.clip(np.rint(0.5 * cell), 2, 10).astype(int)
    refined = np.where(ok[:, None, None], edged, local)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.01)
    if not ok.all():
        crop = np.ascontiguousarray(crop)
    for k in np.flatnonzero(~ok):  # an edge was not found: a local corner search instead
        c = local[k].reshape(-1, 1, 2).copy()
        cv2.cornerSubPix(crop, c, (int(half[k]), int(half[k])), (-1, -1), crit)
        refined[k] = c.reshape(4, 2)
    refined = refined + offset
    # keep the refinement only when it stayed near the detected corner
    moved = np.sqrt(((refined - corners) ** 2).sum(axis=2)).max(axis=1)
    keep = (moved <= np.maximum(1.5 * half, 1.3 * cell)) & quads_ok(refined, 1.0)
    final = np.where(keep[:, None, None], refined, corners).astype(np.float32)
    # polarity: from the edge profiles when they were measured on the detector's own image,
    # else from the border ring against the quiet zone (one vectorised sampling)
    if grey is image and ok.all():
        bright = ~dark
    else:
        bright = borders_are_bright(image, final, cells)
        if grey is image:
            bright = np.where(ok, ~dark, bright)
    return [
        Detection(d.id, np.ascontiguousarray(final[k]), d.dictionary, mirrored=d.mirrored, inverted=bool(bright[k]))
        for k, d in enumerate(dets)
    ]


def _edges_of(
    crop: np.ndarray, local: np.ndarray, cell: np.ndarray, dets: list[Detection], pre: dict[int, tuple], offset: np.ndarray,
    fit: EdgeFit, gamma: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The edge lines of every detection in ``crop``'s px: the ones the finding pass measured
    (``pre``), the others fitted now in one batch (clockwise unless mirrored)."""
    edged = np.empty_like(local)
    ok = np.zeros(len(dets), bool)
    dark = np.zeros(len(dets), bool)
    todo = []
    for k, d in enumerate(dets):
        got = pre.get(id(d))
        if got is None:
            todo.append(k)
        else:
            edged[k], ok[k], dark[k] = got[0] - offset, got[1], got[2]
    if todo:
        clockwise = np.array([not dets[k].mirrored for k in todo])
        e, o, dk = _edge_lines(crop, local[todo], cell[todo], clockwise, None, fit, gamma=gamma)
        edged[todo], ok[todo], dark[todo] = e, o, dk
    return edged, ok, dark


def stayed_near(edged: np.ndarray, corners: np.ndarray, cell: np.ndarray, max_shift: float) -> np.ndarray:
    """(K,) bool: no edge-line corner of ``edged`` (K, 4, 2) moved more than ``max_shift`` cells
    (``cell`` (K,) px; at least 1.5 px) from ``corners``: the rule every edge fit is kept by."""
    return np.abs(edged - corners).max(axis=(1, 2)) <= np.maximum(1.5, max_shift * cell)


def own_edges(
    source: np.ndarray, got: list[tuple[int, np.ndarray]], from_exact: list[bool], fit: EdgeFit | None, cells: int,
    max_shift: float, gamma: float = 1.0, mirrored: list[bool] | None = None,
) -> list[tuple[int, np.ndarray, tuple | None]]:
    """The escalation's decodes as detector items (id, corners, edges or None); those read on an
    own quad (``from_exact``: on the outline already) get their edge lines now with ``fit``
    (searching ``own.edge_search_out`` cells outside: a glowing cut edge just outside would pull
    the full search; None: no edge fit). ``cells``: the marker's grid with its border;
    ``mirrored``: which decodes were read as mirror images (their corners run anticlockwise)."""
    idx = [k for k, e in enumerate(from_exact) if e]
    items: list[tuple[int, np.ndarray, tuple | None]] = [(i, c, None) for i, c in got]
    if not idx or fit is None:
        return items
    q = np.stack([got[k][1] for k in idx]).astype(np.float64)
    cell = quad_sides(q)[0] / cells
    # the decode's corners are in the marker's own order: clockwise unless read mirrored
    turn = np.ones(len(q), bool) if mirrored is None else ~np.asarray(mirrored, bool)[idx]
    edged, ok, dark = _edge_lines(source, q, cell, turn, None, fit, None, gamma)
    ok &= stayed_near(edged, q, cell, max_shift)
    for j, k in enumerate(idx):
        items[k] = (got[k][0], got[k][1], (edged[j], bool(ok[j]), bool(dark[j])))
    return items
