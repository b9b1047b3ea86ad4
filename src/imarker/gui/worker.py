"""The GUI's worker thread: owns the source iterator and the pipeline, publishes encoded views.

Everything that touches the pipeline or the frames runs in this one thread (the pipeline is not
thread-safe); other threads talk to it through :meth:`LiveSession.call`, which queues a function
and waits for its result. Only views some client displays are JPEG-encoded.
"""

from __future__ import annotations

import concurrent.futures
import json
import logging
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterator

import cv2
import numpy as np

from ..config import PipelineConfig, config_to_dict, resolve_tracking
from ..drawing import DEBUG_VIEWS, debug_views
from ..fileio import write_image, write_text
from ..pipeline import Pipeline
from ..sources import Source
from ..types import Frame, FrameResult, ImarkerError, Mode
from .eyedropper import hsv_range_from_pixels, marker_cells_hint
from .files import output_path

__all__ = ["VIEWS", "Packet", "LiveSession", "render_views"]

log = logging.getLogger("imarker")

#: the views the page can show, in display order (:data:`imarker.drawing.DEBUG_VIEWS`)
VIEWS = DEBUG_VIEWS


@dataclass
class Packet:
    """One published frame: JSON metadata and the encoded images of the views being watched
    (JPEG; lossless PNG for 0/255 masks, so a mask stays a mask in the page)."""

    seq: int
    meta: dict[str, Any]
    jpegs: dict[str, bytes] = field(default_factory=dict)


def render_views(frame: Frame, result: FrameResult, pipe: Pipeline, views) -> dict[str, np.ndarray]:
    """The requested views of one processed frame as uint8 images (missing ones left out)."""
    m = pipe.config.marker
    return debug_views(frame, result, views, pipe.intrinsics, sizes=m.sizes, default_size=m.size)


def _result_meta(result: FrameResult) -> dict[str, Any]:
    meta = result.to_dict()
    for d, out in zip(result.detections, meta["markers"]):
        out["distance"] = None if d.pose is None else d.pose.distance
    meta["timings_ms"]["total"] = round(result.timings.total, 4)
    return meta


