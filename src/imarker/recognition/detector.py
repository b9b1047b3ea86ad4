"""The marker detector: candidate quads, decoding, escalation and corners, orchestrated.

One pass over an image (:meth:`MarkerDetector.detect`): the candidate sources
(:mod:`~imarker.recognition.candidates`, OpenCV's contour search and read) give decoded quads
and undecoded ones; a dense dictionary's small decodes must agree with an exact direct read
(:mod:`~imarker.recognition.decode`); the code-like undecoded quads and the decodes share one
edge-line pass (:mod:`~imarker.recognition.corners`), then the undecoded ones get the escalation
pass (:mod:`~imarker.recognition.escalation`). Mirror images are decoded on the flipped image
with their corners mapped back; unwanted ids, non-convex or tiny quads are dropped, the same
marker found twice is reported once, and mirror twins (a code and its mirror image both valid
ids) once per place; corners are refined and the polarity measured; every detection gets its
decode confidence.

Several dictionaries (``marker.dictionary`` a list) share one candidate search: OpenCV's contour
search reads each candidate in every dictionary (``detectMarkersMultiDict``), the own quad search
runs once, and each dictionary's lane (:class:`_Lane`: its direct read, escalation and cell
count) reads the same undecoded quads. The direct reads of all lanes share one random-match
bound (``escalation.max_random_match``, :func:`~imarker.recognition.decode.direct_read_bits`). Where
two dictionaries read the same place, the reading least likely to be a random match is kept.
"""

from __future__ import annotations

import logging
import time
from dataclasses import replace

import cv2
import numpy as np

from ..config import MarkerParams, RecognitionParams
from ..kernels import edge_lines as _edge_lines
from ..kernels import inner_spread, quad_sides
from ..dictionaries import dictionary_label
from ..types import Detection, ImarkerError, check_image
from .candidates import CandidateSource, Candidates, MaskContours, OpenCVCandidates, merged
from .corners import borders_are_bright, edge_fit, own_edges, quads_ok, refine_detections, stayed_near
from .decode import CellReader, random_match, decode_confidence, direct_read_bits
from .escalation import Escalation, flip_x
from .quads import OwnQuads

__all__ = ["MarkerDetector", "detect_markers", "deduplicate"]

_log = logging.getLogger("imarker")
#: the clock of ``MarkerDetector.last_timings`` (wall time, as the pipeline's stage timings)
_clock = time.perf_counter

#: one found marker of a pass: (id, corners, (edge corners, ok, dark inside) or None)
_Item = tuple[int, np.ndarray, tuple | None]


class _Lane:
    """One dictionary of a detector: its name, direct read, escalation and cells across a marker."""

    def __init__(self, name: str, reader: CellReader, escalation: Escalation) -> None:
        self.name = name
        self.reader = reader
        self.escalation = escalation
        self.cells = reader.cells
        #: the chance that a random pattern is read as one of its codes (OpenCV's read, exact): the
        #: tie-break where two dictionaries read one place
        self.random_match = random_match(reader.dictionary, 0)


def deduplicate(detections: list[Detection]) -> list[Detection]:
    """Keep one detection per marker: same id and dictionary with centres closer than half a side."""
    out: list[Detection] = []
    for det in detections:
        dup = next(
            (i for i, o in enumerate(out) if o.id == det.id and o.dictionary == det.dictionary
             and np.linalg.norm(o.center - det.center) < 0.5 * max(o.side_px, 1.0)),
            None,
        )
        if dup is None:
            out.append(det)
        elif out[dup].mirrored and not det.mirrored:
            out[dup] = det
    return out


