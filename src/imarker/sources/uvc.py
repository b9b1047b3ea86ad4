"""USB (UVC) cameras through OpenCV's VideoCapture (V4L2 on Linux): ``uvc:DEVICE,key=value,...``.

``DEVICE`` is an index (``uvc:0``), a device node (``uvc:/dev/video4``, or a stable
``/dev/v4l/by-id/...`` link), or anything else VideoCapture opens (a video file, a URL). Options:

========================  =====================================================================
``width``, ``height``     requested frame size, px (the camera may negotiate another; see strict)
``fps``                   requested frame rate
``fourcc``                pixel format, e.g. ``MJPG`` (high resolutions at full rate) or ``YUYV``
``exposure``              manual exposure in backend units (V4L2: 100 us steps); switches auto off
``auto_exposure``         ``1`` automatic, ``0`` manual
``gain``                  sensor gain in backend units
``gray``                  ``1`` to deliver single-channel frames (UV/IR cameras)
``backend``               ``v4l2`` (default for devices on Linux), ``any``, ``ffmpeg``, ``gstreamer``,
                          ``dshow``, ``msmf``, ``avfoundation``
``reconnect``             seconds to keep re-opening a camera that stopped delivering (unplugged);
                          default 10 for devices, 0 for files (end of file ends the stream)
``threaded``              ``1`` (default for devices) captures in a thread with a bounded queue
``queue``                 frames the capture queue holds (default 2, the oldest is dropped)
``strict``                ``1`` to refuse a camera that does not honour width/height/fps/fourcc
========================  =====================================================================

Every ``cv2.VideoCapture`` call lives in :class:`VideoCaptureDevice`; tests substitute a fake
with the same five methods.
"""

from __future__ import annotations

import logging
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Protocol

import cv2
import numpy as np

from ..types import Frame, ImarkerError
from .base import Source
from .capture import threaded_if
from .options import device_options, parse_bool

__all__ = ["UvcSettings", "VideoCaptureDevice", "UvcSource", "open_uvc_source"]

log = logging.getLogger("imarker")

_BACKENDS = {
    "any": cv2.CAP_ANY,
    "v4l2": cv2.CAP_V4L2,
    "ffmpeg": cv2.CAP_FFMPEG,
    "gstreamer": cv2.CAP_GSTREAMER,
    "dshow": cv2.CAP_DSHOW,
    "msmf": cv2.CAP_MSMF,
    "avfoundation": cv2.CAP_AVFOUNDATION,
}

_PROPS = {
    "width": cv2.CAP_PROP_FRAME_WIDTH,
    "height": cv2.CAP_PROP_FRAME_HEIGHT,
    "fps": cv2.CAP_PROP_FPS,
    "fourcc": cv2.CAP_PROP_FOURCC,
    "exposure": cv2.CAP_PROP_EXPOSURE,
    "auto_exposure": cv2.CAP_PROP_AUTO_EXPOSURE,
    "gain": cv2.CAP_PROP_GAIN,
    "buffersize": cv2.CAP_PROP_BUFFERSIZE,
    "pos_msec": cv2.CAP_PROP_POS_MSEC,
    "frame_count": cv2.CAP_PROP_FRAME_COUNT,
}


def fourcc_code(text: str) -> int:
    if len(text) != 4:
        raise ImarkerError(f"fourcc must be four characters such as MJPG or YUYV, got {text!r}")
    return cv2.VideoWriter_fourcc(*text)


def fourcc_text(code: float) -> str:
    c = int(code)
    return "".join(chr((c >> (8 * i)) & 0xFF) for i in range(4)) if c > 0 else ""


@dataclass(frozen=True)
class UvcSettings:
    """Requested camera settings; ``None`` leaves the camera's own value."""

    device: int | str = 0
    width: int | None = None  #: px
    height: int | None = None  #: px
    fps: float | None = None  #: frames per second
    fourcc: str | None = None  #: e.g. "MJPG", "YUYV"
    exposure: float | None = None  #: backend units (V4L2: 100 us); implies manual exposure
    auto_exposure: bool | None = None
    gain: float | None = None  #: backend units
    gray: bool = False  #: deliver (H, W) single-channel frames
    backend: str = "auto"  #: auto = v4l2 for devices on Linux, any otherwise
    reconnect: float | None = None  #: s; None = 10 for devices, 0 for files
    threaded: bool | None = None  #: None = True for devices
    queue: int = 2
    strict: bool = False

    def __post_init__(self) -> None:
        for name in ("width", "height", "fps"):
            v = getattr(self, name)
            if v is not None and v <= 0:
                raise ImarkerError(f"uvc {name} must be > 0, got {v}")
        if self.fourcc is not None:
            fourcc_code(self.fourcc)
        if self.backend != "auto" and self.backend not in _BACKENDS:
            raise ImarkerError(f"uvc backend must be auto or one of {', '.join(_BACKENDS)}, got {self.backend!r}")
        if self.reconnect is not None and self.reconnect < 0:
            raise ImarkerError(f"uvc reconnect must be >= 0 seconds, got {self.reconnect}")
        if self.queue < 1:
            raise ImarkerError(f"uvc queue must be >= 1, got {self.queue}")

    @property
    def is_device(self) -> bool:
        """True for a camera (index, /dev node, URL); False for a video file."""
        return isinstance(self.device, int) or not Path(str(self.device)).is_file()

    @property
    def backend_id(self) -> int:
        if self.backend == "auto":
            return cv2.CAP_V4L2 if self.is_device and sys.platform.startswith("linux") else cv2.CAP_ANY
        return _BACKENDS[self.backend]


