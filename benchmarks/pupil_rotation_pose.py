"""Pose error per image on ../shared/real-printed/pupil-rotation/ (a 36h11 tag on a turntable).

Ground truth (test_info.yaml ``rotation_test``): K, tag side 0.065 m, tag at (0.30, 0, 0.05) m in
a world frame (x forward, z up) of a camera at the origin looking along x, the tag turned by the
file's angle about the world's vertical axis (0 deg: facing the camera). In the camera frame the
tag is then at (0, -0.05, 0.30) m and its rotation is ``Rot(-y_cam, a) @ diag(1, -1, -1)``.

Prints, per image in turntable order (-70..70 deg, 10 frames/s): the raw pose's rotation error
(best IPPE solution), the tracked pose's (flip rejection, constant-velocity filter off and on),
the IPPE ambiguity, the position error and the bearing error (angle between the measured and
true directions to the tag, independent of scale).

    PYTHONPATH=src python benchmarks/pupil_rotation_pose.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import yaml

from imarker.bundle import rotation_angle_deg
from imarker.config import PipelineConfig
from imarker.pipeline import Pipeline
from imarker.types import CameraIntrinsics, Frame

DATA = Path(__file__).resolve().parents[2] / "shared" / "real-printed" / "pupil-rotation"


def truth(angle_deg: float, sign: float) -> tuple[np.ndarray, np.ndarray]:
    """Nominal rotation and position of the tag in a level camera's frame."""
    turn = cv2.Rodrigues(np.array([0.0, -1.0, 0.0]) * np.radians(sign * angle_deg))[0]
    return turn @ np.diag([1.0, -1.0, -1.0]), np.array([0.0, -0.05, 0.30])


def run(data: Path = DATA) -> list[dict]:
    info = yaml.safe_load((data / "test_info.yaml").read_text())["rotation_test"]
    k = CameraIntrinsics(np.array(info["K"]).reshape(3, 3), np.zeros(5), info["width"], info["height"])
    files = sorted(info["files"], key=lambda f: int(f.rsplit("_", 1)[1][:-4]))
    base = {"mode": "printed", "marker": {"dictionary": "apriltag_36h11", "size": info["tag_size"]}}
    pipes = {
        "flip": Pipeline(PipelineConfig(**base, tracking={"enabled": True, "filter": False}), intrinsics=k),
        "filter": Pipeline(PipelineConfig(**base, tracking={"enabled": True}), intrinsics=k),
    }
    rows = []
    for n, f in enumerate(files):
        a = int(f.rsplit("_", 1)[1][:-4])
        img = cv2.imread(str(data / f))
        res = {name: p.process(Frame(img, index=n, timestamp=n / 10.0)) for name, p in pipes.items()}
        d = res["flip"].detections[0]
        side = float(np.mean(np.linalg.norm(d.corners - np.roll(d.corners, -1, axis=0), axis=1)))
        rows.append({"file": f, "angle": a, "raw_r": d.pose.rotation_matrix, "raw_t": d.pose.tvec, "amb": d.pose.ambiguity, "side_px": side,
                     "flip_r": d.tracked_pose.rotation_matrix, "filter_r": res["filter"].detections[0].tracked_pose.rotation_matrix})
    # not stated: the sign of the turn, how the camera is mounted (its pitch) and how the code
    # sits on the stand. Fit both fixed rotations (camera <- turntable C, turntable <- tag D,
    # chordal means) on the unambiguous views (|a| >= 30 deg, ambiguity <= 0.08) so that
    # R(a) = C Ry(sign a) D; the per-image error is then the departure from a pure turn.
    from imarker.tracking import mean_rotation

    fit_rows = [r for r in rows if abs(r["angle"]) >= 30]

    def ry(angle: float) -> np.ndarray:
        return cv2.Rodrigues(np.array([0.0, np.radians(angle), 0.0]))[0]

    best = None
    for sign in (1.0, -1.0):
        c = np.eye(3)
        d = mean_rotation([r["raw_r"] for r in fit_rows])
        for _ in range(50):
            c = mean_rotation([r["raw_r"] @ d.T @ ry(sign * r["angle"]).T for r in fit_rows])
            d = mean_rotation([ry(sign * r["angle"]).T @ c.T @ r["raw_r"] for r in fit_rows])
        e = float(np.median([rotation_angle_deg(r["raw_r"], c @ ry(sign * r["angle"]) @ d) for r in fit_rows]))
        if best is None or e < best[0]:
            best = (e, sign, c, d)
    _, sign, c, d = best
    for r in rows:
        tt = truth(r["angle"], sign)[1]
        rt = c @ ry(sign * r["angle"]) @ d
        r.update(sign=sign, fit=(c, d))
        r["raw_deg"] = rotation_angle_deg(r["raw_r"], rt)
        r["flip_deg"] = rotation_angle_deg(r["flip_r"], rt)
        r["filter_deg"] = rotation_angle_deg(r["filter_r"], rt)
        r["pos_mm"] = 1000 * float(np.linalg.norm(r["raw_t"] - tt))
        cos = float(r["raw_t"] @ tt / np.linalg.norm(r["raw_t"]) / np.linalg.norm(tt))
        r["bearing_deg"] = float(np.degrees(np.arccos(min(1.0, cos))))
        r["range_ratio"] = float(np.linalg.norm(r["raw_t"]) / np.linalg.norm(tt))
    # one common scale (the stated range and the stated tag size disagree, see main): position
    # error after every measured position is multiplied by 1 / the median range ratio
    scale = 1.0 / float(np.median([r["range_ratio"] for r in rows]))
    for r in rows:
        r["scaled_pos_mm"] = 1000 * float(np.linalg.norm(scale * r["raw_t"] - truth(r["angle"], sign)[1]))
        r["scale"] = scale
    return rows


