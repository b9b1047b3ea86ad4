"""The benchmarks' ``--set KEY=VALUE`` options: parsed and validated against the configuration
model once, before any work, so a bad key or value ends with one ``error:`` line (argparse's)."""

from __future__ import annotations

import argparse

import yaml

from imarker.config import PipelineConfig, with_overrides
from imarker.types import ImarkerError


def value(text: str):
    """A --set value: YAML scalars (numbers, true/false, lists), but 'off'/'on' stay strings."""
    v = yaml.safe_load(text)
    return text if isinstance(v, bool) and text.lower() not in ("true", "false") else v


def parse_sets(parser: argparse.ArgumentParser, items: list[str], prefix: str = "") -> dict:
    """``items`` (``KEY=VALUE`` strings) as a dotted-key override dict (each key under ``prefix``,
    e.g. ``"recognition."``), checked against :class:`PipelineConfig`; ``parser.error`` on a
    malformed item, an unknown key or a bad value."""
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            parser.error(f"--set takes KEY=VALUE, got {item!r}")
        out[prefix + key] = value(text)
    try:
        with_overrides(PipelineConfig(), out)
    except ImarkerError as exc:
        parser.error(str(exc))
    return out
