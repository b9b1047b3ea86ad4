"""imarker.sim: a physically grounded simulator of iMarkers and the sensors that reveal them.

No iMarker hardware or public data set exists, so every mode's tests, the evaluation and the
benchmarks run on this simulator. It models light per spectral band (blue, green, red, near-UV,
near-IR) in a circular-polarization basis, CSR cells (one handedness reflected, retroreflective,
the rest reaching the substrate through glue), circular polarizers with finite extinction, a
liquid-crystal switchable polarizer with slow relaxation, a dual-camera beamsplitter rig,
UV/IR torches, a pinhole camera with distortion, and a sensor with shot/read noise, capped
auto-exposure, gamma and 8-bit quantization. See ``docs/simulator.md`` for the model.

It depends only on the core's types (``imarker.types``, ``imarker.dictionaries``,
``imarker.camera``, ``imarker.sources.base``), never on the pipeline, so tests stay independent
of what they test.

Public API
----------
Scene description (frozen dataclasses, ``to_dict``/``from_dict``/``to_json``/``from_json``):
    :class:`Scene`, :class:`CameraSpec`, :class:`SensorSetup`, :class:`Lighting`,
    :class:`MarkerSpec`, :class:`BoardSpec`, :class:`Background`, :class:`Occluder`;
    materials :class:`CsrMaterial`, :class:`Glue`.
Builders:
    ``make_scene(setup="static", variant="visible", *, distance, angle, roll, markers, id, ...)``
    ``pose_facing(camera, distance, angle_deg, roll_deg, at_px) -> (rvec, tvec)``
    ``make_bundle_scene(shape, ...)``, ``bundle_layout(shape, ...)``, ``camera_path(frames, ...)``,
    ``scene_from_camera(scene, T_world_cam)`` (in :mod:`imarker.sim.scene`: bundles, moving cameras)
Rendering (randomness only through ``rng``; same seed -> same bytes):
    ``render_frame(scene, rng, *, index=0, view="sensor"|"unpolarized") -> (image, FrameTruth)``
    ``render_pair(scene, rng, *, index=0) -> (first, second, FrameTruth)``  (dual setups)
    ``render_sequence(scene, n, rng, *, start=0) -> Iterator[Rendered(image, second, truth)]``
    ``render_labels(scene, rng, *, index=0) -> (H, W) uint8``  (0 bg, 1 glue/paper, 2 CSR/ink)
    ``render_planar(texture, rvec, tvec, plane_size, intrinsics, ...) -> uint8 image``
      (low level: any flat texture, e.g. a chessboard, through the camera model incl. distortion)
    ``marker_corners(rvec, tvec, size, intrinsics) -> (4, 2)``; ``pair_homography(setup, width)``
Metrics:
    ``delta_e_2000(lab1, lab2)``, ``bgr_to_lab(bgr)``, ``camouflage_delta_e(image, labels)``
Source:
    ``sim:`` URIs (:func:`imarker.sim.source.open_sim_source`), e.g.
    ``sim:setup=dynamic,variant=visible,frames=60``.

Example
-------
>>> from imarker.sim import make_scene, render_frame
>>> image, truth = render_frame(make_scene("static", "visible", width=320, height=240), rng=0)
>>> truth.markers[0].corners.shape
(4, 2)
"""

from .color import bgr_to_lab, camouflage_delta_e, delta_e_2000
from .optics import CsrMaterial, Glue
from .render import (
    FrameTruth,
    MarkerTruth,
    Rendered,
    marker_corners,
    pair_homography,
    render_frame,
    render_labels,
    render_pair,
    render_planar,
    render_sequence,
)
from .scene import (
    Background,
    BoardSpec,
    CameraSpec,
    Lighting,
    MarkerSpec,
    Occluder,
    Scene,
    SensorSetup,
    make_scene,
    pose_facing,
)

__all__ = [
    "Scene",
    "CameraSpec",
    "SensorSetup",
    "Lighting",
    "MarkerSpec",
    "BoardSpec",
    "Background",
    "Occluder",
    "CsrMaterial",
    "Glue",
    "make_scene",
    "pose_facing",
    "render_frame",
    "render_pair",
    "render_sequence",
    "render_labels",
    "render_planar",
    "marker_corners",
    "pair_homography",
    "FrameTruth",
    "MarkerTruth",
    "Rendered",
    "delta_e_2000",
    "bgr_to_lab",
    "camouflage_delta_e",
]
