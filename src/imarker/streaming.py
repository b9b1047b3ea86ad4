"""Region-of-interest and scale tracking for streams (where to search the next frame, at what scale).

The ArUco 3 idea (Romero-Ramirez et al., "Speeded up detection of squared fiducial markers",
2018) applied to the whole iMarker path: on video, most of a frame holds no marker, and the
markers seen in one frame are found again a few pixels away in the next. Between full searches
the pipeline therefore reveals, post-processes and decodes only

- padded windows around each tracked marker's corners, predicted with its motion over the last
  frames (full resolution: decoding and corner refinement see the same pixels as a full search),
- the border strip of the image, where new markers enter, at the scale the smallest tracked
  marker allows (ArUco 3's "minimum marker size" in the downscaled image); a marker found there
  is decoded again at full resolution in its own window.

A full-resolution search runs whenever a marker may be missed: no marker tracked, a tracked
marker (predicted wholly inside the image) not found in its window, and every ``full_every``
frames. This module holds the pure geometry (:func:`predict_corners`, :func:`marker_window`,
:func:`merge_windows`, :func:`border_strips`, :func:`choose_scale`) and the small state
(:class:`RoiTracker`) the pipeline consults; the parameters are :class:`~imarker.config.StreamParams`.

Pose tracking (filtering poses over time) is a different concern, see ``tracking.py``.

Example
-------
>>> tracker = RoiTracker(StreamParams(tracking=True))
>>> tracker.plan((768, 1024), index=0).full      # nothing tracked yet: search everything
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from .config import StreamParams
from .kernels import cell_levels
from .recognition import code_errors
from .types import Detection, ImarkerError

__all__ = [
    "Window",
    "SearchPlan",
    "TrackedQuad",
    "predict_corners",
    "marker_window",
    "merge_windows",
    "border_strips",
    "choose_scale",
    "inflow_edges",
    "quad_inside",
    "pack_tiles",
    "marker_code_distance",
    "marker_code_distances",
    "RoiTracker",
]

#: window sizes are rounded up to this many px, so the detector's per-shape objects are reused
_ALIGN = 16
#: a re-identification's window (read, not searched by the detector) is rounded to this many px
_READ_ALIGN = 4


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


@dataclass(frozen=True)
class TrackedQuad:
    """A tracked marker's prediction for this frame: re-identified in ``window`` by refining the
    predicted ``corners`` (full-frame px) and reading its code, without a new detection."""

    id: int
    corners: np.ndarray
    window: Window  #: where the re-identification reads (the edge fit's reach around the prediction)
    inverted: bool
    side: float  #: mean side at the last sighting, px
    #: padding (px) of the window a marker that is not re-identified is detected in: the
    #: prediction's error and the detector's quiet zone must fit (:meth:`search_window`)
    search_margin: float = 0.0

    def search_window(self, shape: tuple[int, ...]) -> Window:
        """The window to detect this marker in when its re-identification fails."""
        return marker_window(self.corners, shape, self.search_margin)


@dataclass(frozen=True)
class SearchPlan:
    """What to search in one frame: everything (``full``), or the ``tracks`` (re-identified in
    their windows), ``windows`` to detect in at full resolution (mirrored tracks) and ``strips``
    (at their own scale) where new markers may enter; ``reason`` says why."""

    full: bool
    tracks: tuple[TrackedQuad, ...] = ()
    windows: tuple[Window, ...] = ()
    strips: tuple[Window, ...] = ()
    reason: str = ""
    #: the tracked markers' mean image motion, px per frame (0, 0 when nothing is tracked)
    flow: tuple[float, float] = (0.0, 0.0)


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


def _side(corners: np.ndarray) -> float:
    d = corners[_NEXT] - corners
    return float(np.sqrt((d * d).sum(axis=1)).mean())


_NEXT = [1, 2, 3, 0]
_STILL = ((0.0, 0.0),) * 4  #: a track's velocity before its second sighting, px per frame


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


def marker_window(corners: np.ndarray, shape: tuple[int, ...], margin_px: float, align: int = _ALIGN) -> Window:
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


def _window(lo, hi, hw: tuple[int, int], margin: float, align: int = _ALIGN) -> Window:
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


def marker_code_distance(
    grey: np.ndarray, corners: np.ndarray, dictionary: cv2.aruco.Dictionary, marker_id: int, cell_px: int = 6
) -> tuple[int, int]:
    """Bit errors between the code read inside ``corners`` and ``marker_id`` in its corner order.

    The quad is read on a grid of ``markerSize + 2`` cells through its homography: each cell's
    centre half is averaged over as many samples per axis as a warp of ``cell_px`` px per cell
    has pixels there (the compiled :func:`~imarker.kernels.cell_levels`). The cell means then
    follow :func:`~imarker.recognition.code_errors`: split halfway between the darkest and
    brightest (a quad with less than 8 grey levels of contrast holds no code:
    ``(markerSize + 2)**2``), the polarity the one that makes most border cells dark (a revealed
    mask, a difference image and a V channel show CSR cells bright or dark), the count the border
    cells of the wrong value and the Hamming distance of the inner bits to ``marker_id`` at
    rotation 0 (OpenCV's ``getDistanceToId``), returned as ``(border_errors, code_errors)``. A
    tracked marker could be re-identified this way, with the acceptance of OpenCV's own decoding,
    instead of being detected again (the pipeline reads its cells once for this and the decode
    confidence: :func:`~imarker.recognition.read_codes`). ``grey`` is (H, W) uint8.
    :func:`marker_code_distances` reads many quads in one call.

    Raises ImarkerError for a non-grey image or bad corners.
    """
    c = _check_corners(corners)
    return tuple(int(v) for v in marker_code_distances(grey, c[None], dictionary, [marker_id], cell_px)[0])


def marker_code_distances(
    grey: np.ndarray, corners: np.ndarray, dictionary: cv2.aruco.Dictionary, marker_ids, cell_px: int = 6
) -> np.ndarray:
    """:func:`marker_code_distance` of K quads (``corners`` (K, 4, 2) px, ``marker_ids`` (K,)) in
    one compiled pass over every quad's cells; returns (K, 2) int ``(border_errors,
    code_errors)`` rows. K = 0 gives a (0, 2) array."""
    if not isinstance(grey, np.ndarray) or grey.dtype != np.uint8 or grey.ndim != 2:
        raise ImarkerError(f"grey must be a (H, W) uint8 array, got {getattr(grey, 'shape', type(grey).__name__)}")
    if cell_px < 4:
        raise ImarkerError(f"cell_px must be >= 4, got {cell_px}")
    q = np.asarray(corners, np.float64)
    ids = [int(i) for i in np.asarray(marker_ids).reshape(-1)]
    if q.ndim != 3 or q.shape[1:] != (4, 2) or not np.all(np.isfinite(q)):
        raise ImarkerError(f"corners must be a finite (K, 4, 2) array, got shape {q.shape}")
    if len(ids) != len(q):
        raise ImarkerError(f"marker_ids must give one id per quad: {len(ids)} ids for {len(q)} quads")
    k_n, n = len(q), int(dictionary.markerSize) + 2
    if k_n == 0:
        return np.zeros((0, 2), np.int64)
    m = int(dictionary.markerSize)
    codes = np.stack([cv2.aruco.Dictionary.getBitsFromByteList(dictionary.bytesList[i : i + 1], m) for i in ids])
    # the centre half of each cell, as many samples per axis as a cell_px warp has pixels there
    cells = cell_levels(grey, q, n, int(cell_px) - 2 * (int(cell_px) // 4), 0.5)[0].reshape(k_n, n, n)
    border, wrong = code_errors(cells, codes)
    return np.stack([border, wrong], axis=1)


@dataclass
class _Track:
    corners: np.ndarray  #: (4, 2) last seen, px
    index: int  #: frame index where last seen
    velocity: np.ndarray = field(default_factory=lambda: np.zeros((4, 2)))  #: px per frame, per corner (4, 2)
    inverted: bool = False
    side: float = 0.0  #: mean side, px
    cells: int = 7  #: cells across the marker (code + border)
    earlier: tuple[np.ndarray, int] | None = None  #: the sighting before the last (corners, index)
    #: ``corners`` and ``velocity`` as plain (x, y) tuples (the planner's arithmetic)
    pts: list[tuple[float, float]] = field(init=False)
    vel: list[tuple[float, float]] = field(init=False)

    def __post_init__(self) -> None:
        self.pts = [tuple(q) for q in np.asarray(self.corners, np.float64).tolist()]
        self.vel = [tuple(q) for q in np.asarray(self.velocity, np.float64).tolist()]


class RoiTracker:
    """Marker windows carried from frame to frame (the only state of the streaming shortcuts).

    Call :meth:`plan` before a frame, then :meth:`update` with what the frame's search found
    (or :meth:`lost` to learn whether a tracked marker went missing inside the image).
    """

    def __init__(self, params: StreamParams | None = None, cells: int = 7, reach_cells: float | None = None) -> None:
        self.params = params or StreamParams()
        if cells < 3:
            raise ImarkerError(f"cells must be >= 3 (code plus border), got {cells}")
        reach = self.params.track_search_out if reach_cells is None else reach_cells
        if not 0 <= reach <= 10:
            raise ImarkerError(f"reach_cells must be in [0, 10] marker cells (default: params.track_search_out), got {reach}")
        self.cells = int(cells)  #: cells across a marker of the dictionary (its window's corner search)
        #: how far outside a marker its re-identification's edge fit reads, in cells
        self.reach_cells = float(reach)
        self.reset()

    def reset(self) -> None:
        self._tracks: dict[tuple[int, bool], _Track] = {}
        self._shape: tuple[int, int] | None = None
        self._last_full: int | None = None
        self._last_index: int | None = None
        self._edge_last: dict[str, int] = {}  #: frame index each border edge was last searched
        self._fail_streak = 0  #: windowed frames in a row that lost a marker
        self._backoff_until = -1  #: frame index before which full searches run directly

    @property
    def tracked(self) -> int:
        """Number of markers being tracked."""
        return len(self._tracks)

    def predicted(self, index: int) -> dict[tuple[int, bool], np.ndarray]:
        """Each track's corners predicted at frame ``index`` (key: id, mirrored)."""
        return {k: predict_corners(t.corners, t.velocity, index - t.index) for k, t in self._tracks.items()}

    def plan(self, shape: tuple[int, ...], index: int) -> SearchPlan:
        """Where to search frame ``index`` of ``shape``."""
        hw = _check_shape(shape)
        p = self.params
        if not p.tracking_on:
            return SearchPlan(True, reason="tracking off")
        if self._shape != hw or (self._last_index is not None and index <= self._last_index):
            self.reset()
            self._shape = hw
        if not self._tracks:
            return SearchPlan(True, reason="nothing tracked")
        if self._last_full is None or index - self._last_full >= p.full_every:
            return SearchPlan(True, reason=f"every {p.full_every} frames")
        if index < self._backoff_until:
            return SearchPlan(True, reason="backing off: markers were lost in the last windowed frames")
        h, w = hw
        keys = list(self._tracks)
        tracks = [self._tracks[k] for k in keys]
        # plain floats: a few tracks of 8 numbers each, where every numpy call on such tiny arrays
        # costs more than its arithmetic (measured: plan 84 -> 30 us for two tracks)
        dts, preds, los, his, peak = [], [], [], [], []
        fx = fy = 0.0
        for t in tracks:
            dt = index - t.index
            (x0, y0), (x1, y1), (x2, y2), (x3, y3) = t.pts
            (a0, b0), (a1, b1), (a2, b2), (a3, b3) = t.vel
            px0, px1, px2, px3 = x0 + a0 * dt, x1 + a1 * dt, x2 + a2 * dt, x3 + a3 * dt
            py0, py1, py2, py3 = y0 + b0 * dt, y1 + b1 * dt, y2 + b2 * dt, y3 + b3 * dt
            dts.append(dt)
            preds.append(((px0, py0), (px1, py1), (px2, py2), (px3, py3)))
            los.append((min(px0, px1, px2, px3), min(py0, py1, py2, py3)))
            his.append((max(px0, px1, px2, px3), max(py0, py1, py2, py3)))
            # the fastest corner of the track, px per frame
            peak.append(max(abs(a0), abs(a1), abs(a2), abs(a3), abs(b0), abs(b1), abs(b2), abs(b3)))
            fx += a0 + a1 + a2 + a3
            fy += b0 + b1 + b2 + b3
        # the markers' mean image motion: where the scene enters, and the temporal windows' alignment
        flow = (fx / (4 * len(tracks)), fy / (4 * len(tracks)))
        wins, quads, sides = [], [], []
        for k, (key, t) in enumerate(zip(keys, tracks)):
            side = t.side
            sides.append(side)
            speed = peak[k] * max(1, dts[k])
            (lx, ly), (hx, hy) = los[k], his[k]
            inside_by = min(lx, ly, w - 1 - hx, h - 1 - hy)
            if inside_by >= p.reidentify_inside_px + p.reidentify_inside_sides * side and not key[1]:
                # re-identified from its prediction: the window holds what the edge fit reads, no
                # more (it reads reach_cells outside the predicted outline, 2 px more for its
                # samples; a window edge nearer than that is a false step: the mosaic's blank gap
                # beyond it). A marker further off than the fit reaches is not re-identified (its
                # correction is held under 0.2 cells + 1 px): it is detected in a window grown by
                # the prediction's error as well (search_margin)
                cell = side / t.cells
                fit = max(min(10.0, max(2.0, round(0.5 * cell))), self.reach_cells * cell + 2.0)
                quads.append(TrackedQuad(key[0], np.array(preds[k]), _window(los[k], his[k], hw, fit, _READ_ALIGN),
                                         t.inverted, side, fit + p.motion_margin * speed + 4.0))
                continue
            margin = p.window_margin * side + p.motion_margin * speed + 4.0
            if hx + margin < 0 or hy + margin < 0 or lx - margin > w or ly - margin > h:
                continue  # left the image: the border strips watch for its return
            if p.drop_outside_px is not None and inside_by < -p.drop_outside_px and not key[1]:
                continue  # cut by the image edge: it cannot be decoded until it comes back whole
            wins.append(_window(los[k], his[k], hw, margin))  # mirrored, or partly outside: detect it
        wins = merge_windows(wins)
        strips: list[Window] = []
        if p.border_sides > 0 and sides:
            # markers enter where the scene comes in: the trailing edges only while the camera pans
            edges = _inflow(flow[0], flow[1], p.still_px) if p.inflow_only else _EDGES
            # the scene's travel into each edge between two of its searches: at most border_every
            # frames of motion, or border_travel of the smallest marker where that allows more frames
            travel = p.border_travel * min(sides)
            width = p.border_sides * max(sides) + max(p.border_every * max(peak), travel)
            inflow = {"top": flow[1], "bottom": -flow[1], "left": flow[0], "right": -flow[0]}
            due = self._due_edges(edges, index, 2 * math.ceil(width) >= min(hw), inflow, travel)
            if due:
                strips = border_strips(hw, width, choose_scale(sides, p.search_side_px, p.min_scale), due)
        return SearchPlan(False, tuple(quads), tuple(wins), tuple(strips), reason="tracked windows",
                          flow=(float(flow[0]), float(flow[1])))

    def _due_edges(self, edges: tuple[str, ...], index: int, whole: bool, inflow: dict[str, float], travel: float) -> tuple[str, ...]:
        """The border edges to search at ``index``: each every ``border_every`` frames, or every
        ``travel // inflow[e]`` frames where the scene enters edge ``e`` at ``inflow[e]`` px per
        frame (above ``still_px``) and that is longer (a slow pan brings in a marker's
        ``travel`` px over many frames). Each edge is on its own grid of frames, the side edges
        one frame after the top and bottom (a diagonal pan's two inflow edges take turns instead
        of falling on the same frame); an edge is searched at once when its interval has passed
        since it was searched (a frame was skipped) or since the last full search (which searched
        every edge). ``whole``: the strips cover the whole image (one search for every edge)."""
        every = self.params.border_every
        still = self.params.still_px
        since_full = self._last_full if self._last_full is not None else index - every
        due = []
        for e in edges:
            last = max(self._edge_last.get(e, since_full), since_full)
            k = every
            if travel > 0 and inflow[e] > still:
                k = max(every, int(travel // inflow[e]))
            if index - last >= k or (index > last and (index + _PHASE[e]) % k == 0):
                due.append(e)
        if whole and due:
            due = list(edges)
        for e in due:
            self._edge_last[e] = index
        return tuple(due)

    def report_lost(self, index: int) -> None:
        """A windowed search at ``index`` lost a marker (a full search followed): while that keeps
        happening (motion too fast or erratic to predict), search whole frames directly for 1, 3,
        7... frames (at most ``full_every``), so an untrackable stream costs little more than
        tracking off."""
        self._fail_streak += 1
        self._backoff_until = index + 1 + min(2**self._fail_streak - 1, self.params.full_every)

    def lost(self, detections: list[Detection], index: int, shape: tuple[int, ...]) -> list[tuple[int, bool]]:
        """Tracked markers predicted wholly inside the image at ``index`` but not in ``detections``."""
        found = {(d.id, d.mirrored) for d in detections}
        hw = _check_shape(shape)
        return [k for k, c in self.predicted(index).items() if k not in found and quad_inside(c, hw, 2.0)]

    def update(self, detections: list[Detection], index: int, full: bool) -> None:
        """Record what frame ``index`` found; a full search replaces the tracks, a windowed one
        updates the markers it found and keeps the others only while their prediction may still be
        in the image (the caller runs a full search when one went missing inside it)."""
        new: dict[tuple[int, bool], _Track] = {}
        for d in detections:
            # plain floats per detection (see plan): 8 numbers each
            key = (d.id, d.mirrored)
            c = np.array(d.corners, np.float64).reshape(4, 2)
            pts = [tuple(q) for q in c.tolist()]
            side = 0.25 * (math.dist(pts[0], pts[1]) + math.dist(pts[1], pts[2]) + math.dist(pts[2], pts[3]) + math.dist(pts[3], pts[0]))
            old = self._tracks.get(key)
            earlier = (old.corners, old.index) if old is not None and index > old.index else None
            vel = _STILL
            if earlier is not None:
                # per-corner velocity over the last two steps: translation, in-plane rotation and
                # scale change alike, and steady where sightings alternate (the temporal mode's
                # difference shows the marker where the CSR reflected: every other frame moves)
                base, base_index = old.earlier if old.earlier is not None else earlier
                dt = float(index - base_index)
                b = base.ravel().tolist()
                step = [((pts[k][0] - b[2 * k]) / dt, (pts[k][1] - b[2 * k + 1]) / dt) for k in range(4)]
                # a jump larger than half the marker's side per frame is a different marker of the same id
                if max(abs(v) for q in step for v in q) < 0.5 * side:
                    vel = step
            new[key] = _Track(c, index, np.array(vel, np.float64), bool(d.inverted), side, self.cells, earlier)
        if not full:
            self._fail_streak = 0
            for key, t in self._tracks.items():
                if key not in new and index - t.index < self.params.full_every:
                    new[key] = t
        self._tracks = new
        if full:
            self._last_full = index
        self._last_index = index
