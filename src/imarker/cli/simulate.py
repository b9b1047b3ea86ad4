"""``imarker simulate``: render simulated frames, their ground truth and the camera file.

Output layout: single-stream setups write ``OUT/frames/000000.png ...``; the dual setup writes
``OUT/first/000000.png`` and ``OUT/second/000000.png``; always ``OUT/truth.json`` (scene + every
frame's truth) and ``OUT/camera.yaml`` (OpenCV FileStorage, what ``--camera`` reads).
"""

from __future__ import annotations

import argparse
import json

from ..camera import save_intrinsics
from ..types import ImarkerError

__all__ = ["register", "run"]


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="render simulated iMarker frames + truth.json + camera.yaml",
        description="Render frames of a simulated iMarker scene with ground truth.",
    )
    p.add_argument("--setup", default="static", choices=["static", "dynamic", "dual", "printed"])
    p.add_argument("--variant", default="visible", choices=["visible", "uv", "ir"])
    p.add_argument("--frames", type=int, default=10, help="number of frames (default 10)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seed", type=int, default=0)
    g = p.add_argument_group("scene options (as in sim: URIs)")
    g.add_argument("--width", type=int, default=1024)
    g.add_argument("--height", type=int, default=768)
    g.add_argument("--distance", type=float, default=0.6, help="m")
    g.add_argument("--angle", type=float, default=0.0, help="viewing angle, degrees")
    g.add_argument("--roll", type=float, default=0.0, help="in-plane rotation, degrees")
    g.add_argument("--markers", type=int, default=4)
    g.add_argument("--id", type=int, default=10, help="first marker id")
    g.add_argument("--dictionary", default="DICT_ARUCO_ORIGINAL")
    g.add_argument("--size", type=float, default=0.07, help="marker side, m")
    g.add_argument("--lux", type=float, default=None, help="ambient illuminance, lux (default 300)")
    g.add_argument("--background", default="clutter", choices=["board", "pattern", "texture", "grid", "net", "clutter", "plain"])
    g.add_argument("--fps", type=float, default=30.0)
    g.add_argument("--jpeg", type=int, default=0, help="JPEG quality, 0 = off")
    g.add_argument("--csr-cells", default="black", choices=["black", "white"])
    g.add_argument("--motion", type=float, default=0.0, help="camera jitter, px/frame")
    g.add_argument("--polarizer", default=None, choices=["block", "pass", "none"])
    g.add_argument("--torch-power", type=float, default=None, help="UV/IR torch radiant power, W")
    g.add_argument("--extinction", type=float, default=None, help="polarizer extinction ratio (all bands)")
    g.add_argument("--split-ratio", type=float, default=0.5, help="dual: transmitted fraction")
    g.add_argument("--sync-offset", type=float, default=0.0, help="dual: second view delay, frames")
    g.add_argument("--occluders", type=int, default=0)
    g.add_argument("--highlights", type=int, default=0)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..fileio import check_output_dir, write_image, write_text
    from ..sim import make_scene, render_sequence
    from ..sim.source import SimOptions, validate_sim_options

    if args.frames < 1:
        raise ImarkerError(f"--frames must be >= 1, got {args.frames}")
    # the same ranges as sim: URIs (no 7.5 GB frames, no inf/NaN)
    validate_sim_options({k: v for k, v in vars(args).items() if k in SimOptions.model_fields and v is not None})
    scene = make_scene(
        args.setup,
        args.variant,
        width=args.width,
        height=args.height,
        distance=args.distance,
        angle=args.angle,
        roll=args.roll,
        markers=args.markers,
        id=args.id,
        dictionary=args.dictionary,
        size=args.size,
        lux=args.lux,
        background=args.background,
        fps=args.fps,
        jpeg=args.jpeg,
        csr_cells=args.csr_cells,
        motion=args.motion,
        polarizer=args.polarizer,
        torch_power=args.torch_power,
        extinction=args.extinction,
        split_ratio=args.split_ratio,
        sync_offset=args.sync_offset,
        occluders=args.occluders,
        highlights=args.highlights,
    )
    out = check_output_dir(args.out, "--out")
    dual = scene.setup.kind == "dual"
    dirs = [out / "first", out / "second"] if dual else [out / "frames"]
    frames = []
    for r in render_sequence(scene, args.frames, rng=args.seed):
        name = f"{r.truth.index:06d}.png"
        write_image(dirs[0] / name, r.image)
        if dual:
            write_image(dirs[1] / name, r.second)
        frames.append(r.truth.to_dict())
    truth = {"seed": args.seed, "setup": args.setup, "variant": args.variant, "scene": scene.to_dict(), "frames": frames}
    write_text(out / "truth.json", json.dumps(truth, indent=1))
    save_intrinsics(scene.camera.intrinsics(), out / "camera.yaml")
    print(f"wrote {len(frames)} {'pairs' if dual else 'frames'} to {out} (truth.json, camera.yaml)")
    return 0
