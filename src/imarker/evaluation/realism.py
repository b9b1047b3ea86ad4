"""Image statistics that say whether a (simulated) frame looks like a real capture.

Pure functions over 8-bit grey images (``(H, W) uint8``; a BGR image is converted with
``cv2.COLOR_BGR2GRAY``). Regions are ``(x0, y0, x1, y1)`` pixel boxes, end exclusive. The same
statistics run on a real capture and on a simulated frame of the matching setup; the simulator's
effect parameters (:mod:`imarker.sim.scene`) are set from them (``docs/simulator.md``).

- :func:`contrast_ratio`: median of the brighter over the darker class of a marker region
  (Otsu split): how strongly the revealed code stands out from its own surround.
- :func:`speck_density`: isolated bright specks (CSR glitter) per cm2 of a region, and their
  brightness above the local level.
- :func:`edge_profile_width`: 10-90 % rise distance (px) across a straight edge (defocus, ISP).
- :func:`noise_power`: radially averaged power spectrum of a flat patch at two spatial
  frequencies (sensor noise level, denoise and sharpening of the camera's ISP, JPEG).
- :func:`class_texture`: relative mottling of one class of a marker region (frosted film).
- :func:`edge_glow_ratio`: peak of the profile across the laminate's cut edge over the film.
- :func:`image_statistics`: all of them for one image and a :class:`Regions` description.

Example
-------
>>> img = np.full((40, 40), 60, np.uint8); img[:, 20:] = 180
>>> round(contrast_ratio(img, (0, 0, 40, 40)), 2)
3.0
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from ..types import ImarkerError, check_image

__all__ = [
    "Box",
    "Regions",
    "as_gray",
    "contrast_ratio",
    "speck_density",
    "edge_profile_width",
    "noise_power",
    "class_texture",
    "edge_glow_ratio",
    "image_statistics",
]

Box = tuple[int, int, int, int]


def as_gray(image: np.ndarray) -> np.ndarray:
    """``(H, W) uint8`` grey view of an 8-bit grey or BGR image; raises ImarkerError otherwise."""
    img = check_image(np.asarray(image), "image")
    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def _crop(gray: np.ndarray, box: Box, name: str, min_side: int = 4) -> np.ndarray:
    if len(box) != 4:
        raise ImarkerError(f"{name} must be (x0, y0, x1, y1), got {box}")
    x0, y0, x1, y1 = (int(v) for v in box)
    h, w = gray.shape
    if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
        raise ImarkerError(f"{name} {box} must lie inside the {w}x{h} image with x0 < x1 and y0 < y1")
    if x1 - x0 < min_side or y1 - y0 < min_side:
        raise ImarkerError(f"{name} {box} must be at least {min_side}x{min_side} px")
    return gray[y0:y1, x0:x1]


def _classes(crop: np.ndarray, erode_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Dark and bright masks of a crop (Otsu on a 3x3-smoothed copy), eroded by ``erode_px``."""
    sm = cv2.GaussianBlur(crop, (3, 3), 0)
    _, bright = cv2.threshold(sm, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    dark = (1 - bright).astype(np.uint8)
    if erode_px > 0:
        k = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8)
        bright, dark = cv2.erode(bright, k), cv2.erode(dark, k)
    return dark.astype(bool), bright.astype(bool)


def _class_region(image: np.ndarray, box: Box, level: str, erode_px: int) -> tuple[np.ndarray, np.ndarray]:
    """The grey crop of ``box`` and the mask of its ``level`` ("bright" or "dark") class."""
    if level not in ("bright", "dark"):
        raise ImarkerError(f"level must be 'bright' or 'dark', got {level!r}")
    crop = _crop(as_gray(image), box, "box", min_side=8)
    dark, bright = _classes(crop, erode_px)
    return crop, (bright if level == "bright" else dark)


def contrast_ratio(image: np.ndarray, box: Box, erode_px: int = 1) -> float:
    """Median grey level of the bright class over the dark class inside ``box`` (>= 1).

    The box should hold the marker and a little surround; the classes come from Otsu's
    threshold and are eroded by ``erode_px`` so blurred edges do not count. 8-bit values as
    the camera delivers them (gamma encoded). Raises ImarkerError when a class is empty.
    """
    crop = _crop(as_gray(image), box, "box")
    dark, bright = _classes(crop, erode_px)
    if dark.sum() < 4 or bright.sum() < 4:
        raise ImarkerError(f"box {box} holds no two-level pattern (a class has < 4 px after erosion); enlarge it")
    return float(np.median(crop[bright])) / max(float(np.median(crop[dark])), 1.0)


