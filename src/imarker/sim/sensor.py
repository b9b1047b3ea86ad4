"""The simulated camera: motion and defocus blur, auto-exposure and white balance, photon shot and
read noise, and the 8-bit stages (gamma table, the ISP's denoise and sharpening, Bayer demosaicing, JPEG)."""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

from .optics import Analyzer
from .scene import CameraSpec, Effects, SensorSetup

__all__ = [
    "gamma_lut",
    "apply_isp",
    "bayer_roundtrip",
    "blur",
    "defocus_rad",
    "exposure_limit",
    "auto_exposure",
    "white_balance",
    "expose",
]


@lru_cache(maxsize=8)
def gamma_lut(gamma: float) -> np.ndarray:
    x = np.arange(4096, dtype=np.float64) / 4095.0
    return np.clip(np.round(255.0 * x ** (1.0 / gamma)), 0, 255).astype(np.uint8)


def apply_isp(img: np.ndarray, denoise_sigma: float, amount: float, sharpen_sigma: float) -> np.ndarray:
    """A camera ISP's spatial stages on the encoded 8-bit image: Gaussian denoise, then unsharp
    masking (``out = x + amount (x - blur(x))``), re-quantized to 8 bit."""
    x = img.astype(np.float32)
    if denoise_sigma > 0.05:
        x = cv2.GaussianBlur(x, (0, 0), denoise_sigma)
    if amount > 0:
        x = x + np.float32(amount) * (x - cv2.GaussianBlur(x, (0, 0), max(sharpen_sigma, 0.3)))
    return np.clip(np.round(x), 0, 255).astype(np.uint8).reshape(img.shape)


def bayer_roundtrip(v: np.ndarray) -> np.ndarray:
    h, w, _ = v.shape
    raw = np.empty((h, w), np.float32)
    # BGGR-free layout: RGGB (R at (0,0)); channels of v are B, G, R
    raw[0::2, 0::2] = v[0::2, 0::2, 2]
    raw[0::2, 1::2] = v[0::2, 1::2, 1]
    raw[1::2, 0::2] = v[1::2, 0::2, 1]
    raw[1::2, 1::2] = v[1::2, 1::2, 0]
    q = np.clip(raw * 65535.0, 0, 65535).astype(np.uint16)
    bgr = cv2.cvtColor(q, cv2.COLOR_BayerRG2BGR)
    return bgr.astype(np.float32) / 65535.0


def blur(lin: np.ndarray, velocity: np.ndarray | None, sigma: float) -> np.ndarray:
    """Motion blur along ``velocity`` (px over the exposure; None: none), then a Gaussian defocus
    of ``sigma`` px, of the canvas signal ``lin`` (h, w, C)."""
    shape = lin.shape  # OpenCV drops a single trailing channel: restore it after filtering
    if velocity is not None:
        v = velocity
        length = float(np.hypot(*v))
        if length >= 0.75:
            ksz = int(math.ceil(length)) | 1
            ksz = max(ksz, 3)
            kern = np.zeros((ksz, ksz), np.float32)
            cc = ksz // 2
            ux, uy = v / length
            for s in np.linspace(-length / 2, length / 2, 4 * ksz):
                xi, yi = cc + s * ux, cc + s * uy
                ix, iy = int(round(xi)), int(round(yi))
                if 0 <= ix < ksz and 0 <= iy < ksz:
                    kern[iy, ix] += 1
            kern /= kern.sum()
            lin = cv2.filter2D(lin, -1, kern, borderType=cv2.BORDER_REPLICATE)
    if sigma > 0.05:
        lin = cv2.GaussianBlur(lin, (0, 0), sigma)
    return lin.reshape(shape)


def defocus_rad(ef: Effects, distance: float) -> float:
    """Blur sigma (rad) of the fixed-focus lens at ``distance`` m."""
    if ef.blur_aperture_mm <= 0:
        return 0.0
    inv_f = 1.0 / ef.focus_distance_m if ef.focus_distance_m > 0 else 0.0
    return ef.blur_aperture_mm * 1e-3 * abs(1.0 / distance - inv_f)


