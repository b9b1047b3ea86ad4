"""One call for one image: :func:`detect`, as short as OpenCV's ``ArucoDetector.detectMarkers``.

It builds the configuration from its keyword arguments, runs :class:`imarker.pipeline.Pipeline`
on the image and returns the detections (with poses when a camera is given). Streams, pairs and
temporal reveals need :class:`~imarker.pipeline.Pipeline` itself.

Example
-------
>>> import imarker
>>> dets = imarker.detect(image, dictionary="4x4_50", mode="printed",            # doctest: +SKIP
...                       camera="camera.yaml", marker_size=0.05)
>>> [(d.id, d.pose.distance) for d in dets]                                        # doctest: +SKIP
[(7, 0.6712)]
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .camera import load_intrinsics
from .config import PipelineConfig, with_overrides
from .pipeline import Pipeline
from .reveal.base import check_image
from .types import CameraIntrinsics, Detection, Frame, ImarkerError, Mode

__all__ = ["detect", "default_size_warning"]

log = logging.getLogger("imarker")

#: the last call's pipeline, reused while the configuration and camera stay the same (its
#: detectors are built once; the single-image modes keep no state between frames)
_cache: dict[str, Any] = {}


def default_size_warning(size: float) -> str:
    """The one warning given when poses use the default marker size (no size was given)."""
    return (f"poses use the default marker side {size} m (marker.size): no marker size was given; "
            "pass --marker-size METRES (marker_size= in Python) for metric poses")


def _camera(camera: Any) -> CameraIntrinsics | None:
    if camera is None or isinstance(camera, CameraIntrinsics):
        return camera
    if isinstance(camera, (str, Path)):
        return load_intrinsics(camera)
    raise ImarkerError(f"camera must be a CameraIntrinsics, a calibration file path or None, got {type(camera).__name__}")


def _config(config: Any) -> PipelineConfig:
    if config is None:
        return PipelineConfig()
    if isinstance(config, PipelineConfig):
        return config
    if isinstance(config, Mapping):
        return with_overrides(PipelineConfig(), config)
    raise ImarkerError(f"config must be a PipelineConfig, a mapping of dotted keys or None, got {type(config).__name__}")


def detect(
    image: np.ndarray,
    dictionary: str | list[str] | None = None,
    camera: CameraIntrinsics | str | Path | None = None,
    marker_size: float | Mapping[int, float] | None = None,
    mode: str | Mode | None = None,
    config: PipelineConfig | Mapping[str, Any] | None = None,
) -> list[Detection]:
    """Markers in one image, with poses when ``camera`` is given.

    Parameters
    ----------
    image : (H, W, 3) BGR or (H, W) uint8
    dictionary : str or list of str, optional
        ``4x4_50``, ``aruco_original``, ``apriltag_36h11``, ..., a custom dictionary ``.yml`` (OpenCV's
        format), or several (a list, or comma-separated) searched together (``marker.dictionary``).
    camera : CameraIntrinsics or path, optional
        Intrinsics, or an OpenCV / ROS camera_info YAML file. Checked against the image size
        (:func:`imarker.camera.fit_intrinsics`: an exact binning is scaled, another size refused).
    marker_size : float or {id: float}, optional
        Side length in metres, or per-id side lengths; without it poses use ``marker.size``
        (0.07 m by default) and one warning says so.
    mode : str, optional
        ``printed`` (plain printed ArUco/AprilTag), ``masking`` (the default), ``thresholding``.
    config : PipelineConfig or {dotted key: value}, optional
        Everything else (``{"recognition.corner_refinement": "contour"}``); the arguments above win.

    Returns
    -------
    list of Detection
        Ordered by id (then by position); empty when there is none.

    Raises
    ------
    ImarkerError
        On any wrong argument (naming it), or a mode that needs a stream (temporal, spatial).
    """
    image = check_image(image, "image")
    cfg = _config(config)
    over: dict[str, Any] = {}
    if mode is not None:
        over["mode"] = mode.value if isinstance(mode, Mode) else mode
    if dictionary is not None:
        over["marker.dictionary"] = dictionary
    if isinstance(marker_size, Mapping):
        over["marker.sizes"] = dict(marker_size)
    elif marker_size is not None:
        if isinstance(marker_size, bool) or not isinstance(marker_size, (int, float)):
            raise ImarkerError(f"marker_size must be a number of metres or a mapping id -> metres, got {marker_size!r}")
        over["marker.size"] = float(marker_size)
    cfg = with_overrides(cfg, over) if over else cfg
    if cfg.mode in (Mode.TEMPORAL, Mode.SPATIAL):
        raise ImarkerError(f"mode {cfg.mode.value} needs a stream (consecutive frames or a pair); detect() takes one "
                           "image: use imarker.pipeline.Pipeline(config).run(source), or mode printed, masking or thresholding")
    intrinsics = _camera(camera) if camera is not None else (load_intrinsics(cfg.camera) if cfg.camera else None)
    if intrinsics is not None and marker_size is None and not isinstance(config, (PipelineConfig, Mapping)):
        log.warning(default_size_warning(cfg.marker.size))
    key = (cfg.model_dump_json(), id(intrinsics))
    if _cache.get("key") != key:
        _cache.update(key=key, pipe=Pipeline(cfg, intrinsics=intrinsics), intrinsics=intrinsics)
    return list(_cache["pipe"].process(Frame(image, source="imarker.detect")).detections)
