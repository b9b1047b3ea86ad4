"""What every revealer returns, and the small helpers they share."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar

import cv2
import numpy as np

from ..types import Frame, FrameResult, ImarkerError
from ..types import check_image as _check_image

__all__ = ["RevealOutput", "Revealer", "to_gray", "check_image", "ecc_warp", "ecc_first_step", "frame_note"]

_ECC_MOTIONS = {
    "translation": cv2.MOTION_TRANSLATION,
    "euclidean": cv2.MOTION_EUCLIDEAN,
    "affine": cv2.MOTION_AFFINE,
    "homography": cv2.MOTION_HOMOGRAPHY,
}
#: ECC's image derivative (OpenCV's ecc.cpp: central differences, filter2D's default border)
_ECC_DX = np.array([[-0.5, 0.0, 0.5]], np.float32)


@dataclass
class RevealOutput:
    """The processing stage's output for one frame.

    ``image`` is ``(H, W) uint8``: a binary mask (0/255) or a grey difference image in which the
    CSR pattern differs from its surroundings; None together with a non-empty ``skipped`` when the
    frame cannot be revealed (first temporal frame, undefined polarization).
    """

    image: np.ndarray | None
    skipped: str = ""
    binary: bool = False  #: True when ``image`` is already 0/255
    #: grey image with soft marker edges for sub-pixel corner refinement (None: use ``image``)
    refine: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)
    #: a windowed reveal (``process_windowed`` of the temporal and spatial revealers, for streams
    #: searched in windows): ``crop(x0, y0, x1, y1)`` gives the reveal of that region, equal to
    #: the same region of the whole frame's; ``crop(x0, y0, x1, y1, (w, h))`` the region reduced
    #: to ``w x h`` px (both inputs reduced with ``INTER_AREA`` first, then compared: the
    #: downscaled border search never computes a full-resolution difference); ``image`` is None
    #: then and ``skipped`` empty
    crop: Callable[..., np.ndarray] | None = None
    #: Otsu's level of ``image`` (:func:`imarker.postprocess.otsu_level`) when the revealer
    #: measured it on the way (the temporal pair's judge reads the same histogram); None: not
    level: int | None = None
    #: grey views in ``image``'s pixel grid where a marker's outline shows although the reveal
    #: cancels it (the dual-vision pair: a white border is alike in both views, so their difference
    #: keeps only the cells): the own quad search looks there too, the cells are read in ``image``
    views: tuple[np.ndarray, ...] = ()

    @property
    def refine_image(self) -> np.ndarray | None:
        """The grey image corners are refined on: ``refine``, else ``image`` when it is grey (a
        difference image); None for a bare mask."""
        return self.refine if self.refine is not None else (None if self.binary else self.image)


class Revealer:
    """A mode's reveal stage, split into the paper's preprocessing and processing stages, and what
    it can do, declared here (a caller asks these attributes; it never compares mode names or
    probes for methods).

    Subclasses implement :meth:`preprocess`, :meth:`process` and :meth:`reset`, set the
    capabilities below where they differ, and override the variants they have; the base
    variants fall back to the whole-frame reveal.

    Capabilities (class attributes)
    -------------------------------
    stateless : bool
        True when the revealer holds no state between frames that a crop would disturb, so crops
        of a frame (a stream's search mosaic) are revealed directly with :meth:`process_crop`
        (masking, thresholding, printed); False: the whole frame is revealed (or windowed with
        :meth:`process_windowed`) and the mosaic is cut from that.
    difference : bool
        True when ``RevealOutput.image`` is a grey difference image (temporal, spatial), not a
        camera's encoded grey levels: corners are refined on it without the edge gamma.
    default_threshold : str
        What ``postprocess.threshold="auto"`` means for this mode: ``"none"`` (a mask or a grey
        frame the detector thresholds itself) or ``"otsu"`` (a difference image).
    """

    stateless: ClassVar[bool] = False
    difference: ClassVar[bool] = False
    default_threshold: ClassVar[str] = "none"

    def preprocess(self, frame: Frame) -> Any:
        """The paper's preprocessing stage (colour conversion, grey, second-view resize)."""
        raise NotImplementedError(f"{type(self).__name__} must implement preprocess")

    def process(self, prepared: Any) -> RevealOutput:
        """The paper's processing stage: the reveal of :meth:`preprocess`'s output."""
        raise NotImplementedError(f"{type(self).__name__} must implement process")

    def reset(self) -> None:
        """Forget the state carried between frames (nothing by default)."""

    def preprocess_windowed(self, frame: Frame) -> Any:
        """:meth:`preprocess` for :meth:`process_windowed`: the windowed reveal reads a few windows
        (the spatial revealer converts only those to grey); by default :meth:`preprocess`."""
        return self.preprocess(frame)

    def process_windowed(self, prepared: Any, motion: tuple[float, float] | None = None) -> RevealOutput:
        """A reveal whose regions are computed when asked for (``RevealOutput.crop``; temporal and
        spatial); ``motion`` is the tracked markers' image motion, px per frame. By default the
        whole frame's :meth:`process` (``crop`` None)."""
        return self.process(prepared)

    def process_crop(self, prepared: Any) -> RevealOutput:
        """:meth:`process` of a crop (or a mosaic of crops) of the frame, with the state measured
        on whole frames used and not updated; by default :meth:`process`."""
        return self.process(prepared)

    def describe(self) -> str:
        """How this revealer reveals, for the ``-v`` line of a frame (its bounds or range); ""
        (the default) when the mode says it all."""
        return ""

    def refine_view(self, image: np.ndarray) -> np.ndarray | None:
        """The grey image corners are refined on, of a frame or crop, without the rest of the
        reveal (the V channel, the grey); None (the default): the revealer has no such view and
        a crop is revealed instead."""
        return None


def _memo(fn: Callable[..., np.ndarray]) -> Callable[..., np.ndarray]:
    """``fn`` with its results kept per region and size (one frame's windows are cut more than once)."""
    done: dict[tuple, np.ndarray] = {}

    def crop(x0: int, y0: int, x1: int, y1: int, size: tuple[int, int] | None = None) -> np.ndarray:
        key = (int(x0), int(y0), int(x1), int(y1), None if size is None else (int(size[0]), int(size[1])))
        if key not in done:
            done[key] = fn(*key)
        return done[key]

    return crop


def reduced_map(m: np.ndarray, src_shape: tuple[int, int], src_size: tuple[int, int], box: tuple[int, int, int, int],
                size: tuple[int, int]) -> np.ndarray:
    """A full-resolution map ``m`` (3x3, or 2x3 affine) from a source image of ``src_shape``
    (H, W) to the frame, moved to the reduced grids: from the source reduced to ``src_size``
    (w, h) to the frame region ``box`` (x0, y0, x1, y1) reduced to ``size`` (w, h). Pixel centres
    follow ``INTER_AREA``'s convention (reduced px ``u`` covers full px ``(u + 0.5) / f - 0.5``).
    Returns a 3x3 float64 matrix (take ``[:2]`` for ``warpAffine``)."""
    full = np.eye(3)
    full[: np.asarray(m).shape[0]] = m
    sx, sy = src_size[0] / src_shape[1], src_size[1] / src_shape[0]
    x0, y0, x1, y1 = box
    fx, fy = size[0] / (x1 - x0), size[1] / (y1 - y0)
    up = np.array([[1.0 / sx, 0.0, 0.5 / sx - 0.5], [0.0, 1.0 / sy, 0.5 / sy - 0.5], [0.0, 0.0, 1.0]])
    down = np.array([[fx, 0.0, (0.5 - x0) * fx - 0.5], [0.0, fy, (0.5 - y0) * fy - 0.5], [0.0, 0.0, 1.0]])
    return down @ full @ up


def reducer(image: np.ndarray) -> Callable[[float, float], np.ndarray]:
    """``image`` reduced by ``(fx, fy)`` with ``INTER_AREA``, computed once per factor pair."""
    done: dict[tuple[int, int], np.ndarray] = {}

    def reduce(fx: float, fy: float) -> np.ndarray:
        size = (max(1, round(image.shape[1] * fx)), max(1, round(image.shape[0] * fy)))
        if size not in done:
            done[size] = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        return done[size]

    return reduce


def check_image(image: np.ndarray, name: str = "image", color: bool | None = None) -> np.ndarray:
    """:func:`imarker.types.check_image` as the revealers use it: at least 8x8 px, and a colour
    image required for masking (``color=True``)."""
    return _check_image(image, name, color, min_side=8, why=" for masking; use mode thresholding for grey UV/IR frames")


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 grey from a BGR or grey image (no copy for grey input)."""
    if image.ndim == 2:
        return image
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def ecc_first_step(template: np.ndarray, image: np.ndarray, gauss_size: int = 3) -> tuple[float, float, float] | None:
    """OpenCV's first ECC iteration for a translation from the identity, without its per-iteration
    warps (at the identity the image is its own warp): ``(dx, dy, rho)``, the step taking
    ``template`` coordinates to ``image`` ones and the correlation before it; None where ECC stops
    (a flat image, or the step's normaliser not positive: OpenCV raises there). The same numbers as
    ``cv2.findTransformECC`` with ``MOTION_TRANSLATION`` and one iteration (to ~1e-4 px,
    tests/test_reveal_temporal.py) in ~0.3 ms instead of ~0.8 at 256x192: both images smoothed
    with ``gauss_size``, the image's central-difference gradients, and the closed-form step of
    Evangelidis and Psarakis (2008) on the zero-mean images."""
    t = cv2.GaussianBlur(np.asarray(template, np.float32), (gauss_size, gauss_size), 0, 0)
    i = cv2.GaussianBlur(np.asarray(image, np.float32), (gauss_size, gauss_size), 0, 0)
    if t.shape != i.shape or t.ndim != 2:
        raise ImarkerError(f"template and image must be same-size grey images, got {t.shape} and {i.shape}")
    gx = cv2.filter2D(i, -1, _ECC_DX).ravel()
    gy = cv2.filter2D(i, -1, _ECC_DX.T).ravel()
    tz = (t - np.float32(t.mean())).ravel()
    iz = (i - np.float32(i.mean())).ravel()
    t2, i2, corr = float(tz @ tz), float(iz @ iz), float(tz @ iz)
    hxx, hxy, hyy = float(gx @ gx), float(gx @ gy), float(gy @ gy)
    det = hxx * hyy - hxy * hxy
    if t2 <= 0 or i2 <= 0 or det <= 1e-12 * max(hxx * hyy, 1e-30):
        return None
    ipx, ipy, tpx, tpy = float(gx @ iz), float(gy @ iz), float(gx @ tz), float(gy @ tz)
    # the inverse Hessian applied to the image's projection on the Jacobian
    hx, hy = (hyy * ipx - hxy * ipy) / det, (hxx * ipy - hxy * ipx) / det
    lam_d = corr - (tpx * hx + tpy * hy)
    if lam_d <= 0:
        return None
    lam = (i2 - (ipx * hx + ipy * hy)) / lam_d
    ex, ey = lam * tpx - ipx, lam * tpy - ipy
    return (hyy * ex - hxy * ey) / det, (hxx * ey - hxy * ex) / det, corr / math.sqrt(i2 * t2)


def ecc_warp(
    template: np.ndarray,
    image: np.ndarray,
    motion: str = "translation",
    warp: np.ndarray | None = None,
    iterations: int = 30,
    eps: float = 1e-4,
    gauss_size: int = 3,
) -> tuple[np.ndarray | None, float]:
    """ECC registration (``cv2.findTransformECC``): the warp taking ``template`` coordinates to
    ``image`` coordinates, and the final correlation coefficient (0-1).

    The one wrapper of OpenCV's ECC for the temporal and spatial revealers. ``template`` and
    ``image`` are same-size grey images (float32 preferred); ``motion`` is ``translation``,
    ``euclidean``, ``affine`` (2x3 warps) or ``homography`` (3x3); ``warp`` is the starting
    point (identity when None). Returns ``(None, 0.0)`` when ECC does not converge.
    """
    if motion not in _ECC_MOTIONS:
        raise ImarkerError(f"motion must be one of {', '.join(_ECC_MOTIONS)}, got {motion!r}")
    if warp is None:
        warp = np.eye(3, 3, dtype=np.float32) if motion == "homography" else np.eye(2, 3, dtype=np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, int(iterations), float(eps))
    try:
        rho, out = cv2.findTransformECC(template, image, np.asarray(warp, np.float32), _ECC_MOTIONS[motion], criteria, None, gauss_size)
    except cv2.error:
        return None, 0.0
    return out, float(rho)


def frame_note(cfg, revealer: Revealer, frame: Frame, out: RevealOutput, binary: np.ndarray, is_binary: bool,
               result: FrameResult) -> str:
    """``-v``'s line for a frame (``cfg`` its PipelineConfig): its source, how it was revealed and
    thresholded, what was found."""
    r = revealer
    how = [f"mode {cfg.mode.value}"] + ([r.describe()] if r.describe() else [])
    if out.level is not None:
        how.append(f"Otsu level {out.level}")
    how.append(f"threshold {r.default_threshold if cfg.postprocess.threshold == 'auto' else cfg.postprocess.threshold}")
    how.append(f"detector input binary, {np.count_nonzero(binary) / max(binary.size, 1):.1%} foreground" if is_binary
               else "detector input grey (thresholded by the detector's windows)")
    ids = sorted({d.id for d in result.detections})
    found = f"{len(result.detections)} marker(s) (ids {', '.join(map(str, ids))})" if ids else \
        f"no {cfg.marker.dictionary} marker decoded"
    return f"frame {frame.index} {frame.source or '(array)'}: {', '.join(how)}; {found}"