def exposure_limit(cam: CameraSpec, setup: SensorSetup) -> float:
    """The longest exposure (s) auto-exposure may choose: the camera's cap, the frame period, and
    for a dynamic setup the time left after the LC has settled."""
    period = 1.0 / setup.fps
    t_max = min(cam.max_exposure_ms * 1e-3, period)
    if setup.kind == "dynamic":
        # a synchronized switchable polarizer exposes only after the LC has settled (3 tau
        # of the slow relaxation); at high frame rates that is impossible and frames go
        # undefined, as the paper reports
        settle = 3.0 * setup.lc_tau_off_ms * 1e-3
        t_max = min(t_max, max(period - settle, 0.5 * period))
    return t_max


def auto_exposure(cam: CameraSpec, lin: np.ndarray, t_max: float) -> tuple[float, float]:
    """Exposure (s) and analog gain that bring the preview rate ``lin`` (e-/s) to the camera's
    target, keeping the top 0.5 % unclipped; the camera's fixed exposure or gain win."""
    mean_rate = float(np.mean(lin)) + 1e-9
    p99 = float(np.percentile(lin, 99.5)) + 1e-9
    need = cam.ae_target * cam.full_well_e / mean_rate  # seconds x gain
    need = min(need, 0.9 * cam.full_well_e / p99)  # highlight protection: the top 0.5 % unclipped
    if cam.exposure_ms is not None:
        t = cam.exposure_ms * 1e-3
        g = float(np.clip(need / t, 1.0, cam.max_gain))
        return t, g
    t = min(need, t_max)
    g = 1.0 if need <= t_max else min(need / t_max, cam.max_gain)
    if cam.gain is not None:
        g = float(cam.gain)
    return max(t, 20e-6), float(g)


def white_balance(w_amb0: np.ndarray, analyzer: Analyzer, channels: int) -> np.ndarray:
    """Per-channel gains that make a grey surface grey under the ambient light and ``analyzer``."""
    if channels == 1:
        return np.ones(1, np.float32)
    grey = w_amb0[:, :3] @ analyzer.t_u[:3]
    return (grey[1] / np.maximum(grey, 1e-12)).astype(np.float32)


def expose(rate: np.ndarray, exposure_s: float, gain: float, wb: np.ndarray, cam: CameraSpec,
           noise_rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """Photo-electron rate ``(H, W, C)`` e-/s -> the camera's 8-bit image and the mean collected
    signal (e- per pixel): shot and read noise, gain, white balance, Bayer, gamma, ISP, JPEG."""
    e = np.maximum(rate * np.float32(exposure_s), 0, dtype=np.float32)
    mean_e = float(e.mean())
    rn2 = np.float32(cam.read_noise_e**2)
    # shot + read noise: Gaussian with variance e + read^2 where the count is large, exact
    # Poisson (plus Gaussian read noise) where it is small
    sig = noise_rng.standard_normal(e.shape, dtype=np.float32)
    sig *= np.sqrt(e + rn2)
    sig += e
    low = e < 20
    if np.any(low):
        el = e[low]
        read = noise_rng.standard_normal(el.shape, dtype=np.float32) * np.float32(cam.read_noise_e)
        sig[low] = noise_rng.poisson(el).astype(np.float32) + read
    sig *= (np.float32(gain / cam.full_well_e) * wb).reshape(1, 1, -1)
    v = sig
    if cam.bayer and cam.channels == 3:
        v = bayer_roundtrip(v)
    q = np.clip(v * 4095.0, 0, 4095).astype(np.uint16)
    img = gamma_lut(cam.gamma)[q]
    if cam.channels == 1:
        img = img[..., 0]
    img = np.ascontiguousarray(img)
    if cam.denoise_sigma_px > 0 or cam.sharpen_amount > 0:
        img = apply_isp(img, cam.denoise_sigma_px, cam.sharpen_amount, cam.sharpen_sigma_px)
    if cam.jpeg_quality:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(cam.jpeg_quality)])
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    return img, mean_e
