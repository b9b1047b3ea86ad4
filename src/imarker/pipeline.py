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
import math
import time
from dataclasses import dataclass, replace
from typing import Iterable, Iterator

import cv2
import numpy as np

from .bundle import estimate_bundle_poses, load_maps
from .camera import fit_intrinsics, load_intrinsics
from .config import PipelineConfig
from .pose import estimate_poses
from .postprocess import otsu_level, postprocess
from .recognition import MAX_SHIFT_CELLS, MarkerDetector, deduplicate, read_codes, reidentify_quads
from .reveal import make_revealer
from .reveal.base import RevealOutput
from .rig import RigCalibration
from .tracking import PoseTracker
from .streaming import (
    RoiTracker,
    SearchPlan,
    TrackedQuad,
    Window,
    marker_window,
    merge_windows,
    pack_tiles,
)
from .types import CameraIntrinsics, Detection, Frame, FrameResult, ImarkerError, Mode, StageTimings

__all__ = ["Pipeline"]

log = logging.getLogger("imarker")

#: modes whose revealer holds no state between frames: crops of the frame are revealed directly
_CROP_REVEAL = frozenset({Mode.MASKING, Mode.THRESHOLDING, Mode.PRINTED})
#: px between the windows pasted into one search mosaic (each tile's edge pixels continue into
#: half of it; masks are blanked there)
_GAP = 8
#: share of the dictionary's correctable bits a re-identified code may differ by (OpenCV's
#: ``errorCorrectionRate`` default, the acceptance of a fresh detection)
_CORRECTION_RATE = 0.6
#: cornerSubPix stopping rule, as the detector's own sub-pixel fallback uses
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.01)


