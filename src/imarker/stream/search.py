"""The tracked search of one stream frame: re-identify -> windows -> border strips -> confirm -> fall back.

:class:`TrackedSearch` asks its :class:`~imarker.stream.tracker.RoiTracker` where to search a
frame and runs the pipeline's stages (:class:`Stages`: reveal, binarize, detect) only there
(the pipeline then estimates the poses of what it found, as for a whole-frame search):

1. **re-identify**: each tracked marker's predicted corners are refined on the revealer's grey
   refine view of its window and its code is read there (:meth:`TrackedSearch.reidentify`);
2. **windows**: the markers that were not re-identified (and mirrored ones) are detected in
   their windows at full resolution, all windows in one mosaic (:meth:`TrackedSearch.search`);
3. **border strips**: where new markers enter, downscaled, with the markers already found blanked;
4. **confirm**: a marker new in a strip is decoded again at full resolution in its own window;
5. **fall back**: a tracked marker predicted inside the image and not found makes the same frame
   a full search (and the tracker backs off while that keeps happening).

Any object with the :class:`Stages` members can stand in for the pipeline (the tests run the
search against a fake).
"""

from __future__ import annotations

from typing import Protocol

import cv2
import numpy as np

from ..config import PipelineConfig, PostprocessParams
from ..dictionaries import get_dictionary
from ..postprocess import apply_roi, otsu_level
from ..recognition import MAX_SHIFT_CELLS, deduplicate, read_codes, reidentify_quads
from ..reveal.base import RevealOutput, Revealer
from ..types import Detection, Frame, FrameResult, StageTimings
from .mosaic import GAP, Mosaic
from .tracker import RoiTracker, SearchPlan, TrackedQuad
from .windows import Window, marker_window, merge_windows, pack_tiles

__all__ = ["Stages", "TrackedSearch", "MosaicSearch"]

#: share of the dictionary's correctable bits a re-identified code may differ by (OpenCV's
#: ``errorCorrectionRate`` default, the acceptance of a fresh detection)
_CORRECTION_RATE = 0.6
#: cornerSubPix stopping rule, as the detector's own sub-pixel fallback uses
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.01)


class Stages(Protocol):
    """The stages a tracked search runs (:class:`~imarker.pipeline.Pipeline` is one), each adding
    its time to ``timings``."""

    @property
    def config(self) -> PipelineConfig: ...

    @property
    def revealer(self) -> Revealer: ...

    def reveal(self, frame: Frame, timings: StageTimings, how: str = "frame",
               motion: tuple[float, float] | None = None) -> RevealOutput: ...

    def binarize(self, out: RevealOutput, timings: StageTimings, pp: PostprocessParams | None = None,
                 roi: np.ndarray | None = None) -> tuple[np.ndarray, bool, np.ndarray | None]: ...

    def detect(self, binary: np.ndarray, refine: np.ndarray | None, is_binary: bool, timings: StageTimings,
               scout: bool = False, own: bool = True, outlines: tuple[np.ndarray, ...] = ()) -> list[Detection]: ...


class MosaicSearch:
    """What one :meth:`TrackedSearch.search` found: each detection (full-frame px) with its window,
    and the mosaic's reveal and detector input with the windows' top-lefts in it."""

    __slots__ = ("found", "revealed", "binary", "pos")

    def __init__(self, found: list[tuple[Detection, Window]], revealed: np.ndarray | None = None,
                 binary: np.ndarray | None = None, pos: list[tuple[int, int]] | None = None) -> None:
        self.found, self.revealed, self.binary, self.pos = found, revealed, binary, pos or []

    @property
    def detections(self) -> list[Detection]:
        return [d for d, _ in self.found]


