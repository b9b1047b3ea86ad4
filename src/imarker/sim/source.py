"""The ``sim:`` source: simulated frames wherever a source is accepted.

``sim:`` with no options is a static, visible-range scene of four camouflaged green iMarkers
(what ``imarker detect`` with the default ``masking`` mode decodes). Options are
``key=value`` pairs separated by commas, e.g.
``sim:setup=dynamic,variant=visible,frames=60,angle=30``; see :data:`SIM_OPTIONS`.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Iterator

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..sources.base import Source
from ..sources.options import parse_bool, parse_options
from ..types import Frame, ImarkerError
from .render import render_frame, render_sequence
from .scene import Scene, camera_path, make_bundle_scene, make_scene, scene_from_camera

__all__ = ["SimSource", "open_sim_source", "SIM_OPTIONS", "SimOptions", "validate_sim_options", "scene_from_options", "DEFAULT_FRAMES"]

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
    # marker bundles and moving-camera sequences (make_bundle_scene, camera_path)
    "bundle": str,
    "spacing": float,
    "path": str,
    "sweep": float,
}

#: options that select a bundle scene or a camera path rather than make_scene keywords
_MOTION_KEYS = ("bundle", "path", "sweep")


class SimOptions(BaseModel):
    """Ranges of the numeric ``sim:`` options, checked before anything is rendered.

    The bounds keep one URI from hanging or exhausting memory (``width=20000`` is a 7.5 GB
    frame, ``occluders=1000000`` never finishes, ``fps=inf`` divides by zero) and reject NaN
    and inf everywhere. Options without a field here (strings, booleans, options added later)
    pass through unchanged; :func:`~imarker.sim.scene.make_scene` checks their values.
    """

    model_config = ConfigDict(extra="allow", frozen=True, allow_inf_nan=False)

    frames: int = Field(DEFAULT_FRAMES, ge=1, le=100_000, description="frames to render")
    seed: int = Field(0, ge=0, le=2**32 - 1, description="random seed")
    width: int = Field(1024, ge=16, le=4096, description="image width, px (the renderer holds ~30 float planes per pixel)")
    height: int = Field(768, ge=16, le=4096, description="image height, px")
    distance: float = Field(0.6, gt=0, le=100, description="camera-to-board distance, m")
    angle: float = Field(0.0, ge=0, lt=89.5, description="viewing angle, degrees")
    roll: float = Field(0.0, ge=-360, le=360, description="board roll, degrees")
    markers: int = Field(4, ge=1, le=64, description="markers on the board")
    id: int = Field(10, ge=0, le=1_000_000, description="first marker id (the dictionary bounds it further)")
    size: float = Field(0.07, gt=0, le=10, description="marker side, m")
    lux: float = Field(300.0, ge=0, le=200_000, description="ambient illuminance, lux (full sunlight ~100000)")
    fps: float = Field(30.0, ge=0.1, le=10_000, description="frame rate, Hz")
    jpeg: int = Field(0, ge=0, le=100, description="JPEG quality, 0 = off")
    motion: float = Field(0.0, ge=0, le=200, description="camera jitter, px per frame")
    torch_power: float = Field(0.5, ge=0, le=100, description="torch power in its band, W")
    extinction: float = Field(100.0, ge=1, le=1e6, description="polarizer extinction ratio")
    split_ratio: float = Field(0.5, gt=0, lt=1, description="beamsplitter transmitted fraction")
    sync_offset: float = Field(0.0, ge=0, le=1, description="second exposure delay, fraction of a frame")
    lc_tau_off_ms: float = Field(4.0, gt=0, le=1000, description="LC ON->OFF relaxation time constant, ms")
    occluders: int = Field(0, ge=0, le=64, description="random occluding polygons")
    highlights: int = Field(0, ge=0, le=64, description="specular glints")
    defocus: float = Field(0.0, ge=0, le=50, description="defocus blur sigma, px")
    spacing: float = Field(1.7, ge=1, le=100, description="marker pitch on a board or bundle, marker sides")
    sweep: float = Field(30.0, ge=0, le=180, description="path=arc: the camera's sweep around the scene, degrees")


def validate_sim_options(options: dict[str, Any]) -> dict[str, Any]:
    """``options`` with every numeric value checked against :class:`SimOptions`.

    Returns only the keys that were given (defaults stay :func:`make_scene`'s). Raises
    ImarkerError naming the option and its range.
    """
    try:
        SimOptions.model_validate(options)
    except ValidationError as exc:
        msgs = []
        for err in exc.errors():
            key = ".".join(str(p) for p in err["loc"])
            msgs.append(f"sim option {key}={options.get(key, '?')!r}: {err['msg']}")
        raise ImarkerError("; ".join(msgs)) from None
    return dict(options)


#: what ``sim:`` with no options means
DEFAULTS: dict[str, Any] = {"setup": "static", "variant": "visible", "markers": 4}


def scene_from_options(options: dict[str, Any]) -> Scene:
    """Build the scene a ``sim:`` option mapping describes (frames/seed/realtime ignored)."""
    kw = {**DEFAULTS, **{k: v for k, v in options.items() if k not in ("frames", "seed", "realtime", *_MOTION_KEYS)}}
    if kw.get("markers", 1) > 1 and "id" in options and "markers" not in options:
        kw["markers"] = 1  # an explicit id alone means that one marker
    if "bundle" in options:
        shape = options["bundle"]
        if shape == "box" and "markers" not in options:
            kw["markers"] = 3
        return make_bundle_scene(shape, **kw)
    return make_scene(**kw)


class SimSource(Source):
    """Frames rendered on the fly from a :class:`Scene`.

    Frames carry ``meta={"truth": FrameTruth}``; ``polarization`` comes from the LC state for the
    dynamic setup; ``second`` is the reflected view for the dual setup. With ``realtime`` the
    source paces frames at the scene's fps.
    """

    kind = "sim: sequence"

    def __init__(self, scene: Scene, frames: int = DEFAULT_FRAMES, seed: int = 0, name: str = "sim:", realtime: bool = False,
                 path: list | None = None):
        super().__init__(name)
        if frames < 1:
            raise ImarkerError(f"sim frames must be >= 1, got {frames}")
        if path is not None and len(path) < frames:
            raise ImarkerError(f"the camera path has {len(path)} poses for {frames} frames")
        #: moving camera: [(t, T_world_cam)] per frame (camera_path); frames then carry
        #: meta["camera_pose"] and the scene's markers are in the world frame
        self.path = path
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
        for r in self._rendered():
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
                meta={"truth": tr, "scene": self.scene, **({"camera_pose": self.path[tr.index][1]} if self.path else {})},
            )

    def _rendered(self) -> Iterator:
        if self.path is None:
            yield from render_sequence(self.scene, self.frames, rng=self.seed)
            return
        from .render import Rendered

        for k in range(self.frames):
            image, truth = render_frame(scene_from_camera(self.scene, self.path[k][1]), rng=self.seed + k, index=k)
            yield Rendered(image, None, truth)


def open_sim_source(rest: str, options: dict[str, Any]) -> Source:
    """Open ``sim:<key=value,...>`` (the part after ``sim:`` is ``rest``).

    Raises ImarkerError on an unknown key (listing the valid ones) or a bad value.
    """
    opts = validate_sim_options(parse_options(rest, SIM_OPTIONS, "sim"))
    for k in options:
        if k not in ("topic",):
            raise ImarkerError(f"the sim: source takes no option {k!r}; put settings in the URI, e.g. sim:frames=10")
    try:
        scene = scene_from_options(opts)
    except TypeError as exc:  # pragma: no cover - guarded by SIM_OPTIONS
        raise ImarkerError(f"bad sim option: {exc}") from None
    frames = opts.get("frames", DEFAULT_FRAMES)
    path = None
    if "path" in opts or "sweep" in opts:
        if scene.setup.kind in ("dual", "dynamic"):
            raise ImarkerError("sim path= (moving camera) works with setup=static or printed")
        path = camera_path(max(1, frames), kind=opts.get("path", "arc"), radius=opts.get("distance", 0.6),
                           sweep_deg=opts.get("sweep", 30.0), fps=scene.setup.fps)
    return SimSource(
        scene,
        frames=frames,
        path=path,
        seed=opts.get("seed", 0),
        name="sim:" + rest,
        realtime=opts.get("realtime", False),
    )