class LiveSession:
    """A looping source + pipeline in a worker thread.

    Parameters
    ----------
    open_source : callable(Mode) -> Source
        Opens the source for a mode; called again when a finite source ends (the GUI loops it)
        and when the mode changes (the built-in ``sim:`` scene depends on the mode).
    config : PipelineConfig
    max_fps : float
        Upper bound on the processing rate (finite sources would otherwise spin); live cameras
        set their own pace below it.
    jpeg_quality : int
        JPEG quality of the streamed views, 1-100.
    on_packet : callable(Packet), optional
        Called from the worker thread after every published frame.
    paused : bool
        Start paused on the first frame.
    cache_mb : float
        A finite source (known length: sim with frames=N, folders, videos) whose frames fit in
        this many megabytes is read once and then replayed from memory, so the loop runs at the
        pipeline's speed rather than the renderer's or decoder's (replayed frames have
        ``acquisition_ms`` 0). 0 disables the cache: the source is reopened at each loop.
    """

    def __init__(
        self,
        open_source: Callable[[Mode], Source],
        config: PipelineConfig,
        max_fps: float = 30.0,
        jpeg_quality: int = 80,
        on_packet: Callable[[Packet], None] | None = None,
        paused: bool = False,
        cache_mb: float = 512.0,
    ) -> None:
        if not max_fps > 0:
            raise ImarkerError(f"max_fps must be > 0, got {max_fps}")
        if cache_mb < 0:
            raise ImarkerError(f"cache_mb must be >= 0, got {cache_mb}")
        if not 1 <= jpeg_quality <= 100:
            raise ImarkerError(f"jpeg_quality must be in 1-100, got {jpeg_quality}")
        self._open = open_source
        self._cache_limit = int(cache_mb * 1024 * 1024)
        self._cache: list[Frame] | None = None
        self._cache_bytes = 0
        self._replaying = False
        self.max_fps = float(max_fps)
        self.jpeg_quality = int(jpeg_quality)
        self.on_packet = on_packet
        self._commands: queue.Queue = queue.Queue()
        self._views: frozenset[str] = frozenset()
        self._max_width: int | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.paused = bool(paused)
        self._steps = 1 if paused else 0
        self._seq = 0
        self._fps = 0.0
        self._last_t = 0.0
        self._error = ""
        self.failure: BaseException | None = None
        self.packet: Packet | None = None
        self._recent: deque[Frame] = deque(maxlen=2)  # enough to re-run a temporal pair
        self._images: deque[tuple[int, np.ndarray]] = deque(maxlen=8)  # (seq, raw) for the eyedropper
        self._last: tuple[Frame, FrameResult] | None = None
        self._pending: Frame | None = None
        self._source = self._open(config.mode)
        try:
            #: the configuration as set (stream.tracking may be auto); the pipeline runs it decided
            self._config = config
            resolved, self._tracking = resolve_tracking(config, self._source.sequence, self._source.kind)
            self._pipe = Pipeline(resolved, keep_images=True)
            self._begin(self._source)
            # read the first frame now: a source that opens but cannot deliver (an unreadable
            # image, a dead camera) is an error at start-up (exit 2), not a server with a dead worker
            try:
                self._pending = next(self._it)
            except StopIteration:
                raise ImarkerError(f"source {self._source.name!r} produced no frames") from None
        except BaseException:
            self._source.close()
            raise

    # -- public API (any thread) ------------------------------------------------------------
    @property
    def config(self) -> PipelineConfig:
        return self._config

    @property
    def source_name(self) -> str:
        return self._source.name

    @property
    def is_pair(self) -> bool:
        return bool(self._source.is_pair)

    @property
    def intrinsics_origin(self) -> str:
        """Where the poses' camera model comes from: the ``camera`` file, the source's own model
        (the simulator's, a RealSense's, a bag's camera_info), or ``""`` (no poses)."""
        k = self._pipe.intrinsics
        if self._pipe.config.camera:
            return str(self._pipe.config.camera)
        if k is None:
            return ""
        return f"the source's own ({self._source.name}, {k.width}x{k.height})"

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="imarker-gui-worker", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._commands.put(None)
        if self._thread is not None:
            self._thread.join(timeout)
        self._source.close()

    def call(self, fn: Callable[[], Any], timeout: float = 30.0) -> Any:
        """Run ``fn()`` in the worker thread and return its result (or raise its exception)."""
        if self._thread is None or not self._thread.is_alive():
            raise ImarkerError(f"the GUI worker is not running{': ' + repr(self.failure) if self.failure else ''}")
        fut: concurrent.futures.Future = concurrent.futures.Future()
        self._commands.put((fn, fut))
        return fut.result(timeout)

    def set_views(self, views, max_width: int | None = None) -> None:
        """Views some client displays and the widest they are shown at (device px; None = full
        size): views are encoded only if watched and no wider than shown. A paused session
        re-publishes its frame when a view is added or enlarged."""
        new = frozenset(v for v in views if v in VIEWS)
        width = int(max_width) if max_width else None
        if new != self._views or width != self._max_width:
            grew = not new <= self._views or (self._max_width is not None and (width is None or width > self._max_width))
            self._views, self._max_width = new, width
            if grew and self.paused:
                self._commands.put((self._republish, concurrent.futures.Future()))

    # -- commands (run in the worker via call) ------------------------------------------------
    def apply_config(self, cfg: PipelineConfig) -> None:
        """Switch to ``cfg``; a mode change reopens the source. Raises ImarkerError and keeps the
        old configuration when the new one cannot run."""
        old = self._pipe.config
        if cfg.mode != old.mode:
            src = self._open(cfg.mode)  # raises on e.g. spatial without a pair: nothing changed yet
            try:
                resolved, tracking = resolve_tracking(cfg, src.sequence, src.kind)
                pipe = Pipeline(resolved, keep_images=True)
            except BaseException:
                src.close()
                raise
            self._tracking = tracking
            self._source.close()
            self._pipe = pipe
            self._begin(src)
            self._last = None
        else:
            resolved, tracking = resolve_tracking(cfg, self._source.sequence, self._source.kind)
            try:
                self._pipe.update(resolved)
            except BaseException:
                self._pipe.update(old)
                raise
            self._tracking = tracking
        self._config = cfg
        self._error = ""
        if self.paused and self._recent:
            self._reprocess()

    def pause(self, paused: bool) -> None:
        """Pause or resume; the current frame is re-published so clients see the new state."""
        if bool(paused) != self.paused:
            self.paused = bool(paused)
            self._republish()

    def step(self) -> None:
        """Process one more frame while paused."""
        self.paused = True
        self._steps += 1

    def eyedropper(self, region, seq: int | None = None, **kw) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
        """HSV range of ``region`` in the raw frame ``seq`` (the latest when None or forgotten)."""
        image = None
        for s, img in reversed(self._images):
            if seq is None or s == seq:
                image = img
                break
        if image is None:
            if not self._images:
                raise ImarkerError("no frame yet: wait for the first frame before using the eyedropper")
            image = self._images[-1][1]
        return hsv_range_from_pixels(image, region, **kw)

    def eyedropper_hint(self, region) -> str:
        """A hint when ``region`` lies on a marker the current frame's result found ("" otherwise)."""
        if self._last is None:
            return ""
        frame, result = self._last
        return marker_cells_hint(frame.image.shape, region, {d.id: d.corners for d in result.detections})

    def snapshot(self, out_dir: str | Path, name: str) -> list[str]:
        """Write every view (PNG) and the result JSON of the current frame; returns file names."""
        if self._last is None:
            raise ImarkerError("no frame yet: wait for the first frame before saving a snapshot")
        frame, result = self._last
        written = []
        for view, img in render_views(frame, result, self._pipe, VIEWS).items():
            path = output_path(out_dir, f"{name}_{view}", ".png")
            write_image(path, img)  # atomic; raises ImarkerError naming the path
            written.append(path.name)
        path = output_path(out_dir, name, ".json")
        doc = {**_result_meta(result), "config": config_to_dict(self._config)}
        write_text(path, json.dumps(doc, indent=2))
        written.append(path.name)
        return written

    def current(self) -> dict[str, Any] | None:
        """The latest published metadata (JSON-able)."""
        return None if self.packet is None else dict(self.packet.meta)

    # -- the loop -------------------------------------------------------------------------------
    def _begin(self, source: Source) -> None:
        """Start reading ``source`` from its first frame."""
        self._source = source
        self._pipe.adopt_intrinsics(source)
        self._it = iter(source)
        self._frames_this_pass = 0
        self._recent.clear()
        self._replaying = False
        self._cache = [] if self._cache_limit and source.length is not None else None
        self._cache_bytes = 0

    def _replay(self) -> Iterator[Frame]:
        for f in list(self._cache or []):
            yield replace(f, acquisition_ms=0.0, meta={k: v for k, v in f.meta.items() if k != "gui_acquired"})

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                if self.paused and self._steps == 0:
                    self._serve(timeout=0.1)
                    continue
                t0 = time.perf_counter()
                try:
                    frame = self._next_frame()
                except Exception as exc:  # noqa: BLE001 - a failing source pauses, the worker lives
                    log.warning("gui: source %s failed: %s", self._source.name, exc)
                    self.paused, self._steps = True, 0
                    self._publish_error(f"source failed: {exc}; press step or play to retry")
                    continue
                if frame is None:
                    continue
                if self._steps:
                    self._steps -= 1
                self._recent.append(frame)
                self._process(frame)
                # pace finite sources without delaying commands
                remaining = 1.0 / self.max_fps - (time.perf_counter() - t0)
                self._serve(timeout=max(0.0, remaining))
        except BaseException as exc:  # recorded for the page and re-raised into the thread's log
            self.failure = exc
            self._publish_error(f"worker stopped: {exc!r}")
            raise

    def _serve(self, timeout: float) -> None:
        """Run queued commands; wait up to ``timeout`` s for the first one."""
        deadline = time.perf_counter() + timeout
        while True:
            try:
                item = self._commands.get(timeout=max(0.0, deadline - time.perf_counter()))
            except queue.Empty:
                return
            if item is None:
                return
            fn, fut = item
            try:
                fut.set_result(fn())
            except BaseException as exc:
                fut.set_exception(exc)
            if deadline - time.perf_counter() <= 0:
                return

    def _next_frame(self) -> Frame | None:
        if self._pending is not None:
            frame, self._pending = self._pending, None
            return self._keep(frame)
        try:
            frame = next(self._it)
        except StopIteration:
            if self._frames_this_pass == 0:
                self.paused = True
                self._publish_error(f"source {self._source.name!r} produced no frames")
                return None
            self._pipe.reset()  # the loop's seam is not a real frame-to-frame step
            self._recent.clear()
            self._frames_this_pass = 0
            if self._cache is not None:  # the whole source is in memory: replay it
                self._replaying = True
                self._it = self._replay()
            else:
                self._source.close()
                self._begin(self._open(self._pipe.config.mode))
            return None
        return self._keep(frame)

    def _keep(self, frame: Frame) -> Frame:
        self._frames_this_pass += 1
        if self._cache is not None and not self._replaying:
            self._cache_bytes += frame.image.nbytes + (0 if frame.second is None else frame.second.nbytes)
            if self._cache_bytes > self._cache_limit:
                self._cache = None
            else:
                self._cache.append(frame)
        frame.meta = {**frame.meta, "gui_acquired": time.time()}
        return frame

    def _process(self, frame: Frame) -> None:
        try:
            result = self._pipe.process(frame)
        except ImarkerError as exc:
            # the frame does not suit the current settings (grey frame in masking mode, ...):
            # shown in the page until the user changes them; the loop goes on
            if str(exc) != self._error:
                log.warning("gui: %s", exc)
            self._publish_error(str(exc), frame)
            return
        except Exception as exc:  # noqa: BLE001 - one bad frame or setting must not kill the worker
            message = f"internal error on this frame: {type(exc).__name__}: {exc}"
            if message != self._error:
                log.warning("gui: %s", message)
            self._publish_error(message, frame)
            return
        self._error = ""
        self._last = (frame, result)
        now = time.perf_counter()
        if self._last_t:
            dt = now - self._last_t
            self._fps = 1.0 / dt if not self._fps else 0.9 * self._fps + 0.1 / max(dt, 1e-6)
        self._last_t = now
        try:
            self._publish()
        except Exception as exc:  # noqa: BLE001 - drawing/encoding one frame failed: shown, loop goes on
            self._publish_error(f"could not draw this frame: {exc}", frame)

    def _reprocess(self) -> None:
        """Re-run the kept frames under the new settings (paused: show their effect at once)."""
        self._pipe.reset()
        for f in self._recent:
            try:
                result = self._pipe.process(f)
            except Exception as exc:  # noqa: BLE001 - shown in the page; the worker goes on
                self._publish_error(str(exc) if isinstance(exc, ImarkerError) else f"internal error: {exc!r}", f)
                return
            self._last = (f, result)
        self._publish()

    def _republish(self) -> None:
        if self._last is not None:
            self._publish()

    def _base_meta(self) -> dict[str, Any]:
        return {
            "mode": self._pipe.config.mode.value,
            "source": self._source.name,
            "paused": self.paused,
            "fps": round(self._fps, 2),
            "max_fps": self.max_fps,
            "tracking": self._tracking,
            "error": self._error,
            "views": sorted(self._views),
        }

    def _publish_error(self, message: str, frame: Frame | None = None) -> None:
        self._error = message
        self._seq += 1
        meta = self._base_meta()
        meta.update(seq=self._seq, frame=None if frame is None else frame.index, markers=[], timings_ms={})
        self._emit(Packet(self._seq, meta))

    def _publish(self) -> None:
        frame, result = self._last  # type: ignore[misc]
        self._seq += 1
        self._images.append((self._seq, frame.image))
        t0 = time.perf_counter()
        jpegs = {}
        binary = {"revealed": result.revealed_is_binary, "detector_input": result.detector_input_is_binary}
        for view, img in render_views(frame, result, self._pipe, sorted(self._views)).items():
            mask = binary.get(view, False)
            if self._max_width is not None and img.shape[1] > self._max_width:
                # encode at the size shown: a quarter of the pixels for a side-by-side grid
                size = (self._max_width, max(1, round(img.shape[0] * self._max_width / img.shape[1])))
                img = cv2.resize(img, size, interpolation=cv2.INTER_NEAREST if mask else cv2.INTER_AREA)
            if mask:
                ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
            else:
                ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            if not ok:
                raise ImarkerError(f"image encoding of the {view} view failed")
            jpegs[view] = buf.tobytes()
        meta = self._base_meta()
        meta.update(_result_meta(result))
        h, w = frame.image.shape[:2]
        meta.update(
            seq=self._seq,
            width=w,
            height=h,
            encode_ms=round((time.perf_counter() - t0) * 1000.0, 3),
            t_acquired=frame.meta.get("gui_acquired", time.time()),
            t_published=time.time(),
            skipped=result.skipped,
            binary_views=binary,
            info={k: v for k, v in result.info.items() if isinstance(v, (int, float, str, bool))},
        )
        self._emit(Packet(self._seq, meta, jpegs))

    def _emit(self, packet: Packet) -> None:
        self.packet = packet
        if self.on_packet is not None:
            self.on_packet(packet)
