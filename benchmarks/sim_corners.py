"""Corner error and signed corner bias per mode on simulated scenes, for configurations side by side.

Every frame is rendered once and processed by each configuration (a fresh pipeline per
configuration and condition), so the columns compare on the same pixels. Conditions: one 7 cm
marker at 0.6 m, viewing angles 0-50 deg, 1024x768 and 512x384, ``--frames`` noise seeds each
(``--realism calibrated``, the simulator's default, or ``clean``).

Per mode and configuration: detected frames, median and p95 of the per-frame corner RMSE (px),
and the median signed corner bias (px along the outward diagonal, negative = corners inside the
true outline; :func:`imarker.evaluation.experiments.corner_radial_bias`).

    python benchmarks/sim_corners.py                                  # defaults only
    python benchmarks/sim_corners.py --compare recognition.edge_gamma=1.0
    python benchmarks/sim_corners.py --modes printed --angles 0 --frames 4 --compare a=1 --compare a=2,b=3
"""

from __future__ import annotations

import argparse
import json
import sys

import cv2
import numpy as np
import yaml

from imarker.config import PipelineConfig, with_overrides
from imarker.evaluation.experiments import MARKERS, corner_radial_bias
from imarker.evaluation.metrics import TruthMarker, corner_rmse, match_detections
from imarker.pipeline import Pipeline
from imarker.rig import RigCalibration
from imarker.sim import make_scene, pair_homography, render_sequence
from imarker.types import Frame

MODES = {"masking": "imarker-static", "thresholding-uv": "imarker-uv-static", "temporal": "imarker-dynamic",
         "spatial": "imarker-dual", "printed": "printed"}


def _overrides(text: str) -> dict:
    out = {}
    for part in filter(None, text.split(",")):
        k, v = part.split("=", 1)
        out[k] = yaml.safe_load(v)
    return out


def run(modes, angles, sizes, frames, realism, configs) -> dict:
    cv2.setNumThreads(1)
    res: dict = {}
    for mode in modes:
        setup, variant, pmode = MARKERS[MODES[mode]]
        rows = {name: {"err": [], "bias": [], "n": 0, "det": 0} for name in configs}
        for w, h in sizes:
            for ang in angles:
                sc = make_scene(setup, variant, width=w, height=h, angle=ang, distance=0.6, markers=1, realism=realism)
                rig = None
                if pmode == "spatial":
                    rig = RigCalibration(pair_homography(sc.setup, w), (w, h), (w, h), mirrored=True)
                pipes = {
                    name: Pipeline(with_overrides(PipelineConfig(mode=pmode, marker={"size": 0.07}), ov),
                                   intrinsics=sc.camera.intrinsics(), rig=rig)
                    for name, ov in configs.items()
                }
                lead = 1 if pmode == "temporal" else 0
                for k, r in enumerate(render_sequence(sc, frames + lead, rng=int(ang) * 7 + w)):
                    tr = r.truth
                    tm = [TruthMarker(m.id, m.corners, m.rvec, m.tvec, m.size) for m in tr.markers]
                    for name, pipe in pipes.items():
                        out = pipe.process(Frame(r.image, index=k, timestamp=tr.timestamp, second=r.second,
                                                 polarization=tr.polarization))
                        if k < lead:
                            continue
                        m = match_detections(out.detections, tm)
                        st = rows[name]
                        st["n"] += 1
                        if m.matched:
                            det, tru = m.matched[0]
                            st["det"] += 1
                            st["err"].append(corner_rmse(det.corners, tru.corners))
                            st["bias"].append(corner_radial_bias(det.corners, tru.corners))
        res[mode] = {
            name: {"detected": f"{st['det']}/{st['n']}",
                   "median": float(np.median(st["err"])) if st["err"] else None,
                   "p95": float(np.percentile(st["err"], 95)) if st["err"] else None,
                   "bias": float(np.median(st["bias"])) if st["bias"] else None}
            for name, st in rows.items()
        }
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modes", default=",".join(MODES), help="comma-separated: " + ", ".join(MODES))
    ap.add_argument("--angles", default="0,10,20,30,40,50")
    ap.add_argument("--sizes", default="1024x768,512x384")
    ap.add_argument("--frames", type=int, default=2)
    ap.add_argument("--realism", default="calibrated", choices=["calibrated", "clean"])
    ap.add_argument("--compare", action="append", default=[], help="a configuration: key=value[,key=value] (repeatable)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    configs = {"default": {}}
    configs.update({c: _overrides(c) for c in a.compare})
    sizes = [tuple(int(v) for v in s.split("x")) for s in a.sizes.split(",")]
    res = run(a.modes.split(","), [float(v) for v in a.angles.split(",")], sizes, a.frames, a.realism, configs)
    if a.json:
        json.dump(res, sys.stdout, indent=1)
        return 0
    print(f"| mode | configuration | detected | median px | p95 px | median bias px |  ({a.realism})")
    print("|---|---|---|---|---|---|")
    def f(x: float | None) -> str:
        return "-" if x is None else f"{x:.3f}"

    for mode, by in res.items():
        for name, v in by.items():
            print(f"| {mode} | {name} | {v['detected']} | {f(v['median'])} | {f(v['p95'])} | {f(v['bias'])} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