class CaptureDevice(Protocol):
    """The driver boundary of :class:`UvcSource` (what a fake must provide)."""

    def is_opened(self) -> bool: ...
    def set(self, prop: str, value: float) -> bool: ...
    def get(self, prop: str) -> float: ...
    def read(self) -> np.ndarray | None: ...
    def release(self) -> None: ...


class VideoCaptureDevice:
    """The only place that calls ``cv2.VideoCapture``; properties are named (``"width"``, ...)."""

    def __init__(self, target: int | str, backend: int = cv2.CAP_ANY) -> None:
        # OpenCV logs its own "can't capture by index" warnings when a camera is missing; the
        # caller turns that into one actionable error, so keep OpenCV quiet while opening.
        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
        try:
            self._cap = cv2.VideoCapture(target, backend)
        finally:
            cv2.utils.logging.setLogLevel(level)

    def is_opened(self) -> bool:
        return bool(self._cap.isOpened())

    def set(self, prop: str, value: float) -> bool:
        return bool(self._cap.set(_PROPS[prop], float(value)))

    def get(self, prop: str) -> float:
        return float(self._cap.get(_PROPS[prop]))

    def read(self) -> np.ndarray | None:
        ok, img = self._cap.read()
        return img if ok and img is not None else None

    def release(self) -> None:
        self._cap.release()


DeviceFactory = Callable[[int | str, int], CaptureDevice]