def main() -> int:
    if not DATA.is_dir():
        print(f"error: {DATA} not found", file=sys.stderr)
        return 2
    rows = run()
    c, d = rows[0]["fit"]
    print(f"turn sign {rows[0]['sign']:+.0f}; fitted camera<-turntable rotation {np.degrees(cv2.Rodrigues(c)[0].ravel()).round(1)} deg "
          f"(rvec), turntable<-tag {np.degrees(cv2.Rodrigues(d)[0].ravel()).round(1)} deg")
    print("| angle | ambiguity | raw rot err deg | tracked (flip only) | tracked (+filter) | pos err mm | bearing err deg "
          "| range ratio | pos err mm, common scale | side px |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['angle']} | {r['amb']:.2f} | {r['raw_deg']:.2f} | {r['flip_deg']:.2f} | {r['filter_deg']:.2f} | "
              f"{r['pos_mm']:.0f} | {r['bearing_deg']:.2f} | {r['range_ratio']:.3f} | {r['scaled_pos_mm']:.1f} | {r['side_px']:.1f} |")
    zero = next(r for r in rows if r["angle"] == 0)
    info = yaml.safe_load((DATA / "test_info.yaml").read_text())["rotation_test"]
    stated = float(np.linalg.norm(truth(0, 1)[1]))
    f = float(np.mean([info["K"][0], info["K"][4]]))
    print(f"at 0 deg: tag side {zero['side_px']:.1f} px, range {np.linalg.norm(zero['raw_t']):.3f} m; the stated {stated:.3f} m "
          f"and {info['tag_size']} m would give a {f * info['tag_size'] / stated:.1f} px side; the measured side at the stated "
          f"range means a {info['tag_size'] * stated / np.linalg.norm(zero['raw_t']):.4f} m tag (common scale {zero['scale']:.3f})")
    for key in ("raw_deg", "flip_deg", "filter_deg"):
        v = [r[key] for r in rows]
        print(f"{key}: median {np.median(v):.2f}, max {np.max(v):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
