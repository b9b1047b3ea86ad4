"""Fakes at the driver boundary of the camera sources: recorded frames and metadata, no hardware.

Each fake implements exactly the calls the device module makes (cv2.VideoCapture via
``VideoCaptureDevice``'s five methods, pyrealsense2, ids_peak + ids_peak_ipl), and records the
settings it was given so tests can check what would have reached the device.
"""

from __future__ import annotations

from functools import partial
from types import SimpleNamespace

import numpy as np


def recorded_frames(n=6, shape=(48, 64, 3), seed=0):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 255, shape, dtype=np.uint8) for _ in range(n)]


# ---------------------------------------------------------------- UVC (VideoCaptureDevice)
class FakeCapture:
    """Stands in for ``VideoCaptureDevice``; ``unplug_after`` frames, then ``read`` fails."""

    opened_count = 0

    def __init__(self, frames, opened=True, unplug_after=None, honour=("width", "height", "fps", "fourcc"),
                 settable=("width", "height", "fps", "fourcc", "buffersize", "auto_exposure", "exposure")):
        self.frames = list(frames)
        self.opened = opened
        self.unplug_after = unplug_after
        self.honour = set(honour)
        self.settable = set(settable)
        h, w = self.frames[0].shape[:2] if self.frames else (0, 0)
        self.props = {"width": w, "height": h, "fps": 30.0, "fourcc": 0.0, "pos_msec": 0.0, "frame_count": -1.0}
        self.sets = []
        self.pos = 0
        self.released = False

    def is_opened(self):
        return self.opened

    def set(self, prop, value):
        self.sets.append((prop, value))
        if prop in self.honour:
            self.props[prop] = value
        return prop in self.settable

    def get(self, prop):
        return float(self.props.get(prop, 0.0))

    def read(self):
        if self.unplug_after is not None and self.pos >= self.unplug_after:
            return None
        if self.pos >= len(self.frames):
            return None
        img = self.frames[self.pos]
        self.pos += 1
        self.props["pos_msec"] = self.pos * 33.3
        return img.copy()

    def release(self):
        self.released = True


class FakeCaptureFactory:
    """Returns the prepared captures one per open (reconnection opens a new one)."""

    def __init__(self, captures):
        self.captures = list(captures)
        self.calls = []

    def __call__(self, target, backend):
        self.calls.append((target, backend))
        if not self.captures:
            return FakeCapture([], opened=False)
        return self.captures.pop(0)


# ---------------------------------------------------------------- pyrealsense2
class _Enum(SimpleNamespace):
    pass


class _RsSensor:
    def __init__(self, ctx, name):
        self.ctx, self.name = ctx, name

    def supports(self, option):
        return option != self.ctx.rs.option.gain or self.name == "color"

    def set_option(self, option, value):
        self.ctx.state.options[(self.name, option)] = value


class _RsDevice:
    def __init__(self, ctx):
        self.ctx = ctx

    def get_info(self, key):
        assert key == self.ctx.rs.camera_info.serial_number
        return self.ctx.serial

    def first_color_sensor(self):
        return _RsSensor(self.ctx, "color")

    def first_depth_sensor(self):
        return _RsSensor(self.ctx, "depth")


class _RsVideoFrame:
    def __init__(self, img, n):
        self.img, self.n = img, n

    def __bool__(self):
        return True

    def get_data(self):
        return memoryview(self.img)

    def get_timestamp(self):
        return 1000.0 + 33.3 * self.n

    def get_frame_number(self):
        return 100 + self.n


class _RsFrameset:
    def __init__(self, ctx, img, n):
        self.ctx, self.f = ctx, _RsVideoFrame(img, n)

    def get_color_frame(self):
        assert self.ctx.state.streams[0][0] == self.ctx.rs.stream.color
        return self.f

    def get_infrared_frame(self, index):
        assert self.ctx.state.streams[0][0] == self.ctx.rs.stream.infrared and index == 1
        return self.f


