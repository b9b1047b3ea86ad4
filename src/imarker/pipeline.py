"""The detection pipeline: reveal -> post-process -> recognise -> pose, with the paper's stage timings.

Streams searched in windows (``stream.tracking``) run the same stages through
:class:`~imarker.stream.search.TrackedSearch`.

Example
-------
>>> from imarker.config import PipelineConfig
>>> from imarker.pipeline import Pipeline
>>> pipe = Pipeline(PipelineConfig(mode="thresholding"))      # doctest: +SKIP
>>> for result in pipe.run(open_source("uv_frames/")):         # doctest: +SKIP
...     print(result.index, [d.id for d in result.detections])
"""

from __future__ import annotations

import logging
from typing import Iterable, Iterator

import cv2
import numpy as np

from .bundle import estimate_bundle_poses, load_maps
from .camera import IntrinsicsFit, load_intrinsics
from .config import PipelineConfig, PostprocessParams
from .pose import estimate_poses
from .postprocess import postprocess
from .recognition import MarkerDetector
from .reveal import make_revealer
from .reveal.base import RevealOutput, Revealer, frame_note
from .rig import RigCalibration
from .stream import TrackedSearch
from .tracking import PoseTracker
from .types import OWN, CameraIntrinsics, Detection, Frame, FrameResult, ImarkerError, Mode, StageTimings, OwnValue, reading_order

__all__ = ["Pipeline", "OWN"]

log = logging.getLogger("imarker")


