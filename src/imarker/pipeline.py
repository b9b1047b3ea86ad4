"""The detection pipeline: reveal -> post-process -> recognise -> pose, with the paper's stage timings.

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
import time
from dataclasses import replace
from typing import Iterable, Iterator

from .bundle import estimate_bundle_poses, load_maps
from .camera import load_intrinsics
from .config import PipelineConfig
from .pose import estimate_pose
from .postprocess import postprocess
from .recognition import MarkerDetector
from .reveal import make_revealer
from .rig import RigCalibration
from .tracking import PoseTracker
from .types import CameraIntrinsics, Frame, FrameResult, ImarkerError, Mode, StageTimings

__all__ = ["Pipeline"]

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
        self._config = config
        self._build(config, None)

    @property
    def config(self) -> PipelineConfig:
        return self._config

    @property
    def mode(self) -> Mode:
        return self._config.mode

    @property
    def revealer(self):
        return self._revealer

    def _build(self, new: PipelineConfig, old: PipelineConfig | None) -> None:
        if old is None or new.mode != old.mode or new.reveal != old.reveal:
            self._revealer = make_revealer(new, self._rig)
        if old is None or new.map != old.map:
            # marker maps and tracking (imarker.bundle, imarker.tracking): off unless configured
            self._maps = load_maps(new.map.file) if new.map.file else []
        if old is None or new.tracking != old.tracking:
            self._tracker = PoseTracker(new.tracking) if new.tracking.enabled else None
        if old is None or new.marker != old.marker or new.recognition != old.recognition:
            # one detector tuned for revealed binary masks, one for grey images (printed markers,
            # multi-window thresholding): chosen per frame by what post-processing produced
            self._detectors = {
                True: MarkerDetector(new.marker, new.recognition, binary_input=True),
                False: MarkerDetector(new.marker, new.recognition, binary_input=False),
            }

    def update(self, config: PipelineConfig) -> None:
        """Switch to a new configuration; stages whose parameters did not change keep their state."""
        if not isinstance(config, PipelineConfig):
            raise ImarkerError(f"config must be a PipelineConfig, got {type(config).__name__}")
        if config.camera and config.camera != self._config.camera:
            self.intrinsics = load_intrinsics(config.camera)
        old, self._config = self._config, config
        self._build(config, old)

    def reset(self) -> None:
        """Forget state carried between frames (temporal reference, cached homography)."""
        self._revealer.reset()
        if self._tracker is not None:
            self._tracker.reset()

    def process(self, frame: Frame) -> FrameResult:
        """Run every stage on one frame (or pair).

        Raises
        ------
        ImarkerError
            If the frame does not suit the mode (grey frame for masking, no second view for
            spatial, size change mid-stream).
        """
        if not isinstance(frame, Frame):
            raise ImarkerError(f"frame must be an imarker.types.Frame, got {type(frame).__name__}")
        timings = StageTimings(acquisition=float(frame.acquisition_ms))
        t0 = time.perf_counter()
        prepared = self._revealer.preprocess(frame)
        t1 = time.perf_counter()
        out = self._revealer.process(prepared)
        t2 = time.perf_counter()
        timings.preprocessing = (t1 - t0) * 1000.0
        timings.processing = (t2 - t1) * 1000.0
        result = FrameResult(frame.index, frame.source, [], timings, timestamp=frame.timestamp, info=dict(out.info))
        if out.image is None:
            result.skipped = out.skipped or "nothing to reveal"
            return result
        pp = self._config.postprocess
        detector_input = postprocess(out.image, pp, self._revealer.default_threshold, input_binary=out.binary)
        method = self._revealer.default_threshold if pp.threshold == "auto" else pp.threshold
        is_binary = out.binary or method != "none"
        t3 = time.perf_counter()
        refine = out.refine if out.refine is not None else (None if out.binary else out.image)
        if refine is not None and refine.shape != detector_input.shape:
            refine = None
        detections = self._detectors[is_binary].detect(detector_input, refine)
        if self.intrinsics is not None:
            marker = self._config.marker
            detections = [
                replace(d, pose=estimate_pose(d.corners, marker.size_of(d.id), self.intrinsics, d.mirrored))
                for d in detections
            ]
            if self._maps:
                result.bundles = estimate_bundle_poses(detections, self._maps, self.intrinsics, self._config.map)
            if self._tracker is not None:
                detections, result.bundles = self._tracker.track(detections, result.bundles, frame.timestamp)
        elif detections and not self._warned_no_intrinsics:
            self._warned_no_intrinsics = True
            log.warning("no camera intrinsics: poses are null; pass --camera FILE (OpenCV or ROS camera_info YAML)")
        t4 = time.perf_counter()
        timings.postprocessing = (t3 - t2) * 1000.0
        timings.recognition = (t4 - t3) * 1000.0
        result.detections = detections
        result.revealed_is_binary = out.binary
        result.detector_input_is_binary = is_binary
        if self.keep_images:
            result.revealed = out.image
            result.detector_input = detector_input
        return result

    def adopt_intrinsics(self, source) -> None:
        """Use ``source``'s own intrinsics (simulator, RealSense, bag camera_info) when the
        pipeline has none; the one place every front end takes a source's camera model from."""
        if self.intrinsics is None:
            self.intrinsics = getattr(source, "intrinsics", None)

    def run(self, frames: Iterable[Frame], max_frames: int | None = None) -> Iterator[FrameResult]:
        """Process a source (or any iterable of frames) lazily, in order.

        A source's own intrinsics (simulator, RealSense) are used when the pipeline has none.
        """
        self.adopt_intrinsics(frames)
        for n, frame in enumerate(frames):
            if max_frames is not None and n >= max_frames:
                return
            yield self.process(frame)