class _RsProfile:
    def __init__(self, ctx):
        self.ctx = ctx

    def get_device(self):
        return _RsDevice(self.ctx)

    def get_stream(self, stream):
        intr = self.ctx.intr
        return SimpleNamespace(as_video_stream_profile=lambda: SimpleNamespace(get_intrinsics=lambda: intr))


class _RsConfig:
    def __init__(self, ctx):
        self.ctx = ctx

    def enable_device(self, s):
        self.ctx.state.device = s

    def enable_stream(self, *args):
        self.ctx.state.streams.append(args)


class _RsPipeline:
    def __init__(self, ctx):
        self.ctx, self.n = ctx, 0

    def start(self, cfg):
        if self.ctx.fail_start:
            raise RuntimeError("Couldn't resolve requests")
        self.ctx.state.started = True
        return _RsProfile(self.ctx)

    def wait_for_frames(self, timeout_ms):
        frames = self.ctx.frames
        if self.n >= len(frames):
            raise RuntimeError("Frame didn't arrive within %d" % timeout_ms)
        fs = _RsFrameset(self.ctx, frames[self.n], self.n)
        self.n += 1
        return fs

    def stop(self):
        self.ctx.state.stopped = True


def fake_pyrealsense2(frames, intr=None, fail_start=False, serial="123456789"):
    """A stand-in for the ``pyrealsense2`` module delivering ``frames`` (BGR or grey arrays)."""
    rs = SimpleNamespace()
    rs.stream = _Enum(color="stream.color", infrared="stream.infrared")
    rs.format = _Enum(bgr8="format.bgr8", y8="format.y8")
    rs.option = _Enum(exposure="option.exposure", gain="option.gain", enable_auto_exposure="option.enable_auto_exposure",
                      emitter_enabled="option.emitter_enabled")
    rs.distortion = _Enum(none="distortion.none", brown_conrady="distortion.brown_conrady",
                          modified_brown_conrady="distortion.modified_brown_conrady",
                          inverse_brown_conrady="distortion.inverse_brown_conrady", ftheta="distortion.ftheta")
    rs.camera_info = _Enum(serial_number="camera_info.serial_number")
    h, w = frames[0].shape[:2]
    intr = intr or SimpleNamespace(width=w, height=h, fx=600.0, fy=601.0, ppx=w / 2 - 0.5, ppy=h / 2 + 0.5,
                                   model=rs.distortion.brown_conrady, coeffs=[0.1, -0.05, 0.0, 0.0, 0.0])
    state = SimpleNamespace(streams=[], device=None, options={}, started=False, stopped=False)
    rs.state = state
    ctx = SimpleNamespace(rs=rs, state=state, frames=frames, intr=intr, fail_start=fail_start, serial=serial)
    rs.pipeline, rs.config = partial(_RsPipeline, ctx), partial(_RsConfig, ctx)
    return rs


# ---------------------------------------------------------------- ids_peak
class _IdsNode:
    def __init__(self, ctx, name):
        self.ctx, self.name = ctx, name

    def SetValue(self, v):
        self.ctx.state.nodes[self.name] = v

    def SetCurrentEntry(self, v):
        self.ctx.state.nodes[self.name] = v

    def Value(self):
        return 1000 if self.name == "PayloadSize" else self.ctx.state.nodes.get(self.name, 0)

    def Minimum(self):
        return 0 if self.name.startswith("Offset") else 16

    def Maximum(self):
        return {"Width": self.ctx.roi_max[0], "Height": self.ctx.roi_max[1]}.get(self.name, 4096)

    def Increment(self):
        return 8 if self.name in ("Width", "OffsetX") else 2

    def Execute(self):
        self.ctx.state.executed.append(self.name)

    def WaitUntilDone(self):
        pass


class _IdsNodeMap:
    def __init__(self, ctx):
        self.ctx = ctx

    def FindNode(self, name):
        return _IdsNode(self.ctx, name)