class Pipeline:
    """Runs one mode's stages on frames and returns :class:`FrameResult` objects.

    Parameters
    ----------
    config : PipelineConfig
        Every parameter; ``config.camera`` is loaded when ``intrinsics`` is not given.
    intrinsics : CameraIntrinsics, optional
        Camera model for pose; without it poses are None (one warning is logged).
    rig : RigCalibration, optional
        Dual-vision alignment; otherwise ``config.reveal.spatial.rig`` or automatic estimation.
    keep_images : bool
        Keep the reveal output (``revealed``) and the detector input (``detector_input``) in each
        result (see :class:`~imarker.types.FrameResult`).
    """

    def __init__(
        self,
        config: PipelineConfig | None = None,
        intrinsics: CameraIntrinsics | None = None,
        rig: RigCalibration | None = None,
        keep_images: bool = False,
    ) -> None:
        config = config or PipelineConfig()
        if not isinstance(config, PipelineConfig):
            raise ImarkerError(f"config must be a PipelineConfig, got {type(config).__name__}")
        if intrinsics is None and config.camera:
            intrinsics = load_intrinsics(config.camera)
        self.intrinsics = intrinsics
        self.keep_images = keep_images
        self._rig = rig
        self._warned_no_intrinsics = False
        self._fit = IntrinsicsFit()
        self._tracked: TrackedSearch | None = None
        self._scouts: dict[bool, MarkerDetector] | None = None
        self._config = config
        self._build(config, None)

    @property
    def config(self) -> PipelineConfig:
        return self._config

    @property
    def mode(self) -> Mode:
        return self._config.mode

    @property
    def revealer(self) -> Revealer:
        return self._revealer

    @property
    def tracked_search(self) -> TrackedSearch | None:
        """The tracked search of streams (None while ``stream.tracking`` is off)."""
        return self._tracked

    def _build(self, new: PipelineConfig, old: PipelineConfig | None) -> None:
        def changed(*parts: str) -> bool:
            return old is None or any(getattr(new, p) != getattr(old, p) for p in parts)

        if changed("mode", "reveal"):
            self._revealer = make_revealer(new, self._rig)
        if changed("map"):
            # marker maps and tracking (imarker.bundle, imarker.tracking): off unless configured
            self._maps = load_maps(new.map.file) if new.map.file else []
        if changed("tracking"):
            self._tracker = PoseTracker(new.tracking) if new.tracking.enabled else None
        if changed("marker", "recognition"):
            # one detector tuned for revealed binary masks, one for grey images (printed markers,
            # multi-window thresholding): chosen per frame by what post-processing produced
            self._detectors = {b: MarkerDetector(new.marker, new.recognition, binary_input=b) for b in (True, False)}
            self._scouts = None
        if not new.stream.tracking_on:
            self._tracked = None
            return
        if self._scouts is None:
            # the downscaled border search only locates new markers (decoded again at full
            # resolution in their own window): no small-candidate retries, no corner refinement
            scout = new.recognition.model_copy(update={"escalate": "off", "corner_refinement": "none"})
            self._scouts = {b: MarkerDetector(new.marker, scout, binary_input=b) for b in (True, False)}
        if self._tracked is None or changed("stream") or new.marker.dictionary != old.marker.dictionary:
            self._tracked = TrackedSearch(self)
        elif changed("mode", "reveal", "postprocess"):
            self._tracked.reset()  # the tracks were found with other stages

    def update(self, config: PipelineConfig) -> None:
        """Switch to a new configuration; stages whose parameters did not change keep their state."""
        if not isinstance(config, PipelineConfig):
            raise ImarkerError(f"config must be a PipelineConfig, got {type(config).__name__}")
        if config.camera and config.camera != self._config.camera:
            self.intrinsics = load_intrinsics(config.camera)
        old, self._config = self._config, config
        self._build(config, old)

    def reset(self) -> None:
        """Forget state carried between frames (temporal reference, cached homography, tracked markers)."""
        self._revealer.reset()
        if self._tracker is not None:
            self._tracker.reset()
        if self._tracked is not None:
            self._tracked.reset()

    def process(
        self, frame: Frame, intrinsics: CameraIntrinsics | None | OwnValue = OWN, keep_images: bool | None = None
    ) -> FrameResult:
        """Run every stage on one frame (or pair).

        With ``config.stream.tracking`` the frame is searched where the markers of the last
        frames allow (see :mod:`imarker.stream`); ``result.info["stream"]`` says how.

        Parameters
        ----------
        frame : Frame
        intrinsics : CameraIntrinsics or None, optional
            The camera model of this frame (a ROS node's camera_info, scaled to the image); None:
            no poses for this frame; by default the pipeline's own (:attr:`intrinsics`).
        keep_images : bool, optional
            Keep this frame's reveal output and detector input; by default the pipeline's
            ``keep_images``.

        Raises
        ------
        ImarkerError
            If the frame does not suit the mode (grey frame for masking, no second view for
            spatial, size change mid-stream).
        """
        if not isinstance(frame, Frame):
            raise ImarkerError(f"frame must be an imarker.types.Frame, got {type(frame).__name__}")
        if intrinsics is not OWN and intrinsics is not None and not isinstance(intrinsics, CameraIntrinsics):
            raise ImarkerError(f"intrinsics must be CameraIntrinsics or None, got {type(intrinsics).__name__}")
        keep = self.keep_images if keep_images is None else bool(keep_images)
        timings = StageTimings(acquisition=float(frame.acquisition_ms))
        camera = self._fit(self.intrinsics if intrinsics is OWN else intrinsics, frame.image.shape[1], frame.image.shape[0])
        seen = None
        if self._tracked is not None:
            result = self._tracked.process(frame, timings, keep)
        else:
            result, seen = self._search(frame, timings, keep)
        if not result.skipped:
            result.detections = self.poses(result.detections, timings, result, camera)
        if seen is not None and log.isEnabledFor(logging.INFO):  # -v: one line per frame
            log.info(frame_note(self._config, self._revealer, frame, *seen, result))
        return result

    def _search(self, frame: Frame, timings: StageTimings, keep: bool) -> tuple[FrameResult, tuple | None]:
        """The whole frame revealed, post-processed and recognised (no poses yet), and what the
        ``-v`` line describes (None for a skipped frame)."""
        out = self.reveal(frame, timings)
        result = FrameResult(frame.index, frame.source, [], timings, timestamp=frame.timestamp, info=dict(out.info))
        if out.image is None:
            result.skipped = out.skipped or "nothing to reveal"
            return result, None
        binary, is_binary, refine = self.binarize(out, timings)
        result.detections = self.detect(binary, refine, is_binary, timings, outlines=out.views)
        # the recognition stage's parts (candidate search, the bounded escalation pass, corner
        # refinement), ms: what the escalation's worst-case budget cost on this frame
        result.info["recognition_ms"] = dict(self._detectors[is_binary].last_timings)
        result.revealed_is_binary = out.binary
        result.detector_input_is_binary = is_binary
        if keep:
            result.revealed = out.image
            result.detector_input = binary
        return result, (out, binary, is_binary)

    # -- stages (the seams imarker.stream.search.Stages names) --------------------------------
    def reveal(self, frame: Frame, timings: StageTimings, how: str = "frame",
               motion: tuple[float, float] | None = None) -> RevealOutput:
        """The reveal of a whole frame (``how="frame"``), of a mosaic of its crops (``"crop"``: the
        revealer's state measured on whole frames is used, not updated) or of the regions asked
        for later (``"windowed"``: ``RevealOutput.crop``, the image ``motion`` px/frame, prepared
        only where a region asks, ``Revealer.preprocess_windowed``)."""
        if how not in ("frame", "crop", "windowed"):
            raise ImarkerError(f"how must be frame, crop or windowed, got {how!r}")
        r = self._revealer
        with timings.timed("preprocessing"):
            # a windowed reveal may prepare less (the spatial revealer converts only the windows
            # and the border strips to grey; measured on the simulated 1024x768 pan, six tracked
            # windows: 2.34 against 2.67 ms; with a side strip as well, docs/performance.md)
            prepared = (r.preprocess_windowed if how == "windowed" else r.preprocess)(frame)
        with timings.timed("processing"):
            if how == "windowed":
                return r.process_windowed(prepared, motion=motion)
            return r.process_crop(prepared) if how == "crop" else r.process(prepared)

    def binarize(
        self, out: RevealOutput, timings: StageTimings, pp: PostprocessParams | None = None, roi: np.ndarray | None = None
    ) -> tuple[np.ndarray, bool, np.ndarray | None]:
        """Post-processed detector input, whether it is binary, and the refine image."""
        with timings.timed("postprocessing"):
            pp = pp or self._config.postprocess
            default = self._revealer.default_threshold
            binary = postprocess(out.image, pp, default, input_binary=out.binary, otsu=out.level)
            if roi is not None:
                binary = cv2.bitwise_and(binary, roi)
            is_binary = out.binary or (default if pp.threshold == "auto" else pp.threshold) != "none"
            refine = out.refine_image
            if refine is not None and refine.shape != binary.shape:
                refine = None
        return binary, is_binary, refine

    def detect(
        self, binary: np.ndarray, refine: np.ndarray | None, is_binary: bool, timings: StageTimings, scout: bool = False,
        own: bool = True, outlines: tuple[np.ndarray, ...] = (),
    ) -> list[Detection]:
        """The markers in a post-processed image (``scout``: the streams' downscaled border search,
        no small-candidate retries and no corner refinement; ``own``: False leaves the own quad
        search out; ``outlines``: the reveal's views, searched by the own quad search too)."""
        detectors = self._scouts if scout else self._detectors
        if detectors is None:
            raise ImarkerError("scout detection needs stream.tracking on")
        with timings.timed("recognition"):
            # difference images (temporal, spatial) are refined as they are, not as a camera's
            # encoded grey levels
            return detectors[is_binary].detect(binary, refine, refine_encoded=not self._revealer.difference, own_search=own,
                                               outline_images=outlines)

    def poses(self, detections: list[Detection], timings: StageTimings, result: FrameResult,
              intrinsics: CameraIntrinsics | None) -> list[Detection]:
        """Poses of ``detections`` under ``intrinsics`` (None: none); bundle poses and tracked
        poses (when configured) go to ``result``; ``detections`` are put in one order for every
        front end (CLI lines, GUI table, JSON): by id, then left to right."""
        with timings.timed("recognition"):
            detections = sorted(detections, key=reading_order)
            if intrinsics is not None:
                marker = self._config.marker
                # every marker of the frame in one compiled pass; a degenerate quad keeps no pose
                detections = estimate_poses(detections, intrinsics, marker.sizes, marker.size, marker.corner_noise_px)
                if self._maps:
                    result.bundles = estimate_bundle_poses(detections, self._maps, intrinsics, self._config.map,
                                                           marker.corner_noise_px)
                if self._tracker is not None:
                    detections, result.bundles = self._tracker.track(detections, result.bundles, result.timestamp)
            elif detections and not self._warned_no_intrinsics:
                self._warned_no_intrinsics = True
                log.warning("no camera intrinsics: poses are null; pass --camera FILE (OpenCV or ROS camera_info YAML)")
        return detections

    def adopt_intrinsics(self, source) -> None:
        """Use ``source``'s own intrinsics (simulator, RealSense, bag camera_info) when the
        pipeline has none; the one place every front end takes a source's camera model from."""
        if self.intrinsics is None:
            self.intrinsics = getattr(source, "intrinsics", None)

    def run(self, frames: Iterable[Frame], max_frames: int | None = None) -> Iterator[FrameResult]:
        """Process a source (or any iterable of frames) lazily, in order.

        A source's own intrinsics (simulator, RealSense) are used when the pipeline has none.
        To overlap acquisition (file decoding, rendering) with processing, pass the source
        wrapped in :class:`~imarker.sources.capture.ThreadedCapture` with ``drop="never"``
        (``imarker batch`` does, ``config.stream.prefetch`` frames ahead); OpenCV releases the
        GIL, so the two threads share the cores. An error of the source is raised here, after
        the frames read before it were processed.
        """
        self.adopt_intrinsics(frames)
        for n, frame in enumerate(frames):
            if max_frames is not None and n >= max_frames:
                return
            yield self.process(frame)
