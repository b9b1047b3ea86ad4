"""Rotation error near face-on, raw and tracked, on several independent simulated sequences.

Sequences (640x480 unless stated; 3 noise seeds for static ones, 2 for turning ones): masking,
printed and UV thresholding; 4-10 cm markers at 0.5-1.2 m (27-150 px sides); 300 and 40 lux;
static at 0, 5, 10, 15 deg; turning slowly through 0 deg (-8..8 and -6..6 deg over 41 frames) and
fast (-30..30 deg at 4 deg/frame; a +-25 deg swing over 30 frames). Per sequence: median rotation
error of the raw pose (best IPPE solution), of the tracked pose without the frontal merge
(``corner_noise_px=0``: the prediction picks a solution), with the frontal merge but no branch
evidence (``evidence_min_frames`` huge: the rule before the evidence) and with the defaults, over all frames
and over the frames within 1 deg of face-on; also the marker's side (px) and the random corner
error (after removing shift, scale and rotation against the truth, px) that
``tracking.corner_noise_px`` stands for. Takes about 15 minutes on one core.

    PYTHONPATH=src python benchmarks/flip_sequences.py [--only NAME ...]
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np

from imarker.bundle import rotation_angle_deg
from imarker.config import PipelineConfig, TrackingParams
from imarker.pipeline import Pipeline
from imarker.sim import make_scene, render_frame, render_sequence
from imarker.tracking import PoseTracker, image_side_px
from imarker.types import Frame


def sequences() -> dict[str, tuple[str, str, str, dict, list[float]]]:
    """name -> (mode, setup, variant, make_scene keywords, angle per frame)."""
    def still(n: int, a: float = 0.0) -> list[float]:
        return [a] * n
    mask, printed = ("masking", "static", "visible"), ("printed", "printed", "visible")
    return {
        "masking 7 cm 0.6 m": (*mask, dict(distance=0.6, size=0.07, motion=1.0), still(30)),
        "masking 4 cm 0.5 m": (*mask, dict(distance=0.5, size=0.04, motion=1.0), still(30)),
        "masking 7 cm 1.2 m": (*mask, dict(distance=1.2, size=0.07, motion=1.0), still(30)),
        "masking 40 lux": (*mask, dict(distance=0.6, size=0.07, motion=1.0, lux=40), still(30)),
        "thresholding UV": ("thresholding", "static", "uv", dict(distance=0.6, size=0.07, motion=1.0), still(30)),
        "printed 5 cm 0.7 m": (*printed, dict(distance=0.7, size=0.05, motion=1.0), still(30)),
        "printed 10 cm 0.5 m 1024x768": (*printed, dict(distance=0.5, size=0.10, motion=1.0, width=1024, height=768), still(30)),
        "masking static 5 deg": (*mask, dict(distance=0.6, size=0.07, motion=1.0), still(30, 5.0)),
        "masking static 10 deg": (*mask, dict(distance=0.6, size=0.07, motion=1.0), still(30, 10.0)),
        "printed static 5 deg": (*printed, dict(distance=0.7, size=0.05, motion=1.0), still(30, 5.0)),
        "printed static 15 deg": (*printed, dict(distance=0.7, size=0.05, motion=1.0), still(30, 15.0)),
        "masking slow -8..8 deg": (*mask, dict(distance=0.6, size=0.07, motion=0.5), list(np.linspace(-8, 8, 41))),
        "printed slow -6..6 deg": (*printed, dict(distance=0.8, size=0.05, motion=0.5), list(np.linspace(-6, 6, 41))),
        "masking fast -30..30 deg": (*mask, dict(distance=0.6, size=0.07, motion=0.5), list(np.linspace(-30, 30, 16))),
        "masking swing +-25 deg": (*mask, dict(distance=0.6, size=0.07, motion=0.5), list(25 * np.sin(np.linspace(0, 2 * np.pi, 30)))),
    }


def shape_error_px(corners: np.ndarray, truth: np.ndarray) -> float:
    """RMS corner error after the best similarity (shift, scale, rotation) onto the truth, px."""
    a, b = np.asarray(corners, float), np.asarray(truth, float)
    za = (a[:, 0] - a[:, 0].mean()) + 1j * (a[:, 1] - a[:, 1].mean())
    zb = (b[:, 0] - b[:, 0].mean()) + 1j * (b[:, 1] - b[:, 1].mean())
    s = np.vdot(za, zb) / np.vdot(za, za)
    return float(np.sqrt(np.mean(np.abs(s * za - zb) ** 2)))


def collect(mode: str, setup: str, variant: str, kw: dict, angles: list[float], seed: int) -> list[dict]:
    kw = {"width": 640, "height": 480, **kw}
    base = make_scene(setup, variant, angle=float(angles[0]), **kw)
    pipe = Pipeline(PipelineConfig(mode=mode, marker={"size": kw["size"]}), intrinsics=base.camera.intrinsics())
    static = len(set(angles)) == 1
    frames = render_sequence(base, len(angles), rng=seed) if static else None
    rows = []
    for k, a in enumerate(angles):
        if frames is not None:
            r = next(frames)
            img, truth = r.image, r.truth
        else:
            img, truth = render_frame(make_scene(setup, variant, angle=float(a), **kw), rng=1000 * seed + k, index=k)
        m = truth.markers[0]
        dets = [d for d in pipe.process(Frame(img, index=k, timestamp=k / 30.0)).detections if d.id == m.id and d.pose is not None]
        if dets:
            rows.append({"t": k / 30.0, "angle": float(a), "r_true": cv2.Rodrigues(np.asarray(m.rvec))[0], "pose": dets[0].pose,
                         "corners": np.asarray(dets[0].corners, float), "shape_px": shape_error_px(dets[0].corners, m.corners)})
    return rows


def errors(rows: list[dict], params: TrackingParams) -> tuple[list[float], list[float]]:
    tr = PoseTracker(params)
    raw, tracked = [], []
    for r in rows:
        out = tr.update("m", r["pose"], r["t"], image_side_px(r["corners"]))
        raw.append(rotation_angle_deg(r["pose"].rotation_matrix, r["r_true"]))
        tracked.append(rotation_angle_deg(out.rotation_matrix, r["r_true"]))
    return raw, tracked


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", nargs="*", help="sequence names (default: all)")
    args = ap.parse_args()
    variants = {"no merge": TrackingParams(enabled=True, corner_noise_px=0.0),
                "merge only": TrackingParams(enabled=True, evidence_min_frames=10**9),
                "defaults": TrackingParams(enabled=True)}
    print("| sequence | posed | side px | corner err px (median) | rotation err deg, all frames: raw / no merge / merge only / "
          "defaults | within 1 deg of face-on: raw / no merge / merge only / defaults |")
    print("|---|---|---|---|---|---|")
    for name, (mode, setup, variant, kw, angles) in sequences().items():
        if args.only and name not in args.only:
            continue
        seeds = (1, 2, 3) if len(set(angles)) == 1 else (1, 2)
        runs = [collect(mode, setup, variant, kw, angles, s) for s in seeds]
        rows = [r for run in runs for r in run]
        if not rows:
            print(f"| {name} | 0/{len(angles) * len(seeds)} | | | | |")
            continue
        near = np.array([abs(r["angle"]) <= 1.0 for run in runs for r in run])
        res = {v: [errors(run, p) for run in runs] for v, p in variants.items()}
        raw = np.concatenate([e[0] for e in res["defaults"]])
        trk = {v: np.concatenate([e[1] for e in res[v]]) for v in variants}

        def med(x: np.ndarray, mask: np.ndarray | None = None) -> str:
            x = x if mask is None else x[mask]
            return f"{np.median(x):.2f}" if len(x) else "-"
        side = np.median([image_side_px(r["corners"]) for r in rows])
        shape = np.median([r["shape_px"] for r in rows])
        print(f"| {name} | {len(rows)}/{len(angles) * len(seeds)} | {side:.0f} | {shape:.2f} | "
              f"{med(raw)} / {med(trk['no merge'])} / {med(trk['merge only'])} / {med(trk['defaults'])} | "
              f"{med(raw, near)} / {med(trk['no merge'], near)} / {med(trk['merge only'], near)} / {med(trk['defaults'], near)} |",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