class MarkerDetector:
    """Decodes markers of one or several dictionaries; holds the configured stages.

    Parameters
    ----------
    marker : MarkerParams
        Dictionaries, ids to report, mirrored decoding.
    params : RecognitionParams
        Thresholding windows, escalation pass, corner refinement, rejection rules.
    binary_input : bool
        True when images are revealed binary masks (one thresholding window suffices);
        False for grey camera frames (printed mode), which use ``params.grey_window_*``.

    Attributes
    ----------
    last_timings : dict[str, float]
        Milliseconds spent in the last :meth:`detect` call: ``candidates`` (the candidate search and
        read), ``escalation`` (the escalation pass), ``refinement`` (edge lines and polarity).
    opencv : OpenCVCandidates
        OpenCV's contour search (a candidate source, and the escalation's crop search).
    sources : tuple of CandidateSource
        The candidate sources of every pass, their results merged in order: the mask contours
        (binary inputs, ``recognition.mask_candidates: contours``) or OpenCV's search; none with
        ``candidates: own``.
    """

    def __init__(self, marker: MarkerParams | None = None, params: RecognitionParams | None = None, binary_input: bool = True) -> None:
        self.marker = marker or MarkerParams()
        self.params = params or RecognitionParams()
        if not isinstance(self.marker, MarkerParams):
            raise ImarkerError(f"marker must be a MarkerParams, got {type(self.marker).__name__}")
        if not isinstance(self.params, RecognitionParams):
            raise ImarkerError(f"params must be a RecognitionParams, got {type(self.params).__name__}")
        self.binary_input = binary_input
        self.lanes = self._lanes(binary_input)
        self._lane_of = {lane.name: lane for lane in self.lanes}
        #: the first dictionary's direct read, cells and OpenCV dictionary
        self.reader = self.lanes[0].reader
        self.dictionary = self.reader.dictionary
        self._cells = self.reader.cells
        self._fit = edge_fit(self.params)
        self._own_fit = replace(self._fit, search_out=self.params.own.edge_search_out)
        self.opencv = OpenCVCandidates([lane.reader.dictionary for lane in self.lanes], self.params, binary_input)
        # revealed masks: their own borders traced (recognition.mask_candidates), grey frames: OpenCV's search
        main: CandidateSource = self.opencv
        if binary_input and self.params.mask_candidates == "contours":
            main = MaskContours([lane.reader for lane in self.lanes], self.params)
        self.sources: tuple[CandidateSource, ...] = () if self.params.candidates == "own" else (main,)
        #: the own quad search, run on the grey image (a frame, or the refine image beside a revealed
        #: mask); none without the escalation pass, which reads its quads
        use_own = self.params.candidates != "opencv" and self.params.escalate == "auto"
        self.own = OwnQuads(self.params.own, self.params.min_side_px) if use_own else None
        self.escalation = self.lanes[0].escalation
        self._warned_overlaps: set[tuple[str, str]] = set()
        self._warned_twins: set[tuple[int, int]] = set()
        self.last_timings: dict[str, float] = {"candidates": 0.0, "escalation": 0.0, "refinement": 0.0}

    def _lanes(self, binary_input: bool) -> list[_Lane]:
        """One lane per dictionary; the direct reads' corrected bits share ``escalation.max_random_match``."""
        names = self.marker.dictionaries
        markers = [self.marker if len(names) == 1 else self.marker.model_copy(update={"dictionary": n}) for n in names]
        rp = self.params.escalation
        from ..dictionaries import get_dictionary

        bits = direct_read_bits([get_dictionary(n) for n in names], rp.max_correction_rate, rp.max_random_match)
        lanes = []
        for name, marker, b in zip(names, markers, bits):
            reader = CellReader(marker, self.params, b)
            # each lane's crop search reads its own dictionary (within escalation.max_crops per lane)
            crops = OpenCVCandidates(reader.dictionary, self.params, binary_input)
            lanes.append(_Lane(name, reader, Escalation(self.params, reader, crops)))
        return lanes

    def _accept(self, dets: list[Detection]) -> list[Detection]:
        dets = [d for d in dets if self._lane_of[d.dictionary].reader.wanted(d.id)]
        if not dets:
            return dets
        ok = quads_ok(np.stack([d.corners for d in dets]), self.params.min_side_px)
        return [d for d, good in zip(dets, ok) if good]

    def _candidates(self, image: np.ndarray, source: np.ndarray) -> Candidates:
        """Every source's candidates; a dense dictionary's decodes kept only where an exact direct
        read agrees (a 10 px 4X4_1000 "code" on a real roof photo did not, nor did a 70 px
        ARUCO_ORIGINAL marker OpenCV's read took for 4X4_1000 id 999)."""
        got = merged([s.find(image) for s in self.sources])
        found, which = got.decoded, got.dictionary_indices()
        out_found, out_which = [], []
        for k, lane in enumerate(self.lanes):
            mine = [f for f, w in zip(found, which) if w == k]
            if mine and lane.reader.read_bits < 0:
                mine = lane.reader.confirmed(source, mine)
            out_found += mine
            out_which += [k] * len(mine)
        return Candidates(out_found, got.quads, tuple(out_which))

    def _edge_pass(
        self, source: np.ndarray, found: list[tuple[int, np.ndarray]], quads: np.ndarray, gamma: float, n_cells: int
    ) -> tuple[list[_Item], np.ndarray, np.ndarray]:
        """One edge-line pass over the decodes (when corners are refined) and the code-like quads
        together: the items with their edges, and the quads' edge corners and ok."""
        rp = self.params
        nf = len(found) if rp.corner_refinement == "edges" else 0
        batch = np.concatenate([np.array([c for _, c in found[:nf]], np.float64).reshape(-1, 4, 2), quads])
        cells = quad_sides(batch)[0] / n_cells
        # the escalated quads search less far inside: a small undecoded code's inner cells sit close
        search_in = np.r_[np.full(nf, rp.edge_search_in), np.full(len(quads), rp.escalation.edge_search_in)]
        # the direct read of escalated quads reads at the encoded edges (where the contour search
        # and OpenCV's read put them; linearised ones lost a 26 px tag of 109 on the corridor
        # photos); a decode is refined again afterwards, linearised
        gammas = np.r_[np.full(nf, gamma), np.ones(len(quads))]
        edged, ok, dark = _edge_lines(source, batch, cells, np.ones(len(batch), bool), None, self._fit, search_in, gammas)
        ok &= stayed_near(edged, batch, cells, rp.edge_max_shift)
        items: list[_Item] = [(i, c, (edged[k], bool(ok[k]), bool(dark[k])) if k < nf else None) for k, (i, c) in enumerate(found)]
        return items, edged[nf:], ok[nf:]

    def _detect_once(
        self, image: np.ndarray, source: np.ndarray, gamma: float = 1.0, own: np.ndarray | None = None, opencv: bool = True,
        n_open: int = 0, mirror_own: bool = False,
    ) -> tuple[list[tuple[int, _Item, bool]], tuple[float, float, float]]:
        """One pass: the candidate search (the sources' when ``opencv``, every dictionary at once),
        then per dictionary lane one edge-line pass over its markers and the code-like undecoded
        quads together (the sources', then the ``own`` search's (K, 4, 2), whose first ``n_open``
        open-side quads are read within their own budget), then its escalation (``mirror_own``:
        the own quads read as mirror images too). Returns (lane index, item, read mirrored)
        triples and the ms spent."""
        t0 = _clock()
        cand = self._candidates(image, source) if opencv else Candidates([], np.zeros((0, 4, 2), np.float32))
        found_all, rejected, which = cand.decoded, cand.quads, cand.dictionary_indices()
        t1 = _clock()
        if not found_all and opencv:
            # (OpenCV's coarse look at the negative for large low-contrast outlines)
            rejected = np.concatenate([rejected, *(s.look_again(image) for s in self.sources)])
        out: list[tuple[int, _Item, bool]] = []
        esc = ref = 0.0
        for k, lane in enumerate(self.lanes):
            ta = _clock()
            found = [f for f, w in zip(found_all, which) if w == k]
            # (the quads near any dictionary's decode are left out, as near the lane's own)
            quads = lane.escalation.code_like(source, rejected, found_all)
            exact = np.zeros(len(quads), bool)
            if own is not None and len(own):
                op = self.params.own
                mine = lane.escalation.code_like(source, own[n_open:], found_all, op.max_quads, op.min_spread)
                if n_open:  # (within their own budget: few, and outranked on textured frames)
                    opened = lane.escalation.code_like(source, own[:n_open], found_all, op.open_side_max, op.min_spread)
                    mine = np.concatenate([opened, mine])
                quads = np.concatenate([quads.reshape(-1, 4, 2), mine])
                exact = np.r_[exact, np.ones(len(mine), bool)]
            t1b = _clock()
            items: list[_Item] = [(i, c, None) for i, c in found]
            mirrored = [False] * len(items)
            t2 = t1b
            if (found and self.params.corner_refinement == "edges") or len(quads):
                items, edged, ok = self._edge_pass(source, found, quads, gamma, lane.cells)
                t2 = _clock()
                if len(quads):
                    got = lane.escalation.run(image, source, quads, edged, ok, exact, mirror_own)
                    items += own_edges(source, got.decoded, got.exact, self._own_fit if self.params.corner_refinement == "edges" else None,
                                       lane.cells, self.params.edge_max_shift, gamma, got.mirrored)
                    mirrored += got.mirrored
            t3 = _clock()
            esc += t1b - ta + t3 - t2
            ref += t2 - t1b
            out += [(k, item, m) for item, m in zip(items, mirrored)]
        # ms: the candidate search; the escalation; the shared edge-line pass (counted as refinement)
        return out, (1000.0 * (t1 - t0), 1000.0 * esc, 1000.0 * ref)

    def _resolve_mirror_twins(self, dets: list[Detection]) -> list[Detection]:
        """One reading per place when a code and its mirror image are both valid ids.

        Some dictionaries (ARUCO_ORIGINAL) contain mirror twins: id 832 is the mirror image of
        id 7. Where both readings land on the same quad, the unmirrored one is kept and a warning
        says how to resolve it (list the ids in ``marker.ids``).
        """
        out = [d for d in dets if not d.mirrored]
        for m in (d for d in dets if d.mirrored):
            twin = next((d for d in out if not d.mirrored and d.dictionary == m.dictionary
                         and np.linalg.norm(d.center - m.center) < 0.5 * max(d.side_px, 1.0)), None)
            if twin is None:
                out.append(m)
            elif twin.id != m.id and (twin.id, m.id) not in self._warned_twins:
                self._warned_twins.add((twin.id, m.id))
                _log.warning(
                    "%s id %d reads as mirrored id %d too; kept %d. List your ids in marker.ids to resolve mirror twins",
                    dictionary_label(m.dictionary), twin.id, m.id, twin.id,
                )
        return out

    def _resolve_overlaps(self, dets: list[Detection]) -> list[Detection]:
        """One reading per place when several dictionaries read it: the one whose dictionary a
        random pattern matches least often is kept (a 36h11 tag can read as a 4x4 code, the
        reverse is all but impossible; of two dictionaries sharing codes, the smaller), with one
        warning per pair of dictionaries."""
        if len(self.lanes) == 1 or len(dets) < 2:
            return dets
        rank = {lane.name: (lane.random_match, k) for k, lane in enumerate(self.lanes)}
        out: list[Detection] = []
        for d in sorted(dets, key=lambda d: rank[d.dictionary]):
            other = next((o for o in out if o.dictionary != d.dictionary
                          and np.linalg.norm(o.center - d.center) < 0.5 * max(o.side_px, d.side_px, 1.0)), None)
            if other is None:
                out.append(d)
            elif (other.dictionary, d.dictionary) not in self._warned_overlaps:
                self._warned_overlaps.add((other.dictionary, d.dictionary))
                _log.warning("%s id %d also reads as %s id %d; kept %s (dictionaries sharing codes report such places once)",
                             dictionary_label(other.dictionary), other.id, dictionary_label(d.dictionary), d.id,
                             dictionary_label(other.dictionary))
        order = {id(d): k for k, d in enumerate(dets)}
        return sorted(out, key=lambda d: order[id(d)])

    def _found(
        self, image: np.ndarray, grey: np.ndarray, gamma: float, own_search: bool = True, outlines: tuple[np.ndarray, ...] = ()
    ) -> tuple[list[Detection], dict[int, tuple], tuple]:
        """The detections of the image (and of its mirror image when mirrored markers are allowed,
        their corners mapped back), the edges measured on the way (id(detection) -> edges) and
        the passes' summed ms. ``candidates: auto`` runs the own search only where OpenCV's
        passes decoded nothing or only faint codes; ``both`` always."""
        mode = self.params.candidates
        # a revealed mask without its grey image: the own search would see what OpenCV's sees
        own = self.own if own_search and (grey is not image or not self.binary_input or mode == "own") else None
        if own is None or mode == "auto":
            dets, pre, ms = self._passes(image, grey, gamma, None, bool(self.sources))
            # (faint where OpenCV searched: a revealed mask holds its codes at full contrast, however
            # faint they are in the refine image)
            if own is None or (dets and not self._faint(image, dets)):
                return dets, pre, ms
            more = self._passes(image, grey, gamma, self._own_search(grey, outlines), False)
            # (the own pass's decodes of markers found already are deduplicated by the caller)
            return dets + more[0], {**pre, **more[1]}, tuple(a + b for a, b in zip(ms, more[2]))
        return self._passes(image, grey, gamma, self._own_search(grey, outlines), bool(self.sources))

    def _faint(self, searched: np.ndarray, dets: list[Detection]) -> bool:
        """Does a decoded marker look faint (grey-level std inside below ``own.faint_spread``)? Where one
        is, others beside it are likely faint too, and out of OpenCV's reach (``candidates: auto``)."""
        limit = self.params.own.faint_spread
        if limit <= 0:
            return False
        quads = np.stack([d.corners for d in dets]).astype(np.float64)
        return bool((inner_spread(searched, quads, self.params.escalation.inner_fraction, 8) < limit).any())

    def _own_search(self, grey: np.ndarray, outlines: tuple[np.ndarray, ...] = ()) -> tuple[tuple[np.ndarray, int], float]:
        """((quads of ``grey`` and of each outline image, how many of them, first, are open-side
        quads), ms)."""
        t0 = _clock()
        cells = tuple(dict.fromkeys(lane.cells for lane in self.lanes))
        found = [self.own.find_all(g, cells) for g in (grey, *(outlines if self.params.own.views else ()))]
        opened = [q[:n] for q, n in found]
        closed = [q[n:] for q, n in found]
        quads = np.concatenate([*opened, *closed]).reshape(-1, 4, 2)
        return (quads, sum(len(q) for q in opened)), 1000.0 * (_clock() - t0)

    def _passes(
        self, image: np.ndarray, grey: np.ndarray, gamma: float, own: tuple[tuple[np.ndarray, int], float] | None, opencv: bool
    ) -> tuple[list[Detection], dict[int, tuple], tuple]:
        """The plain pass and, when mirrored markers are allowed, the mirrored one: the sources'
        search on the flipped image (OpenCV decodes mirror images there); the own quads are read
        as mirror images in the plain pass, from the same samples (a mirror image is the same
        quads, read with the grid's columns reversed)."""
        names = [lane.name for lane in self.lanes]
        w = image.shape[1]
        (quads, n_open), t_own = ((None, 0), 0.0) if own is None else own
        mirrored = self.marker.allow_mirrored
        found, ms = self._detect_once(image, grey, gamma, quads, opencv, n_open, mirrored)
        ms = (ms[0] + t_own, ms[1], ms[2])
        pre: dict[int, tuple] = {}
        dets = []
        for k, (i, c, e), m in found:
            dets.append(Detection(i, np.ascontiguousarray(c, np.float32), names[k], mirrored=m))
            if e is not None:
                pre[id(dets[-1])] = e
        if mirrored and opencv:
            flipped = cv2.flip(image, 1)
            flipped_grey = flipped if grey is image else cv2.flip(grey, 1)
            found, ms2 = self._detect_once(flipped, flipped_grey, gamma)
            ms = tuple(a + b for a, b in zip(ms, ms2))
            for k, (i, c, e), _ in found:
                dets.append(Detection(i, flip_x(c, w), names[k], mirrored=True))
                if e is not None:
                    pre[id(dets[-1])] = (flip_x(e[0], w), e[1], e[2])
        return dets, pre, ms

    def detect(
        self, image: np.ndarray, refine_image: np.ndarray | None = None, refine_encoded: bool = True, own_search: bool = True,
        outline_images: tuple[np.ndarray, ...] = (),
    ) -> list[Detection]:
        """Decode every marker in ``image``.

        Parameters
        ----------
        image : (H, W) uint8
            Revealed binary image (or a grey frame for printed markers).
        refine_image : (H, W) uint8, optional
            Grey image in which the marker's edges are soft (the difference image, the V channel):
            corners are refined there to sub-pixel accuracy, free of the binary mask's threshold
            bias, and the escalation pass reads cells there. Defaults to ``image``.
        refine_encoded : bool
            True when the refine image holds a camera's gamma-encoded grey levels (a frame, its grey
            or V channel): edges are located on linearised levels (``params.edge_gamma``). False for
            difference images (temporal, spatial modes), whose levels are not a camera encoding.
        own_search : bool
            False leaves the own quad search out of this call whatever ``params.candidates`` says
            (``own`` then finds nothing); a stream with nothing tracked runs it every
            ``stream.own_every`` frames.
        outline_images : tuple of (H, W) uint8
            Grey views in the image's pixel grid where outlines show that the reveal cancelled (the
            dual-vision pair's views): the own quad search searches them as well, the cells are
            read in ``refine_image``.

        Returns
        -------
        list of Detection, without poses; empty when nothing decodes.
        """
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 2:
            shape = getattr(image, "shape", None)
            raise ImarkerError(f"image must be a (H, W) uint8 array, got {type(image).__name__} {shape}")
        if image.size == 0:
            raise ImarkerError(f"image is empty ({image.shape[0]}x{image.shape[1]}); pass a frame with pixels")
        grey = image if refine_image is None else refine_image
        if not isinstance(grey, np.ndarray) or grey.shape != image.shape or grey.dtype != np.uint8 or grey.ndim != 2:
            raise ImarkerError(
                f"refine_image must be (H, W) uint8 like image {image.shape}, "
                f"got {getattr(grey, 'shape', None)} {getattr(grey, 'dtype', None)}"
            )
        outlines = tuple(check_image(v, f"outline_images[{k}]", color=False) for k, v in enumerate(outline_images))
        for k, view in enumerate(outlines):
            if view.shape != image.shape:
                raise ImarkerError(f"outline_images[{k}] must be the size of image {image.shape}, got {view.shape}")
        gamma = self.params.edge_gamma if refine_encoded else 1.0
        dets, pre, ms = self._found(image, grey, gamma, own_search, outlines)
        t0 = _clock()
        dets = deduplicate(self._accept(dets))
        if self.marker.allow_mirrored:
            dets = self._resolve_mirror_twins(dets)
        dets = self._resolve_overlaps(dets)
        out = list(dets)
        for lane in self.lanes:  # refined per dictionary: its cells across a marker
            idx = [k for k, d in enumerate(dets) if d.dictionary == lane.name]
            mine = [dets[k] for k in idx]
            if mine and self.params.corner_refinement == "edges":
                mine = refine_detections(grey, image, mine, pre, self._fit, lane.cells, self.params.edge_max_shift, gamma)
            elif mine:
                bright = borders_are_bright(image, np.stack([d.corners for d in mine]), lane.cells)
                mine = [replace(d, inverted=bool(b)) for d, b in zip(mine, bright)]
            for k, d in zip(idx, mine):
                out[k] = d
        dets = out
        dets = decode_confidence(grey, dets, self.params)
        self.last_timings = {"candidates": ms[0], "escalation": ms[1], "refinement": ms[2] + (_clock() - t0) * 1000.0}
        return dets


def detect_markers(
    image: np.ndarray,
    dictionary: str | list[str] = "DICT_ARUCO_ORIGINAL",
    allow_mirrored: bool = False,
    binary_input: bool = True,
) -> list[Detection]:
    """One-shot convenience over :class:`MarkerDetector` (build the class once for streams)."""
    marker = MarkerParams(dictionary=dictionary, allow_mirrored=allow_mirrored)
    return MarkerDetector(marker, RecognitionParams(), binary_input=binary_input).detect(image)
