"""Turn the printed tags of a real photo into iMarker-like faint patches (the generator of faint_codes.py).

A printed tag is located by its outline quad (the outer edge of its black border, as a detector
returns it). Its *patch* is that quad grown by ``margin_cells`` cells on every side (perspective-
correct: through the homography of the quad), i.e. the tag and its white quiet zone. Inside the patch,
in this order:

1. **contrast**: the photo's grey values are mapped linearly from their 2nd-98th percentile in the
   patch onto ``levels`` grey levels around ``base``: black = ``base - levels // 2``, white =
   ``black + levels`` (clipped), so the patch spans exactly ``levels`` grey levels;
2. **polarity**: with probability ``invert`` per tag the mapping is reversed (white-on-black code);
3. **glow**: a bright thin outline (the laminate's glowing cut edge) ``glow_offset_cells`` outside the
   code's outline, ``glow`` grey levels above the code's white, ``max(1, 0.15 cell)`` px thick;
4. **blur**: a Gaussian of ``blur_sigma`` px over the patch's own pixels (normalised convolution: the
   photo around the patch does not bleed in);
5. **glitter**: bright specks (single pixels and 2x2 blobs, half each by count) covering ``glitter`` of the
   patch's pixels, each ``speck_gain`` grey levels above the code's white (drawn after the blur: CSR
   glitter is sharp);
6. **noise**: Gaussian sensor noise of ``noise_sigma`` grey levels;
7. **mirror**: with probability ``mirror`` the whole photo is flipped left-right (the codes appear
   mirror-imaged).

Pixels outside every patch are not touched (up to the mirror of the whole photo). All randomness comes
from one ``rng``; the draws are made in the same order whatever is enabled, so two parameter sets on the
same seed give the same polarities.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["FadeParams", "FadedPhoto", "fade_tags", "grown_quad", "quad_mask"]

_SQUARE = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]], dtype=np.float32)
_SHIFT = 4  # fractional bits of the polygon fills (1/16 px)


@dataclass(frozen=True)
class FadeParams:
    """One faint level. Units: grey levels (0-255 scale), px, cells of the code (outline = ``cells`` cells)."""

    levels: int  #: code contrast, white minus black, grey levels (2-255)
    base: int = 128  #: mid-grey the code is centred on
    invert: float = 0.0  #: probability per tag of inverted polarity (0.5 = random)
    glitter: float = 0.0  #: fraction of the patch's pixels covered by bright specks (0-0.5)
    glow: float = 0.0  #: glowing cut edge, grey levels above the code's white; 0 = none
    mirror: float = 0.0  #: probability of flipping the whole photo left-right (1 = always)
    blur_sigma: float = 0.0  #: Gaussian blur in the patch, px; 0 = none
    noise_sigma: float = 0.0  #: sensor noise in the patch, grey levels; 0 = none
    margin_cells: float = 1.0  #: patch = outline grown by this many cells per side (the quiet zone)
    glow_offset_cells: float = 0.75  #: glow line this many cells outside the outline (< margin_cells)
    speck_gain: tuple[float, float] = (30.0, 90.0)  #: speck brightness above the code's white, uniform range

    def __post_init__(self) -> None:
        if not 2 <= self.levels <= 255:
            raise ValueError(f"levels must be 2-255 grey levels, got {self.levels}")
        if not 0 <= self.base <= 255:
            raise ValueError(f"base must be 0-255, got {self.base}")
        if not (0.0 <= self.invert <= 1.0 and 0.0 <= self.mirror <= 1.0):
            raise ValueError(f"invert and mirror must be probabilities 0-1, got {self.invert} and {self.mirror}")
        if not 0.0 <= self.glitter <= 0.5:
            raise ValueError(f"glitter must be a fraction 0-0.5, got {self.glitter}")
        if self.glow < 0 or self.blur_sigma < 0 or self.noise_sigma < 0:
            raise ValueError("glow, blur_sigma and noise_sigma must be >= 0")
        if not 0 < self.glow_offset_cells < self.margin_cells:
            raise ValueError(f"glow_offset_cells must be in (0, margin_cells={self.margin_cells}), got {self.glow_offset_cells}")


@dataclass
class FadedPhoto:
    """The faded photo and where its codes are, in its own (possibly mirrored) coordinates."""

    image: np.ndarray  #: (H, W) uint8
    quads: list[np.ndarray]  #: per tag, (4, 2) float32 outline corners
    patch_mask: np.ndarray  #: (H, W) bool, the pixels the generator wrote
    speck_mask: np.ndarray  #: (H, W) bool, glitter pixels
    inverted: list[bool]  #: per tag, polarity reversed
    mirrored: bool  #: the photo was flipped left-right


def grown_quad(quad: np.ndarray, cells_out: float, cells: int) -> np.ndarray:
    """``quad`` grown by ``cells_out`` cells per side through its homography; (4, 2) float32."""
    q = np.asarray(quad, dtype=np.float32).reshape(4, 2)
    h = cv2.getPerspectiveTransform(_SQUARE, q)
    s = 1.0 + 2.0 * cells_out / cells
    return cv2.perspectiveTransform((_SQUARE * s).reshape(1, 4, 2), h).reshape(4, 2)


def quad_mask(shape: tuple[int, int], quad: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels whose centre (integer coordinates) lies inside the convex ``quad`` (either winding)."""
    q = np.asarray(quad, dtype=np.float64).reshape(4, 2)
    m = np.zeros(shape, bool)
    x0, y0 = np.maximum(np.floor(q.min(axis=0)).astype(int), 0)
    x1, y1 = np.minimum(np.ceil(q.max(axis=0)).astype(int), (shape[1] - 1, shape[0] - 1))
    if x1 < x0 or y1 < y0:
        return m
    ys, xs = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
    e = np.roll(q, -1, axis=0) - q
    cross = np.stack([e[k, 0] * (ys - q[k, 1]) - e[k, 1] * (xs - q[k, 0]) for k in range(4)])
    m[y0 : y1 + 1, x0 : x1 + 1] = (cross >= 0).all(axis=0) | (cross <= 0).all(axis=0)
    return m


