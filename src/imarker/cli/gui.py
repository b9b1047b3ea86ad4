"""``imarker gui``: the live web GUI (a local web app) on any source."""

from __future__ import annotations

import argparse
import sys

from .common import add_pipeline_options, config_from_args, default_sim_uri, open_sources


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "gui",
        help="live web GUI: views, detections, timings and every parameter, in the browser",
        description=(
            "Start a local web app showing the raw frame, reveal mask, post-processed binary and detections "
            "live, with controls for every parameter of the mode. SOURCE as for imarker detect; without one "
            "the built-in simulated scene of the mode is used (and follows mode switches). The URL is the "
            "first line printed on stdout."
        ),
    )
    p.add_argument("sources", nargs="*", metavar="SOURCE", help="input(s), as for imarker detect (default: sim:)")
    add_pipeline_options(p)
    p.add_argument("--port", type=int, default=8765, help="TCP port (0 = any free port; default 8765)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1, this machine only); anything else exposes the GUI")
    p.add_argument("--out-dir", default="imarker-gui-out", metavar="DIR",
                   help="the one folder snapshots and exported configs are written to (default ./imarker-gui-out)")
    p.add_argument("--max-fps", type=float, default=30.0, help="upper bound on the processing rate (default 30)")
    p.add_argument("--jpeg-quality", type=int, default=80, help="JPEG quality of the streamed views, 1-100 (default 80)")
    p.add_argument("--topic", metavar="TOPIC", help="image topic to read from a ROS bag")
    p.add_argument("--paused", action="store_true", help="start paused on the first frame")
    p.add_argument("--token", metavar="TOKEN",
                   help="access token every request must carry (default: a random one when --host is not loopback, "
                   "printed in the URL; none on loopback)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        from ..gui.server import GuiServer, is_loopback
        from ..gui.worker import LiveSession
    except ImportError as exc:
        if getattr(exc, "name", "") and exc.name.split(".")[0] == "aiohttp":
            from ..sources.base import missing_extra

            raise missing_extra("aiohttp", "gui", "imarker gui") from None
        raise
    cfg = config_from_args(args)
    options = {"topic": args.topic} if args.topic else {}
    sources = list(args.sources)
    if not sources:
        print(f"note: no SOURCE given; using the built-in simulated scene {default_sim_uri(cfg.mode)}", file=sys.stderr)
    session = LiveSession(lambda mode: open_sources(sources, mode, **options), cfg,
                          max_fps=args.max_fps, jpeg_quality=args.jpeg_quality, paused=args.paused)
    try:
        server = GuiServer(session, host=args.host, port=args.port, out_dir=args.out_dir, token=args.token)
    except BaseException:
        session.stop()
        raise

    def ready(srv: GuiServer) -> None:
        print(srv.url, flush=True)
        if not is_loopback(args.host):
            print(f"warning: the GUI listens on {args.host}: anyone who can reach this address and has the token "
                  "in the URL can view the camera and change the settings; use the default 127.0.0.1 unless you "
                  "need remote access", file=sys.stderr, flush=True)
        print(f"note: snapshots and exported configs go to {srv.out_dir.resolve()}; press Ctrl+C to stop",
              file=sys.stderr, flush=True)

    try:
        server.serve_forever(on_ready=ready)
    except KeyboardInterrupt:
        return 130  # as every other command stopped with Ctrl-C
    return 0
