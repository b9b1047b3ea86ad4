"""AprilTag 3 (pupil-apriltags) as a peer in the benchmarks, kept safe from its finaliser.

pupil-apriltags' ``Detector.__del__`` may crash in ``apriltag_detector_destroy`` (a known upstream
bug, pupil-labs/apriltags#46; about one benchmark run in six here). The detectors made here are
never freed before the process ends, and :func:`exit_now` ends it without finalisers once the
report is flushed.
"""

from __future__ import annotations

import os
import sys

__all__ = ["detector", "exit_now"]

#: every detector made, alive until the process ends
_ALIVE: list = []


def detector(family: str):
    """A full-resolution, one-thread ``pupil_apriltags.Detector`` of ``family`` (ImportError when
    the package is absent)."""
    from pupil_apriltags import Detector

    _ALIVE.append(Detector(families=family, nthreads=1, quad_decimate=1.0))
    return _ALIVE[-1]


def exit_now(code: int) -> None:
    """Flush the report and end the process with ``code``, running no finalisers."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
