"""``imarker batch``: run the pipeline over many recordings, locally or on a Ray cluster."""

from __future__ import annotations

import argparse

from .common import add_pipeline_options, config_from_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "batch",
        help="process many recordings in parallel (process pool or Ray)",
        description=(
            "Process each INPUT (folder, video, bag, pair:A,B or sim: URI) with its own pipeline and write "
            "OUT/<name>.jsonl (one JSON object per frame, no timings), OUT/summary.json and OUT/summary.csv. "
            "The outputs are identical whichever engine runs them."
        ),
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="recordings, one per worker task")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--engine", choices=["process", "ray"], default="process", help="process pool (default) or Ray")
    p.add_argument("--workers", type=int, metavar="N", help="parallel workers (default: CPU count)")
    p.add_argument("--address", metavar="ADDR", help="Ray cluster address (e.g. auto, ray://head:10001); default: a local Ray")
    add_pipeline_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..evaluation.batch import run_batch
    from ..types import ImarkerError

    if args.address and args.engine != "ray":
        raise ImarkerError("--address needs --engine ray")
    from ..fileio import check_output_dir

    cfg = config_from_args(args)
    check_output_dir(args.out, "--out")

    def report(s) -> None:  # each recording as it finishes
        per_id = ", ".join(f"{i}: {n}" for i, n in sorted(s.ids.items(), key=lambda kv: int(kv[0]))) or "none"
        status = f"failed: {s.error}" if s.error else f"{s.frames} frames, {s.detections} detections; frames per id: {per_id}"
        print(f"{s.name}: {status}", flush=True)

    summaries = run_batch(args.inputs, cfg, args.out, engine=args.engine, workers=args.workers, address=args.address,
                          on_result=report)
    failed = [s.name for s in summaries if s.error]
    print(f"wrote {len(summaries)} result files and summary.json/csv to {args.out}")
    if failed:
        raise ImarkerError(f"{len(failed)} of {len(summaries)} recordings failed ({', '.join(failed)}); "
                           "the others are complete")
    return 0