def speck_density(
    image: np.ndarray, box: Box, px_per_cm: float, *, k_sigma: float = 4.0, level: str = "bright", erode_px: int = 3
) -> dict[str, float]:
    """Isolated bright specks per cm2 inside one class (``bright`` or ``dark``) of ``box``.

    A speck is a connected group of pixels above the local background (5x5 median) by more
    than ``k_sigma`` robust standard deviations (1.4826 MAD of that residual over the class),
    no larger than 9 px. ``px_per_cm`` is the image scale on the marker plane. Returns
    ``{"density_per_cm2", "count", "area_cm2", "contrast"}`` where contrast is the median
    speck peak over the local background (ratio, 8-bit values).
    """
    if not (math.isfinite(px_per_cm) and px_per_cm > 0):
        raise ImarkerError(f"px_per_cm must be a finite number > 0, got {px_per_cm}")
    crop, region = _class_region(image, box, level, erode_px)
    if region.sum() < 16:
        return {"density_per_cm2": 0.0, "count": 0.0, "area_cm2": 0.0, "contrast": 1.0}
    bg = cv2.medianBlur(crop, 5).astype(np.float32)
    res = crop.astype(np.float32) - bg
    vals = res[region]
    sigma = 1.4826 * float(np.median(np.abs(vals - np.median(vals)))) + 0.5
    hot = ((res > k_sigma * sigma) & region).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(hot, connectivity=8)
    peaks = []
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] <= 9:
            sel = lab == i
            j = np.argmax(np.where(sel, crop, 0))
            peaks.append(float(crop.flat[j]) / max(float(bg.flat[j]), 1.0))
    area_cm2 = float(region.sum()) / px_per_cm**2
    return {
        "density_per_cm2": len(peaks) / area_cm2,
        "count": float(len(peaks)),
        "area_cm2": area_cm2,
        "contrast": float(np.median(peaks)) if peaks else 1.0,
    }


