"""``imarker config``: print the default configuration or check a file."""

from __future__ import annotations

import argparse

from ..config import default_config_yaml, dump_config, load_config


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="print the default configuration or validate a config file")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--defaults", action="store_true", help="print the full default YAML configuration")
    g.add_argument("--check", metavar="FILE", help="validate FILE and print it with every default filled in")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.defaults:
        print(default_config_yaml(), end="")
        return 0
    print(dump_config(load_config(args.check)), end="")
    return 0
