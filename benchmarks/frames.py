"""Benchmark inputs: simulated 1024x768 frames per mode, held in memory, and the pipeline to run them.

Shared by ``throughput.py`` and ``memory.py``. Each mode's frames come from the simulator scene
of that sensor setup (a 7 cm marker at 0.5 m); ``spatial`` gets the rig's known homography.
"""

from __future__ import annotations

from dataclasses import dataclass


from imarker.config import PipelineConfig
from imarker.pipeline import Pipeline
from imarker.rig import RigCalibration
from imarker.sim import make_scene, pair_homography, render_sequence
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

    def pipeline(self) -> Pipeline:
        return Pipeline(PipelineConfig(mode=self.mode), intrinsics=self.intrinsics, rig=self.rig)


def render_mode(mode: str, n: int = 24, width: int = 1024, height: int = 768, seed: int = 0) -> ModeFrames:
    """``n`` (even, so a cycled temporal stream keeps alternating) rendered frames of ``mode``."""
    if n % 2:
        n += 1
    setup, variant = MODES[mode]
    scene = make_scene(setup, variant, width=width, height=height, distance=0.5, size=0.07)
    frames, ids = [], set()
    for k, r in enumerate(render_sequence(scene, n, rng=seed)):
        frames.append(Frame(r.image, index=k, timestamp=r.truth.timestamp, second=r.second, polarization=r.truth.polarization))
        ids.update(m.id for m in r.truth.markers)
    rig = None
    if mode == "spatial":
        rig = RigCalibration(pair_homography(scene.setup, width), (width, height), (width, height), mirrored=True)
    return ModeFrames(mode, frames, scene.camera.intrinsics(), rig, ids)


def cycle(frames: list[Frame], count: int):
    """``count`` frames cycling through ``frames`` with increasing index (the arrays are shared)."""
    n = len(frames)
    for i in range(count):
        f = frames[i % n]
        yield Frame(f.image, index=i, timestamp=i / 30.0, second=f.second, polarization=f.polarization)
