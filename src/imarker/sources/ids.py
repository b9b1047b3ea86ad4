"""IDS industrial cameras (U3-3271LE and other uEye+/GenICam models) through IDS peak: ``ids:[SERIAL][,key=value...]``.

Options: ``exposure`` (us), ``gain`` (GainSelector All, factor), ``fps``, ``width``, ``height``,
``offset_x``, ``offset_y`` (the ROI, px), ``pixel_format`` (GenICam name, e.g. ``BayerRG8``,
``Mono8``; colour formats are delivered as BGR, mono ones as grey), ``trigger`` (``off``
free-running, ``master``: free-running and driving ``output_line`` high during exposure, ``slave``:
exposure starts on a rising edge of ``trigger_line``, ``software``), ``trigger_line`` (default
``Line0``, the opto-isolated input), ``output_line`` (default ``Line1``, the GPIO used as
output), ``timeout_ms`` (default 5000), ``threaded`` (default 1), ``queue``.

A hardware-triggered dual-vision pair is ``pair:ids:MASTER,trigger=master+ids:SLAVE,trigger=slave``
(wiring in docs/sensors.md). Every ids_peak call is in this module, imported only when an ``ids:``
source is opened; tests substitute the three driver modules through the ``driver`` argument.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, Iterator

import numpy as np

from ..types import Frame, ImarkerError
from .base import Source, missing_extra
from .capture import threaded_if
from .options import device_options, parse_bool

__all__ = ["IdsSettings", "IdsSource", "open_ids_source", "import_ids_peak"]

log = logging.getLogger("imarker")

_MONO = {"Mono8", "Mono10", "Mono12", "Mono16"}
_lib_lock = threading.Lock()
_lib_users = 0


def import_ids_peak() -> SimpleNamespace:
    """``peak`` (ids_peak), ``ipl`` (ids_peak_ipl) and ``ext`` (ids_peak_ipl_extension), or the install hint."""
    try:
        from ids_peak import ids_peak, ids_peak_ipl_extension
        from ids_peak_ipl import ids_peak_ipl
    except ImportError:
        raise missing_extra("ids-peak", "ids", "the ids: source") from None
    return SimpleNamespace(peak=ids_peak, ipl=ids_peak_ipl, ext=ids_peak_ipl_extension)


@dataclass(frozen=True)
class IdsSettings:
    serial: str = ""  #: empty = the first openable device
    exposure: float | None = None  #: us
    gain: float | None = None
    fps: float | None = None
    width: int | None = None  #: ROI, px
    height: int | None = None
    offset_x: int | None = None
    offset_y: int | None = None
    pixel_format: str | None = None  #: GenICam name, e.g. BayerRG8, Mono8
    trigger: str = "off"  #: off | master | slave | software
    trigger_line: str = "Line0"
    output_line: str = "Line1"
    timeout_ms: int = 5000
    threaded: bool = True
    queue: int = 2

    def __post_init__(self) -> None:
        if self.trigger not in ("off", "master", "slave", "software"):
            raise ImarkerError(f"ids trigger must be off, master, slave or software, got {self.trigger!r}")
        for name in ("exposure", "fps", "width", "height", "timeout_ms", "queue"):
            v = getattr(self, name)
            if v is not None and v <= 0:
                raise ImarkerError(f"ids {name} must be > 0, got {v}")
        for name in ("offset_x", "offset_y", "gain"):
            v = getattr(self, name)
            if v is not None and v < 0:
                raise ImarkerError(f"ids {name} must be >= 0, got {v}")


class IdsSource(Source):
    """Frames from one IDS camera (host-monotonic timestamps; device stamp and frame id in meta)."""

    kind = "camera"

    live = True

    def __init__(self, settings: IdsSettings, driver: SimpleNamespace | None = None) -> None:
        super().__init__(f"ids:{settings.serial}" if settings.serial else "ids:")
        self.settings = settings
        self._drv = driver if driver is not None else import_ids_peak()
        self._device: Any = None
        self._stream: Any = None
        self._nodes: Any = None
        self._init_library()
        try:
            self._open()
        except BaseException:
            self.close()
            raise

    def _init_library(self) -> None:
        global _lib_users
        with _lib_lock:
            if _lib_users == 0:
                self._drv.peak.Library.Initialize()
            _lib_users += 1
        self._lib = True

    def _node(self, name: str) -> Any:
        return self._nodes.FindNode(name)

    def _open(self) -> None:
        peak, s = self._drv.peak, self.settings
        manager = peak.DeviceManager.Instance()
        manager.Update()
        found = [d for d in manager.Devices() if not s.serial or str(d.SerialNumber()) == s.serial]
        if not found:
            available = ", ".join(str(d.SerialNumber()) for d in manager.Devices()) or "none"
            raise ImarkerError(f"no IDS camera {'with serial ' + s.serial if s.serial else 'found'} (connected: {available})")
        desc = found[0]
        if not desc.IsOpenable():
            raise ImarkerError(f"IDS camera {desc.SerialNumber()} is in use by another program (close IDS peak Cockpit)")
        self._device = desc.OpenDevice(peak.DeviceAccessType_Control)
        self.device_serial = str(desc.SerialNumber())
        self._nodes = self._device.RemoteDevice().NodeMaps()[0]
        self._configure()
        self._stream = self._device.DataStreams()[0].OpenDataStream()
        payload = self._node("PayloadSize").Value()
        for _ in range(max(3, self._stream.NumBuffersAnnouncedMinRequired())):
            self._stream.QueueBuffer(self._stream.AllocAndAnnounceBuffer(payload))
        self._node("TLParamsLocked").SetValue(1)
        self._stream.StartAcquisition()
        start = self._node("AcquisitionStart")
        start.Execute()
        start.WaitUntilDone()

    def _configure(self) -> None:
        s = self.settings
        if s.pixel_format is not None:
            self._node("PixelFormat").SetCurrentEntry(s.pixel_format)
        # ROI: offsets to 0 first so a larger width/height is accepted, then size, then offsets.
        if s.width is not None or s.height is not None or s.offset_x is not None or s.offset_y is not None:
            self._node("OffsetX").SetValue(0)
            self._node("OffsetY").SetValue(0)
            for name, value in (("Width", s.width), ("Height", s.height), ("OffsetX", s.offset_x), ("OffsetY", s.offset_y)):
                if value is not None:
                    self._set_int(name, value)
        if s.exposure is not None:
            self._node("ExposureTime").SetValue(float(s.exposure))
        if s.gain is not None:
            self._node("GainSelector").SetCurrentEntry("All")
            self._node("Gain").SetValue(float(s.gain))
        self._node("TriggerSelector").SetCurrentEntry("ExposureStart")
        if s.trigger in ("slave", "software"):
            self._node("TriggerMode").SetCurrentEntry("On")
            self._node("TriggerSource").SetCurrentEntry(s.trigger_line if s.trigger == "slave" else "Software")
            if s.trigger == "slave":
                self._node("TriggerActivation").SetCurrentEntry("RisingEdge")
        else:
            self._node("TriggerMode").SetCurrentEntry("Off")
            if s.fps is not None:
                self._node("AcquisitionFrameRate").SetValue(float(s.fps))
        if s.trigger == "master":
            self._node("LineSelector").SetCurrentEntry(s.output_line)
            self._node("LineMode").SetCurrentEntry("Output")
            self._node("LineSource").SetCurrentEntry("ExposureActive")

    def _set_int(self, name: str, value: int) -> None:
        node = self._node(name)
        lo, hi, inc = node.Minimum(), node.Maximum(), max(1, node.Increment())
        if not lo <= value <= hi or (value - lo) % inc:
            raise ImarkerError(f"ids {name.lower()}={value} is not allowed by this camera: range {lo}..{hi} in steps of {inc}")
        node.SetValue(int(value))

    def _to_array(self, buffer: Any) -> np.ndarray:
        ipl, ext = self._drv.ipl, self._drv.ext
        image = ext.BufferToImage(buffer)
        fmt = self.settings.pixel_format or ""
        if fmt in _MONO:
            return np.array(image.ConvertTo(ipl.PixelFormatName_Mono8).get_numpy_2D(), copy=True)
        return np.array(image.ConvertTo(ipl.PixelFormatName_BGR8).get_numpy_3D(), copy=True)

    def _frames(self) -> Iterator[Frame]:
        s = self.settings
        i = 0
        while not self._closed:
            t0 = time.perf_counter()
            if s.trigger == "software":
                cmd = self._node("TriggerSoftware")
                cmd.Execute()
                cmd.WaitUntilDone()
            try:
                buffer = self._stream.WaitForFinishedBuffer(s.timeout_ms)
            except Exception as exc:  # ids_peak raises its own exception types (Timeout, Aborted)
                if self._closed:
                    return
                hint = " (slave: is the trigger line wired and the master running?)" if s.trigger == "slave" else ""
                raise ImarkerError(f"{self.name}: no frame within {s.timeout_ms} ms: {exc}{hint}") from None
            ts = time.monotonic()
            try:
                if buffer.IsIncomplete():
                    continue
                img = self._to_array(buffer)
                meta = {"device_timestamp_ns": int(buffer.Timestamp_ns()), "device_frame": int(buffer.FrameID()),
                        "serial": self.device_serial}
            finally:
                self._stream.QueueBuffer(buffer)
            acq = (time.perf_counter() - t0) * 1000.0
            yield Frame(img, index=i, timestamp=ts, source=self.name, acquisition_ms=max(acq, 1e-6), meta=meta)
            i += 1

    def close(self) -> None:
        global _lib_users
        if self._closed:
            return
        super().close()
        peak = self._drv.peak
        if self._stream is not None:
            stop = self._node("AcquisitionStop")
            stop.Execute()
            stop.WaitUntilDone()
            self._stream.KillWait()
            self._stream.StopAcquisition(peak.AcquisitionStopMode_Default)
            self._stream.Flush(peak.DataStreamFlushMode_DiscardAll)
            for buffer in self._stream.AnnouncedBuffers():
                self._stream.RevokeBuffer(buffer)
            self._node("TLParamsLocked").SetValue(0)
            self._stream = None
        self._device = None
        if getattr(self, "_lib", False):
            with _lib_lock:
                _lib_users -= 1
                if _lib_users == 0:
                    peak.Library.Close()
            self._lib = False


_OPTIONS = {
    "exposure": float, "gain": float, "fps": float, "width": int, "height": int, "offset_x": int, "offset_y": int,
    "pixel_format": str, "trigger": str.lower, "trigger_line": str, "output_line": str, "timeout_ms": int,
    "threaded": parse_bool, "queue": int,
}


def open_ids_source(rest: str, options: dict[str, Any], driver: SimpleNamespace | None = None) -> Source:
    """Open ``ids:[SERIAL][,key=value...]`` (see the module docstring)."""
    serial, opts = device_options("ids", rest, _OPTIONS)
    if options:
        raise ImarkerError(f"option(s) {', '.join(options)} do not apply to ids:; valid keys: {', '.join(_OPTIONS)}")
    settings = IdsSettings(serial=serial, **opts)
    return threaded_if(IdsSource(settings, driver=driver), settings.threaded, settings.queue)
