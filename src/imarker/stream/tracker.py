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
frames. The pure geometry lives in :mod:`imarker.stream.windows`; this module holds the small state
(:class:`RoiTracker`) :class:`~imarker.stream.search.TrackedSearch` consults; the parameters are
:class:`~imarker.config.StreamParams`.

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

import numpy as np

from ..config import StreamParams
from ..types import Detection, ImarkerError
from .windows import (
    _EDGES,
    _PHASE,
    Window,
    _check_shape,
    _inflow,
    _window,
    border_strips,
    choose_scale,
    marker_window,
    merge_windows,
    predict_corners,
    quad_inside,
)

__all__ = ["SearchPlan", "TrackedQuad", "RoiTracker"]

#: a re-identification's window (read, not searched by the detector) is rounded to this many px
_READ_ALIGN = 4
_STILL = ((0.0, 0.0),) * 4  #: a track's velocity before its second sighting, px per frame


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
    #: a full search runs the own quad search too (``recognition.candidates``); after ``stream.own_every``
    #: frames with nothing tracked, on every ``own_every``-th frame only
    own: bool = True


@dataclass
class _Track:
    corners: np.ndarray  #: (4, 2) last seen, px
    index: int  #: frame index where last seen
    velocity: np.ndarray = field(default_factory=lambda: np.zeros((4, 2)))  #: px per frame, per corner (4, 2)
    inverted: bool = False
    side: float = 0.0  #: mean side, px
    cells: int = 7  #: cells across the marker (code + border)
    earlier: tuple[np.ndarray, int] | None = None  #: the sighting before the last (corners, index)
    #: ``corners`` and ``velocity`` as plain (x, y) tuples (the planner's arithmetic); derived
    #: from them when not given
    pts: list[tuple[float, float]] | None = None
    vel: list[tuple[float, float]] | None = None

    def __post_init__(self) -> None:
        if self.pts is None:
            self.pts = [tuple(q) for q in np.asarray(self.corners, np.float64).tolist()]
        if self.vel is None:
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
        self._empty_since: int | None = None  #: first frame index of the current run with nothing tracked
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
            # the own quad search on the first own_every frames with nothing tracked, then on every
            # own_every-th: a stream without markers pays a fraction of it
            if self._empty_since is None:
                self._empty_since = index
            quiet = index - self._empty_since
            return SearchPlan(True, reason="nothing tracked", own=quiet < p.own_every or quiet % p.own_every == 0)
        self._empty_since = None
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
            new[key] = _Track(c, index, np.array(vel, np.float64), bool(d.inverted), side, self.cells, earlier, pts,
                              [tuple(v) for v in vel])
        if not full:
            self._fail_streak = 0
            for key, t in self._tracks.items():
                if key not in new and index - t.index < self.params.full_every:
                    new[key] = t
        self._tracks = new
        if full:
            self._last_full = index
        self._last_index = index
