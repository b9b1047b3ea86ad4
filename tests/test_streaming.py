"""imarker.stream: ROI/scale geometry, the tracker, and the pipeline with stream.tracking on."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from imarker.config import PipelineConfig, StreamParams, with_overrides
from imarker.pipeline import Pipeline
from imarker.sim import make_scene
from imarker.sim.panning import panning_offsets, render_panning
from imarker.stream import (
    RoiTracker,
    Window,
    border_strips,
    choose_scale,
    marker_window,
    merge_windows,
    pack_tiles,
    predict_corners,
    quad_inside,
)
from imarker.sources.base import Source
from imarker.sources.capture import ThreadedCapture
from imarker.types import Detection, Frame, ImarkerError

from scenes import code_image, printed_scene

SQUARE = np.array([[100.0, 100.0], [140.0, 100.0], [140.0, 140.0], [100.0, 140.0]])
REAL_PRINTED = Path(__file__).resolve().parents[2] / "shared" / "real-printed"


# ----------------------------------------------------------------------------- pure geometry
def test_predict_corners_moves_by_velocity_times_frames():
    out = predict_corners(SQUARE, np.array([3.0, -1.0]), 2)
    np.testing.assert_allclose(out, SQUARE + [6.0, -2.0])
    per_corner = predict_corners(SQUARE, np.ones((4, 2)), 0.5)
    np.testing.assert_allclose(per_corner, SQUARE + 0.5)


def test_predict_corners_rejects_bad_shapes():
    with pytest.raises(ImarkerError, match="corners must be a finite"):
        predict_corners(np.zeros((3, 2)), np.zeros(2))
    with pytest.raises(ImarkerError, match="velocity must be"):
        predict_corners(SQUARE, np.zeros(3))


def test_marker_window_pads_aligns_and_stays_inside():
    w = marker_window(SQUARE, (480, 640), 20)
    assert (w.x0, w.y0, w.x1, w.y1) == (72, 72, 168, 168)  # 41 + 40 px -> 96 (multiple of 16)
    assert w.x0 <= 80 and w.x1 >= 161
    # at the image edge the window is shifted, not cut: same size
    edge = marker_window(SQUARE - 95, (480, 640), 20)
    assert (edge.x0, edge.y0) == (0, 0) and edge.width == w.width and edge.height == w.height
    with pytest.raises(ImarkerError, match="margin_px"):
        marker_window(SQUARE, (480, 640), -1)


def test_merge_windows_joins_overlaps_and_keeps_disjoint():
    a, b, c = Window(0, 0, 50, 50), Window(40, 40, 90, 90), Window(200, 200, 220, 220)
    out = merge_windows([a, b, c])
    assert Window(0, 0, 90, 90) in out and c in out and len(out) == 2
    assert merge_windows([]) == []


def test_inflow_edges_follow_the_image_motion():
    from imarker.stream import inflow_edges

    assert inflow_edges(np.array([3.0, 1.0])) == ("top", "left")
    assert inflow_edges(np.array([-3.0, 0.0])) == ("top", "bottom", "right")
    assert inflow_edges(np.zeros(2)) == ("top", "bottom", "left", "right")
    assert [w.x0 for w in border_strips((480, 640), 50, 1.0, ("left",))] == [0]
    assert border_strips((480, 640), 50, 1.0, ("left", "top"))[1].y0 == 0  # the side strip runs to the corner
    with pytest.raises(ImarkerError, match="velocity"):
        inflow_edges(np.zeros(3))
    with pytest.raises(ImarkerError, match="edges must be"):
        border_strips((480, 640), 50, 1.0, ("middle",))


def test_border_strips_cover_the_border_and_hold_corner_markers_whole():
    strips = border_strips((480, 640), 50, 0.5)
    assert len(strips) == 4 and all(s.scale == 0.5 for s in strips)
    cover = np.zeros((480, 640), np.uint8)
    for s in strips:
        cover[s.y0 : s.y1, s.x0 : s.x1] += 1
    ring = np.ones((480, 640), bool)
    ring[50:430, 50:590] = False
    assert (cover[ring] >= 1).all() and (cover[~ring] == 0).all()
    # a marker entering near a corner (straddling the top strip's lower edge) fits in the left strip
    assert any(s.x0 <= 2 and s.x1 >= 46 and s.y0 <= 30 and s.y1 >= 74 for s in strips)
    assert border_strips((480, 640), 0) == []
    assert border_strips((480, 640), 300) == [Window(0, 0, 640, 480, 1.0)]
    with pytest.raises(ImarkerError, match="scale"):
        border_strips((480, 640), 10, 0.0)


def test_choose_scale_keeps_the_smallest_marker_above_the_target():
    assert choose_scale([120.0, 200.0], 40.0, 0.25) == 0.5  # 120 px -> 60 px >= 40
    assert choose_scale([170.0], 40.0, 0.25) == 0.25  # 42.5 px
    assert choose_scale([170.0], 40.0, 0.5) == 0.5  # floor
    assert choose_scale([30.0], 40.0, 0.25) == 1.0  # small markers: no downscaling
    assert choose_scale([], 40.0, 0.25) == 1.0
    with pytest.raises(ImarkerError, match="target_side_px"):
        choose_scale([100.0], 0.0, 0.25)


def test_pack_tiles_places_rectangles_apart_inside_the_mosaic():
    sizes = [(100, 50), (100, 80), (300, 20), (64, 64)]
    pos, (w, h) = pack_tiles(sizes, 256, gap=4)
    boxes = [(x, y, x + sw, y + sh) for (x, y), (sw, sh) in zip(pos, sizes)]
    for i, a in enumerate(boxes):
        assert a[0] >= 4 and a[1] >= 4 and a[2] <= w and a[3] <= h
        for b in boxes[i + 1 :]:
            assert a[2] + 4 <= b[0] or b[2] + 4 <= a[0] or a[3] + 4 <= b[1] or b[3] + 4 <= a[1]
    assert pack_tiles([], 100) == ([], (0, 0))
    with pytest.raises(ImarkerError, match="tile sizes"):
        pack_tiles([(0, 5)], 100)


def test_quad_inside_with_margin():
    assert quad_inside(SQUARE, (480, 640), 5)
    assert not quad_inside(SQUARE - 98, (480, 640), 5)
    with pytest.raises(ImarkerError, match="shape"):
        quad_inside(SQUARE, (4, 4))


def _code_frame(marker_id: int, inverted: bool = False) -> tuple[np.ndarray, np.ndarray]:
    code, side, q = code_image("DICT_ARUCO_ORIGINAL", marker_id, cells_px=12)
    img = code if not inverted else 255 - code
    canvas = np.full((200, 200), 30 if inverted else 225, np.uint8)
    canvas[40 : 40 + img.shape[0], 40 : 40 + img.shape[1]] = img
    c = np.array([[40 + q, 40 + q], [40 + q + side, 40 + q], [40 + q + side, 40 + q + side], [40 + q, 40 + q + side]], float) - 0.5
    return canvas, c


def test_the_one_code_read_reads_the_tracked_id_in_either_polarity():
    # tracked markers are confirmed by recognition.read_codes (the one code reader)
    from imarker.recognition import read_codes

    for inverted in (False, True):
        img, c = _code_frame(7, inverted)
        quads = np.stack([c, c, np.roll(c, 1, axis=0)])
        read = read_codes(img, quads, "DICT_ARUCO_ORIGINAL", [7, 8, 7])
        assert (read.border_errors[0], read.code_errors[0]) == (0, 0)
        assert read.code_errors[1] >= 1  # another id differs in its bits
        assert read.code_errors[2] >= 1  # wrong rotation
    flat = np.full((200, 200), 128, np.uint8)
    assert read_codes(flat, c[None], "DICT_ARUCO_ORIGINAL", [7]).code_errors[0] >= 1
    with pytest.raises(ImarkerError, match="grey must be"):
        read_codes(np.zeros((20, 20, 3), np.uint8), c[None], "DICT_ARUCO_ORIGINAL", [7])


def test_roi_tracker_plans_full_then_windows_then_full_every_n():
    tracker = RoiTracker(StreamParams(tracking=True, full_every=3, border_every=1))
    assert tracker.plan((480, 640), 0).full
    det = Detection(7, SQUARE.astype(np.float32), "DICT_ARUCO_ORIGINAL")
    tracker.update([det], 0, full=True)
    moved = Detection(7, (SQUARE + [4.0, 0.0]).astype(np.float32), "DICT_ARUCO_ORIGINAL")
    plan = tracker.plan((480, 640), 1)
    assert not plan.full and len(plan.tracks) == 1
    assert plan.strips  # the border is watched for entering markers
    tracker.update([moved], 1, full=False)
    plan = tracker.plan((480, 640), 2)
    np.testing.assert_allclose(plan.tracks[0].corners, SQUARE + [8.0, 0.0])  # constant velocity
    w = plan.tracks[0].window
    assert w.x0 <= 108 and w.x1 >= 149 and w.y0 <= 100 and w.y1 >= 141
    # moving right: new content enters on the left (and top/bottom, no vertical motion), not the right
    assert len(plan.strips) == 3 and not any(w.x0 > 0 and w.x1 == 640 and w.height == 480 for w in plan.strips)
    assert tracker.plan((480, 640), 3).full  # every 3 frames
    assert RoiTracker(StreamParams()).plan((480, 640), 5).reason == "tracking off"


def _edges_of(plan, shape=(480, 640)) -> set[str]:
    h, w = shape
    out = set()
    for s in plan.strips:
        out |= {"top"} if (s.y0 == 0 and s.width == w and s.height < h) else set()
        out |= {"bottom"} if (s.y1 == h and s.y0 > 0 and s.width == w) else set()
        out |= {"left"} if (s.x0 == 0 and s.height == h and s.width < w) else set()
        out |= {"right"} if (s.x1 == w and s.x0 > 0 and s.height == h) else set()
    return out


@pytest.mark.parametrize("every", [1, 2, 3])
def test_each_inflow_edge_is_searched_every_border_every_frames_and_two_edges_take_turns(every):
    tracker = RoiTracker(StreamParams(tracking=True, full_every=50, border_every=every, border_travel=0.0))
    step = np.array([3.0, 2.0])  # moving right and down: content enters on the left and at the top
    assert tracker.plan((480, 640), 0).full
    tracker.update([Detection(7, SQUARE.astype(np.float32), "DICT_ARUCO_ORIGINAL")], 0, full=True)
    searched: dict[str, list[int]] = {"top": [], "left": []}
    per_frame = []
    for i in range(1, 13):
        plan = tracker.plan((480, 640), i)
        assert not plan.full
        edges = _edges_of(plan)
        if i > 1:  # (at frame 1 no motion is known yet: all four edges are inflow edges)
            assert edges <= {"top", "left"}  # never the edges the scene leaves through
        for e in edges & {"top", "left"}:
            searched[e].append(i)
        per_frame.append(len(edges))
        tracker.update([Detection(7, (SQUARE + step * i).astype(np.float32), "DICT_ARUCO_ORIGINAL")], i, full=False)
    for e, frames in searched.items():
        gaps = np.diff([0] + frames)  # the full search at frame 0 searched every edge
        assert gaps.max() <= every, (e, frames)
    if every == 2:
        assert per_frame[1:] == [1] * 11  # after the first frame, one edge per frame: the two alternate
    if every == 1:
        assert per_frame[1:] == [2] * 11


@pytest.mark.parametrize("travel", [0.0, 0.1, 0.3])
def test_a_slow_pans_inflow_edge_is_searched_once_the_scene_moved_border_travel_into_it(travel):
    # a 104 px marker, the scene entering on the left at 3 px/frame and at the top at 1 px/frame
    side = 104.0
    big = np.array([[300.0, 200.0], [300.0 + side, 200.0], [300.0 + side, 200.0 + side], [300.0, 200.0 + side]])
    step = np.array([3.0, 1.0])
    tracker = RoiTracker(StreamParams(tracking=True, full_every=100, border_every=2, border_travel=travel))
    assert tracker.plan((768, 1024), 0).full
    tracker.update([Detection(7, big.astype(np.float32), "DICT_ARUCO_ORIGINAL")], 0, full=True)
    searched: dict[str, list[int]] = {"top": [], "left": []}
    widths = set()
    for i in range(1, 100):
        plan = tracker.plan((768, 1024), i)
        for e in _edges_of(plan, (768, 1024)) & {"top", "left"}:
            searched[e].append(i)
        widths |= {min(s.width, s.height) for s in plan.strips}
        tracker.update([Detection(7, (big + step * i).astype(np.float32), "DICT_ARUCO_ORIGINAL")], i, full=False)
    for e, v in (("left", 3.0), ("top", 1.0)):
        every = max(2, int(travel * side // v))  # frames between two searches of the edge
        gaps = np.diff(searched[e][1:])  # (frames 1-2 have no steady motion yet)
        assert gaps.max() == every, (e, searched[e])
        assert np.median(gaps) == every
        # the scene moves at most border_travel of the marker into the edge between two searches
        assert (every - 1) * v <= max(2 * v, travel * side)
    # the strip holds a marker that moved in that far: border_sides of it plus the travel
    assert max(widths) >= 1.2 * side + max(2 * 3.0, travel * side)


def test_stream_params_validate_their_ranges():
    with pytest.raises(ImarkerError, match="stream.full_every"):
        with_overrides(PipelineConfig(), {"stream.full_every": 0})
    assert with_overrides(PipelineConfig(), {"stream.tracking": True}).stream.tracking


# ----------------------------------------------------------------------------- simulator pans
def test_panning_offsets_and_truth_follow_the_velocity():
    np.testing.assert_array_equal(panning_offsets(3, (2.0, -1.0), (10, 10)), [[10, 10], [12, 9], [14, 8]])
    scene = make_scene("printed", "visible", width=360, height=260, distance=0.5, markers=1)
    frames = list(render_panning(scene, 5, (320, 240), (4.0, 2.0), rng=0, realisations=2))
    assert frames[0].image.shape[:2] == (240, 320)
    c0, c4 = frames[0].truth.markers[0].corners, frames[4].truth.markers[0].corners
    np.testing.assert_allclose(c4 - c0, np.tile([16.0, 8.0], (4, 1)), atol=1e-9)
    with pytest.raises(ImarkerError, match="does not fit"):
        list(render_panning(scene, 50, (320, 240), (4.0, 2.0)))


# ----------------------------------------------------------------------------- pipeline
def _printed_pan(n: int, step_m: float = 0.004) -> tuple[list[Frame], list[np.ndarray]]:
    frames, truth = [], []
    for k in range(n):
        img, t = printed_scene(marker_id=7, distance=0.5, offset=(-0.05 + step_m * k, 0.01), seed=k)
        frames.append(Frame(img, index=k))
        truth.append(t.corners)
    return frames, truth


def _run(pipe: Pipeline, frames: list[Frame]):
    return [pipe.process(f) for f in frames]


def test_tracking_finds_what_the_full_search_finds_with_no_worse_corners():
    frames, truth = _printed_pan(14)
    cfg = PipelineConfig(mode="printed")
    full = _run(Pipeline(cfg), frames)
    tracked = _run(Pipeline(with_overrides(cfg, {"stream.tracking": True, "stream.full_every": 10})), frames)
    searches = [r.info["stream"]["search"] for r in tracked]
    assert searches.count("windows") >= 10  # most frames searched only near the marker
    assert max(r.info["stream"]["searched_fraction"] for r in tracked if r.info["stream"]["search"] == "windows") < 0.7
    err = {"full": [], "tracked": []}
    for name, results in (("full", full), ("tracked", tracked)):
        for r, c in zip(results, truth):
            ids = {d.id: d.corners for d in r.detections}
            assert set(ids) == {7}, f"{name} frame {r.index}: {sorted(ids)}"
            err[name].append(float(np.linalg.norm(ids[7] - c, axis=1).mean()))
    assert np.mean(err["tracked"]) <= np.mean(err["full"]) + 0.05
    # markers re-found in windows carry the same decode confidence a full search reports
    for r in tracked:
        for d in r.detections:
            assert d.hamming == 0 and d.margin > 0.5, (r.info["stream"]["search"], d.hamming, d.margin)


def test_a_lost_marker_triggers_a_full_search_on_the_same_frame():
    frames, _ = _printed_pan(4)
    blank = Frame(np.full_like(frames[3].image, 150), index=3)
    pipe = Pipeline(PipelineConfig(mode="printed", stream=StreamParams(tracking=True)))
    for f in frames[:3]:
        pipe.process(f)
    r = pipe.process(blank)
    assert r.detections == [] and r.info["stream"]["search"] == "full" and r.info["stream"]["reason"] == "lost 7"
    # nothing tracked any more: the next frame is searched whole
    assert pipe.process(Frame(frames[0].image, index=4)).info["stream"]["reason"] == "nothing tracked"


def test_tracking_keeps_images_of_the_searched_windows():
    frames, _ = _printed_pan(3)
    pipe = Pipeline(PipelineConfig(mode="printed", stream=StreamParams(tracking=True)), keep_images=True)
    results = _run(pipe, frames)
    assert all(r.revealed is not None and r.revealed.shape == frames[0].image.shape[:2] for r in results)


def test_tracking_on_a_simulated_masking_pan_with_a_marker_entering():
    scene = make_scene("static", "visible", width=560, height=300, distance=0.5, markers=2, spacing=3.0)
    k = scene.camera.intrinsics().matrix * [[0.7], [0.7], [1.0]]  # a longer lens: ~70 px markers
    cam = dataclasses.replace(scene.camera, matrix=tuple(tuple(float(v) for v in row) for row in k))
    scene = scene.replace(camera=cam)
    frames = list(render_panning(scene, 24, (400, 300), (6.0, 0.0), rng=1, realisations=2))
    cfg = PipelineConfig(mode="masking")
    full = _run(Pipeline(cfg), [Frame(r.image, index=i) for i, r in enumerate(frames)])
    tracked = _run(Pipeline(with_overrides(cfg, {"stream.tracking": True})), [Frame(r.image, index=i) for i, r in enumerate(frames)])
    hits = {"full": 0, "tracked": 0}
    total = 0
    for i, r in enumerate(frames):
        ids = {m.id for m in r.truth.markers}
        total += len(ids)
        hits["full"] += len(ids & {d.id for d in full[i].detections})
        hits["tracked"] += len(ids & {d.id for d in tracked[i].detections})
        assert {d.id for d in tracked[i].detections} <= {m.id for m in scene.markers}  # no false positive
    assert total > 20 and hits["full"] >= 0.9 * total
    # the full search's own quad search reads marker 10 on frame 4, 1.8 px inside the image's edge
    # (no quiet zone on that side); the border strip's contour search needs the closed outline and
    # finds it one frame later: an entering marker's latency, not a lost one
    late = [i for i, (f, t) in enumerate(zip(full, tracked)) if {d.id for d in f.detections} - {d.id for d in t.detections}]
    assert hits["tracked"] >= hits["full"] - 1 and late in ([], [4])
    assert all({d.id for d in full[i].detections} <= {d.id for d in tracked[i + 1].detections} for i in late)
    assert sum(r.info["stream"]["search"] == "windows" for r in tracked) >= 12


@pytest.mark.skipif(not REAL_PRINTED.is_dir(), reason="../shared/real-printed is absent")
def test_tracking_on_real_rotation_photos_matches_the_full_search():
    files = sorted((REAL_PRINTED / "pupil-rotation").glob("test_image_rotation_*.png"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    frames = [Frame(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), index=i) for i, p in enumerate(files)]
    cfg = PipelineConfig(mode="printed", marker={"dictionary": "DICT_APRILTAG_36H11"})
    full = _run(Pipeline(cfg), frames)
    tracked = _run(Pipeline(with_overrides(cfg, {"stream.tracking": True})), frames)
    n_full = sum(len(r.detections) for r in full)
    assert n_full >= 12
    assert sum(len(r.detections) for r in tracked) >= n_full
    for a, b in zip(full, tracked):
        for d in a.detections:
            twin = next(x for x in b.detections if x.id == d.id)
            assert float(np.abs(twin.corners - d.corners).max()) < 1.5


# ----------------------------------------------------------------------------- reader thread
class _ListSource(Source):
    """Frames from a list, then (optionally) an error: an offline source read in a thread."""

    def __init__(self, frames, error: str | None = None) -> None:
        super().__init__("list")
        self._items, self._error = list(frames), error

    @property
    def length(self):
        return len(self._items)

    def _frames(self):
        yield from self._items
        if self._error:
            raise ImarkerError(self._error)


def test_threaded_capture_never_dropping_keeps_order_and_reraises_source_errors():
    frames = [Frame(np.full((16, 16), k, np.uint8), index=k) for k in range(7)]
    with ThreadedCapture(_ListSource(frames), queue_size=2, drop="never") as cap:
        assert [f.index for f in cap] == list(range(7))
        assert cap.stats.dropped == 0
    got = []
    with pytest.raises(ImarkerError, match="camera unplugged"):
        for f in ThreadedCapture(_ListSource(frames[:2], "camera unplugged"), queue_size=1, drop="never"):
            got.append(f.index)
    assert got == [0, 1]
    with pytest.raises(ImarkerError, match="queue_size must be"):
        ThreadedCapture(_ListSource(frames), queue_size=0, drop="never")


def test_pipeline_run_on_a_threaded_source_gives_the_same_results():
    frames, _ = _printed_pan(4)
    cfg = PipelineConfig(mode="printed")
    plain = [[d.id for d in r.detections] for r in Pipeline(cfg).run(frames)]
    with ThreadedCapture(_ListSource(frames), queue_size=2, drop="never") as cap:
        ahead = [[d.id for d in r.detections] for r in Pipeline(cfg).run(cap)]
    assert plain == ahead == [[7]] * 4
    cap = ThreadedCapture(_ListSource(frames), queue_size=2, drop="never")
    assert len(list(Pipeline(cfg).run(cap, max_frames=2))) == 2
    cap.close()  # stops the reader thread early
    assert not cap._thread.is_alive()


def test_tracker_backs_off_while_markers_keep_being_lost():
    tracker = RoiTracker(StreamParams(tracking=True, full_every=10))
    det = Detection(7, SQUARE.astype(np.float32), "DICT_ARUCO_ORIGINAL")
    assert tracker.plan((480, 640), 0).full
    tracker.update([det], 0, full=True)
    assert not tracker.plan((480, 640), 1).full
    tracker.report_lost(1)  # first loss: one frame searched whole directly
    tracker.update([det], 1, full=True)
    assert tracker.plan((480, 640), 2).reason.startswith("backing off")
    assert not tracker.plan((480, 640), 3).full
    tracker.report_lost(3)  # second loss in a row: three frames
    tracker.update([det], 3, full=True)
    assert [tracker.plan((480, 640), i).full for i in (4, 5, 6, 7)] == [True, True, True, False]


# ----------------------------------------------------------------------------- batched calls, windowed reveals
def _pan(mode: str, n: int, size=(480, 360), velocity=(3.0, 1.0), markers: int = 3):
    """A small moving-camera sequence of ``mode`` (as benchmarks/frames.py render_moving, smaller):
    frames, per-frame truth {id: corners} and the pipeline config (spatial: its known rig)."""
    from imarker.rig import RigCalibration
    from imarker.sim import pair_homography

    setup, variant = {"masking": ("static", "visible"), "temporal": ("dynamic", "visible"),
                      "spatial": ("dual", "visible"), "printed": ("printed", "visible")}[mode]
    w, h = size
    big_w, big_h = w + int(abs(velocity[0]) * n) + 2, h + int(abs(velocity[1]) * n) + 2
    scene = make_scene(setup, variant, width=big_w, height=big_h, distance=0.5, size=0.05, markers=markers, spacing=3.0)
    fx = scene.camera.intrinsics().matrix[0, 0] * w / big_w * 1.6
    cam = dataclasses.replace(scene.camera, matrix=((fx, 0.0, (big_w - 1) / 2), (0.0, fx, (big_h - 1) / 2), (0.0, 0.0, 1.0)))
    scene = scene.replace(camera=cam)
    frames, truth = [], []
    for k, r in enumerate(render_panning(scene, n, size, velocity, rng=0, realisations=2)):
        frames.append(Frame(r.image, index=k, timestamp=k / 30.0, second=r.second, polarization=r.truth.polarization))
        truth.append({m.id: m.corners for m in r.truth.markers})
    rig = None
    if mode == "spatial":
        small = make_scene(setup, variant, width=w, height=h, distance=0.5, size=0.05)
        rig = RigCalibration(pair_homography(small.setup, w), (w, h), (w, h), mirrored=True)
    return frames, truth, rig


def test_refine_corners_batch_equals_the_one_marker_fit_and_checks_its_input():
    from imarker.recognition import refine_corners_batch, refine_corners_by_edges

    img, t = printed_scene(marker_id=7, distance=0.5, offset=(0.0, 0.0), seed=3)
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
    c = t.corners.astype(np.float64)
    cell = float(np.linalg.norm(c[1] - c[0])) / 7
    starts = np.stack([c + 1.0, c - [1.0, 0.5], c])
    out, ok = refine_corners_batch(grey, starts, cell)
    assert ok.all()
    for k in range(3):
        np.testing.assert_allclose(out[k], refine_corners_by_edges(grey, starts[k], cell), atol=1e-4)
        assert float(np.linalg.norm(out[k] - c, axis=1).max()) < 0.6  # back on the true outline
    empty, ok0 = refine_corners_batch(grey, np.zeros((0, 4, 2)), cell)
    assert empty.shape == (0, 4, 2) and ok0.shape == (0,)
    with pytest.raises(ImarkerError, match="corners must be"):
        refine_corners_batch(grey, c, cell)
    with pytest.raises(ImarkerError, match="cell_px"):
        refine_corners_batch(grey, starts, 0.0)


def test_reidentify_quads_equals_the_edge_fit_the_shift_check_and_the_cell_read():
    from imarker.config import RecognitionParams
    from dataclasses import replace

    from imarker.recognition import edge_fit, read_codes, refine_corners_batch, reidentify_quads

    rp = RecognitionParams()
    rng = np.random.default_rng(4)
    # two 47 px markers side by side, 65 px apart
    img, t = printed_scene(marker_id=7, distance=0.5, size=0.05, offset=(-0.06, 0.0), seed=3)
    other, t2 = printed_scene(marker_id=12, distance=0.5, size=0.05, offset=(0.06, 0.0), seed=4)
    grey = cv2.cvtColor(np.minimum(img, other), cv2.COLOR_BGR2GRAY)
    truth = np.stack([t.corners, t2.corners]).astype(np.float64)
    cell = np.linalg.norm(truth[:, 1] - truth[:, 0], axis=1) / 7
    agree = rejected = 0
    for noise in (0.0, 0.5, 1.5, 4.0):
        pred = truth + rng.normal(0.0, noise, truth.shape)
        got = reidentify_quads(grey, pred, cell, "DICT_ARUCO_ORIGINAL", [7, 12], rp, search_out=0.5)
        e, ok = refine_corners_batch(grey, pred, cell, None, True, replace(edge_fit(rp), search_out=0.5))
        ok &= np.abs(e.astype(np.float64) - pred).max(axis=(1, 2)) <= 0.2 * cell + 1.0
        np.testing.assert_array_equal(got.ok, ok)
        np.testing.assert_array_equal(got.corners[ok], e[ok])
        rejected += int((~ok).sum())
        if ok.any():
            r = read_codes(grey, e[ok].astype(np.float64), "DICT_ARUCO_ORIGINAL", np.array([7, 12])[ok], rp)
            for name in r._fields:
                np.testing.assert_array_equal(getattr(got.read, name)[ok], getattr(r, name))
            agree += int(ok.sum())
        assert (got.read.hamming[~ok] == -1).all()
    assert agree >= 4 and rejected >= 1  # the exact and near predictions confirmed, a far one refused
    exact = reidentify_quads(grey, truth, cell, "DICT_ARUCO_ORIGINAL", [7, 12], rp)
    assert exact.ok.all() and (exact.read.code_errors == 0).all() and (exact.read.border_errors == 0).all()
    assert reidentify_quads(grey, np.zeros((0, 4, 2)), 1.0, "DICT_ARUCO_ORIGINAL", []).ok.shape == (0,)


def test_reidentify_quads_names_bad_input():
    from imarker.recognition import reidentify_quads

    grey = np.zeros((50, 50), np.uint8)
    quad = np.array([[[10.0, 10.0], [30.0, 10.0], [30.0, 30.0], [10.0, 30.0]]])
    with pytest.raises(ImarkerError, match=r"grey must be a non-empty \(H, W\) uint8"):
        reidentify_quads(np.zeros((50, 50, 3), np.uint8), quad, 3.0, "DICT_ARUCO_ORIGINAL", [1])
    with pytest.raises(ImarkerError, match=r"predicted must be \(K, 4, 2\)"):
        reidentify_quads(grey, quad[0], 3.0, "DICT_ARUCO_ORIGINAL", [1])
    with pytest.raises(ImarkerError, match="cell_px must be one positive value"):
        reidentify_quads(grey, quad, 0.0, "DICT_ARUCO_ORIGINAL", [1])
    with pytest.raises(ImarkerError, match="one id per quad"):
        reidentify_quads(grey, quad, 3.0, "DICT_ARUCO_ORIGINAL", [1, 2])
    with pytest.raises(ImarkerError, match="marker id 5000 is not in"):
        reidentify_quads(grey, quad, 3.0, "DICT_ARUCO_ORIGINAL", [5000])
    with pytest.raises(ImarkerError, match="must be finite"):
        reidentify_quads(grey, quad * np.nan, 3.0, "DICT_ARUCO_ORIGINAL", [1])
    with pytest.raises(ImarkerError, match="max_shift_px must be one value >= 0"):
        reidentify_quads(grey, quad, 3.0, "DICT_ARUCO_ORIGINAL", [1], max_shift_px=-1.0)


@pytest.mark.parametrize("mode", ["temporal", "spatial"])
def test_windowed_reveal_equals_the_whole_frame_reveal_in_each_window(mode):
    from imarker.reveal import make_revealer

    frames, _, rig = _pan(mode, 6)
    cfg = PipelineConfig(mode=mode)
    whole, windowed = make_revealer(cfg, rig), make_revealer(cfg, rig)
    regions = [(0, 0, 480, 360), (32, 16, 160, 144), (400, 300, 480, 360)]
    compared = 0
    for f in frames:
        a = whole.process(whole.preprocess(f))
        b = windowed.process_windowed(windowed.preprocess(f))
        assert (a.image is None) == (b.crop is None and b.image is None)
        assert a.skipped == b.skipped
        if a.image is None:
            continue
        img = a.image if b.crop is None else None
        for x0, y0, x1, y1 in regions:
            got = img[y0:y1, x0:x1] if img is not None else b.crop(x0, y0, x1, y1)
            # warps of the whole frame and of a window round the same samples alike (within a grey level)
            assert int(np.abs(got.astype(int) - a.image[y0:y1, x0:x1]).max()) <= 1
            compared += 1
    assert compared >= 6


def test_masking_crop_reveal_keeps_the_whole_frame_bound():
    from imarker.reveal import ColorRevealer

    from imarker.config import MaskingParams

    frames, _, _ = _pan("masking", 1)
    rev = ColorRevealer(MaskingParams(coarse_tile=0))  # every pixel tested (a crop's tiles lie elsewhere)
    whole = rev.process(rev.preprocess(frames[0]))
    crop = Frame(np.ascontiguousarray(frames[0].image[40:200, 60:300]), index=1)
    out = rev.process_crop(rev.preprocess(crop))
    np.testing.assert_array_equal(out.image, whole.image[40:200, 60:300])


def _score(results, truth):
    hits, total, err = 0, 0, []
    for r, t in zip(results, truth):
        got = {d.id: d.corners for d in r.detections}
        assert set(got) <= set().union(*truth), f"frame {r.index}: a false id in {sorted(got)}"
        for i, c in t.items():
            total += 1
            if i in got:
                hits += 1
                err.append(float(np.linalg.norm(got[i] - c, axis=1).mean()))
    return hits, total, float(np.mean(err))


@pytest.mark.parametrize("mode, overrides", [
    ("temporal", {"stream.window_reveal": True}),
    ("temporal", {"stream.window_reveal": True, "stream.window_motion": "ecc"}),
    ("spatial", {"stream.window_reveal": True}),
    ("masking", {"stream.turn_strips": True}),
])
def test_windowed_tracking_finds_what_the_full_search_finds(mode, overrides):
    frames, truth, rig = _pan(mode, 24)
    # spatial: the known rig kept (no re-qualification: the pan changes the registration's NCC)
    cfg = with_overrides(PipelineConfig(mode=mode), {"reveal.spatial.check_every": 1000} if mode == "spatial" else {})
    full = _run(Pipeline(cfg, rig=rig), frames)
    tracked = _run(Pipeline(with_overrides(cfg, {"stream.tracking": True, **overrides}), rig=rig), frames)
    assert sum(r.info.get("stream", {}).get("search") == "windows" for r in tracked) >= 12
    h_full, total, e_full = _score(full, truth)
    h_tr, _, e_tr = _score(tracked, truth)
    assert total >= 30 and h_full >= 0.9 * total
    assert h_tr >= h_full - 0.01 * total
    assert e_tr <= e_full + 0.05


# ----------------------------------------------------------------------------- cheaper windowed frames
def test_refine_view_equals_the_reveals_refine_image_without_the_reveal():
    from imarker.reveal import ColorRevealer, PrintedRevealer, RangeRevealer

    frames, _, _ = _pan("masking", 1)
    img = frames[0].image
    rev = ColorRevealer()
    np.testing.assert_array_equal(rev.refine_view(img), rev.process(rev.preprocess(frames[0])).refine)
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    assert RangeRevealer().refine_view(grey) is grey and PrintedRevealer().refine_view(grey) is grey
    np.testing.assert_array_equal(PrintedRevealer().refine_view(img), grey)
    with pytest.raises(ImarkerError, match="colour"):
        rev.refine_view(grey)


def test_reduced_map_lays_a_reduced_image_on_a_reduced_window():
    from imarker.reveal.base import reduced_map, reducer

    rng = np.random.default_rng(3)
    img = cv2.GaussianBlur(rng.integers(0, 255, (96, 128), dtype=np.uint8), (0, 0), 3)
    reduce = reducer(img)
    small = reduce(0.5, 0.5)
    assert small.shape == (48, 64) and reduce(0.5, 0.5) is small  # reduced once per factor
    box = (32, 16, 96, 80)
    m = reduced_map(np.eye(3), img.shape, (64, 48), box, (32, 32))
    got = cv2.warpAffine(small, m[:2], (32, 32), flags=cv2.INTER_LINEAR)
    np.testing.assert_array_equal(got, cv2.resize(img[16:80, 32:96], (32, 32), interpolation=cv2.INTER_AREA))
    # a 6 px shift at full resolution is a 3 px shift of the reduced window
    shift = np.array([[1.0, 0.0, 6.0], [0.0, 1.0, 0.0]])
    moved = cv2.warpAffine(small, reduced_map(shift, img.shape, (64, 48), box, (32, 32))[:2], (32, 32), flags=cv2.INTER_LINEAR)
    np.testing.assert_array_equal(moved[:, 3:], got[:, :-3])


@pytest.mark.parametrize("mode", ["temporal", "spatial"])
def test_windowed_reveal_reduced_crop_matches_the_reduced_difference(mode):
    from imarker.reveal import make_revealer

    frames, _, rig = _pan(mode, 4)
    rev = make_revealer(PipelineConfig(mode=mode), rig)
    outs = [rev.process(rev.preprocess(f)) for f in frames[:2]]
    out = rev.process_windowed(rev.preprocess(frames[2]), motion=(3.0, 1.0))
    assert outs[1].image is not None and out.crop is not None
    box = (0, 0, 480, 96)
    small = out.crop(*box, (240, 48))
    assert small.shape == (48, 240) and out.crop(*box, (240, 48)) is small  # kept per region and size
    ref = cv2.resize(out.crop(*box), (240, 48), interpolation=cv2.INTER_AREA).astype(int)
    # reduced before differencing: the noise averages out, the cells' difference stays
    assert np.abs(small.astype(int) - ref).mean() < 3.0
    assert np.corrcoef(small.ravel(), ref.ravel())[0, 1] > 0.8


def test_spatial_strip_crop_converts_only_its_region_and_equals_the_whole_views_reduction():
    from imarker.reveal import make_revealer
    from imarker.reveal.base import reduced_map
    from imarker.reveal.spatial import apply_gain, spatial_difference

    frames, _, rig = _pan("spatial", 4)
    rev = make_revealer(PipelineConfig(mode="spatial"), rig)
    rev.process(rev.preprocess(frames[0]))
    pair = rev.preprocess_windowed(frames[2])
    out = rev.process_windowed(pair)
    g1, g2 = rev.preprocess(frames[2])
    for box, size in (((0, 0, 64, 360), (32, 180)), ((416, 0, 480, 360), (32, 180)), ((0, 296, 480, 360), (120, 16))):
        got = out.crop(*box, size)
        assert pair._whole == [None, None]  # neither view converted whole
        # the reference: both views whole, the second reduced whole, warped and differenced
        x0, y0, x1, y1 = box
        small = cv2.resize(g2, (round(g2.shape[1] * size[0] / (x1 - x0)), round(g2.shape[0] * size[1] / (y1 - y0))),
                           interpolation=cv2.INTER_AREA)
        aligned = cv2.warpPerspective(small, reduced_map(rev.homography, g2.shape, small.shape[1::-1], box, size), size,
                                      flags=cv2.INTER_LINEAR)
        aligned = apply_gain(aligned, rev._gain, rev.params.gain_tolerance)
        first = cv2.resize(g1[y0:y1, x0:x1], size, interpolation=cv2.INTER_AREA)
        ref = spatial_difference(first, aligned, cv2.resize(rev._valid[y0:y1, x0:x1], size, interpolation=cv2.INTER_NEAREST))
        diff = np.abs(got.astype(int) - ref)
        # (the warp's matrix moved to the region: its float arithmetic may round a sample the other way)
        assert diff.max() <= 1 and (diff > 0).mean() < 0.002, box


def test_tracker_drops_a_marker_cut_by_the_image_edge():
    det = Detection(7, (SQUARE - [100.0, 0.0]).astype(np.float32), "DICT_ARUCO_ORIGINAL")  # x from 0 to 40
    left = Detection(7, (SQUARE - [103.0, 0.0]).astype(np.float32), "DICT_ARUCO_ORIGINAL")  # moving left
    plans = {}
    for drop in (None, 2.0):
        tracker = RoiTracker(StreamParams(tracking=True, drop_outside_px=drop, border_every=1))
        tracker.plan((480, 640), 0)
        tracker.update([det], 0, full=True)
        tracker.plan((480, 640), 1)
        tracker.update([left], 1, full=False)  # predicted 6 px outside at frame 2
        plans[drop] = tracker.plan((480, 640), 2)
    assert not plans[None].tracks and len(plans[None].windows) == 1
    assert not plans[2.0].tracks and not plans[2.0].windows and plans[2.0].strips


def test_blanking_known_markers_in_the_strips_changes_no_detection():
    frames, truth, _ = _pan("masking", 16)
    cfg = with_overrides(PipelineConfig(mode="masking"), {"stream.tracking": True})
    on = _run(Pipeline(cfg), frames)
    off = _run(Pipeline(with_overrides(cfg, {"stream.blank_known": False})), frames)
    assert sum(r.info["stream"]["search"] == "windows" for r in on) >= 8
    for a, b in zip(on, off):
        assert sorted(d.id for d in a.detections) == sorted(d.id for d in b.detections)
        ca, cb = {d.id: d.corners for d in a.detections}, {d.id: d.corners for d in b.detections}
        for i in ca:
            np.testing.assert_allclose(ca[i], cb[i], atol=1e-3)
    assert _score(on, truth)[0] >= 0.9 * _score(on, truth)[1]


@pytest.mark.parametrize("border_every, travel", [(1, 0.0), (2, 0.0), (2, 0.1), (1, 0.3)])
def test_a_marker_entering_is_found_within_border_every_frames_or_border_travel_of_the_full_search(border_every, travel):
    # the camera pans up and left: markers enter through the top edge, touching it, at 5 px/frame
    frames, truth, _ = _pan("masking", 24, velocity=(4.0, 5.0), markers=9)
    cfg = PipelineConfig(mode="masking")
    full = _run(Pipeline(cfg), frames)
    tracked = _run(Pipeline(with_overrides(cfg, {"stream.tracking": True, "stream.border_every": border_every,
                                                 "stream.border_travel": travel})), frames)
    side = max(float(np.linalg.norm(c[1] - c[0])) for t in truth for c in t.values())
    every = max(border_every, int(travel * side // 5.0))  # frames between two searches of the top edge
    entered = 0
    for mid in set().union(*truth):
        first = next(i for i, t in enumerate(truth) if mid in t)
        seen_full = next((i for i, r in enumerate(full) if mid in {d.id for d in r.detections}), None)
        if first == 0 or seen_full is None:
            continue
        entered += 1
        seen_tracked = next((i for i, r in enumerate(tracked) if mid in {d.id for d in r.detections}), len(tracked))
        assert seen_tracked - seen_full <= every - 1, f"id {mid}: full search at {seen_full}, tracking at {seen_tracked}"
    assert entered >= 2
    assert sum(r.info["stream"]["search"] == "windows" for r in tracked) >= 12


def test_a_tracked_windows_edge_lies_beyond_the_corner_fits_reach():
    tracker = RoiTracker(StreamParams(tracking=True), cells=7, reach_cells=0.9)
    big = np.array([[300.0, 200.0], [404.0, 200.0], [404.0, 304.0], [300.0, 304.0]])  # 104 px: 14.9 px cells
    assert tracker.plan((768, 1024), 0).full
    tracker.update([Detection(7, big.astype(np.float32), "DICT_ARUCO_ORIGINAL")], 0, full=True)
    (t,) = tracker.plan((768, 1024), 1).tracks
    reach = 0.9 * 104.0 / 7 + 2.0  # edge_search_out cells, and the bilinear samples' 2 px
    w = t.window
    assert min(300 - w.x0, 200 - w.y0, w.x1 - 1 - 404, w.y1 - 1 - 304) >= reach
    # no more than that is read (rounded to 4 px); the window a failed re-identification is
    # detected in holds the prediction's error and a quiet zone as well
    assert max(300 - w.x0, 200 - w.y0, w.x1 - 1 - 404, w.y1 - 1 - 304) <= reach + 4
    s = t.search_window((768, 1024))
    assert min(300 - s.x0, 200 - s.y0, s.x1 - 1 - 404, s.y1 - 1 - 304) >= reach + 4
    with pytest.raises(ImarkerError, match="reach_cells must be in"):
        RoiTracker(StreamParams(tracking=True), reach_cells=-1.0)


def test_a_marker_off_its_prediction_is_found_in_its_search_window_without_a_full_search():
    # a printed marker panning 3.7 px/frame jumps 11 px further at frame 6: more than a re-identified
    # corner may move (0.2 cells + 1 px) and out of the window it is read in; the wider window it is
    # then detected in holds it (with the read window there, it was lost and a full search ran)
    frames, truth = [], []
    for k in range(9):
        x = -0.05 + 0.004 * k + (0.012 if k >= 6 else 0.0)
        img, t = printed_scene(marker_id=7, distance=0.5, offset=(x, 0.01), seed=k)
        frames.append(Frame(img, index=k))
        truth.append(t.corners)
    pipe = Pipeline(with_overrides(PipelineConfig(mode="printed"), {"stream.tracking": True, "stream.border_sides": 0}))
    results = [pipe.process(f) for f in frames]
    jump = results[6]
    assert results[5].info["stream"]["search"] == "windows"
    assert jump.info["stream"]["search"] == "windows", jump.info["stream"]  # not lost: no full search
    (d,) = jump.detections
    assert d.id == 7 and float(np.linalg.norm(d.corners - truth[6], axis=1).max()) < 1.0
    assert jump.info["stream"]["searched_fraction"] > results[5].info["stream"]["searched_fraction"]


@pytest.mark.parametrize("mode", ["masking", "printed"])
def test_still_markers_are_re_identified_not_detected_again(mode):
    # a still camera, one 7 cm marker at 0.5 m (104 px, 15 px cells): nothing moves, so its window
    # gets no motion margin (the case where the window edge, within the edge fit's reach, was taken
    # for the marker's edge and every frame fell back to a new detection in the window)
    from imarker.sim import render_sequence

    setup = {"masking": "static", "printed": "printed"}[mode]
    scene = make_scene(setup, "visible", width=1024, height=768, distance=0.5, size=0.07)
    frames, truth = [], []
    for k, r in enumerate(render_sequence(scene, 6, rng=0)):
        frames.append(Frame(r.image, index=k, timestamp=r.truth.timestamp))
        truth.append(sorted(m.id for m in r.truth.markers))
    full_resolution_detections = []

    class Spy(Pipeline):  # the detect stage, seen through the pipeline's public seam
        def detect(self, binary, refine, is_binary, timings, scout=False, own=True, outlines=()):
            if not scout:
                full_resolution_detections.append(binary.shape)
            return super().detect(binary, refine, is_binary, timings, scout, own, outlines)

    results = _run(Spy(with_overrides(PipelineConfig(mode=mode), {"stream.tracking": True})), frames)
    assert [r.info["stream"]["search"] for r in results[1:]] == ["windows"] * 5
    # the first frame's full search only: the still markers were never detected again in a window
    assert full_resolution_detections == [frames[0].image.shape[:2]]
    assert [sorted(d.id for d in r.detections) for r in results] == truth


def test_the_tracked_fit_searches_track_search_out_cells_outside_and_its_window_holds_that(monkeypatch):
    import imarker.stream.search as S

    frames, truth = _printed_pan(4)
    seen = []
    fit = S.reidentify_quads

    def spy(grey, local, cell, dictionary, ids, params, s_out, *a):
        seen.append(s_out)
        return fit(grey, local, cell, dictionary, ids, params, s_out, *a)

    monkeypatch.setattr(S, "reidentify_quads", spy)
    pipe = Pipeline(with_overrides(PipelineConfig(mode="printed"), {"stream.tracking": True, "stream.track_search_out": 0.7}))
    results = _run(pipe, frames)
    assert seen and set(seen) == {0.7}
    assert pipe.tracked_search.tracker.reach_cells == 0.7
    assert [sorted(d.id for d in r.detections) for r in results] == [[7]] * 4
    with pytest.raises(ImarkerError, match="stream.track_search_out"):
        with_overrides(PipelineConfig(), {"stream.track_search_out": 0.1})


# -- stream.tracking: auto ------------------------------------------------------------------------

def test_stream_tracking_defaults_to_auto_and_true_false_stay_on_off():
    assert StreamParams().tracking == "auto" and not StreamParams().tracking_on
    assert StreamParams(tracking=True).tracking == "on" and StreamParams(tracking=True).tracking_on
    assert StreamParams(tracking=False).tracking == "off"
    assert with_overrides(PipelineConfig(), {"stream.tracking": "true"}).stream.tracking == "on"
    assert with_overrides(PipelineConfig(), {"stream.tracking": "false"}).stream.tracking == "off"
    with pytest.raises(ImarkerError, match="tracking"):
        with_overrides(PipelineConfig(), {"stream.tracking": "sometimes"})


def test_tracking_auto_is_on_for_sequences_and_off_for_independent_stills(tmp_path):
    from imarker.config import resolve_tracking
    from imarker.sources import open_source

    for i in range(2):
        cv2.imwrite(str(tmp_path / f"photo{i}.png"), np.full((32, 32, 3), 40 * i, np.uint8))
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 32))
    for i in range(3):
        writer.write(np.full((32, 32, 3), 30 * i, np.uint8))
    writer.release()
    expected = {str(tmp_path): ("off", "image files"), str(tmp_path / "photo0.png"): ("off", "image files"),
                str(video): ("on", "video file"), "sim:setup=static,frames=2": ("on", "sim: sequence")}
    for uri, (state, kind) in expected.items():
        with open_source(uri) as src:
            cfg, note = resolve_tracking(PipelineConfig(), src.sequence, src.kind)
            assert cfg.stream.tracking == state and note == f"stream tracking {state} (auto: {kind})", uri
            # an explicit choice stays, whatever the source
            for chosen in ("on", "off"):
                cfg, note = resolve_tracking(with_overrides(PipelineConfig(), {"stream.tracking": chosen}), src.sequence, src.kind)
                assert cfg.stream.tracking == chosen and note == f"stream tracking {chosen} (set)"


def test_a_pipeline_given_auto_without_a_source_searches_whole_frames():
    frames = [Frame(printed_scene(seed=s)[0], index=s) for s in range(3)]
    results = _run(Pipeline(PipelineConfig(mode="printed")), frames)
    assert all("stream" not in r.info for r in results)  # the tracked path reports its search there
    tracked = _run(Pipeline(PipelineConfig(mode="printed", stream=StreamParams(tracking="on"))), frames)
    assert all("stream" in r.info for r in tracked)


def test_detect_summary_says_which_tracking_is_in_effect(tmp_path, capsys):
    from imarker.cli.main import main

    for i in range(2):
        cv2.imwrite(str(tmp_path / f"photo{i}.png"), printed_scene(seed=i)[0])
    assert main(["detect", str(tmp_path), "--mode", "printed", "--json"]) == 0
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-1].endswith("; stream tracking off (auto: image files)"), err