class _IdsBuffer:
    def __init__(self, n):
        self.n = n

    def IsIncomplete(self):
        return False

    def Timestamp_ns(self):
        return 5_000_000 + 33_000_000 * self.n

    def FrameID(self):
        return 7 + self.n


class _IdsDataStream:
    def __init__(self, ctx):
        self.ctx = ctx
        self.n = 0
        self.announced = []

    def NumBuffersAnnouncedMinRequired(self):
        return 2

    def AllocAndAnnounceBuffer(self, size):
        b = object()
        self.announced.append(b)
        return b

    def QueueBuffer(self, b):
        self.ctx.state.queued += 1

    def StartAcquisition(self):
        self.ctx.state.acquiring = True

    def WaitForFinishedBuffer(self, timeout_ms):
        if self.n >= len(self.ctx.frames):
            raise RuntimeError(f"Wait timed out after {timeout_ms} ms")
        b = _IdsBuffer(self.n)
        self.n += 1
        return b

    def KillWait(self):
        pass

    def StopAcquisition(self, mode):
        self.ctx.state.acquiring = False

    def Flush(self, mode):
        pass

    def AnnouncedBuffers(self):
        return list(self.announced)

    def RevokeBuffer(self, b):
        self.ctx.state.revoked += 1


class _IdsDevice:
    def __init__(self, ctx):
        self.ctx = ctx

    def RemoteDevice(self):
        return SimpleNamespace(NodeMaps=lambda: [_IdsNodeMap(self.ctx)])

    def DataStreams(self):
        return [SimpleNamespace(OpenDataStream=partial(_IdsDataStream, self.ctx))]


class _IdsDescriptor:
    def __init__(self, ctx, serial):
        self.ctx, self.serial = ctx, serial

    def SerialNumber(self):
        return self.serial

    def IsOpenable(self):
        return self.ctx.openable

    def OpenDevice(self, access):
        self.ctx.state.access = access
        return _IdsDevice(self.ctx)


class _IdsManager:
    def __init__(self, ctx):
        self.ctx = ctx

    def Update(self):
        pass

    def Devices(self):
        return [_IdsDescriptor(self.ctx, s) for s in self.ctx.serials]


class _IdsLibrary:
    def __init__(self, ctx):
        self.ctx = ctx

    def Initialize(self):
        self.ctx.state.initialized += 1

    def Close(self):
        self.ctx.state.closed += 1


class _IdsImage:
    def __init__(self, img):
        self.img = img

    def ConvertTo(self, fmt):
        img = self.img
        if fmt == "Mono8" and img.ndim == 3:
            img = img[..., 1]
        return SimpleNamespace(get_numpy_3D=lambda: img, get_numpy_2D=lambda: img)


def fake_ids_peak(frames, serials=("4104000001",), openable=True, roi_max=(2048, 1536)):
    """A stand-in for ``SimpleNamespace(peak=ids_peak, ipl=ids_peak_ipl, ext=ids_peak_ipl_extension)``."""
    state = SimpleNamespace(nodes={}, executed=[], initialized=0, closed=0, queued=0, revoked=0, acquiring=False)
    ctx = SimpleNamespace(state=state, frames=frames, serials=serials, openable=openable, roi_max=roi_max)
    peak = SimpleNamespace(
        Library=_IdsLibrary(ctx), DeviceManager=SimpleNamespace(Instance=lambda: _IdsManager(ctx)),
        DeviceAccessType_Control="control", AcquisitionStopMode_Default="default",
        DataStreamFlushMode_DiscardAll="discard",
    )
    ipl = SimpleNamespace(PixelFormatName_BGR8="BGR8", PixelFormatName_Mono8="Mono8")
    ext = SimpleNamespace(BufferToImage=lambda b: _IdsImage(frames[b.n]))
    return SimpleNamespace(peak=peak, ipl=ipl, ext=ext, state=state)
