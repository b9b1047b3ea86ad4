"""The ``sim:`` source: simulated frames wherever a source is accepted.

``sim:`` with no options is a static, visible-range scene of four camouflaged green iMarkers
(what ``imarker detect`` with the default ``masking`` mode decodes). Options are
``key=value`` pairs separated by commas, e.g.
``sim:setup=dynamic,variant=visible,frames=60,angle=30``; see :data:`SIM_OPTIONS`.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Iterator

from ..sources.base import Source
from ..sources.options import parse_bool, parse_options
from ..types import Frame, ImarkerError
from .render import render_sequence
from .scene import Scene, make_scene

__all__ = ["SimSource", "open_sim_source", "SIM_OPTIONS", "scene_from_options", "DEFAULT_FRAMES"]

DEFAULT_FRAMES = 30


#: option -> converter; every key maps onto :func:`make_scene` except frames, seed, realtime.
SIM_OPTIONS: dict[str, Callable[[str], Any]] = {
    "setup": str,
    "variant": str,
    "frames": int,
    "seed": int,
    "width": int,
    "height": int,
    "distance": float,
    "angle": float,
    "roll": float,
    "markers": int,
    "id": int,
    "dictionary": str,
    "size": float,
    "lux": float,
    "background": str,
    "fps": float,
    "jpeg": int,
    "csr_cells": str,
    "motion": float,
    "polarizer": str,
    "torch_power": float,
    "illuminant": str,
    "extinction": float,
    "split_ratio": float,
    "sync_offset": float,
    "lc_tau_off_ms": float,
    "occluders": int,
    "highlights": int,
    "defocus": float,
    "realism": str,  # calibrated (default) | clean: see imarker.sim.scene.make_scene
    "realtime": parse_bool,
}

#: what ``sim:`` with no options means
DEFAULTS: dict[str, Any] = {"setup": "static", "variant": "visible", "markers": 4}


def scene_from_options(options: dict[str, Any]) -> Scene:
    """Build the scene a ``sim:`` option mapping describes (frames/seed/realtime ignored)."""
    kw = {**DEFAULTS, **{k: v for k, v in options.items() if k not in ("frames", "seed", "realtime")}}
    if kw.get("markers", 1) > 1 and "id" in options and "markers" not in options:
        kw["markers"] = 1  # an explicit id alone means that one marker
    return make_scene(**kw)


class SimSource(Source):
    """Frames rendered on the fly from a :class:`Scene`.

    Frames carry ``meta={"truth": FrameTruth}``; ``polarization`` comes from the LC state for the
    dynamic setup; ``second`` is the reflected view for the dual setup. With ``realtime`` the
    source paces frames at the scene's fps.
    """

    def __init__(self, scene: Scene, frames: int = DEFAULT_FRAMES, seed: int = 0, name: str = "sim:", realtime: bool = False):
        super().__init__(name)
        if frames < 1:
            raise ImarkerError(f"sim frames must be >= 1, got {frames}")
        self.scene = scene
        self.frames = int(frames)
        self.seed = int(seed)
        self.realtime = bool(realtime)
        self.intrinsics = scene.camera.intrinsics()
        self.is_pair = scene.setup.kind == "dual"

    @property
    def length(self) -> int | None:
        return self.frames

    def _frames(self) -> Iterator[Frame]:
        period = 1.0 / self.scene.setup.fps
        t_start = time.perf_counter()
        for r in render_sequence(self.scene, self.frames, rng=self.seed):
            if self._closed:
                return
            tr = r.truth
            if self.realtime:
                wait = t_start + tr.index * period - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
            yield Frame(
                image=r.image,
                index=tr.index,
                timestamp=tr.timestamp,
                source=self.name,
                second=r.second,
                polarization=tr.polarization,
                meta={"truth": tr, "scene": self.scene},
            )


def open_sim_source(rest: str, options: dict[str, Any]) -> Source:
    """Open ``sim:<key=value,...>`` (the part after ``sim:`` is ``rest``).

    Raises ImarkerError on an unknown key (listing the valid ones) or a bad value.
    """
    opts = parse_options(rest, SIM_OPTIONS, "sim")
    for k in options:
        if k not in ("topic",):
            raise ImarkerError(f"the sim: source takes no option {k!r}; put settings in the URI, e.g. sim:frames=10")
    try:
        scene = scene_from_options(opts)
    except TypeError as exc:  # pragma: no cover - guarded by SIM_OPTIONS
        raise ImarkerError(f"bad sim option: {exc}") from None
    return SimSource(
        scene,
        frames=opts.get("frames", DEFAULT_FRAMES),
        seed=opts.get("seed", 0),
        name="sim:" + rest,
        realtime=opts.get("realtime", False),
    )
