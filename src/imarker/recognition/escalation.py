"""The escalation pass: a bounded second look at quads that were found but did not decode.

Small, blurred, speckled, foreshortened or faint codes often give OpenCV a quad but no read.
The code-like ones (:meth:`Escalation.code_like`: contrast inside, away from decoded markers, the
most contrasted first, at most ``escalation.max_candidates``) get their cells read directly at
edge-refined corners (:class:`~imarker.recognition.decode.CellReader`, mean then median cells),
then small or steep ones are searched again in an upscaled crop (plain, negative, despeckled,
CLAHE), within ``escalation.max_crops`` searches per pass (:class:`~imarker.config.EscalationParams`).
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np

from ..config import RecognitionParams
from ..kernels import clockwise, inner_spread, quad_sides
from .candidates import OpenCVCandidates
from .decode import CellReader, Decoded, alignments

__all__ = ["Escalation", "Escalated", "flip_x"]


class Escalated(NamedTuple):
    """The escalation pass's decodes (:meth:`Escalation.run`), with two flags each."""

    decoded: list[Decoded]  #: (id, corners (4, 2) float32 in the marker's own order) per decode
    exact: list[bool]  #: read on an own quad (on the code's outline already)
    mirrored: list[bool]  #: read as a mirror image (corners in its own order as it reads mirrored)


def flip_x(corners: np.ndarray, width: int) -> np.ndarray:
    """``corners`` (..., 2) px mirrored left to right in an image ``width`` px wide (as
    ``cv2.flip(image, 1)`` maps pixel centres), float32."""
    c = np.array(corners, dtype=np.float32)
    c[..., 0] = (width - 1) - c[..., 0]
    return c


def _near(quad: np.ndarray, decoded: list[np.ndarray]) -> bool:
    """True when ``quad``'s centre is within half a diagonal of a ``decoded`` quad's centre."""
    if not decoded:
        return False
    centre = quad.mean(axis=0)
    return any(np.linalg.norm(c.mean(axis=0) - centre) < np.linalg.norm(c[0] - c[2]) * 0.5 for c in decoded)


