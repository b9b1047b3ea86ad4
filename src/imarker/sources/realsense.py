"""Intel RealSense cameras (D435 and family) through pyrealsense2: ``realsense:[SERIAL][,key=value...]``.

Options: ``width``, ``height`` (default 1280x720; the paper's evaluation used 1024x768 frames),
``fps`` (default 30), ``stream`` (``color``, default, BGR; or ``infrared``, grey, left imager),
``exposure`` (us, switches auto exposure off), ``gain``, ``auto_exposure`` (1/0), ``emitter``
(1/0: the IR dot projector; default off for ``infrared`` so it does not print dots on the
marker), ``timeout_ms`` (wait for a frame, default 5000), ``threaded`` (default 1), ``queue``.

The stream's intrinsics are read from the device and set as ``source.intrinsics``, so poses work
without ``--camera`` (a ``--camera`` file still wins). Every pyrealsense2 call is in this module;
the import happens only when a ``realsense:`` source is opened.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, Iterator

import numpy as np

from ..types import CameraIntrinsics, Frame, ImarkerError
from .base import Source, missing_extra
from .capture import threaded_if
from .options import device_options, parse_bool

__all__ = ["RealSenseSettings", "RealSenseSource", "open_realsense_source", "import_pyrealsense2"]

log = logging.getLogger("imarker")


def import_pyrealsense2() -> Any:
    """The pyrealsense2 module, or ImarkerError with the install hint."""
    try:
        import pyrealsense2 as rs
    except ImportError:
        raise missing_extra("pyrealsense2", "realsense", "the realsense: source") from None
    return rs


@dataclass(frozen=True)
class RealSenseSettings:
    serial: str = ""  #: empty = the first device found
    width: int = 1280
    height: int = 720
    fps: int = 30
    stream: str = "color"  #: "color" (BGR) or "infrared" (grey, imager 1)
    exposure: float | None = None  #: us; implies manual exposure
    gain: float | None = None
    auto_exposure: bool | None = None
    emitter: bool | None = None  #: None = off for infrared, untouched for color
    timeout_ms: int = 5000
    threaded: bool = True
    queue: int = 2

    def __post_init__(self) -> None:
        if self.stream not in ("color", "infrared"):
            raise ImarkerError(f"realsense stream must be 'color' or 'infrared', got {self.stream!r}")
        for name in ("width", "height", "fps", "timeout_ms", "queue"):
            if getattr(self, name) <= 0:
                raise ImarkerError(f"realsense {name} must be > 0, got {getattr(self, name)}")


def intrinsics_from_realsense(intr: Any, rs: Any) -> CameraIntrinsics | None:
    """OpenCV intrinsics from an ``rs.intrinsics``; None for a model OpenCV cannot use as is."""
    k = np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])
    coeffs = np.asarray(list(intr.coeffs)[:5], dtype=np.float64)
    model = intr.model
    brown = {rs.distortion.brown_conrady, rs.distortion.modified_brown_conrady}
    if model == rs.distortion.none or not np.any(coeffs):
        return CameraIntrinsics(k, np.zeros(5), int(intr.width), int(intr.height))
    if model in brown:
        return CameraIntrinsics(k, coeffs, int(intr.width), int(intr.height))
    log.warning(
        "the RealSense stream reports distortion model %s, which OpenCV does not use; poses need "
        "--camera from imarker calibrate camera", model,
    )
    return None


class RealSenseSource(Source):
    """Frames from one RealSense stream; ``rs`` (the pyrealsense2 module) is injectable for tests."""

    kind = "camera"

    live = True

    def __init__(self, settings: RealSenseSettings, rs: Any = None) -> None:
        super().__init__(f"realsense:{settings.serial}" if settings.serial else "realsense:")
        self.settings = settings
        self._rs = rs if rs is not None else import_pyrealsense2()
        self._pipe: Any = None
        self._start()

    def _start(self) -> None:
        rs, s = self._rs, self.settings
        pipe, cfg = rs.pipeline(), rs.config()
        if s.serial:
            cfg.enable_device(s.serial)
        if s.stream == "color":
            cfg.enable_stream(rs.stream.color, s.width, s.height, rs.format.bgr8, s.fps)
        else:
            cfg.enable_stream(rs.stream.infrared, 1, s.width, s.height, rs.format.y8, s.fps)
        try:
            profile = pipe.start(cfg)
        except RuntimeError as exc:
            raise ImarkerError(
                f"cannot start RealSense {s.stream} {s.width}x{s.height}@{s.fps} ({exc}); check the serial "
                "with rs-enumerate-devices and pick a supported mode"
            ) from None
        self._pipe = pipe
        device = profile.get_device()
        self.device_serial = str(device.get_info(rs.camera_info.serial_number))
        sensor = device.first_color_sensor() if s.stream == "color" else device.first_depth_sensor()
        self._set(sensor, rs.option.enable_auto_exposure, None if s.auto_exposure is None else float(s.auto_exposure))
        if s.exposure is not None:
            self._set(sensor, rs.option.enable_auto_exposure, 0.0)
            self._set(sensor, rs.option.exposure, s.exposure)
        self._set(sensor, rs.option.gain, s.gain)
        emitter = (False if s.stream == "infrared" else None) if s.emitter is None else s.emitter
        if emitter is not None:
            self._set(device.first_depth_sensor(), rs.option.emitter_enabled, float(emitter))
        stream = rs.stream.color if s.stream == "color" else rs.stream.infrared
        vsp = profile.get_stream(stream).as_video_stream_profile()
        self.intrinsics = intrinsics_from_realsense(vsp.get_intrinsics(), rs)

    def _set(self, sensor: Any, option: Any, value: float | None) -> None:
        if value is None:
            return
        if not sensor.supports(option):
            log.warning("%s: the sensor does not support %s", self.name, option)
            return
        sensor.set_option(option, value)

    def _frames(self) -> Iterator[Frame]:
        s = self.settings
        i = 0
        while not self._closed:
            t0 = time.perf_counter()
            try:
                frames = self._pipe.wait_for_frames(s.timeout_ms)
            except RuntimeError as exc:
                raise ImarkerError(f"{self.name}: no frame within {s.timeout_ms} ms ({exc}); is the camera still connected?") from None
            f = frames.get_color_frame() if s.stream == "color" else frames.get_infrared_frame(1)
            if not f:
                continue
            img = np.asanyarray(f.get_data()).copy()
            acq = (time.perf_counter() - t0) * 1000.0
            meta = {"device_timestamp_ms": float(f.get_timestamp()), "device_frame": int(f.get_frame_number()),
                    "serial": self.device_serial}
            yield Frame(img, index=i, timestamp=time.monotonic(), source=self.name, acquisition_ms=max(acq, 1e-6), meta=meta)
            i += 1

    def close(self) -> None:
        if self._pipe is not None:
            self._pipe.stop()
            self._pipe = None
        super().close()


_OPTIONS = {
    "width": int, "height": int, "fps": int, "stream": str.lower, "exposure": float, "gain": float,
    "auto_exposure": parse_bool, "emitter": parse_bool, "timeout_ms": int, "threaded": parse_bool, "queue": int,
}


def open_realsense_source(rest: str, options: dict[str, Any], rs: Any = None) -> Source:
    """Open ``realsense:[SERIAL][,key=value...]`` (see the module docstring)."""
    serial, opts = device_options("realsense", rest, _OPTIONS)
    if options:
        raise ImarkerError(f"option(s) {', '.join(options)} do not apply to realsense:; valid keys: {', '.join(_OPTIONS)}")
    settings = RealSenseSettings(serial=serial, **opts)
    return threaded_if(RealSenseSource(settings, rs=rs), settings.threaded, settings.queue)
