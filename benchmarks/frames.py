"""Benchmark inputs: simulated 1024x768 frames per mode, held in memory, and the pipeline to run them.

Shared by ``throughput.py`` and ``memory.py``. Each mode's frames come from the simulator scene
of that sensor setup (a 7 cm marker at 0.5 m); ``spatial`` gets the rig's known homography.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field


import numpy as np

from imarker.config import PipelineConfig
from imarker.pipeline import Pipeline
from imarker.rig import RigCalibration
from imarker.sim import make_scene, pair_homography, render_sequence
from imarker.sim.panning import render_panning
from imarker.types import CameraIntrinsics, Frame

#: mode -> (make_scene setup, variant)
MODES = {
    "masking": ("static", "visible"),
    "thresholding": ("static", "uv"),
    "temporal": ("dynamic", "visible"),
    "spatial": ("dual", "visible"),
    "printed": ("printed", "visible"),
}


@dataclass
class ModeFrames:
    mode: str
    frames: list[Frame]
    intrinsics: CameraIntrinsics
    rig: RigCalibration | None
    truth_ids: set[int]
    #: per frame, id -> (4, 2) true corners of the markers wholly inside it (moving sequences)
    truth: list[dict[int, np.ndarray]] = field(default_factory=list)

    def pipeline(self, **overrides) -> Pipeline:
        from imarker.config import with_overrides

        cfg = with_overrides(PipelineConfig(mode=self.mode), overrides)
        return Pipeline(cfg, intrinsics=self.intrinsics, rig=self.rig)


def render_mode(mode: str, n: int = 24, width: int = 1024, height: int = 768, seed: int = 0, background: str = "clutter") -> ModeFrames:
    """``n`` (even, so a cycled temporal stream keeps alternating) rendered frames of ``mode``, on
    one of the simulator's ``background`` kinds (:data:`imarker.sim.scene.BACKGROUNDS`)."""
    if n % 2:
        n += 1
    setup, variant = MODES[mode]
    scene = make_scene(setup, variant, width=width, height=height, distance=0.5, size=0.07, background=background)
    frames, ids, truth = [], set(), []
    for k, r in enumerate(render_sequence(scene, n, rng=seed)):
        frames.append(Frame(r.image, index=k, timestamp=r.truth.timestamp, second=r.second, polarization=r.truth.polarization))
        ids.update(m.id for m in r.truth.markers)
        truth.append({m.id: m.corners for m in r.truth.markers})
    rig = None
    if mode == "spatial":
        rig = RigCalibration(pair_homography(scene.setup, width), (width, height), (width, height), mirrored=True)
    return ModeFrames(mode, frames, scene.camera.intrinsics(), rig, ids, truth)


def cycle(frames: list[Frame], count: int):
    """``count`` frames cycling through ``frames`` with increasing index (the arrays are shared)."""
    n = len(frames)
    for i in range(count):
        f = frames[i % n]
        yield Frame(f.image, index=i, timestamp=i / 30.0, second=f.second, polarization=f.polarization)


def render_moving(
    mode: str, n: int = 120, velocity: tuple[float, float] = (3.0, 1.0), width: int = 1024, height: int = 768,
    markers: int = 6, seed: int = 0,
) -> ModeFrames:
    """``n`` frames of a camera panning over a board of ``markers`` markers (7 cm at 0.5 m, ~100 px),
    the scene moving ``velocity`` px/frame: markers enter and leave (``imarker.sim.panning``)."""
    setup, variant = MODES[mode]
    span_x, span_y = int(abs(velocity[0]) * (n - 1)) + 2, int(abs(velocity[1]) * (n - 1)) + 2
    big_w, big_h = width + span_x, height + span_y
    scene = make_scene(setup, variant, width=big_w, height=big_h, distance=0.5, size=0.07, markers=markers, spacing=3.2)
    # the wide view keeps the output camera's focal length (a crop of a wider sensor)
    fx = scene.camera.intrinsics().matrix[0, 0] * width / big_w
    cam = dataclasses.replace(scene.camera, matrix=((fx, 0.0, (big_w - 1) / 2), (0.0, fx, (big_h - 1) / 2), (0.0, 0.0, 1.0)))
    scene = scene.replace(camera=cam)
    frames, truth, ids = [], [], set()
    for k, r in enumerate(render_panning(scene, n, (width, height), velocity, rng=seed)):
        frames.append(Frame(r.image, index=k, timestamp=k / 30.0, second=r.second, polarization=r.truth.polarization))
        truth.append({m.id: m.corners for m in r.truth.markers})
        ids.update(truth[-1])
    small = make_scene(setup, variant, width=width, height=height, distance=0.5, size=0.07)
    rig = None
    if mode == "spatial":
        rig = RigCalibration(pair_homography(small.setup, width), (width, height), (width, height), mirrored=True)
    return ModeFrames(mode, frames, small.camera.intrinsics(), rig, ids, truth)
