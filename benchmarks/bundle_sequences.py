"""Bundle pose vs its best single member on simulated moving-camera sequences.

For a plane bundle (4 members of 5 cm, 8 cm apart) and a box bundle (3 faces) the camera moves on
a 40 deg arc at 0.7 m (12 frames, 640x480, printed markers). Per frame: the bundle's rotation and
translation error (raw and tracked) against the truth, and the best single member's (the member
with the lowest error in that frame, its pose carried to the bundle frame through the layout).

    PYTHONPATH=src python benchmarks/bundle_sequences.py [--frames N]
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


def run(shape: str, frames: int, markers: int) -> dict[str, list[float]]:
    kw = dict(markers=markers, size=0.05, spacing=1.6)
    world = make_bundle_scene(shape, setup="printed", width=640, height=480, distance=0.7, **kw)
    layout = bundle_layout(shape, **kw)
    mmap = maps_from_dict(layout)[0]
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "map.yaml"
        p.write_text(yaml.safe_dump({"bundles": [layout]}))
        cfg = PipelineConfig(mode="printed", marker={"size": 0.05}, map={"file": str(p)}, tracking={"enabled": True})
        pipe = Pipeline(cfg, intrinsics=world.camera.intrinsics())
        out: dict[str, list[float]] = {k: [] for k in ("b_rot", "b_tr", "bt_rot", "bt_tr", "s_rot", "s_tr")}
        for k, (ts, t_wc) in enumerate(camera_path(frames, radius=0.7, sweep_deg=40.0)):
            scene = scene_from_camera(world, t_wc)
            truth = bundle_pose_of(scene, layout)
            img, _ = render_frame(scene, rng=k, index=k)
            res = pipe.process(Frame(img, index=k, timestamp=ts))
            if not res.bundles:
                continue
            b = res.bundles[0]
            out["b_rot"].append(rotation_angle_deg(b.pose.rotation_matrix, truth[:3, :3]))
            out["b_tr"].append(1000 * float(np.linalg.norm(b.pose.tvec - truth[:3, 3])))
            out["bt_rot"].append(rotation_angle_deg(b.tracked.rotation_matrix, truth[:3, :3]))
            out["bt_tr"].append(1000 * float(np.linalg.norm(b.tracked.tvec - truth[:3, 3])))
            singles = []
            for det in res.detections:
                t_b = _t(det.pose.rvec, det.pose.tvec) @ np.linalg.inv(mmap.member(det.id).matrix)
                singles.append((rotation_angle_deg(t_b[:3, :3], truth[:3, :3]), 1000 * float(np.linalg.norm(t_b[:3, 3] - truth[:3, 3]))))
            out["s_rot"].append(min(s[0] for s in singles))
            out["s_tr"].append(min(s[1] for s in singles))
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=12)
    args = ap.parse_args()
    print("| bundle | frames posed | rotation err deg: bundle / tracked / best member | translation err mm: bundle / tracked / best member |")
    print("|---|---|---|---|")
    for shape, n in (("plane", 4), ("box", 3)):
        r = run(shape, args.frames, n)
        med = {k: float(np.median(v)) for k, v in r.items()}
        print(f"| {shape} ({n}) | {len(r['b_rot'])}/{args.frames} | {med['b_rot']:.3f} / {med['bt_rot']:.3f} / {med['s_rot']:.3f} | "
              f"{med['b_tr']:.2f} / {med['bt_tr']:.2f} / {med['s_tr']:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