def edge_profile_width(image: np.ndarray, box: Box, axis: int = 1) -> float:
    """10-90 % rise distance (px) of the mean profile across one straight edge inside ``box``.

    ``axis=1``: the edge runs vertically (profile along x, averaged over rows); ``axis=0``:
    horizontally. The profile is oriented dark to bright; crossings are linearly interpolated.
    Raises ImarkerError when the box holds no edge (levels differ by < 8 grey levels).
    """
    if axis not in (0, 1):
        raise ImarkerError(f"axis must be 0 (horizontal edge) or 1 (vertical edge), got {axis}")
    crop = _crop(as_gray(image), box, "box").astype(np.float64)
    prof = crop.mean(axis=0 if axis == 1 else 1)
    k = max(2, len(prof) // 5)
    lo_side, hi_side = prof[:k].mean(), prof[-k:].mean()
    if hi_side < lo_side:
        prof = prof[::-1]
        lo_side, hi_side = hi_side, lo_side
    if hi_side - lo_side < 8:
        raise ImarkerError(f"box {box} holds no edge (levels {lo_side:.0f} and {hi_side:.0f}); place it across one edge")

    def crossing(frac: float) -> float:
        v = lo_side + frac * (hi_side - lo_side)
        above = np.nonzero(prof >= v)[0]
        i = int(above[0]) if above.size else len(prof) - 1
        if i == 0:
            return 0.0
        a, b = prof[i - 1], prof[i]
        return i - 1 + (v - a) / (b - a) if b != a else float(i)

    # the last 10 % crossing before the first 90 % crossing (robust to noise on the dark plateau)
    x90 = crossing(0.9)
    v10 = lo_side + 0.1 * (hi_side - lo_side)
    below = np.nonzero(prof[: int(math.ceil(x90)) + 1] < v10)[0]
    if below.size:
        i = int(below[-1])
        a, b = prof[i], prof[i + 1]
        x10 = i + (v10 - a) / (b - a) if b != a else float(i)
    else:
        x10 = 0.0
    return float(max(x90 - x10, 0.0))


def noise_power(image: np.ndarray, box: Box, freqs: tuple[float, float] = (0.1, 0.35), band: float = 0.05) -> dict[str, float]:
    """Noise power of a flat patch at two spatial frequencies (cycles/px), grey levels^2.

    The patch is detrended (least-squares plane), Hann-windowed and Fourier transformed; the
    power spectral density is averaged over the annulus ``|f - f_k| < band`` for each
    frequency. Returns ``{"low", "high", "ratio", "std"}`` (ratio = high/low: < 1 when the ISP
    denoises or JPEG drops fine detail, > 1 with white noise plus sharpening; std: the residual's
    standard deviation). A flat region of white noise of variance s2 gives low = high = s2.
    """
    f_lo, f_hi = freqs
    if not (0 < f_lo < f_hi <= 0.5):
        raise ImarkerError(f"freqs must satisfy 0 < low < high <= 0.5 cycles/px, got {freqs}")
    crop = _crop(as_gray(image), box, "box", min_side=16).astype(np.float64)
    h, w = crop.shape
    yy, xx = np.mgrid[0:h, 0:w]
    a = np.column_stack([xx.ravel(), yy.ravel(), np.ones(h * w)])
    coef, *_ = np.linalg.lstsq(a, crop.ravel(), rcond=None)
    res = crop - (a @ coef).reshape(h, w)
    win = np.outer(np.hanning(h), np.hanning(w))
    spec = np.abs(np.fft.fft2(res * win)) ** 2 / float((win**2).sum())
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.fftfreq(w)[None, :]
    fr = np.hypot(fy, fx)

    def at(f: float) -> float:
        sel = np.abs(fr - f) < band
        return float(spec[sel].mean())

    lo, hi = at(f_lo), at(f_hi)
    return {"low": lo, "high": hi, "ratio": hi / max(lo, 1e-9), "std": float(res.std())}


def class_texture(image: np.ndarray, box: Box, level: str = "bright", erode_px: int = 2) -> float:
    """Robust relative standard deviation (1.4826 MAD / median) of one class of ``box`` after
    removing its large-scale shading (Gaussian, sigma 8 px): the film's frosted mottling plus
    noise, dimensionless."""
    crop, region = _class_region(image, box, level, erode_px)
    if region.sum() < 16:
        raise ImarkerError(f"box {box} holds < 16 px of the {level} class after erosion; enlarge it")
    f = crop.astype(np.float32)
    w = region.astype(np.float32)
    shade = cv2.GaussianBlur(f * w, (0, 0), 8) / np.maximum(cv2.GaussianBlur(w, (0, 0), 8), 1e-3)
    rel = (f / np.maximum(shade, 1.0))[region]
    return float(1.4826 * np.median(np.abs(rel - np.median(rel))))


def edge_glow_ratio(image: np.ndarray, box: Box, axis: int = 0) -> float:
    """Peak of the mean profile across a laminate's cut edge over the brighter plateau at the
    box's ends (``axis`` as in :func:`edge_profile_width`); 1.0 means no glow."""
    if axis not in (0, 1):
        raise ImarkerError(f"axis must be 0 (horizontal edge) or 1 (vertical edge), got {axis}")
    crop = _crop(as_gray(image), box, "box").astype(np.float64)
    prof = crop.mean(axis=0 if axis == 1 else 1)
    k = max(2, len(prof) // 4)
    plateau = max(float(np.median(prof[:k])), float(np.median(prof[-k:])), 1.0)
    return float(prof.max()) / plateau


@dataclass(frozen=True)
class Regions:
    """Where to measure in one image (pixel boxes, end exclusive); None skips a statistic.

    marker: the marker and a little surround (contrast ratio); specks: a box over the CSR
    film, with ``speck_level`` the class the CSR cells form there and ``px_per_cm`` the scale;
    edge: a box across one straight marker edge with ``edge_axis`` (see
    :func:`edge_profile_width`); flat: a featureless patch (noise power).
    """

    marker: Box | None = None
    specks: Box | None = None
    speck_level: str = "bright"
    px_per_cm: float | None = None
    edge: Box | None = None
    edge_axis: int = 1
    flat: Box | None = None


def image_statistics(image: np.ndarray, regions: Regions) -> dict[str, float]:
    """Every statistic ``regions`` asks for: keys contrast_ratio, speck_density_per_cm2,
    speck_contrast, edge_width_px, noise_low, noise_high, noise_ratio, noise_std."""
    out: dict[str, Any] = {}
    if regions.marker is not None:
        out["contrast_ratio"] = contrast_ratio(image, regions.marker)
    if regions.specks is not None:
        if regions.px_per_cm is None:
            raise ImarkerError("regions.px_per_cm is needed with regions.specks (image scale on the marker, px per cm)")
        s = speck_density(image, regions.specks, regions.px_per_cm, level=regions.speck_level)
        out["speck_density_per_cm2"] = s["density_per_cm2"]
        out["speck_contrast"] = s["contrast"]
    if regions.edge is not None:
        out["edge_width_px"] = edge_profile_width(image, regions.edge, regions.edge_axis)
    if regions.flat is not None:
        n = noise_power(image, regions.flat)
        out.update(noise_low=n["low"], noise_high=n["high"], noise_ratio=n["ratio"], noise_std=n["std"])
    return out


# ----------------------------------------------------------------------------- reference captures


@dataclass(frozen=True)
class Reference:
    """A real capture and the simulated frame that matches it.

    ``file`` is a name in the real-capture folder (``../shared/real``); ``regions`` are boxes in
    that image; ``scene`` is the :func:`imarker.sim.make_scene` keyword arguments of a frame
    with the same setup, marker pixel size and viewing angle; ``view`` is ``sensor`` or
    ``unpolarized``; ``tolerance`` maps each compared statistic to its allowed relative
    deviation of the simulated from the real value.
    """

    name: str
    file: str
    regions: Regions
    scene: dict[str, Any]
    tolerance: dict[str, float]
    view: str = "sensor"
    glow: Box | None = None  #: box across the laminate's cut edge
    glow_axis: int = 0
    renders: int = 1  #: simulated frames (seeds) the statistics are averaged over


#: One reference per setup with a real capture (docs/simulator.md: what each box covers).
REFERENCES: dict[str, Reference] = {
    "static-visible": Reference(
        "static-visible", "marker-detected-4.png",
        Regions(marker=(478, 294, 526, 338), edge=(492, 291, 512, 302), edge_axis=0, flat=(530, 292, 566, 340)),
        {"setup": "static", "variant": "visible", "width": 336, "height": 380, "distance": 0.357, "angle": 30.0,
         "background": "board"},
        {"contrast_ratio": 0.25, "edge_width_px": 0.35, "noise_ratio": 0.5, "noise_std": 0.5, "texture": 0.5},
    ),
    "static-uv": Reference(
        "static-uv", "marker-detected-3.png",
        Regions(marker=(496, 182, 598, 268), edge=(522, 197, 542, 213), edge_axis=1, flat=(430, 200, 486, 260)),
        {"setup": "static", "variant": "uv", "width": 336, "height": 256, "distance": 0.163, "angle": 10.0,
         "background": "board"},
        {"contrast_ratio": 0.35, "edge_width_px": 0.35, "noise_ratio": 0.6, "texture": 0.5},
    ),
    "dual": Reference(
        "dual", "marker-detected-2.png",
        Regions(flat=(360, 300, 440, 380)),
        {"setup": "dual", "variant": "visible", "width": 334, "height": 310, "distance": 0.30, "angle": 35.0,
         "background": "texture", "lux": 40.0},
        {"noise_ratio": 0.6, "glow_ratio": 0.35},
        glow=(530, 210, 556, 228), glow_axis=1,
    ),
    "glitter": Reference(
        "glitter", "ir-marker-in-hand.jpg",
        Regions(specks=(700, 330, 770, 410), speck_level="bright", px_per_cm=33.6),
        {"setup": "static", "variant": "visible", "width": 1024, "height": 683, "distance": 0.16, "angle": 10.0,
         "background": "plain", "csr_cells": "white"},
        {"speck_density_per_cm2": 0.6, "speck_contrast": 0.2, "glow_ratio": 0.05},
        view="unpolarized", glow=(680, 400, 800, 432), glow_axis=0, renders=3,
    ),
}


def _stats(image: np.ndarray, regions: Regions, glow: Box | None, glow_axis: int) -> dict[str, float]:
    out = image_statistics(image, regions)
    if regions.marker is not None:
        out["texture"] = class_texture(image, regions.marker)
    if glow is not None:
        out["glow_ratio"] = edge_glow_ratio(image, glow, glow_axis)
    return out


def real_statistics(ref: Reference, folder) -> dict[str, float]:
    """The reference's statistics on its real capture in ``folder`` (raises if it is missing)."""
    from pathlib import Path

    from ..sources.files import read_image

    path = Path(folder) / ref.file
    if not path.is_file():
        raise ImarkerError(f"real capture {path} not found; point the folder at ../shared/real")
    img = read_image(path)
    return _stats(img, ref.regions, ref.glow, ref.glow_axis)


def _box(x0: float, y0: float, x1: float, y1: float, w: int, h: int) -> Box:
    return (max(int(round(x0)), 0), max(int(round(y0)), 0), min(int(round(x1)), w), min(int(round(y1)), h))


def simulated_regions(corners: np.ndarray, cells: int, width: int, height: int, sheet_cells: float = 0.6,
                      px_per_cm: float | None = None) -> tuple[Regions, Box, int]:
    """Boxes on a simulated frame from a marker's true corners ``(4, 2)`` (OpenCV order), its
    number of cells across (border included) and the image size: the regions
    :func:`image_statistics` takes, and the glow box across the sheet's bottom cut edge."""
    c = np.asarray(corners, float)
    x0, y0 = c.min(0)
    x1, y1 = c.max(0)
    side = float(np.mean(np.linalg.norm(c - np.roll(c, 1, 0), axis=1)))
    cell = side / cells
    pad = 0.6 * cell
    top = float((c[0, 1] + c[1, 1]) / 2)
    bottom = float((c[2, 1] + c[3, 1]) / 2)
    xm0, xm1 = x0 + 0.3 * (x1 - x0), x0 + 0.7 * (x1 - x0)
    regions = Regions(
        marker=_box(x0 - pad, y0 - pad, x1 + pad, y1 + pad, width, height),
        specks=_box(x0, y0, x1, y1, width, height) if px_per_cm else None,
        px_per_cm=px_per_cm,
        edge=_box(xm0, top - 0.45 * cell, xm1, top + 0.8 * cell, width, height),
        edge_axis=0,
        flat=_box(x1 + 0.5 * cell + sheet_cells * cell, (y0 + y1) / 2 - 0.6 * side, x1 + 0.5 * cell + sheet_cells * cell + 0.8 * side,
                  (y0 + y1) / 2 + 0.6 * side, width, height),
    )
    edge = bottom + sheet_cells * cell
    glow = _box(xm0, edge - 1.2 * cell, xm1, edge + 1.2 * cell, width, height)
    return regions, glow, 0


def simulated_statistics(ref: Reference, seed: int = 0, **scene_overrides: Any) -> dict[str, float]:
    """The reference's statistics on simulated frames of its setup (calibrated effects), averaged
    over ``ref.renders`` seeds from ``seed`` (speck counts of one frame are a few dozen)."""
    runs = [_simulated_once(ref, seed + k, **scene_overrides) for k in range(max(1, ref.renders))]
    return {k: float(np.mean([r[k] for r in runs])) for k in runs[0]}


def _simulated_once(ref: Reference, seed: int, **scene_overrides: Any) -> dict[str, float]:
    from ..dictionaries import get_dictionary
    from ..sim import make_scene, render_frame

    kw = {**ref.scene, **scene_overrides}
    scene = make_scene(**kw)
    img, truth = render_frame(scene, rng=seed, view=ref.view)
    m = truth.markers[0]
    cells = get_dictionary(m.dictionary).markerSize + 2
    regions, glow, axis = simulated_regions(m.corners, cells, img.shape[1], img.shape[0], px_per_cm=(
        ref.regions.px_per_cm and float(np.mean(np.linalg.norm(m.corners - np.roll(m.corners, 1, 0), axis=1))) / (100 * m.size)))
    keep = {k for k in ref.tolerance}
    regions = Regions(
        marker=regions.marker if ({"contrast_ratio", "texture"} & keep) else None,
        specks=regions.specks if "speck_density_per_cm2" in keep else None,
        speck_level=ref.regions.speck_level, px_per_cm=regions.px_per_cm,
        edge=regions.edge if "edge_width_px" in keep else None, edge_axis=regions.edge_axis,
        flat=regions.flat if ({"noise_ratio", "noise_std"} & keep) else None,
    )
    return _stats(img, regions, glow if "glow_ratio" in keep else None, axis)


def compare(real: dict[str, float], sim: dict[str, float], tolerance: dict[str, float]) -> list[dict[str, Any]]:
    """Rows ``{statistic, real, sim, deviation, tolerance, ok}``; deviation = |sim - real| / real."""
    rows = []
    for k, tol in tolerance.items():
        r, s = real.get(k), sim.get(k)
        if r is None or s is None:
            raise ImarkerError(f"statistic {k!r} missing on the {'real' if r is None else 'simulated'} side")
        dev = abs(s - r) / max(abs(r), 1e-9)
        rows.append({"statistic": k, "real": r, "sim": s, "deviation": dev, "tolerance": tol, "ok": dev <= tol})
    return rows
