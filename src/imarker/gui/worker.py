"""The GUI's worker thread: owns the source iterator and the pipeline, publishes encoded views.

Everything that touches the pipeline or the frames runs in this one thread (the pipeline is not
thread-safe); other threads talk to it through :meth:`LiveSession.call`, which queues a function
and waits for its result. Only views some client displays are JPEG-encoded
(:mod:`~imarker.gui.views`); the looping source is a :class:`~imarker.gui.feed.FrameFeed`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..config import PipelineConfig, resolve_tracking
from ..pipeline import Pipeline
from ..warmup import prepare
from ..sources import Source
from ..types import Frame, FrameResult, ImarkerError, Mode
from .commands import CommandQueue
from .eyedropper import hsv_range_from_pixels, image_for_seq, marker_cells_hint
from .feed import FrameFeed, RateMeter
from .rules import check_session_options, views_grew
from .views import VIEWS, Packet, encode_views, frame_meta, intrinsics_origin, render_views, write_snapshot

__all__ = ["VIEWS", "Packet", "LiveSession", "render_views"]

log = logging.getLogger("imarker")


def _open_pipeline(open_source: Callable[[Mode], Source], cfg: PipelineConfig) -> tuple[Source, Pipeline, str]:
    """Open ``cfg``'s source and a pipeline for it (the tracking it decided); the source is closed
    again if the pipeline cannot be built."""
    src = open_source(cfg.mode)
    try:
        resolved, tracking = resolve_tracking(cfg, src.sequence, src.kind)
        return src, Pipeline(resolved, keep_images=True), tracking
    except BaseException:
        src.close()
        raise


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
        A finite source whose frames fit in this many megabytes is replayed from memory, so the
        loop runs at the pipeline's speed (:class:`~imarker.gui.feed.FrameFeed`); 0: reopened each loop.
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
        check_session_options(max_fps, jpeg_quality, cache_mb)
        self._open = open_source
        self._feed = FrameFeed(int(cache_mb * 1024 * 1024))
        self.max_fps = float(max_fps)
        self.jpeg_quality = int(jpeg_quality)
        self.on_packet = on_packet
        self._commands = CommandQueue()
        self._views: frozenset[str] = frozenset()
        self._max_width: int | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.paused = bool(paused)
        self._steps = 1 if paused else 0
        self._seq = 0
        self._rate = RateMeter()
        self._error = ""
        self.failure: BaseException | None = None
        self.packet: Packet | None = None
        self._recent: deque[Frame] = deque(maxlen=2)  # enough to re-run a temporal pair
        self._images: deque[tuple[int, np.ndarray]] = deque(maxlen=8)  # (seq, raw) for the eyedropper
        self._last: tuple[Frame, FrameResult] | None = None
        #: the configuration as set (stream.tracking may be auto); the pipeline runs it decided
        self._config = config
        source, self._pipe, self._tracking = _open_pipeline(self._open, config)
        try:
            self._begin(source)
            # an error at start-up (exit 2), not a server with a dead worker
            self._feed.prime()
        except BaseException:
            source.close()
            raise

    # -- public API (any thread) ------------------------------------------------------------
    @property
    def config(self) -> PipelineConfig:
        return self._config

    @property
    def _source(self) -> Source:
        return self._feed.source  # type: ignore[return-value]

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
        return intrinsics_origin(self._pipe, self._source.name)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="imarker-gui-worker", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._commands.wake()
        if self._thread is not None:
            self._thread.join(timeout)
        self._source.close()

    def call(self, fn: Callable[[], Any], timeout: float = 30.0) -> Any:
        """Run ``fn()`` in the worker thread and return its result (or raise its exception)."""
        if self._thread is None or not self._thread.is_alive():
            raise ImarkerError(f"the GUI worker is not running{': ' + repr(self.failure) if self.failure else ''}")
        return self._commands.call(fn, timeout)

    def set_views(self, views, max_width: int | None = None) -> None:
        """Views some client displays and the widest they are shown at (device px; None = full
        size): views are encoded only if watched and no wider than shown. A paused session
        re-publishes its frame when a view is added or enlarged."""
        new = frozenset(v for v in views if v in VIEWS)
        width = int(max_width) if max_width else None
        if new != self._views or width != self._max_width:
            grew = views_grew(self._views, self._max_width, new, width)
            self._views, self._max_width = new, width
            if grew and self.paused:
                self._commands.submit(self._republish)

    # -- commands (run in the worker via call) ------------------------------------------------
    def apply_config(self, cfg: PipelineConfig) -> None:
        """Switch to ``cfg``; a mode change reopens the source. Raises ImarkerError and keeps the
        old configuration when the new one cannot run."""
        old = self._pipe.config
        if cfg.mode != old.mode:
            # raises on e.g. spatial without a pair: nothing changed yet
            src, pipe, tracking = _open_pipeline(self._open, cfg)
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
        return hsv_range_from_pixels(image_for_seq(self._images, seq), region, **kw)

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
        return write_snapshot(out_dir, name, frame, result, self._pipe, self._config)

    def current(self) -> dict[str, Any] | None:
        """The latest published metadata (JSON-able)."""
        return None if self.packet is None else dict(self.packet.meta)

    # -- the loop -------------------------------------------------------------------------------
    def _begin(self, source: Source) -> None:
        """Start reading ``source`` from its first frame."""
        self._feed.begin(source)
        self._pipe.adopt_intrinsics(source)
        self._recent.clear()

    def _run(self) -> None:
        try:
            # the kernels before the first frame (a first run compiles them for about a minute)
            prepare(announce=lambda notice: log.warning("gui: %s", notice))
            while not self._stop.is_set():
                if self.paused and self._steps == 0:
                    self._commands.serve(timeout=0.1)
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
                self._commands.serve(timeout=max(0.0, remaining))
        except BaseException as exc:  # recorded for the page and re-raised into the thread's log
            self.failure = exc
            self._publish_error(f"worker stopped: {exc!r}")
            raise

    def _next_frame(self) -> Frame | None:
        frame = self._feed.pull()
        if frame is not None:
            return frame
        if self._feed.frames_this_pass == 0:
            self.paused = True
            self._publish_error(f"source {self._source.name!r} produced no frames")
            return None
        self._pipe.reset()  # the loop's seam is not a real frame-to-frame step
        self._recent.clear()
        if not self._feed.replay():  # the whole source is not in memory: reopen it
            self._source.close()
            self._begin(self._open(self._pipe.config.mode))
        return None

    def _process(self, frame: Frame) -> None:
        try:
            result = self._pipe.process(frame)
        except Exception as exc:  # noqa: BLE001 - one bad frame or setting must not kill the worker
            # an ImarkerError: the frame does not suit the current settings (grey frame in masking
            # mode, ...), shown in the page until the user changes them; the loop goes on
            internal = f"internal error on this frame: {type(exc).__name__}: {exc}"
            message = str(exc) if isinstance(exc, ImarkerError) else internal
            if message != self._error:
                log.warning("gui: %s", message)
            self._publish_error(message, frame)
            return
        self._error = ""
        self._last = (frame, result)
        self._rate.tick()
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
            "fps": round(self._rate.fps, 2),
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
        jpegs = encode_views(frame, result, self._pipe, self._views, self._max_width, self.jpeg_quality)
        meta = frame_meta(self._base_meta(), frame, result, self._seq, time.perf_counter() - t0)
        self._emit(Packet(self._seq, meta, jpegs))

    def _emit(self, packet: Packet) -> None:
        self.packet = packet
        if self.on_packet is not None:
            self.on_packet(packet)