def _whole_blocks(win: Window) -> Window:
    f = max(1, round(1.0 / win.scale))
    return Window(win.x0, win.y0, win.x0 + (win.width // f) * f, win.y0 + (win.height // f) * f, win.scale)


@dataclass(frozen=True)
class _Mosaic:
    """Where a frame's searched windows sit in one search mosaic: each window ``wins[k]``
    reduced to ``sizes[k]`` (w, h), turned a quarter clockwise when ``turned[k]`` (then
    ``packed[k]`` is its (w, h) in the mosaic), its top-left at ``pos[k]``; ``shape`` (h, w)."""

    wins: list[Window]
    pos: list[tuple[int, int]]
    sizes: list[tuple[int, int]]
    packed: list[tuple[int, int]]
    turned: list[bool]
    shape: tuple[int, int]
    #: per tile, px of its own replicated edge added (left, top, right, bottom) where its window
    #: meets the image border (as the image border continues a frame for the edge-line fit)
    pads: list[tuple[int, int, int, int]] | None = None

    def paste(self, img: np.ndarray | None, cut=None) -> np.ndarray:
        """The windows of ``img`` (or the regions ``cut`` reveals) pasted into the mosaic, each
        tile continued by its own edge pixels into the gap (as the image edge ends a marker in a
        full search: a dark marker at a tile edge must not merge with a dark fill)."""
        g = _GAP // 2
        atlas = None
        pads = self.pads or [(0, 0, 0, 0)] * len(self.wins)
        for win, (x, y), (sw, sh), turn, (pl, pt, pr, pb) in zip(self.wins, self.pos, self.sizes, self.turned, pads):
            if cut is not None:  # a windowed reveal reduces its inputs before comparing them
                sub = cut(win.x0, win.y0, win.x1, win.y1, (sw, sh) if win.scale < 1 else None)
            else:
                sub = img[win.y0 : win.y1, win.x0 : win.x1]
                if win.scale < 1:
                    sub = cv2.resize(sub, (sw, sh), interpolation=cv2.INTER_AREA)
            if atlas is None:
                atlas = np.zeros(self.shape + sub.shape[2:], np.uint8)
            if turn:
                sub = cv2.rotate(sub, cv2.ROTATE_90_CLOCKWISE)
                sw, sh = sh, sw
            atlas[y - g - pt : y + sh + g + pb, x - g - pl : x + sw + g + pr] = cv2.copyMakeBorder(
                sub, g + pt, g + pb, g + pl, g + pr, cv2.BORDER_REPLICATE)
        return atlas

    def tiles_only(self, binary: np.ndarray) -> np.ndarray:
        """``binary`` blanked in the gaps between tiles (tiles separated by background)."""
        tiles = np.zeros(binary.shape, np.uint8)
        for (x, y), (pw, ph) in zip(self.pos, self.packed):
            tiles[y : y + ph, x : x + pw] = 255
        return cv2.bitwise_and(binary, tiles)

    def blank(self, binary: np.ndarray, quads: list[np.ndarray], cells: int) -> None:
        """Clear in ``binary`` (the mosaic's) each full-frame quad of ``quads`` grown by one
        marker cell plus 2 px (the marker and its quiet zone), in every tile it falls in (drawn
        clipped to the tile)."""
        # plain floats: a handful of points, where each numpy call costs more than the arithmetic
        x0 = min(w.x0 for w in self.wins)
        y0 = min(w.y0 for w in self.wins)
        x1 = max(w.x1 for w in self.wins)
        y1 = max(w.y1 for w in self.wins)
        grown = []
        for c in quads:
            pts = np.asarray(c, np.float64).reshape(4, 2).tolist()
            xs, ys = [p[0] for p in pts], [p[1] for p in pts]
            # far from every tile, even grown (below: a corner moves out by about 1.4 cells + 3 px): skipped
            reach = 2.0 * (max(xs) - min(xs) + max(ys) - min(ys)) / cells + 4.0
            if max(xs) + reach < x0 or max(ys) + reach < y0 or min(xs) - reach >= x1 or min(ys) - reach >= y1:
                continue
            cx, cy = sum(xs) / 4.0, sum(ys) / 4.0
            side = sum(math.dist(pts[k], pts[k - 1]) for k in range(4)) / 4.0
            f = 1.0 + (2.0 * side / cells + 4.0) / max(side, 1.0)
            grown.append([(cx + (px - cx) * f, cy + (py - cy) * f) for px, py in pts])
        for win, (x, y), (sw, sh), (pw, ph), turn in zip(self.wins, self.pos, self.sizes, self.packed, self.turned):
            fx, fy = sw / win.width, sh / win.height
            tile = None
            for g in grown:
                if max(p[0] for p in g) < win.x0 or max(p[1] for p in g) < win.y0 or min(p[0] for p in g) >= win.x1 \
                        or min(p[1] for p in g) >= win.y1:
                    continue
                uv = [((px - win.x0 + 0.5) * fx - 0.5, (py - win.y0 + 0.5) * fy - 0.5) for px, py in g]
                if turn:  # the clockwise quarter turn: (u, v) upright is (sh - 1 - v, u) turned
                    uv = [(sh - 1 - v, u) for u, v in uv]
                if tile is None:
                    tile = binary[y : y + ph, x : x + pw]
                cv2.fillConvexPoly(tile, np.rint(uv).astype(np.int32), 0)

    def to_frame(self, dets: list[Detection]) -> list[tuple[Detection, Window]]:
        """Each detection in the mosaic moved to full-frame px, with the window it was found in."""
        found: list[tuple[Detection, Window]] = []
        for d in dets:
            c = d.corners
            for win, (x, y), (sw, sh), (pw, ph), turn in zip(self.wins, self.pos, self.sizes, self.packed, self.turned):
                # a detection belongs to the tile that holds all of its corners (none spans a gap)
                if c[:, 0].min() >= x - 1 and c[:, 1].min() >= y - 1 and c[:, 0].max() <= x + pw and c[:, 1].max() <= y + ph:
                    f = np.array([win.width / sw, win.height / sh], np.float32)
                    local = c - np.array([x, y], np.float32)
                    if turn:  # the clockwise quarter turn undone: (u, v) in the turned tile was (v, sh - 1 - u)
                        local = np.stack([local[:, 1], sh - 1 - local[:, 0]], axis=1)
                    local = (local + 0.5) * f - 0.5
                    found.append((replace(d, corners=local + np.array([win.x0, win.y0], np.float32)), win))
                    break
        return found


def _reading_order(d: Detection) -> tuple[int, float, float]:
    c = d.corners
    return int(d.id), float(c[:, 0].sum()), float(c[:, 1].sum())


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
        self._fitted: CameraIntrinsics | None = None  # self.intrinsics fitted to the frame size
        self._fit_key: tuple | None = None
        self._roi_cache: tuple | None = None
        self._tracker_reset_needed = False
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
        if old is None or new.stream != old.stream or new.marker.dictionary != old.marker.dictionary:
            from .dictionaries import get_dictionary

            self._roi_tracker = RoiTracker(new.stream, get_dictionary(new.marker.dictionaries[0]).markerSize + 2)
        if old is None or new.mode != old.mode or new.reveal != old.reveal or new.postprocess != old.postprocess:
            self._tracker_reset_needed = old is not None
        if old is None or new.marker != old.marker or new.recognition != old.recognition:
            # one detector tuned for revealed binary masks, one for grey images (printed markers,
            # multi-window thresholding): chosen per frame by what post-processing produced
            self._detectors = {
                True: MarkerDetector(new.marker, new.recognition, binary_input=True),
                False: MarkerDetector(new.marker, new.recognition, binary_input=False),
            }
            # the downscaled border search only locates new markers (decoded again at full
            # resolution in their own window): no small-candidate retries, no corner refinement
            scout = new.recognition.model_copy(update={"upscale": "off", "corner_refinement": "none"})
            self._scouts = {
                True: MarkerDetector(new.marker, scout, binary_input=True),
                False: MarkerDetector(new.marker, scout, binary_input=False),
            }

    def update(self, config: PipelineConfig) -> None:
        """Switch to a new configuration; stages whose parameters did not change keep their state."""
        if not isinstance(config, PipelineConfig):
            raise ImarkerError(f"config must be a PipelineConfig, got {type(config).__name__}")
        if config.camera and config.camera != self._config.camera:
            self.intrinsics = load_intrinsics(config.camera)
        old, self._config = self._config, config
        self._build(config, old)
        if self._tracker_reset_needed:
            self._roi_tracker.reset()
            self._tracker_reset_needed = False

    def reset(self) -> None:
        """Forget state carried between frames (temporal reference, cached homography, tracked markers)."""
        self._revealer.reset()
        if self._tracker is not None:
            self._tracker.reset()
        self._roi_tracker.reset()

    def process(self, frame: Frame) -> FrameResult:
        """Run every stage on one frame (or pair).

        With ``config.stream.tracking`` the frame is searched where the markers of the last
        frames allow (see :mod:`imarker.streaming`); ``result.info["stream"]`` says how.

        Raises
        ------
        ImarkerError
            If the frame does not suit the mode (grey frame for masking, no second view for
            spatial, size change mid-stream).
        """
        if not isinstance(frame, Frame):
            raise ImarkerError(f"frame must be an imarker.types.Frame, got {type(frame).__name__}")
        timings = StageTimings(acquisition=float(frame.acquisition_ms))
        self._fit_camera(frame)
        if self._config.stream.tracking:
            return self._process_tracked(frame, timings)
        out = self._reveal(frame, timings)
        result = FrameResult(frame.index, frame.source, [], timings, timestamp=frame.timestamp, info=dict(out.info))
        if out.image is None:
            result.skipped = out.skipped or "nothing to reveal"
            return result
        binary, is_binary, refine = self._binarize(out, timings)
        detections = self._detect(binary, refine, is_binary, timings)
        # the recognition stage's parts (candidate search, the bounded escalation pass, corner
        # refinement), ms: what the escalation's worst-case budget cost on this frame
        result.info["recognition_ms"] = dict(self._detectors[is_binary].last_timings)
        result.detections = self._poses(detections, timings, result)
        result.revealed_is_binary = out.binary
        result.detector_input_is_binary = is_binary
        if self.keep_images:
            result.revealed = out.image
            result.detector_input = binary
        if log.isEnabledFor(logging.INFO):  # -v: one line per frame
            log.info(self._frame_note(frame, out, binary, is_binary, result))
        return result

    def _frame_note(self, frame: Frame, out: RevealOutput, binary: np.ndarray, is_binary: bool, result: FrameResult) -> str:
        """``-v``'s line for a frame: its source, how it was revealed and thresholded, what was found."""
        cfg = self._config
        how = [f"mode {cfg.mode.value}"]
        if cfg.mode is Mode.MASKING:
            m = cfg.reveal.masking
            how.append(f"HSV {m.hsv_lower}-{m.hsv_upper}" if m.hsv_lower else f"colour {m.color} (value ratio {m.value_ratio})")
        elif cfg.mode is Mode.THRESHOLDING and cfg.reveal.thresholding.range:
            how.append(f"range {cfg.reveal.thresholding.range}")
        if out.level is not None:
            how.append(f"Otsu level {out.level}")
        pp = cfg.postprocess.threshold
        how.append(f"threshold {self._revealer.default_threshold if pp == 'auto' else pp}")
        if is_binary:
            how.append(f"detector input binary, {np.count_nonzero(binary) / max(binary.size, 1):.1%} foreground")
        else:
            how.append("detector input grey (thresholded by the detector's windows)")
        ids = sorted({d.id for d in result.detections})
        found = f"{len(result.detections)} marker(s) (ids {', '.join(map(str, ids))})" if ids else \
            f"no {cfg.marker.dictionary} marker decoded"
        return f"frame {frame.index} {frame.source or '(array)'}: {', '.join(how)}; {found}"

    # -- stages ------------------------------------------------------------------------------
    def _reveal(self, frame: Frame, timings: StageTimings, how: str = "frame", **kw) -> RevealOutput:
        """The reveal of a whole frame (``how="frame"``), of a mosaic of its crops (``"crop"``: the
        revealer's state measured on whole frames is used, not updated) or of the regions asked
        for later (``"windowed"``: ``RevealOutput.crop``; revealers without it reveal the frame;
        ``lazy=True``: prepared with the revealer's ``preprocess_windowed`` when it has one)."""
        t0 = time.perf_counter()
        # a windowed reveal of a few windows may prepare less (the spatial revealer converts only
        # the windows to grey; measured on the simulated 1024x768 pan, six tracked windows: 2.34
        # against 2.67 ms; with the border strips as well, whole conversions are cheaper)
        lazy = kw.pop("lazy", False)
        prep = getattr(self._revealer, "preprocess_windowed", None) if how == "windowed" and lazy else None
        prepared = (prep or self._revealer.preprocess)(frame)
        t1 = time.perf_counter()
        process = getattr(self._revealer, {"frame": "process", "crop": "process_crop", "windowed": "process_windowed"}[how], None)
        if process is None:  # a revealer without that variant reveals the whole frame
            process, kw = self._revealer.process, {}
        out = process(prepared, **kw)
        t2 = time.perf_counter()
        timings.preprocessing += (t1 - t0) * 1000.0
        timings.processing += (t2 - t1) * 1000.0
        return out

    def _binarize(
        self, out: RevealOutput, timings: StageTimings, pp=None, roi: np.ndarray | None = None
    ) -> tuple[np.ndarray, bool, np.ndarray | None]:
        """Post-processed detector input, whether it is binary, and the refine image."""
        t0 = time.perf_counter()
        pp = pp or self._config.postprocess
        binary = postprocess(out.image, pp, self._revealer.default_threshold, input_binary=out.binary, otsu=out.level)
        if roi is not None:
            binary = cv2.bitwise_and(binary, roi)
        method = self._revealer.default_threshold if pp.threshold == "auto" else pp.threshold
        is_binary = out.binary or method != "none"
        refine = out.refine_image
        if refine is not None and refine.shape != binary.shape:
            refine = None
        timings.postprocessing += (time.perf_counter() - t0) * 1000.0
        return binary, is_binary, refine

    def _detect(
        self, binary: np.ndarray, refine: np.ndarray | None, is_binary: bool, timings: StageTimings, scout: bool = False
    ) -> list[Detection]:
        t0 = time.perf_counter()
        # temporal and spatial refine on difference images, not on a camera's encoded grey levels
        encoded = self._config.mode not in ("temporal", "spatial")
        dets = (self._scouts if scout else self._detectors)[is_binary].detect(binary, refine, refine_encoded=encoded)
        timings.recognition += (time.perf_counter() - t0) * 1000.0
        return dets

    def _fit_camera(self, frame: Frame) -> None:
        """The intrinsics for this frame's size (:func:`imarker.camera.fit_intrinsics`: an exact
        binning is scaled, said once; any other size raises before any work is done)."""
        intr = self.intrinsics
        if intr is None:
            self._fitted = None
            return
        h, w = frame.image.shape[:2]
        key = (id(intr), w, h)
        if self._fit_key != key:
            self._fitted, note = fit_intrinsics(intr, w, h)
            self._fit_key = key
            if note:
                log.warning(note)

    def _poses(self, detections: list[Detection], timings: StageTimings, result: FrameResult) -> list[Detection]:
        """Poses of ``detections``; bundle poses and tracked poses (when configured) go to ``result``."""
        t0 = time.perf_counter()
        # one order for every front end (CLI lines, GUI table, JSON): by id, then left to right
        detections = sorted(detections, key=_reading_order)
        intr = self._fitted
        if intr is not None:
            marker = self._config.marker
            # every marker of the frame in one compiled pass; a degenerate quad keeps no pose
            detections = estimate_poses(detections, intr, marker.sizes, marker.size, marker.corner_noise_px)
            if self._maps:
                result.bundles = estimate_bundle_poses(detections, self._maps, intr, self._config.map, marker.corner_noise_px)
            if self._tracker is not None:
                detections, result.bundles = self._tracker.track(detections, result.bundles, result.timestamp)
        elif detections and not self._warned_no_intrinsics:
            self._warned_no_intrinsics = True
            log.warning("no camera intrinsics: poses are null; pass --camera FILE (OpenCV or ROS camera_info YAML)")
        timings.recognition += (time.perf_counter() - t0) * 1000.0
        return detections

    # -- streams -----------------------------------------------------------------------------
    def _roi_mask(self, shape: tuple[int, int]) -> np.ndarray | None:
        """The configured post-processing ROI as a full-frame mask (crops are cut from it)."""
        roi = self._config.postprocess.roi
        if roi is None:
            return None
        key = (shape, roi)
        if self._roi_cache is None or self._roi_cache[0] != key:
            from .postprocess import apply_roi

            self._roi_cache = (key, apply_roi(np.full(shape, 255, np.uint8), roi))
        return self._roi_cache[1]

    def _search_mosaic(
        self, frame: Frame, full: RevealOutput | None, wins: list[Window], timings: StageTimings, level: int | None,
        scout: bool = False, known: list[np.ndarray] | None = None,
    ) -> tuple[list[tuple[Detection, Window]], np.ndarray | None, np.ndarray | None, list[tuple[int, int]]]:
        """Search several windows at once: their crops pasted into one mosaic (:func:`pack_tiles`),
        revealed, post-processed and decoded in one call each.

        Returns each detection (full-frame px) with the window it was found in, and the mosaic's
        reveal and binary images with the windows' positions in it (for ``keep_images``).
        Revealers without state between frames (masking, thresholding, printed) reveal the
        mosaic of the frame's crops; the others (temporal, spatial) revealed the whole frame once
        (``full``) and the mosaic is cut from their output, thresholded at the whole frame's level.
        ``known``: full-frame corners of markers already found in this frame; with
        ``stream.blank_known`` they are blanked in a binary detector input (not searched again).
        """
        # a downscaled window is cut to a multiple of the (power-of-two) factor: INTER_AREA then
        # averages whole pixel blocks (its fast path: 0.3 ms where an odd size took 4 ms)
        wins = [w if w.scale >= 1 else _whole_blocks(w) for w in wins]
        sizes = [(max(1, round(w.width * w.scale)), max(1, round(w.height * w.scale))) for w in wins]
        keep = [i for i, (sw, sh) in enumerate(sizes) if min(sw, sh) >= 16]
        if not keep:
            return [], None, None, []
        wins = [wins[i] for i in keep]
        sizes = [sizes[i] for i in keep]
        # a tall border strip is pasted turned a quarter clockwise (the side strips then share one
        # shelf with the top or bottom one: a mosaic about 3x smaller than with them upright,
        # and the reveal and the detector cost by the pixel); a turn keeps corner order
        turned = [scout and self._config.stream.turn_strips and sh > 2 * sw for sw, sh in sizes]
        packed = [(sh, sw) if t else (sw, sh) for t, (sw, sh) in zip(turned, sizes)]
        # a full-resolution window on the image border gets its edge replicated beyond the gap, as
        # far as the edge-line fit looks outside a marker (edge_search_out cells, a cell taken as
        # the window's short side over the cells across a marker): a marker touching the image
        # edge is refined as in a full search, not against the mosaic's blank fill
        hh, ww = frame.image.shape[:2]
        out_cells = self._config.recognition.edge_search_out
        pads = []
        for win, turn in zip(wins, turned):
            p = 0 if scout or turn or win.scale < 1 else math.ceil(out_cells * min(win.width, win.height) / self._roi_tracker.cells)
            pads.append((p * (win.x0 == 0), p * (win.y0 == 0), p * (win.x1 == ww), p * (win.y1 == hh)))
        pos, (aw, ah) = pack_tiles([(pw + a + c, ph + b + d) for (pw, ph), (a, b, c, d) in zip(packed, pads)],
                                   frame.image.shape[1], gap=_GAP)
        pos = [(x + a, y + b) for (x, y), (a, b, _, _) in zip(pos, pads)]
        mosaic = _Mosaic(wins, pos, sizes, packed, turned, (ah, aw), pads)
        paste = mosaic.paste

        pp = self._config.postprocess
        full_roi = self._roi_mask(frame.image.shape[:2])
        roi = None if full_roi is None else paste(full_roi)
        if full_roi is not None:
            pp = pp.model_copy(update={"roi": None})
        t0 = time.perf_counter()
        if full is None:
            atlas = paste(frame.image)
            timings.preprocessing += (time.perf_counter() - t0) * 1000.0
            out = self._reveal(Frame(atlas, frame.index, frame.timestamp, frame.source, polarization=frame.polarization), timings, "crop")
            if out.image is None:
                return [], None, None, []
        elif full.crop is not None:
            # a windowed reveal (temporal, spatial): each tile revealed on its own, difference images
            # (their own refine image)
            tile_img = paste(None, full.crop)
            out = RevealOutput(tile_img, binary=full.binary, refine=None if full.binary else tile_img)
            timings.processing += (time.perf_counter() - t0) * 1000.0
            if level is not None:
                pp = pp.model_copy(update={"threshold": "binary", "threshold_value": level})
        else:
            refine = full.refine_image
            out = RevealOutput(paste(full.image), binary=full.binary, refine=None if refine is None else paste(refine))
            timings.postprocessing += (time.perf_counter() - t0) * 1000.0
            if level is not None:
                pp = pp.model_copy(update={"threshold": "binary", "threshold_value": level})
        binary, is_binary, refine_img = self._binarize(out, timings, pp, roi)
        if is_binary:
            t0 = time.perf_counter()
            binary = mosaic.tiles_only(binary)
            if known and self._config.stream.blank_known:
                mosaic.blank(binary, known, self._roi_tracker.cells)
            timings.postprocessing += (time.perf_counter() - t0) * 1000.0
        found = mosaic.to_frame(self._detect(binary, refine_img, is_binary, timings, scout))
        return found, out.image, binary, pos

    def _track_grey(
        self, frame: Frame, full: RevealOutput | None, wins: list[Window], timings: StageTimings
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The grey image tracked markers are re-identified on, and each window's offset (px)
        from frame to that image; None when the reveal gives no grey image."""
        if full is None and frame.image.ndim == 2 and hasattr(self._revealer, "refine_view"):
            # a grey frame is its own refine image (thresholding, printed): read it in place
            t0 = time.perf_counter()
            grey = self._revealer.refine_view(frame.image)
            timings.preprocessing += (time.perf_counter() - t0) * 1000.0
            offsets = np.zeros((len(wins), 2))
        elif full is None:
            # only the refine image of the tracks' windows (the V channel, the grey), pasted into
            # one mosaic: the rest of the reveal is not needed to re-identify a marker
            pos, (aw, ah) = pack_tiles([(w.width, w.height) for w in wins], frame.image.shape[1], gap=_GAP)
            t0 = time.perf_counter()
            atlas = np.zeros((ah, aw) + frame.image.shape[2:], np.uint8)
            for w, (x, y) in zip(wins, pos):
                atlas[y : y + w.height, x : x + w.width] = frame.image[w.y0 : w.y1, w.x0 : w.x1]
            grey = self._revealer.refine_view(atlas) if hasattr(self._revealer, "refine_view") else None
            timings.preprocessing += (time.perf_counter() - t0) * 1000.0
            if grey is None:
                crop_frame = Frame(atlas, frame.index, frame.timestamp, frame.source, polarization=frame.polarization)
                out = self._reveal(crop_frame, timings, "crop")
                grey = out.refine_image
            if grey is None:
                return None
            offsets = np.array([[x - w.x0, y - w.y0] for w, (x, y) in zip(wins, pos)], np.float64)
        elif full.crop is not None:
            # a windowed reveal: the tracks' windows revealed into one mosaic (a difference image
            # is its own refine image)
            if full.binary:
                return None
            pos, (aw, ah) = pack_tiles([(w.width, w.height) for w in wins], frame.image.shape[1], gap=_GAP)
            t0 = time.perf_counter()
            grey = np.zeros((ah, aw), np.uint8)
            for w, (x, y) in zip(wins, pos):
                grey[y : y + w.height, x : x + w.width] = full.crop(w.x0, w.y0, w.x1, w.y1)
            timings.processing += (time.perf_counter() - t0) * 1000.0
            offsets = np.array([[x - w.x0, y - w.y0] for w, (x, y) in zip(wins, pos)], np.float64)
        else:
            grey = full.refine_image
            if grey is None:
                return None
            offsets = np.zeros((len(wins), 2))
        return grey, offsets

    def _reidentify(
        self, frame: Frame, full: RevealOutput | None, tracks: tuple[TrackedQuad, ...], timings: StageTimings
    ) -> tuple[list[Detection], list[Window]]:
        """Tracked markers found again without a detection: the predicted corners are refined on
        the grey refine image (the detector's edge-line fit, or ``cv2.cornerSubPix``, per
        ``stream.track_refine``) and the code read there must be the tracked id (OpenCV's
        error-correction allowance; the same read scores the decode confidence): for the edge fit
        one compiled pass over every track (:func:`~imarker.recognition.reidentify_quads`).
        Returns the markers confirmed, and the windows of the others, to be searched by the
        detector."""
        if not tracks:
            return [], []
        wins = [t.window for t in tracks]
        got = self._track_grey(frame, full, wins, timings)
        if got is None:
            return [], [t.search_window(frame.image.shape) for t in tracks]
        grey, offsets = got
        t0 = time.perf_counter()
        grey = np.ascontiguousarray(grey)
        detector = self._detectors[True]
        cells = detector.dictionary.markerSize + 2
        allowed = int(detector.dictionary.maxCorrectionBits * _CORRECTION_RATE)
        method = self._config.stream.track_refine
        if method == "auto":
            # the full search's own edge fit, one batched call (see StreamParams.track_refine:
            # cornerSubPix is faster but lands further from the truth than the full search)
            method = "edges"
        # every track's predicted corners in ``grey``'s px (the mosaic's, or the frame's)
        local = np.stack([t.corners for t in tracks]) + offsets[:, None, :]
        cell = np.array([t.side / cells for t in tracks])
        ids = [t.id for t in tracks]
        name = self._config.marker.dictionary
        # the prediction is a pixel or two off; a corner that moved further converged on another
        # feature (the code can still read right): detect the marker again instead
        max_shift = MAX_SHIFT_CELLS * cell + 1.0
        if method == "edges":
            # one compiled pass over every tracked marker: the edge-line fit, the shift check and
            # one read of the cells (the identity rule, OpenCV's error-correction allowance, and the
            # same decode confidence a full search reports)
            rp = self._config.recognition
            # camera grey levels are linearised, difference images are not (as the detector does)
            gamma = rp.edge_gamma if self.mode not in (Mode.TEMPORAL, Mode.SPATIAL) else 1.0
            # (a prediction is nearer the outline than a detector's corners: a shorter search outside)
            edged, ok, read = reidentify_quads(grey, local, cell, name, ids, rp, self._config.stream.track_search_out, gamma,
                                               max_shift)
            edged = edged.astype(np.float64)
        else:
            edged = local.copy()
            half = np.clip(np.rint(0.5 * cell), 2, 10).astype(int)
            for hv in np.unique(half):  # one cornerSubPix call per search size (usually one)
                sel = np.flatnonzero(half == hv)
                q = local[sel].astype(np.float32).reshape(-1, 1, 2)
                cv2.cornerSubPix(grey, q, (int(hv), int(hv)), (-1, -1), _SUBPIX_CRITERIA)
                edged[sel] = q.reshape(-1, 4, 2)
            ok = np.abs(edged - local).max(axis=(1, 2)) <= max_shift
            read = read_codes(grey, np.where(ok[:, None, None], edged, local), name, ids, self._config.recognition)
        ok &= (read.code_errors <= allowed) & (read.border_errors <= cells - 2)
        hamming, margin = read.hamming, read.margin
        failed: list[Window] = []
        verified = []
        frame_px = (edged - offsets[:, None, :]).astype(np.float32)  # (one conversion for every track)
        for k, (t, good, ham, mar) in enumerate(zip(tracks, ok.tolist(), hamming.tolist(), margin.tolist())):
            if good:
                verified.append(Detection(t.id, frame_px[k], name, False, t.inverted, None, None, ham, mar))
            else:
                failed.append(t.search_window(frame.image.shape))
        timings.recognition += (time.perf_counter() - t0) * 1000.0
        return verified, failed

    def _full_search(
        self, frame: Frame, full: RevealOutput | None, timings: StageTimings, result: FrameResult
    ) -> list[Detection] | None:
        """Every marker in the whole frame at full resolution (None: the reveal skipped the frame)."""
        out = full if full is not None else self._reveal(frame, timings)
        if out.crop is not None:  # a windowed reveal, needed whole after all (a marker was lost)
            t0 = time.perf_counter()
            whole = out.crop(0, 0, frame.image.shape[1], frame.image.shape[0])
            timings.processing += (time.perf_counter() - t0) * 1000.0
            out = RevealOutput(whole, binary=out.binary, info=out.info)
        if out.image is None:
            result.skipped = out.skipped or "nothing to reveal"
            return None
        binary, is_binary, refine = self._binarize(out, timings)
        result.revealed_is_binary = out.binary
        result.detector_input_is_binary = is_binary
        if self.keep_images:
            result.revealed, result.detector_input = out.image, binary
        return self._detect(binary, refine, is_binary, timings)

    def _stream_reveal(self, frame: Frame, plan: SearchPlan, timings: StageTimings) -> tuple[RevealOutput, int | None]:
        """A stateful revealer's output for a tracked frame (only the windows between full
        searches, per ``stream.window_reveal``) and the Otsu level its windows are split at."""
        stream = self._config.stream
        if not plan.full and stream.window_reveal:
            motion = plan.flow if stream.window_motion == "tracks" else None
            full = self._reveal(frame, timings, "windowed", motion=motion, lazy=not plan.strips)
        else:
            full = self._reveal(frame, timings)
        pp = self._config.postprocess
        method = self._revealer.default_threshold if pp.threshold == "auto" else pp.threshold
        if method != "otsu" or plan.full or (full.image is None and full.crop is None):
            return full, None
        t0 = time.perf_counter()
        if full.crop is None:
            level = otsu_level(full.image) if full.level is None else full.level
        else:
            # Otsu's level of the tracked markers' windows (the frame's difference image is not
            # computed; the markers' cells and their surround are what is split)
            regions = [t.window for t in plan.tracks] or list(plan.windows) or list(plan.strips)
            level = otsu_level(np.concatenate([full.crop(w.x0, w.y0, w.x1, w.y1).ravel() for w in regions])[None, :])
        timings.postprocessing += (time.perf_counter() - t0) * 1000.0
        return full, level

    def _process_tracked(self, frame: Frame, timings: StageTimings) -> FrameResult:
        shape = frame.image.shape[:2]
        plan: SearchPlan = self._roi_tracker.plan(frame.image.shape, frame.index)
        stateless = self.mode in _CROP_REVEAL
        full: RevealOutput | None = None
        level: int | None = None
        info: dict = {}
        if not stateless:
            full, level = self._stream_reveal(frame, plan, timings)
            info = dict(full.info)
            if full.image is None and full.crop is None:
                # nothing revealed (first temporal frame, undefined polarization): tracks are kept
                res = FrameResult(frame.index, frame.source, [], timings, timestamp=frame.timestamp, info=info)
                res.skipped = full.skipped or "nothing to reveal"
                return res
        result = FrameResult(frame.index, frame.source, [], timings, timestamp=frame.timestamp, info=info)
        reason, searched = plan.reason, 0
        dets: list[Detection] | None = []
        if not plan.full:
            p = self._config.stream
            verified, failed = self._reidentify(frame, full, plan.tracks, timings)
            wins = merge_windows(list(plan.windows) + failed)
            hits, mask_atlas, bin_atlas, pos = self._search_mosaic(frame, full, wins, timings, level)
            found = verified + [d for d, _ in hits]
            searched = sum(w.area for w in wins) + sum(t.window.area for t in plan.tracks)
            confirm = []
            if plan.strips:
                scouted, _, _, _ = self._search_mosaic(frame, full, list(plan.strips), timings, level, scout=True,
                                                       known=[d.corners for d in found])
                searched += sum(int(w.area * w.scale * w.scale) for w in plan.strips)
                for d, _ in scouted:
                    if any(o.id == d.id and np.linalg.norm(o.center - d.center) < max(o.side_px, 1.0) for o in found):
                        continue
                    # a new marker found at reduced scale: decode and refine it at full resolution
                    confirm.append(marker_window(d.corners, shape, p.window_margin * d.side_px + 4.0))
            if confirm:
                again, _, _, _ = self._search_mosaic(frame, full, merge_windows(confirm), timings, level)
                found += [d for d, _ in again]
                searched += sum(w.area for w in confirm)
            dets = deduplicate(found) if len(found) > len(verified) else found
            # a marker predicted wholly inside the image that was not found may have been missed
            seen = {d.id for d in dets if not d.mirrored}
            lost = [t.id for t in plan.tracks if t.id not in seen]
            if lost:
                reason = "lost " + ", ".join(str(i) for i in lost)
                plan = SearchPlan(True, reason=reason)
                self._roi_tracker.report_lost(frame.index)
            elif self.keep_images:
                # what was searched at full resolution (detection windows), blank elsewhere
                result.revealed, result.detector_input = np.zeros(shape, np.uint8), np.zeros(shape, np.uint8)
                if mask_atlas is not None:
                    for w, (x, y) in zip(wins, pos):
                        result.revealed[w.y0 : w.y1, w.x0 : w.x1] = mask_atlas[y : y + w.height, x : x + w.width]
                        result.detector_input[w.y0 : w.y1, w.x0 : w.x1] = bin_atlas[y : y + w.height, x : x + w.width]
        if plan.full:
            dets = self._full_search(frame, full, timings, result)
            searched = shape[0] * shape[1]
            if dets is None:
                return result
        self._roi_tracker.update(dets, frame.index, full=plan.full)
        result.detections = self._poses(dets, timings, result)
        result.info["stream"] = {
            "search": "full" if plan.full else "windows",
            "reason": reason,
            "searched_fraction": round(searched / float(shape[0] * shape[1]), 4),
        }
        return result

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
