"""Moving-camera sequences: a camera panning across a wide scene, markers entering and leaving.

``motion=`` of :func:`~imarker.sim.scene.make_scene` is a mean-reverting jitter (markers stay
where they are); streaming benchmarks and tests need markers that travel a few pixels per frame
across the image, leave it and come in. :func:`render_panning` renders the scene once per
realisation on a canvas wider than the output (same focal length), then crops each output frame
at an offset moving ``velocity`` px per frame (a pure camera rotation, small angles: a
translation of the image). Ground truth is cropped with it: marker corners are shifted into the
output frame and markers not wholly inside it are dropped.

Example
-------
>>> from imarker.sim import make_scene
>>> scene = make_scene("static", "visible", width=1024, height=768, markers=4, spacing=4.0)  # doctest: +SKIP
>>> frames = list(render_panning(scene, 30, (640, 480), velocity=(3.0, 1.0)))              # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Iterator

import numpy as np

from ..types import ImarkerError
from .render import FrameTruth, Rendered, render_sequence
from .scene import Scene

__all__ = ["render_panning", "panning_offsets"]


def panning_offsets(n: int, velocity: tuple[float, float], start: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """(n, 2) integer crop offsets (x, y), px: ``start + k * velocity`` rounded, k = 0..n-1."""
    if n < 0:
        raise ImarkerError(f"number of frames must be >= 0, got {n}")
    k = np.arange(n, dtype=np.float64)[:, None]
    return np.rint(np.asarray(start, np.float64)[None, :] + k * np.asarray(velocity, np.float64)[None, :]).astype(int)


def render_panning(
    scene: Scene,
    n: int,
    size: tuple[int, int],
    velocity: tuple[float, float] = (3.0, 1.0),
    rng: Any = None,
    *,
    realisations: int = 4,
) -> Iterator[Rendered]:
    """Yield ``n`` frames ``size`` = (width, height) px of a camera panning over ``scene``.

    Parameters
    ----------
    scene : Scene
        The wide view: its camera is ``scene.camera`` (width x height, its focal length); the
        output frames are ``size`` crops of it, so it must be at least ``size`` plus the pan.
    velocity : (vx, vy)
        Image motion of the scene, px per frame (the crop moves the other way; ``(3, 1)``
        moves markers 3 px left and 1 px up per frame).
    realisations : int
        Distinct renders of the wide view (noise, LC state for the dynamic setup), cycled by
        frame index: the temporal mode's ON/OFF alternation is kept when it is even.

    Ground truth: ``truth.markers`` holds the markers wholly inside the crop (corners in output
    pixels); the dual setup's ``second`` view is the wide second view warped so that the
    ``pair_homography(scene.setup, width)`` of a ``size`` camera registers it (what a rig
    calibrated at the output size expects).

    Raises
    ------
    ImarkerError
        When the pan does not fit in the wide view or ``realisations`` < 1.
    """
    import cv2

    from .render import pair_homography

    w, h = int(size[0]), int(size[1])
    if w < 16 or h < 16:
        raise ImarkerError(f"size must be at least 16x16 px, got {w}x{h}")
    if realisations < 1:
        raise ImarkerError(f"realisations must be >= 1, got {realisations}")
    W, H = scene.camera.width, scene.camera.height
    vx, vy = float(velocity[0]), float(velocity[1])
    span_x, span_y = math.ceil(abs(vx) * max(0, n - 1)), math.ceil(abs(vy) * max(0, n - 1))
    if w + span_x > W or h + span_y > H:
        raise ImarkerError(
            f"a {w}x{h} crop panning {span_x}x{span_y} px does not fit in the {W}x{H} scene; "
            "widen scene.camera or pass fewer frames / a lower velocity"
        )
    # the scene moves by +velocity in the image: the crop moves by -velocity
    start = (span_x if vx > 0 else 0, span_y if vy > 0 else 0)
    offsets = panning_offsets(n, (-vx, -vy), start)
    wide = list(render_sequence(scene, min(n, realisations), rng=rng))
    h_out = pair_homography(scene.setup, w) if wide and wide[0].second is not None else None
    for k in range(n):
        img, second, truth = wide[k % len(wide)]
        ox, oy = (int(v) for v in offsets[k])
        crop = np.ascontiguousarray(img[oy : oy + h, ox : ox + w])
        sec = None
        if second is not None and truth.homography is not None and h_out is not None:
            t = np.array([[1.0, 0.0, -ox], [0.0, 1.0, -oy], [0.0, 0.0, 1.0]])
            # wide second -> wide first -> output first -> output second
            m = np.linalg.inv(h_out) @ t @ np.asarray(truth.homography, np.float64)
            sec = cv2.warpPerspective(second, m / m[2, 2], (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        shift = np.array([ox, oy], np.float64)
        markers = []
        for m_ in truth.markers:
            c = np.asarray(m_.corners, np.float64) - shift
            if c[:, 0].min() >= 0 and c[:, 1].min() >= 0 and c[:, 0].max() <= w - 1 and c[:, 1].max() <= h - 1:
                markers.append(dataclasses.replace(m_, corners=c, corners_second=None))
        t_frame = FrameTruth(
            index=k,
            timestamp=k / scene.setup.fps,
            polarization=truth.polarization,
            lc_swap=truth.lc_swap,
            exposure_ms=truth.exposure_ms,
            gain=truth.gain,
            markers=tuple(markers),
            homography=h_out,
            view=truth.view,
            mean_electrons=truth.mean_electrons,
        )
        yield Rendered(crop, sec, t_frame)
