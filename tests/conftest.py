"""Test-suite wide settings.

In CI (``CI=true``) a skipped test fails the run: a skipped test is not a passing one, and every
dependency a test needs is installed by ``scripts/test.sh``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

#: the three real captures of the iMarker authors, beside the repository (never copied into it)
REAL_DIR = Path(__file__).resolve().parents[2] / "shared" / "real"


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if os.environ.get("CI", "").lower() not in ("1", "true", "yes"):
        return
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if reporter is None:
        return
    skipped = reporter.stats.get("skipped", [])
    if skipped and session.exitstatus == 0:
        reporter.write_line(f"error: {len(skipped)} test(s) skipped in CI; install what they need in scripts/test.sh", red=True)
        session.exitstatus = 1
