"""``imarker`` entry point: one sub-command per module in this package.

Each sub-command module exposes ``register(subparsers)``, which adds its parser and sets
``func=run`` with ``run(args) -> int``. User errors (:class:`ImarkerError`) and argparse errors
become one ``error: ...`` line on stderr and exit status 2, never a traceback or a usage block
(``--help`` prints the usage). Ctrl-C exits 130, SIGTERM 143, both without a traceback.

Only ``signal`` and ``sys`` are imported at module level: argparse, logging, numpy, OpenCV and
the sub-commands are imported inside :func:`main`, where a Ctrl-C during start-up is caught.
"""

from __future__ import annotations

import signal
import sys

#: sub-commands, in the order ``imarker --help`` lists them
COMMANDS = ("detect", "config", "simulate", "sim_check", "evaluate", "batch", "calibrate", "gui", "ros")


class UsageError(Exception):
    """An argparse error (unknown flag, bad choice, non-number): one ``error:`` line, exit 2."""


def one_line(text: str) -> str:
    """``text`` on one line (multi-line library messages, e.g. YAML parser marks, joined by '; ')."""
    return "; ".join(part.strip() for part in str(text).splitlines() if part.strip())


def _parser_class():
    import argparse

    class Parser(argparse.ArgumentParser):
        """argparse without the usage block on errors: the CLI contract is one ``error:`` line.

        Sub-parsers inherit the class, so every sub-command raises :class:`UsageError` instead
        of printing usage and calling ``sys.exit``; ``--help`` still prints the full usage.
        """

        def error(self, message: str):  # type: ignore[override]
            raise UsageError(f"{message}; see {self.prog} --help")

    return Parser


def build_parser():
    import argparse
    import importlib
    import importlib.util

    from .. import __version__

    parser = _parser_class()(
        prog="imarker",
        description="Detect iMarkers (invisible CSR fiducial markers) in images, videos, cameras and simulations.",
    )
    parser.add_argument("--version", action="version", version=f"imarker {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress and diagnostics to stderr")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        modname = f"imarker.cli.{name}"
        if importlib.util.find_spec(modname) is None:
            continue
        importlib.import_module(modname).register(sub)
    for p in _subparsers(parser):
        # -v also after the sub-command (SUPPRESS: an absent flag keeps the top-level value), and
        # each sub-command remembers its parser so an unknown option is reported with its usage
        p.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS, help="log progress and diagnostics to stderr")
        p.set_defaults(_parser=p)
    return parser


def _subparsers(parser) -> list:
    """Every sub-command parser below ``parser``, nested ones included (``calibrate camera``)."""
    import argparse

    out: list = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for p in dict.fromkeys(action.choices.values()):  # aliases map to the same parser
                out.append(p)
                out.extend(_subparsers(p))
    return out


def _setup_logging(verbose: bool) -> None:
    import logging

    class StderrHandler(logging.StreamHandler):
        """Writes to whatever ``sys.stderr`` is at the time of the record (test capture, redirects)."""

        @property  # type: ignore[override]
        def stream(self):
            return sys.stderr

        @stream.setter
        def stream(self, _value) -> None:
            pass

    class _LevelFormatter(logging.Formatter):
        """``warning: ...`` for warnings (and worse), ``info: ...`` for ``-v``'s progress lines."""

        def format(self, record: logging.LogRecord) -> str:
            prefix = "info" if record.levelno < logging.WARNING else "warning"
            return f"{prefix}: {record.getMessage()}"

    log = logging.getLogger("imarker")
    log.setLevel(logging.INFO if verbose else logging.WARNING)
    if not any(getattr(h, "_imarker_cli", False) for h in log.handlers):
        handler = StderrHandler()
        handler._imarker_cli = True  # type: ignore[attr-defined]
        handler.setFormatter(_LevelFormatter())
        log.addHandler(handler)


def _terminate(signum, _frame) -> None:
    # SIGTERM unwinds like Ctrl-C does: finally blocks run, so atomic writes remove their
    # temporary files and open bags are finished; the exit status is 128 + 15.
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    try:
        import threading

        own = threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
        if own:
            signal.signal(signal.SIGTERM, _terminate)
    except KeyboardInterrupt:
        return 130
    try:
        return _main(argv)
    finally:
        if own:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _main(argv: list[str] | None) -> int:
    try:
        # numpy's C start-up turns a Ctrl-C that lands mid-import into an ImportError with a
        # traceback; hold SIGINT back while the core imports run, then deliver it as usual
        held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            from ..types import ImarkerError

            parser = build_parser()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, held)
        try:
            args, unknown = parser.parse_known_args(argv)
            if unknown:  # reported by the sub-command's parser: its name, not the top-level one
                getattr(args, "_parser", parser).error(f"unrecognized arguments: {' '.join(unknown)}")
        except UsageError as exc:
            print(f"error: {one_line(exc)}", file=sys.stderr)
            return 2
        _setup_logging(args.verbose)
        if not getattr(args, "func", None):
            print(f"error: no command given; choose one of {', '.join(COMMANDS)} (imarker --help describes them)",
                  file=sys.stderr)
            return 2
        try:
            return int(args.func(args) or 0)
        except ImarkerError as exc:
            print(f"error: {one_line(exc)}", file=sys.stderr)
            return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0
    except Exception as exc:
        # a Ctrl-C that lands inside a C extension (numba loading a cached kernel) comes out
        # wrapped in a SystemError: still an interrupt
        if raised_from(exc, KeyboardInterrupt):
            return 130
        raise


def raised_from(exc: BaseException | None, kind: type[BaseException]) -> bool:
    """Is ``exc``, or an exception it was raised from or while handling, a ``kind``? (A signal
    handler's exception that lands inside a C extension comes out wrapped.)"""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, kind):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
