"""``imarker sim-check``: realism statistics of a real capture, beside a simulated frame.

``imarker sim-check REAL.png --setup static-visible`` measures the statistics of
:mod:`imarker.evaluation.realism` on ``REAL.png`` in the boxes given (``--marker``, ``--edge``,
``--flat``, ``--specks`` with ``--px-per-cm``, ``--glow``; default: the boxes of the named
reference capture), renders the calibrated simulator's frame of that setup and prints both with
the reference's tolerance. Exit status 0 when every compared statistic is within tolerance, 1
when one is not, 2 for bad usage.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path


from ..sources.files import read_image
from ..types import ImarkerError

__all__ = ["register", "run"]


def _box(text: str) -> tuple[int, int, int, int]:
    try:
        v = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise ImarkerError(f"a box must be X0,Y0,X1,Y1 integers (pixels, end exclusive), got {text!r}") from None
    if len(v) != 4:
        raise ImarkerError(f"a box must be X0,Y0,X1,Y1 integers (pixels, end exclusive), got {text!r}")
    return v  # type: ignore[return-value]


def register(subparsers) -> None:
    from ..evaluation.realism import REFERENCES

    p = subparsers.add_parser(
        "sim-check",
        help="realism statistics of a real capture beside the calibrated simulator's",
        description="Measure contrast ratio, speck density, edge width, noise power and edge glow on a real capture "
        "and on a simulated frame of the matching setup.",
    )
    p.add_argument("image", metavar="REAL", help="a real capture (PNG/JPEG)")
    p.add_argument("--setup", required=True, choices=sorted(REFERENCES), help="the simulated setup to compare with")
    p.add_argument("--marker", help="X0,Y0,X1,Y1 box around the marker (contrast ratio, film texture)")
    p.add_argument("--edge", help="X0,Y0,X1,Y1 box across one straight marker edge")
    p.add_argument("--edge-axis", type=int, choices=[0, 1], default=None, help="0: horizontal edge, 1: vertical edge")
    p.add_argument("--flat", help="X0,Y0,X1,Y1 featureless patch (noise power)")
    p.add_argument("--specks", help="X0,Y0,X1,Y1 box over the CSR film (glitter)")
    p.add_argument("--px-per-cm", type=float, help="image scale on the marker plane, px per cm (with --specks)")
    p.add_argument("--glow", help="X0,Y0,X1,Y1 box across the laminate's cut edge")
    p.add_argument("--glow-axis", type=int, choices=[0, 1], default=None)
    p.add_argument("--seed", type=int, default=0, help="simulator seed, 0 to 2**32-1 (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..evaluation import realism as R

    ref = R.REFERENCES[args.setup]
    if not 0 <= args.seed < 2**32:  # numpy refuses other seeds with a traceback; 1 means "out of tolerance"
        raise ImarkerError(f"--seed must be in 0-{2**32 - 1}, got {args.seed}")
    if args.px_per_cm is not None and not 0 < args.px_per_cm <= 10000:
        raise ImarkerError(f"--px-per-cm must be in (0, 10000], got {args.px_per_cm}")
    path = Path(args.image)
    try:
        img = read_image(path)  # checks the file before decoding: no OpenCV warning beside the error line
    except ImarkerError as exc:
        raise ImarkerError(f"cannot read image {path} ({exc}); give a PNG or JPEG file") from None
    given = any(getattr(args, k) for k in ("marker", "edge", "flat", "specks", "glow"))
    if given:
        regions = R.Regions(
            marker=_box(args.marker) if args.marker else None,
            specks=_box(args.specks) if args.specks else None,
            speck_level=ref.regions.speck_level,
            px_per_cm=args.px_per_cm,
            edge=_box(args.edge) if args.edge else None,
            edge_axis=ref.regions.edge_axis if args.edge_axis is None else args.edge_axis,
            flat=_box(args.flat) if args.flat else None,
        )
        glow = _box(args.glow) if args.glow else None
        ref = dataclasses.replace(ref, regions=regions, glow=glow,
                                  glow_axis=ref.glow_axis if args.glow_axis is None else args.glow_axis)
    real = R._stats(img, ref.regions, ref.glow, ref.glow_axis)
    tol = {k: v for k, v in ref.tolerance.items() if k in real}
    sim = R.simulated_statistics(dataclasses.replace(ref, tolerance=tol), seed=args.seed)
    rows = R.compare(real, sim, tol)
    if args.json:
        print(json.dumps({"setup": args.setup, "image": str(path), "rows": rows}))
    else:
        print(f"{'statistic':24s} {'real':>10s} {'simulated':>10s} {'deviation':>9s} {'tolerance':>9s}")
        for r in rows:
            print(f"{r['statistic']:24s} {r['real']:10.3f} {r['sim']:10.3f} {r['deviation']:9.2f} {r['tolerance']:9.2f}"
                  f"  {'ok' if r['ok'] else 'OUT'}")
    return 0 if all(r["ok"] for r in rows) else 1
