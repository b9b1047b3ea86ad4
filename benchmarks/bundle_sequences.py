"""Bundle pose vs its best single member on simulated moving-camera sequences.

For a plane bundle (4 members of 5 cm, 8 cm apart) and a box bundle (3 faces) the camera moves on
a 40 deg arc at 0.7 m (12 frames, 640x480, printed markers). Per frame: the bundle's rotation and
translation error (raw and tracked) against the truth, and the best single member's (the member
with the lowest error in that frame, its pose carried to the bundle frame through the layout).

The translation error is then split over the frames into a bias and a spread, in the camera frame:
bias = the mean error vector (mm; z is depth), spread = the RMS distance of the per-frame error
vectors from that mean. Noise averages away over members, a bias common to every member (corners
shrunk or grown by the same fraction make every member look farther or nearer) does not. The same
split is given for each member alone (its pose carried to the bundle frame), as the mean over
members.

    PYTHONPATH=src python benchmarks/bundle_sequences.py [--frames N] [--seeds N] [--no-corner-offset]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import cv2
import numpy as np
import yaml

from imarker.bundle import maps_from_dict, rotation_angle_deg
from imarker.config import PipelineConfig
from imarker.pipeline import Pipeline
from imarker.sim import render_frame
from imarker.sim.scene import bundle_layout, bundle_pose_of, camera_path, make_bundle_scene, scene_from_camera
from imarker.types import Frame


def _t(rvec, tvec) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0]
    t[:3, 3] = tvec
    return t


def run(shape: str, frames: int, markers: int, seed: int = 0, corner_offset: bool = True) -> dict[str, list]:
    kw = dict(markers=markers, size=0.05, spacing=1.6)
    world = make_bundle_scene(shape, setup="printed", width=640, height=480, distance=0.7, **kw)
    layout = bundle_layout(shape, **kw)
    mmap = maps_from_dict(layout)[0]
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "map.yaml"
        p.write_text(yaml.safe_dump({"bundles": [layout]}))
        cfg = PipelineConfig(mode="printed", marker={"size": 0.05}, map={"file": str(p), "corner_offset": corner_offset},
                             tracking={"enabled": True})
        pipe = Pipeline(cfg, intrinsics=world.camera.intrinsics())
        out: dict[str, list] = {k: [] for k in ("b_rot", "b_tr", "bt_rot", "bt_tr", "s_rot", "s_tr", "b_vec", "m_vec", "b_sd", "rejected")}
        for k, (ts, t_wc) in enumerate(camera_path(frames, radius=0.7, sweep_deg=40.0)):
            scene = scene_from_camera(world, t_wc)
            truth = bundle_pose_of(scene, layout)
            img, _ = render_frame(scene, rng=1000 * seed + k, index=k)
            res = pipe.process(Frame(img, index=k, timestamp=ts))
            if not res.bundles:
                continue
            b = res.bundles[0]
            out["b_rot"].append(rotation_angle_deg(b.pose.rotation_matrix, truth[:3, :3]))
            out["b_tr"].append(1000 * float(np.linalg.norm(b.pose.tvec - truth[:3, 3])))
            out["bt_rot"].append(rotation_angle_deg(b.tracked.rotation_matrix, truth[:3, :3]))
            out["bt_tr"].append(1000 * float(np.linalg.norm(b.tracked.tvec - truth[:3, 3])))
            out["b_vec"].append(1000 * (b.pose.tvec - truth[:3, 3]))
            out["rejected"].append(len(b.rejected))
            out["b_sd"].append(1000 * float(np.sqrt(np.trace(b.covariance[3:, 3:]))))
            singles = []
            members = {}
            for det in res.detections:
                t_b = _t(det.pose.rvec, det.pose.tvec) @ np.linalg.inv(mmap.member(det.id).matrix)
                singles.append((rotation_angle_deg(t_b[:3, :3], truth[:3, :3]), 1000 * float(np.linalg.norm(t_b[:3, 3] - truth[:3, 3]))))
                members[det.id] = 1000 * (t_b[:3, 3] - truth[:3, 3])
            out["m_vec"].append(members)
            out["s_rot"].append(min(s[0] for s in singles))
            out["s_tr"].append(min(s[1] for s in singles))
    return out


def split(vecs: list[np.ndarray]) -> tuple[np.ndarray, float]:
    """Bias (mean error vector) and spread (RMS distance from it) of per-frame error vectors, mm."""
    v = np.asarray(vecs, dtype=np.float64).reshape(-1, 3)
    bias = v.mean(axis=0)
    return bias, float(np.sqrt(np.mean(np.sum((v - bias) ** 2, axis=1))))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--seeds", type=int, default=1, help="noise seeds per layout (sequences rendered again)")
    ap.add_argument("--no-corner-offset", action="store_true", help="map.corner_offset off (the plain bundle fit)")
    args = ap.parse_args()
    rows = []
    for shape, n in (("plane", 4), ("box", 3)):
        r: dict[str, list] = {}
        for seed in range(args.seeds):
            for key, v in run(shape, args.frames, n, seed, not args.no_corner_offset).items():
                r.setdefault(key, []).extend(v)
        med = {k: float(np.median(r[k])) for k in ("b_rot", "bt_rot", "s_rot", "b_tr", "bt_tr", "s_tr")}
        b_bias, b_spread = split(r["b_vec"])
        ids = sorted({i for m in r["m_vec"] for i in m})
        per = [split([m[i] for m in r["m_vec"] if i in m]) for i in ids]
        m_bias = np.mean([p[0] for p in per], axis=0)
        m_spread = float(np.mean([p[1] for p in per]))
        m_tr = float(np.mean([np.median([np.linalg.norm(m[i]) for m in r["m_vec"] if i in m]) for i in ids]))
        rows.append((shape, n, f"{len(r['b_rot'])} ({sum(r['rejected'])} members rejected)", med, b_bias, b_spread, m_bias, m_spread, m_tr,
                     float(np.median(r["b_sd"]))))
    frames = args.frames * args.seeds
    print(f"| bundle | frames posed (of {frames}) | rotation err deg: bundle / tracked / best member "
          "| translation err mm: bundle / tracked / best member / a member |")
    print("|---|---|---|---|")
    for shape, n, posed, med, *_rest, m_tr, _sd in rows:
        print(f"| {shape} ({n}) | {posed} | {med['b_rot']:.3f} / {med['bt_rot']:.3f} / {med['s_rot']:.3f} | "
              f"{med['b_tr']:.2f} / {med['bt_tr']:.2f} / {med['s_tr']:.2f} / {m_tr:.2f} |")
    print()
    print("| bundle | bundle bias x, y, z mm (norm) | bundle spread mm (covariance says) "
          "| member bias x, y, z mm (norm), mean | member spread mm, mean |")
    print("|---|---|---|---|---|")
    for shape, n, _, _, b_bias, b_spread, m_bias, m_spread, _, sd in rows:
        print(f"| {shape} ({n}) | {b_bias[0]:+.2f}, {b_bias[1]:+.2f}, {b_bias[2]:+.2f} ({np.linalg.norm(b_bias):.2f}) | "
              f"{b_spread:.2f} ({sd:.2f}) | "
              f"{m_bias[0]:+.2f}, {m_bias[1]:+.2f}, {m_bias[2]:+.2f} ({np.linalg.norm(m_bias):.2f}) | {m_spread:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
