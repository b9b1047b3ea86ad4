"""imarker.stream.search.TrackedSearch over fake stages: the order re-identify -> windows -> border
strips -> confirm -> fall back, without a real revealer or detector.

The fake frame is black with each "marker" a square of grey level 100 + id; the fake detector
reports every such square (in whatever image it is given: a frame or a search mosaic) with its
pixel-box corners, so where the search looked and what it mapped back to the frame is exact.
"""

from __future__ import annotations

import numpy as np

from imarker.config import PipelineConfig, with_overrides
from imarker.reveal.base import RevealOutput, Revealer
from imarker.stream import TrackedSearch
from imarker.types import Detection, Frame, FrameResult, StageTimings

SHAPE = (480, 640)


def _box(x0: int, y0: int, side: int) -> np.ndarray:
    return np.array([[x0 - 0.5, y0 - 0.5], [x0 + side - 0.5, y0 - 0.5], [x0 + side - 0.5, y0 + side - 0.5],
                     [x0 - 0.5, y0 + side - 0.5]], np.float32)


def _frame(index: int, squares: dict[int, tuple[int, int, int]]) -> Frame:
    img = np.zeros(SHAPE, np.uint8)
    for marker_id, (x0, y0, side) in squares.items():
        img[y0 : y0 + side, x0 : x0 + side] = 100 + marker_id
    return Frame(img, index=index)


class _Plain(Revealer):
    """A stateless revealer handing the grey frame on (its own refine view)."""

    stateless = True

    def preprocess(self, frame: Frame) -> np.ndarray:
        return frame.image

    def process(self, prepared: np.ndarray) -> RevealOutput:
        return RevealOutput(prepared)

    def refine_view(self, image: np.ndarray) -> np.ndarray:
        return image


class _FakeStages:
    def __init__(self) -> None:
        self.config = with_overrides(PipelineConfig(mode="printed"), {"stream.tracking": True})
        self.revealer = _Plain()
        self.calls: list[tuple] = []
        self.own: list[bool] = []  #: the own-search flag of every detect call

    def reveal(self, frame, timings, how="frame", motion=None):
        self.calls.append(("reveal", how))
        return self.revealer.process_crop(frame.image) if how == "crop" else self.revealer.process(frame.image)

    def binarize(self, out, timings, pp=None, roi=None):
        return out.image, False, None

    def detect(self, binary, refine, is_binary, timings, scout=False, own=True, outlines=()):
        self.calls.append(("detect", scout, binary.shape))
        self.own.append(own)
        found = []
        for v in np.unique(binary):
            if v < 100:
                continue
            ys, xs = np.nonzero(binary == v)
            x0, y0 = int(xs.min()), int(ys.min())
            side = int(xs.max()) - x0 + 1
            found.append(Detection(int(v) - 100, _box(x0, y0, side), self.config.marker.dictionary))
        return found


def _step(search: TrackedSearch, stages: _FakeStages, frame: Frame) -> tuple[FrameResult, list[tuple]]:
    stages.calls = []
    return search.process(frame, StageTimings()), stages.calls


def test_tracked_search_runs_reidentify_windows_strips_confirm_and_falls_back():
    stages = _FakeStages()
    search = TrackedSearch(stages)
    a = lambda k: (200 + 3 * k, 200, 100)  # noqa: E731  (marker 1, panning 3 px/frame)

    r, calls = _step(search, stages, _frame(0, {1: a(0)}))
    assert r.info["stream"] == {"search": "full", "reason": "nothing tracked", "searched_fraction": 1.0, "own_search": True}
    assert ("reveal", "frame") in calls and ("detect", False, SHAPE) in calls
    assert [d.id for d in r.detections] == [1]

    # re-identify fails (a flat square holds no code), so the marker is detected in its window of
    # a mosaic (crops revealed, never the whole frame), and found where it is in the frame
    r, calls = _step(search, stages, _frame(1, {1: a(1)}))
    assert r.info["stream"]["search"] == "windows" and r.info["stream"]["searched_fraction"] < 0.5
    assert ("reveal", "frame") not in calls and ("reveal", "crop") in calls
    windows = [c for c in calls if c[0] == "detect" and not c[1]]
    assert len(windows) == 1 and windows[0][2][0] * windows[0][2][1] < 0.3 * SHAPE[0] * SHAPE[1]
    (d,) = r.detections
    np.testing.assert_array_equal(d.corners, _box(*a(1)))

    for k in (2, 3):
        _step(search, stages, _frame(k, {1: a(k)}))
    # a marker entering at the top (with no vertical motion, the top and bottom strips are searched
    # every border_every = 2 frames) is found downscaled in the border strip, then confirmed at
    # full resolution in its own window
    r, calls = _step(search, stages, _frame(4, {1: a(4), 2: (300, 10, 40)}))
    assert r.info["stream"]["search"] == "windows"
    scouts = [c for c in calls if c[0] == "detect" and c[1]]
    assert scouts, calls
    detects = [c for c in calls if c[0] == "detect"]
    assert not detects[-1][1]  # the confirmation comes after the strips, at full resolution
    got = {d.id: d.corners for d in r.detections}
    assert set(got) == {1, 2}
    np.testing.assert_array_equal(got[2], _box(300, 10, 40))
    assert calls[-1] == ("detect", False, calls[-1][2])  # nothing after the confirmation (poses are the pipeline's)

    # the tracked marker vanishes inside the image: the same frame is searched whole
    r, calls = _step(search, stages, _frame(5, {2: (300, 10, 40)}))
    assert r.info["stream"]["search"] == "full" and r.info["stream"]["reason"] == "lost 1"
    assert ("detect", False, SHAPE) in calls and [d.id for d in r.detections] == [2]


def test_tracked_search_keeps_what_it_searched_and_forgets_on_reset():
    stages = _FakeStages()
    search = TrackedSearch(stages)
    search.process(_frame(0, {1: (200, 200, 100)}), StageTimings())
    r = search.process(_frame(1, {1: (203, 200, 100)}), StageTimings(), keep_images=True)
    assert r.info["stream"]["search"] == "windows"
    # the window's pixels are kept, the rest of the frame is blank
    assert r.revealed.shape == SHAPE and r.revealed[250, 250] == 101 and r.revealed[10, 600] == 0
    assert search.tracker.tracked == 1
    search.reset()
    assert search.tracker.tracked == 0
    r = search.process(_frame(2, {1: (206, 200, 100)}), StageTimings())
    assert r.info["stream"]["reason"] == "nothing tracked"


def test_after_own_every_frames_with_nothing_tracked_the_own_search_runs_every_own_every_th_frame_and_in_every_search_once_tracked():
    stages = _FakeStages()
    stages.config = with_overrides(stages.config, {"stream.own_every": 3})
    search = TrackedSearch(stages)
    flags = []
    for k in range(7):  # an empty scene
        r, _ = _step(search, stages, _frame(k, {}))
        flags.append(r.info["stream"]["own_search"])
    assert flags == [True, True, True, True, False, False, True]
    assert stages.own == flags
    # a marker appears on a frame without the own search (the fake detector finds it all the same);
    # once it is tracked, every search (windows, full) includes the own search
    stages.own = []
    for k in range(7, 12):
        _step(search, stages, _frame(k, {1: (200, 200, 100)}))
    assert stages.own[0] is False and all(stages.own[1:])