class TrackedSearch:
    """A stream's search between full searches (``stream.tracking``), over ``stages``.

    Parameters
    ----------
    stages : Stages
        The pipeline's stages; its ``config`` is read on every frame (``stream``, ``postprocess``,
        ``recognition``, ``marker``), its ``revealer`` says what it can do.
    """

    def __init__(self, stages: Stages) -> None:
        self.stages = stages
        config = stages.config
        dictionary = get_dictionary(config.marker.dictionaries[0])
        #: cells across a marker of the dictionary (code and border)
        self.cells = int(dictionary.markerSize) + 2
        self._allowed = int(dictionary.maxCorrectionBits * _CORRECTION_RATE)
        self.tracker = RoiTracker(config.stream, self.cells)
        self._roi_cache: tuple | None = None

    def reset(self) -> None:
        """Forget the tracked markers."""
        self.tracker.reset()

    # -- one frame ---------------------------------------------------------------------------
    def process(self, frame: Frame, timings: StageTimings, keep_images: bool = False) -> FrameResult:
        """Search ``frame`` where the tracked markers allow (or whole); ``result.info["stream"]``
        says how. ``keep_images``: the result holds what was searched at full resolution."""
        shape = frame.image.shape[:2]
        plan: SearchPlan = self.tracker.plan(frame.image.shape, frame.index)
        full: RevealOutput | None = None
        level: int | None = None
        info: dict = {}
        if not self.stages.revealer.stateless:
            full, level = self._stream_reveal(frame, plan, timings)
            info = dict(full.info)
            if full.image is None and full.crop is None:
                # nothing revealed (first temporal frame, undefined polarization): tracks are kept
                res = FrameResult(frame.index, frame.source, [], timings, timestamp=frame.timestamp, info=info)
                res.skipped = full.skipped or "nothing to reveal"
                return res
        result = FrameResult(frame.index, frame.source, [], timings, timestamp=frame.timestamp, info=info)
        reason, searched, dets = plan.reason, 0, []
        if not plan.full:
            dets, searched, lost = self._windowed(frame, full, plan, level, timings, result, keep_images)
            if lost:  # fall back: a marker predicted inside the image may have been missed
                reason = "lost " + ", ".join(str(i) for i in lost)
                plan = SearchPlan(True, reason=reason)
                self.tracker.report_lost(frame.index)
        if plan.full:
            dets = self.full_search(frame, full, timings, result, keep_images, own=plan.own)
            searched = shape[0] * shape[1]
            if dets is None:
                return result
        self.tracker.update(dets, frame.index, full=plan.full)
        result.detections = dets
        result.info["stream"] = {
            "search": "full" if plan.full else "windows",
            "reason": reason,
            "searched_fraction": round(searched / float(shape[0] * shape[1]), 4),
            "own_search": bool(plan.full and plan.own),
        }
        return result

    def _windowed(
        self, frame: Frame, full: RevealOutput | None, plan: SearchPlan, level: int | None, timings: StageTimings,
        result: FrameResult, keep_images: bool,
    ) -> tuple[list[Detection], int, list[int]]:
        """Re-identify, windows, border strips, confirm: the detections, the px searched and the
        ids of the tracked markers lost (predicted wholly inside the image, not found)."""
        shape = frame.image.shape[:2]
        verified, failed = self.reidentify(frame, full, plan.tracks, timings)
        wins = merge_windows(list(plan.windows) + failed)
        hits = self.search(frame, full, wins, timings, level)
        found = verified + hits.detections
        searched = sum(w.area for w in wins) + sum(t.window.area for t in plan.tracks)
        confirm = []
        if plan.strips:
            scouted = self.search(frame, full, list(plan.strips), timings, level, scout=True, known=[d.corners for d in found])
            searched += sum(int(w.area * w.scale * w.scale) for w in plan.strips)
            margin = self.stages.config.stream.window_margin
            for d in scouted.detections:
                if any(o.id == d.id and np.linalg.norm(o.center - d.center) < max(o.side_px, 1.0) for o in found):
                    continue
                # a new marker found at reduced scale: decode and refine it at full resolution
                confirm.append(marker_window(d.corners, shape, margin * d.side_px + 4.0))
        if confirm:
            found += self.search(frame, full, merge_windows(confirm), timings, level).detections
            searched += sum(w.area for w in confirm)
        dets = deduplicate(found) if len(found) > len(verified) else found
        seen = {d.id for d in dets if not d.mirrored}
        lost = [t.id for t in plan.tracks if t.id not in seen]
        if not lost and keep_images:
            # what was searched at full resolution (detection windows), blank elsewhere
            result.revealed, result.detector_input = np.zeros(shape, np.uint8), np.zeros(shape, np.uint8)
            if hits.revealed is not None:
                for w, (x, y) in zip(wins, hits.pos):
                    result.revealed[w.y0 : w.y1, w.x0 : w.x1] = hits.revealed[y : y + w.height, x : x + w.width]
                    result.detector_input[w.y0 : w.y1, w.x0 : w.x1] = hits.binary[y : y + w.height, x : x + w.width]
        return dets, searched, lost

    # -- the steps ---------------------------------------------------------------------------
    def _stream_reveal(self, frame: Frame, plan: SearchPlan, timings: StageTimings) -> tuple[RevealOutput, int | None]:
        """A stateful revealer's output for a tracked frame (only the windows between full
        searches, per ``stream.window_reveal``) and the Otsu level its windows are split at."""
        config = self.stages.config
        stream = config.stream
        if not plan.full and stream.window_reveal:
            motion = plan.flow if stream.window_motion == "tracks" else None
            full = self.stages.reveal(frame, timings, "windowed", motion=motion)
        else:
            full = self.stages.reveal(frame, timings)
        pp = config.postprocess
        method = self.stages.revealer.default_threshold if pp.threshold == "auto" else pp.threshold
        if method != "otsu" or plan.full or (full.image is None and full.crop is None):
            return full, None
        with timings.timed("postprocessing"):
            if full.crop is None:
                level = otsu_level(full.image) if full.level is None else full.level
            else:
                # Otsu's level of the tracked markers' windows (the frame's difference image is not
                # computed; the markers' cells and their surround are what is split)
                regions = [t.window for t in plan.tracks] or list(plan.windows) or list(plan.strips)
                level = otsu_level(np.concatenate([full.crop(w.x0, w.y0, w.x1, w.y1).ravel() for w in regions])[None, :])
        return full, level

    def full_search(
        self, frame: Frame, full: RevealOutput | None, timings: StageTimings, result: FrameResult, keep_images: bool = False,
        own: bool = True,
    ) -> list[Detection] | None:
        """Every marker in the whole frame at full resolution (None: the reveal skipped the frame);
        ``own``: with the own quad search where ``recognition.candidates`` asks for it."""
        st = self.stages
        out = full if full is not None else st.reveal(frame, timings)
        if out.crop is not None:  # a windowed reveal, needed whole after all (a marker was lost)
            with timings.timed("processing"):
                whole = out.crop(0, 0, frame.image.shape[1], frame.image.shape[0])
            out = RevealOutput(whole, binary=out.binary, info=out.info)
        if out.image is None:
            result.skipped = out.skipped or "nothing to reveal"
            return None
        binary, is_binary, refine = st.binarize(out, timings)
        result.revealed_is_binary = out.binary
        result.detector_input_is_binary = is_binary
        if keep_images:
            result.revealed, result.detector_input = out.image, binary
        return st.detect(binary, refine, is_binary, timings, own=own, outlines=out.views)

    def _roi_mask(self, shape: tuple[int, int]) -> np.ndarray | None:
        """The configured post-processing ROI as a full-frame mask (crops are cut from it)."""
        roi = self.stages.config.postprocess.roi
        if roi is None:
            return None
        key = (shape, roi)
        if self._roi_cache is None or self._roi_cache[0] != key:
            self._roi_cache = (key, apply_roi(np.full(shape, 255, np.uint8), roi))
        return self._roi_cache[1]

    def search(
        self, frame: Frame, full: RevealOutput | None, wins: list[Window], timings: StageTimings, level: int | None,
        scout: bool = False, known: list[np.ndarray] | None = None,
    ) -> MosaicSearch:
        """Search several windows at once: their crops pasted into one mosaic (:class:`Mosaic`),
        revealed, post-processed and decoded in one call each.

        Revealers without state between frames (``Revealer.stateless``) reveal the mosaic of the
        frame's crops; the others revealed the whole frame once (``full``) and the mosaic is cut
        from their output, thresholded at the whole frame's ``level``. ``scout``: the downscaled
        border search (the side strips turned, the scout detectors). ``known``: full-frame corners
        of markers already found in this frame; with ``stream.blank_known`` they are blanked in a
        binary detector input (not searched again).
        """
        st = self.stages
        config = st.config
        mosaic = Mosaic.layout(wins, frame.image.shape, turn_strips=scout and config.stream.turn_strips,
                               pad_cells=0.0 if scout else config.recognition.edge_search_out, cells=self.cells)
        if mosaic is None:
            return MosaicSearch([])
        paste = mosaic.paste
        pp = config.postprocess
        full_roi = self._roi_mask(frame.image.shape[:2])
        roi = None if full_roi is None else paste(full_roi)
        if full_roi is not None:
            pp = pp.model_copy(update={"roi": None})
        if full is None:
            with timings.timed("preprocessing"):
                atlas = paste(frame.image)
            out = st.reveal(Frame(atlas, frame.index, frame.timestamp, frame.source, polarization=frame.polarization), timings, "crop")
            if out.image is None:
                return MosaicSearch([])
        elif full.crop is not None:
            # a windowed reveal (temporal, spatial): each tile revealed on its own, difference images
            # (their own refine image)
            with timings.timed("processing"):
                tile_img = paste(None, full.crop)
            out = RevealOutput(tile_img, binary=full.binary, refine=None if full.binary else tile_img)
        else:
            with timings.timed("postprocessing"):
                refine = full.refine_image
                out = RevealOutput(paste(full.image), binary=full.binary, refine=None if refine is None else paste(refine))
        if full is not None and level is not None:
            pp = pp.model_copy(update={"threshold": "binary", "threshold_value": level})
        binary, is_binary, refine_img = st.binarize(out, timings, pp, roi)
        if is_binary:
            with timings.timed("postprocessing"):
                binary = mosaic.tiles_only(binary)
                if known and config.stream.blank_known:
                    mosaic.blank(binary, known, self.cells)
        found = mosaic.to_frame(st.detect(binary, refine_img, is_binary, timings, scout))
        return MosaicSearch(found, out.image, binary, mosaic.pos)

    def _track_grey(
        self, frame: Frame, full: RevealOutput | None, wins: list[Window], timings: StageTimings
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The grey image tracked markers are re-identified on, and each window's offset (px)
        from frame to that image; None when the reveal gives no grey image."""
        revealer = self.stages.revealer
        if full is None:
            if frame.image.ndim == 2:
                # a grey frame is its own refine image (thresholding, printed): read it in place
                with timings.timed("preprocessing"):
                    grey = revealer.refine_view(frame.image)
                if grey is not None:
                    return grey, np.zeros((len(wins), 2))
            # only the refine image of the tracks' windows (the V channel, the grey), pasted into
            # one mosaic: the rest of the reveal is not needed to re-identify a marker
            pos, atlas = _tiles(frame.image, wins, frame.image.shape[1], "preprocessing", timings,
                                     lambda w: frame.image[w.y0 : w.y1, w.x0 : w.x1])
            with timings.timed("preprocessing"):
                grey = revealer.refine_view(atlas)
            if grey is None:
                crop_frame = Frame(atlas, frame.index, frame.timestamp, frame.source, polarization=frame.polarization)
                grey = self.stages.reveal(crop_frame, timings, "crop").refine_image
            if grey is None:
                return None
        elif full.crop is not None:
            # a windowed reveal: the tracks' windows revealed into one mosaic (a difference image
            # is its own refine image)
            if full.binary:
                return None
            pos, grey = _tiles(None, wins, frame.image.shape[1], "processing", timings,
                                    lambda w: full.crop(w.x0, w.y0, w.x1, w.y1))
        else:
            grey = full.refine_image
            return None if grey is None else (grey, np.zeros((len(wins), 2)))
        return grey, np.array([[x - w.x0, y - w.y0] for w, (x, y) in zip(wins, pos)], np.float64)

    def reidentify(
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
        got = self._track_grey(frame, full, [t.window for t in tracks], timings)
        if got is None:
            return [], [t.search_window(frame.image.shape) for t in tracks]
        grey, offsets = got
        with timings.timed("recognition"):
            grey = np.ascontiguousarray(grey)
            # every track's predicted corners in ``grey``'s px (the mosaic's, or the frame's)
            local = np.stack([t.corners for t in tracks]) + offsets[:, None, :]
            edged, ok, read = _refine_and_read(grey, local, tracks, self.cells, self.stages.config, self.stages.revealer.difference)
            ok &= (read.code_errors <= self._allowed) & (read.border_errors <= self.cells - 2)
            failed: list[Window] = []
            verified = []
            name = self.stages.config.marker.dictionary
            frame_px = (edged - offsets[:, None, :]).astype(np.float32)  # (one conversion for every track)
            for k, (t, good, ham, mar) in enumerate(zip(tracks, ok.tolist(), read.hamming.tolist(), read.margin.tolist())):
                if good:
                    verified.append(Detection(t.id, frame_px[k], name, False, t.inverted, None, None, ham, mar))
                else:
                    failed.append(t.search_window(frame.image.shape))
        return verified, failed


def _tiles(image: np.ndarray | None, wins: list[Window], width: int, stage: str, timings: StageTimings, cut):
    """``cut(w)`` of each window pasted upright into one mosaic ``GAP`` px apart (the channels
    of ``image``, grey without one): their top-lefts and the mosaic."""
    pos, (aw, ah) = pack_tiles([(w.width, w.height) for w in wins], width, gap=GAP)
    with timings.timed(stage):
        atlas = np.zeros((ah, aw) + (image.shape[2:] if image is not None else ()), np.uint8)
        for w, (x, y) in zip(wins, pos):
            atlas[y : y + w.height, x : x + w.width] = cut(w)
    return pos, atlas


def _refine_and_read(grey: np.ndarray, local: np.ndarray, tracks: tuple[TrackedQuad, ...], cells: int,
                     config: PipelineConfig, difference: bool):
    """The tracks' corners refined on ``grey`` (``local``: predicted, in its px), whether each
    moved no further than a prediction's error allows, and the code read at the refined
    corners (at the predicted ones where the refinement moved too far); ``cells`` across a
    marker, ``difference``: ``grey`` is a difference image (no edge gamma)."""
    cell = np.array([t.side / cells for t in tracks])
    ids = [t.id for t in tracks]
    name = config.marker.dictionary
    # the prediction is a pixel or two off; a corner that moved further converged on another
    # feature (the code can still read right): detect the marker again instead
    max_shift = MAX_SHIFT_CELLS * cell + 1.0
    method = config.stream.track_refine
    if method in ("auto", "edges"):
        # the full search's own edge fit, one batched call (see StreamParams.track_refine:
        # cornerSubPix is faster but lands further from the truth than the full search): the
        # edge-line fit, the shift check and one read of the cells (the identity rule,
        # OpenCV's error-correction allowance, and the same decode confidence a full search
        # reports); camera grey levels are linearised, difference images are not (as the
        # detector does); a prediction is nearer the outline than a detector's corners: a
        # shorter search outside
        rp = config.recognition
        gamma = 1.0 if difference else rp.edge_gamma
        edged, ok, read = reidentify_quads(grey, local, cell, name, ids, rp, config.stream.track_search_out, gamma,
                                           max_shift)
        return edged.astype(np.float64), ok, read
    edged = local.copy()
    half = np.clip(np.rint(0.5 * cell), 2, 10).astype(int)
    for hv in np.unique(half):  # one cornerSubPix call per search size (usually one)
        sel = np.flatnonzero(half == hv)
        q = local[sel].astype(np.float32).reshape(-1, 1, 2)
        cv2.cornerSubPix(grey, q, (int(hv), int(hv)), (-1, -1), _SUBPIX_CRITERIA)
        edged[sel] = q.reshape(-1, 4, 2)
    ok = np.abs(edged - local).max(axis=(1, 2)) <= max_shift
    read = read_codes(grey, np.where(ok[:, None, None], edged, local), name, ids, config.recognition)
    return edged, ok, read