def _contrast(grey: np.ndarray, mask: np.ndarray, p: FadeParams, invert: bool) -> np.ndarray:
    v = grey[mask].astype(np.float64)
    lo, hi = np.percentile(v, (2.0, 98.0))
    t = np.clip((v - lo) / max(hi - lo, 1.0), 0.0, 1.0)
    if invert:
        t = 1.0 - t
    black = max(0, p.base - p.levels // 2)
    return np.clip(black + np.round(t * p.levels), 0, 255)


def _white(p: FadeParams) -> int:
    return min(255, max(0, p.base - p.levels // 2) + p.levels)


def _specks(mask: np.ndarray, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """Bool mask of specks (1x1 and 2x2, half each by count) inside ``mask`` covering ~``fraction`` of it."""
    out = np.zeros_like(mask)
    ys, xs = np.nonzero(mask)
    target = int(round(fraction * ys.size))
    h, w = mask.shape
    while target and out.sum() < target:
        need = target - int(out.sum())
        k = rng.integers(0, ys.size, size=max(1, need // 5))  # small batches: overshoot <= 3 px
        big = rng.random(k.size) < 0.5
        y, x = ys[k], xs[k]
        out[y, x] = True
        y2, x2 = np.minimum(y[big] + 1, h - 1), np.minimum(x[big] + 1, w - 1)
        out[y2, x[big]] = True
        out[y[big], x2] = True
        out[y2, x2] = True
        out &= mask
    return out


def fade_tags(
    grey: np.ndarray, quads: list[np.ndarray], params: FadeParams, rng: np.random.Generator | int | None, cells: int = 8
) -> FadedPhoto:
    """Make the tags at ``quads`` of the photo ``grey`` faint iMarker-like patches (see the module docstring).

    Parameters
    ----------
    grey : (H, W) uint8
    quads : list of (4, 2) outline corners (outer edge of the black border), consecutive corners adjacent
    params : FadeParams
    rng : numpy Generator or seed
    cells : cells across the outline (36h11: 8 = 6 data + 2 border)

    Example
    -------
    >>> faded = fade_tags(grey, [corners], FadeParams(levels=20, invert=0.5), rng=0)
    """
    grey = np.asarray(grey)
    if grey.ndim != 2 or grey.dtype != np.uint8:
        raise ValueError(f"grey must be a (H, W) uint8 image, got {grey.dtype} {grey.shape}")
    rng = np.random.default_rng(rng)
    mirrored = bool(rng.random() < params.mirror)
    out = grey.astype(np.float64)
    union = np.zeros(grey.shape, bool)
    white = _white(params)
    inverted = []
    for q in quads:
        inv = bool(rng.random() < params.invert)
        inverted.append(inv)
        mask = quad_mask(grey.shape, grown_quad(q, params.margin_cells, cells))
        if mask.any():
            out[mask] = _contrast(grey, mask, params, inv)
        union |= mask
    if params.glow > 0:
        _draw_glow(out, union, quads, params, cells, white)
    if params.blur_sigma > 0:
        out[union] = _blur_inside(out, union, params.blur_sigma)
    specks = _specks(union, params.glitter, rng) if params.glitter > 0 else np.zeros_like(union)
    out[specks] = np.minimum(255.0, white + rng.uniform(*params.speck_gain, size=int(specks.sum())))
    if params.noise_sigma > 0:
        out[union] += rng.normal(0.0, params.noise_sigma, size=int(union.sum()))
    image = np.clip(np.round(out), 0, 255).astype(np.uint8)
    image[~union] = grey[~union]
    quads_out = [np.asarray(q, np.float32).reshape(4, 2).copy() for q in quads]
    if mirrored:
        w = grey.shape[1]
        image, union, specks = (np.ascontiguousarray(a[:, ::-1]) for a in (image, union, specks))
        for q in quads_out:
            q[:, 0] = (w - 1) - q[:, 0]
    return FadedPhoto(image, quads_out, union, specks, inverted, mirrored)


def _blur_inside(out: np.ndarray, mask: np.ndarray, sigma: float) -> np.ndarray:
    """The patch's pixels blurred with the patch's own values only (normalised convolution), so the
    photo around it does not bleed in and the patch keeps its stated grey levels."""
    m = mask.astype(np.float64)
    num = cv2.GaussianBlur(out * m, (0, 0), sigma)
    den = cv2.GaussianBlur(m, (0, 0), sigma)
    return num[mask] / np.maximum(den[mask], 1e-9)


def _draw_glow(out: np.ndarray, union: np.ndarray, quads: list[np.ndarray], p: FadeParams, cells: int, white: int) -> None:
    line = np.zeros(out.shape, np.uint8)
    for q in quads:
        g = grown_quad(q, p.glow_offset_cells, cells)
        side = float(np.mean(np.linalg.norm(np.roll(q, -1, axis=0) - q, axis=1)))
        thick = max(1, int(round(0.15 * side / cells)))
        pts = np.round(g * (1 << _SHIFT)).astype(np.int32)
        cv2.polylines(line, [pts], True, 1, thickness=thick, lineType=cv2.LINE_8, shift=_SHIFT)
    on = line.astype(bool) & union
    out[on] = min(255.0, white + p.glow)
