"""Generate docs/sim-setups.png: per sensor setup, the unpolarized view, the sensor's view(s)
and the revealed mask from the pipeline, side by side.

Usage: python scripts/make_sim_figure.py [OUT.png]
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from imarker.config import PipelineConfig, with_overrides
from imarker.pipeline import Pipeline
from imarker.sim import make_scene, render_frame
from imarker.sim.source import SimSource

W, H = 320, 240
ROWS = [
    ("static / visible (masking)", "static", "visible", "masking"),
    ("dynamic / visible (temporal)", "dynamic", "visible", "temporal"),
    ("dual / visible (spatial)", "dual", "visible", "spatial"),
    ("static / UV + 365 nm torch", "static", "uv", "thresholding"),
    ("static / IR + 850 nm torch, 5 lux", "static", "ir", "thresholding"),
]


def tile(img: np.ndarray, label: str) -> np.ndarray:
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    img = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA).copy()
    cv2.rectangle(img, (0, 0), (W, 18), (0, 0, 0), -1)
    cv2.putText(img, label, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def main(out: Path) -> None:
    rows = []
    for title, setup, variant, mode in ROWS:
        kw = {"lux": 5.0} if variant == "ir" else {}
        sc = make_scene(setup, variant, width=640, height=480, markers=2, distance=0.5, angle=25, **kw)
        src = SimSource(sc, frames=2, seed=0)
        cfg = with_overrides(PipelineConfig(), {"mode": mode})
        pipe = Pipeline(cfg, intrinsics=src.intrinsics, keep_images=True)
        frames = list(src)
        res = [pipe.process(f) for f in frames][-1]
        f = frames[-1]
        human = sc
        if variant != "visible":  # what people / a plain RGB camera see: no torch, RGB sensor
            import dataclasses

            human = sc.replace(
                camera=dataclasses.replace(sc.camera, kind="rgb"),
                lighting=dataclasses.replace(sc.lighting, torch="none", lux=max(sc.lighting.lux, 50.0)),
            )
        unpol, _ = render_frame(human, rng=0, index=f.index, view="unpolarized")
        views = [tile(unpol, "unpolarized (human/RGB)")]
        if setup == "dual":
            views.append(tile(f.image, "camera 1 (transmitted)"))
            views.append(tile(f.second, "camera 2 (reflected, mirrored)"))
        elif setup == "dynamic":
            views.append(tile(frames[0].image, f"frame 0: LC {frames[0].polarization.value}"))
            views.append(tile(f.image, f"frame 1: LC {f.polarization.value}"))
        else:
            views.append(tile(f.image, "sensor view"))
            views.append(np.zeros((H, W, 3), np.uint8))
        mask = res.detector_input if res.detector_input is not None else res.revealed
        ids = sorted(d.id for d in res.detections)
        if mask is None:
            mask = np.zeros((480, 640), np.uint8)
        views.append(tile(mask, f"revealed: ids {ids}"))
        row = np.hstack(views)
        band = np.zeros((20, row.shape[1], 3), np.uint8)
        cv2.putText(band, title, (6, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(np.vstack([band, row]))
    fig = np.vstack(rows)
    fig = cv2.resize(fig, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), fig, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {out} ({out.stat().st_size // 1024} KB)")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[1] / "docs" / "sim-setups.png")