class UvcSource(Source):
    """Frames from a UVC camera (or a video file) with settings, verification and reconnection.

    Raises
    ------
    ImarkerError
        When the camera cannot be opened, refuses a setting in ``strict`` mode, or does not come
        back within ``reconnect`` seconds after it stopped delivering frames.
    """

    kind = "camera"

    def __init__(self, settings: UvcSettings, device_factory: DeviceFactory = VideoCaptureDevice,
                 reconnect_interval: float = 0.5) -> None:
        super().__init__(f"uvc:{settings.device}")
        self.settings = settings
        self.live = settings.is_device
        self._factory = device_factory
        self._interval = reconnect_interval
        self._dev: CaptureDevice | None = None
        self.reconnects = 0
        #: what the camera actually delivers after opening (width, height, fps, fourcc)
        self.negotiated: dict[str, Any] = {}
        self._dev = self._open()

    @property
    def length(self) -> int | None:
        if self.live or self._dev is None:
            return None
        n = int(self._dev.get("frame_count"))
        return n if n > 0 else None

    def _open(self) -> CaptureDevice:
        s = self.settings
        dev = self._factory(s.device, s.backend_id)
        if not dev.is_opened():
            dev.release()
            hint = " (is it plugged in? list cameras with v4l2-ctl --list-devices)" if self.live else ""
            raise ImarkerError(f"cannot open camera {self.name}{hint}")
        self._configure(dev)
        return dev

    def _configure(self, dev: CaptureDevice) -> None:
        s = self.settings
        # FOURCC first: the sizes and rates a UVC camera offers depend on the pixel format.
        requested: list[tuple[str, float]] = []
        if s.fourcc is not None:
            requested.append(("fourcc", fourcc_code(s.fourcc)))
        for name in ("width", "height", "fps"):
            v = getattr(s, name)
            if v is not None:
                requested.append((name, float(v)))
        if self.live:
            dev.set("buffersize", 1)  # latest frame, not a stale driver buffer
        for name, value in requested:
            dev.set(name, value)
        controls: list[tuple[str, float]] = []
        if s.exposure is not None:
            controls += [("auto_exposure", 1.0), ("exposure", s.exposure)]  # V4L2: 1 = manual
        elif s.auto_exposure is not None:
            controls.append(("auto_exposure", 3.0 if s.auto_exposure else 1.0))
        if s.gain is not None:
            controls.append(("gain", s.gain))
        for name, value in controls:
            if not dev.set(name, value):
                log.warning("%s: the backend does not allow setting %s", self.name, name)
        self.negotiated = {
            "width": int(dev.get("width")),
            "height": int(dev.get("height")),
            "fps": round(dev.get("fps"), 3),
            "fourcc": fourcc_text(dev.get("fourcc")),
        }
        wrong = []
        for name, value in requested:
            got = self.negotiated[name]
            want: Any = s.fourcc if name == "fourcc" else value
            same = got == want if name == "fourcc" else abs(float(got) - float(want)) <= (0.5 if name == "fps" else 0)
            if not same:
                wrong.append(f"{name}={got} (asked {want if name == 'fourcc' else int(want) if name != 'fps' else want})")
        if wrong:
            msg = f"{self.name} does not honour the requested settings: {', '.join(wrong)}"
            if s.strict:
                dev.release()
                raise ImarkerError(msg + "; list the supported modes with v4l2-ctl --list-formats-ext")
            log.warning("%s; continuing with what it delivers", msg)

    def _reopen(self) -> CaptureDevice:
        s = self.settings
        limit = 10.0 if s.reconnect is None else s.reconnect
        deadline = time.monotonic() + limit
        log.warning("%s stopped delivering frames; trying to reconnect for %.0f s", self.name, limit)
        while True:
            try:
                dev = self._open()
            except ImarkerError:
                if time.monotonic() >= deadline or self._closed:
                    raise ImarkerError(
                        f"camera {self.name} was lost and did not come back within {limit:.0f} s; "
                        "check the cable or raise the reconnect= option"
                    ) from None
                time.sleep(self._interval)
                continue
            self.reconnects += 1
            log.warning("%s reconnected (%d)", self.name, self.reconnects)
            return dev

    def _frames(self) -> Iterator[Frame]:
        if self._dev is None:
            self._dev = self._open()
        s = self.settings
        reconnect = (10.0 if s.reconnect is None else s.reconnect) if self.live else (s.reconnect or 0.0)
        fps = self.negotiated.get("fps") or 30.0
        i = 0
        while not self._closed:
            t0 = time.perf_counter()
            img = self._dev.read()
            if img is None:
                if reconnect <= 0:
                    return
                self._dev.release()
                self._dev = None
                self._dev = self._reopen()
                continue
            acq = (time.perf_counter() - t0) * 1000.0
            if s.gray and img.ndim == 3:
                img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            meta: dict[str, Any] = {"device": str(s.device), "reconnects": self.reconnects}
            if self.live:
                ts = time.monotonic()  # host clock: comparable across cameras of a pair
                meta["device_timestamp_ms"] = self._dev.get("pos_msec")
            else:
                pos = self._dev.get("pos_msec")
                ts = pos / 1000.0 if pos > 0 else i / fps
            yield Frame(img, index=i, timestamp=ts, source=self.name, acquisition_ms=max(acq, 1e-6), meta=meta)
            i += 1

    def close(self) -> None:
        super().close()
        if self._dev is not None:
            self._dev.release()
            self._dev = None


_OPTIONS: dict[str, Callable[[str], Any]] = {
    "width": int,
    "height": int,
    "fps": float,
    "fourcc": str,
    "exposure": float,
    "auto_exposure": parse_bool,
    "gain": float,
    "gray": parse_bool,
    "backend": str.lower,
    "reconnect": float,
    "threaded": parse_bool,
    "queue": int,
    "strict": parse_bool,
}


def open_uvc_source(rest: str, options: dict[str, Any], device_factory: DeviceFactory = VideoCaptureDevice) -> Source:
    """Open ``uvc:DEVICE,key=value,...`` (see the module docstring for the keys).

    Returns a :class:`UvcSource`, wrapped in a :class:`~imarker.sources.capture.ThreadedCapture`
    for cameras unless ``threaded=0``.
    """
    device_text, opts = device_options("uvc", rest, _OPTIONS)
    for key, value in options.items():
        if key not in _OPTIONS:
            raise ImarkerError(f"option {key!r} does not apply to uvc: cameras; valid keys: {', '.join(_OPTIONS)}")
        opts[key] = _OPTIONS[key](str(value)) if isinstance(value, str) else value
    device: int | str = int(device_text) if device_text.isdigit() else (device_text or 0)
    settings = UvcSettings(device=device, **opts)
    src = UvcSource(settings, device_factory=device_factory)
    threaded = settings.is_device if settings.threaded is None else settings.threaded
    return threaded_if(src, threaded, settings.queue)