class Escalation:
    """The escalation pass of one detector.

    Parameters
    ----------
    params : RecognitionParams
        ``escalation`` (candidates, crops, CLAHE, despeckling), ``min_side_px``, ``both_polarities``.
    reader : CellReader
        The direct read and its dictionary.
    search : OpenCVCandidates
        The contour search run on upscaled crops.
    """

    def __init__(self, params: RecognitionParams, reader: CellReader, search: OpenCVCandidates) -> None:
        self.params = params
        self.reader = reader
        self.search = search
        self._clahe = cv2.createCLAHE(clipLimit=params.escalation.clahe_clip or 1.0, tileGridSize=(2, 2))
        own = params.own
        #: the aligned read's grid alignments of an unread own quad (grow, dx, dy cells)
        self.alignments = alignments(own.align_grow, own.align_shift, own.align_step)

    def code_like(
        self, source: np.ndarray, rejected: np.ndarray, found: list[Decoded], limit: int | None = None, min_spread: float | None = None
    ) -> np.ndarray:
        """Rejected quads worth a second look, clockwise, most inner contrast first, at most
        ``limit`` (default ``escalation.max_candidates``) with a spread of at least ``min_spread``
        (default ``escalation.min_spread``): (K, 4, 2) float64 (none when ``escalate`` is off)."""
        rp = self.params.escalation
        limit = rp.max_candidates if limit is None else limit
        min_spread = rp.min_spread if min_spread is None else min_spread
        if self.params.escalate != "auto" or not len(rejected) or limit == 0:
            return np.empty((0, 4, 2))
        rej = clockwise(rejected)
        sides = quad_sides(rej)[0]
        keep = sides >= rp.min_side_factor * self.params.min_side_px
        centres = rej.mean(axis=1)
        if found:  # not within a side of a decoded marker's centre
            fq = np.stack([c for _, c in found]).astype(np.float64)
            side = quad_sides(fq)[0]
            near = ((centres[:, None, :] - fq.mean(axis=1)[None]) ** 2).sum(axis=2) < side[None] ** 2
            keep &= ~near.any(axis=1)
        if not keep.any():
            return np.empty((0, 4, 2))
        rej = rej[keep]
        # A code has contrast inside its quad (its cells); a grid or net cell, a blob or a window
        # pane is flat inside. Rank by the grey-level spread of 8 x 8 samples over the quad's inner part.
        spread = inner_spread(source, rej, rp.inner_fraction, 8)
        order = np.argsort(-spread, kind="stable")
        order = order[spread[order] >= min_spread][:limit]
        return rej[order]

    def run(
        self, image: np.ndarray, source: np.ndarray, quads: np.ndarray, edged: np.ndarray, ok: np.ndarray, exact: np.ndarray | None = None,
        mirrored: bool = False,
    ) -> Escalated:
        """Decodes of the code-like ``quads`` (K, 4, 2) of ``image`` (the detector's input), read in
        ``source`` (its grey refine image) at their edge-line corners ``edged`` where ``ok``, and
        whether each came from an ``exact`` quad (K,) bool: the own search's, on the code's outline
        already, read at their own corners first (a glowing cut edge just outside pulls the edge
        fit), then at the edge-line corners. ``mirrored``: the exact quads are read as mirror
        images as well, from the same samples (direct and aligned reads; their crop searches in
        the flipped crop): what a pass over the flipped image gives them, in ``image``'s px."""
        exact = np.zeros(len(quads), bool) if exact is None else exact
        views = (False, True) if mirrored else (False,)
        # 1. direct read at edge-refined corners (the contour may sit half a cell inside)
        sides = quad_sides(quads)[0]
        use = np.where((ok & ~exact)[:, None, None], edged, quads)
        reads = self.reader.read_views(source, use, views)
        if mirrored:  # (the other quads' mirror images: the flipped image's own contour search)
            reads[1] = [r if exact[k] else None for k, r in enumerate(reads[1])]
        again = [k for k in range(len(quads)) if exact[k] and ok[k] and any(view[k] is None for view in reads)]
        for view, got in zip(reads, self.reader.read_views(source, edged[again], views) if again else []):
            for k, r in zip(again, got):
                if view[k] is None:
                    view[k] = r
        # 1b. own quads still unread: exact reads at grid alignments about them (small blurred
        # codes whose found outline sits a fraction of a cell off; docs/faint-codes.md)
        # (not where a direct read decoded: its corners are the better ones)
        unread = []
        for view in reads:
            done = [r[1] for r in view if r is not None]
            unread.append({k for k, r in enumerate(view) if r is None and exact[k] and not _near(quads[k], done)})
        again = sorted(set().union(*unread))
        if again and len(self.alignments):
            images = [source, cv2.medianBlur(source, 3)] if self.params.own.align_despeckled else [source]
            for view, todo, got in zip(reads, unread, self.reader.read_aligned_views(images, quads[again], self.alignments, views)):
                for k, r in zip(again, got):
                    if k in todo:
                        view[k] = r
        out = Escalated([], [], [])
        # every quad's shortest and longest side at once (a call per quad cost ~30 us on textured frames)
        side_len = np.linalg.norm(quads - np.roll(quads, -1, axis=1), axis=2)
        shortest, longest = side_len.min(axis=1, initial=np.inf), side_len.max(axis=1, initial=0.0)
        for mirror, view in zip(views, reads):
            got = [r for r in view if r is not None]
            out.decoded.extend(got)
            out.exact.extend(bool(exact[k]) for k, r in enumerate(view) if r is not None)
            out.mirrored.extend([mirror] * len(got))
            # (the mirror images of the exact quads only)
            todo = [k for k, r in enumerate(view) if r is None and (exact[k] or not mirror)]
            crops = self._crops(image, source, quads, todo, sides, shortest, longest, exact, got, mirror)
            out.decoded.extend(crops)
            out.exact.extend([False] * len(crops))
            out.mirrored.extend([mirror] * len(crops))
        return out

    def _crops(
        self, image: np.ndarray, source: np.ndarray, quads: np.ndarray, todo: list[int], sides: np.ndarray, shortest: np.ndarray,
        longest: np.ndarray, exact: np.ndarray, decoded: list[Decoded], mirrored: bool,
    ) -> list[Decoded]:
        """2. Small or steep unread quads ``todo``: a contour search in an upscaled crop (plain,
        negative, CLAHE); own quads of any size, within their own budget (a large faint code
        OpenCV's whole-frame search missed is found in its crop: the UV torch capture, despeckled
        and negated); not near one of the view's ``decoded``. ``mirrored``: in the flipped crop."""
        rp = self.params.escalation
        budgets = {False: rp.max_crops, True: self.params.own.max_crops}
        out: list[Decoded] = []
        for k in todo:
            if budgets[False] <= 0 and budgets[True] <= 0:
                break
            q = quads[k]
            short, long_ = float(shortest[k]), float(longest[k])
            small = sides[k] <= rp.crop_max_side_px
            steep = short <= rp.crop_max_side_px and long_ >= rp.crop_steep_ratio * short and long_ <= 3 * rp.crop_max_side_px
            # small and steep quads share the escalation's budget; large own ones have their own
            own = bool(exact[k]) and not (small or steep)
            if not (small or steep or own) or budgets[own] <= 0:
                continue
            if _near(q, [c for _, c in decoded + out]):
                continue
            got, budgets[own] = self._crop_search(image, source, q, short, budgets[own], native=own, mirrored=mirrored)
            if got and self.reader.read_bits < 0:
                # a dense dictionary (a random pattern is a code with probability > max_random_match):
                # keep a crop-search decode only when an exact direct read at its corners agrees
                # (a blob in a mask read as a 4x4 code does not survive this)
                got = self.reader.confirmed(source, got, mirrored=mirrored)
            out += got
        return out

    def _crop_search(
        self, image: np.ndarray, source: np.ndarray, q: np.ndarray, short: float, budget: int, native: bool = False,
        mirrored: bool = False,
    ) -> tuple[list[Decoded], int]:
        """OpenCV's search in an upscaled crop about quad ``q`` (plain, negative, despeckled, CLAHE:
        the first that decodes), each try one of ``budget``; the decodes in ``image``'s px and the
        budget left. ``native``: a quad already over the target side is searched at its own scale
        (the UV torch capture's 180 px code decodes there, not at 1.5x nor shrunk). ``mirrored``:
        the crop of the flipped image about the flipped quad (mirrored codes; corners mapped back)."""
        rp = self.params.escalation
        h, w = image.shape[:2]
        if mirrored:
            q = flip_x(q, w)
        scale = float(np.clip(rp.crop_target_side_px / max(short, 1.0), rp.crop_min_scale, rp.crop_max_scale))
        if native and short >= rp.crop_target_side_px:
            scale = 1.0
        m = short * rp.crop_margin + 4
        x0, y0 = int(max(0, q[:, 0].min() - m)), int(max(0, q[:, 1].min() - m))
        x1, y1 = int(min(w, q[:, 0].max() + m + 1)), int(min(h, q[:, 1].max() + m + 1))
        crop = cv2.flip(source[y0:y1, w - x1 : w - x0], 1) if mirrored else source[y0:y1, x0:x1]
        if crop.shape[0] < 8 or crop.shape[1] < 8:
            return [], budget
        up = cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
        binary = source is image and self.search.binary_input
        pol = self.params.both_polarities
        # OpenCV's inverted-marker search misses white-bordered codes on a darker surround (its
        # contour search follows dark outlines): the negative finds them
        attempts = [lambda: up] + ([lambda: cv2.bitwise_not(up)] if pol else [])
        if rp.despeckle_kernel and not binary:
            attempts.append(lambda: cv2.medianBlur(up, rp.despeckle_kernel))
            if pol:
                attempts.append(lambda: cv2.bitwise_not(cv2.medianBlur(up, rp.despeckle_kernel)))
        if rp.clahe_clip > 0 and not binary:
            attempts.append(lambda: self._clahe.apply(up))
        got: list[Decoded] = []
        for make in attempts:
            if budget <= 0:
                break
            budget -= 1
            got = self.search.search(make(), binary=binary).decoded
            if got:
                break
        sc = np.array(crop.shape[1::-1], np.float32) / np.array(up.shape[1::-1], np.float32)
        got = [(i, (c + 0.5) * sc - 0.5 + np.float32([x0, y0])) for i, c in got]
        return ([(i, flip_x(c, w)) for i, c in got] if mirrored else got), budget
