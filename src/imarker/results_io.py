"""Results on disk in the formats users' tools read: JSON Lines, TUM trajectories, CSV.

- **JSON Lines** (``FrameResult.to_dict`` per line, with ``timestamp`` in seconds from the
  source); :func:`read_results` reads them back into :class:`~imarker.types.FrameResult` objects
  (what ``imarker evaluate recorded --results`` scores).
- **TUM** (:class:`TumWriter`): one file per marker id (``marker_<id>.txt``) and per bundle
  (``bundle_<name>.txt``), ``t tx ty tz qx qy qz qw`` with the pose of the marker (bundle) in the
  camera frame; beside each, the camera's trajectory in that marker's (bundle's, i.e. the map's)
  frame (``camera_in_marker_<id>.txt``, ``camera_in_bundle_<name>.txt``: what localisation users
  compare with motion capture); with tracking on, ``*_tracked.txt`` beside each. ``evo_traj tum``
  and ``evo_ape tum`` read them.
- **CSV** (:class:`CsvWriter`): one row per marker or bundle per frame.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path
from typing import IO, Any, Iterator

import numpy as np

from .pose import rotation_matrices
from .types import Detection, FrameResult, ImarkerError, Pose, StageTimings

__all__ = ["FORMATS", "TumWriter", "CsvWriter", "read_results", "pose_row", "camera_in_target"]

#: values of ``imarker detect --format``
FORMATS = ("text", "json", "tum", "csv")

CSV_COLUMNS = [
    "frame", "timestamp", "kind", "id", "tx", "ty", "tz", "qx", "qy", "qz", "qw",
    "reprojection_error_px", "ambiguity", "tracked_tx", "tracked_ty", "tracked_tz",
    "tracked_qx", "tracked_qy", "tracked_qz", "tracked_qw", "members",
]


def _quat_xyzw(rvec: np.ndarray) -> np.ndarray:
    rv = np.asarray(rvec, dtype=np.float64).reshape(3)
    a = float(np.linalg.norm(rv))
    if a < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    q = np.concatenate([rv / a * np.sin(a / 2), [np.cos(a / 2)]])
    return q if q[3] >= 0 else -q


def pose_row(pose: Pose) -> list[float]:
    """``[tx, ty, tz, qx, qy, qz, qw]`` of a pose (metres, unit quaternion with qw >= 0)."""
    return [float(v) for v in np.asarray(pose.tvec, dtype=np.float64).reshape(3)] + [float(v) for v in _quat_xyzw(pose.rvec)]


def camera_in_target(pose: Pose) -> Pose:
    """The camera's pose in the marker (bundle) frame: the inverse of ``pose`` (marker in camera).

    Example
    -------
    >>> p = camera_in_target(Pose(np.zeros(3), np.array([0.0, 0.0, 2.0]), 0.0, 0.0))
    >>> p.tvec.tolist()
    [-0.0, -0.0, -2.0]
    """
    rvec = np.asarray(pose.rvec, dtype=np.float64).reshape(3)
    r = rotation_matrices(rvec)[0]
    return Pose(-rvec, -(r.T @ np.asarray(pose.tvec, dtype=np.float64).reshape(3)), pose.reprojection_error_px, pose.ambiguity)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def _targets(result: FrameResult) -> Iterator[tuple[str, str, Pose, Pose | None, list[int]]]:
    counts: dict[int, int] = {}
    for d in result.detections:
        counts[d.id] = counts.get(d.id, 0) + 1
    for d in result.detections:
        if d.pose is not None and counts[d.id] == 1:
            yield "marker", str(d.id), d.pose, d.tracked_pose, []
    for b in result.bundles:
        yield "bundle", b.name, b.pose, b.tracked, list(b.members)


class TumWriter:
    """Writes one TUM file per marker id and per bundle into ``directory`` (created), and beside
    each the camera's trajectory in that marker's (bundle's) frame (``camera_in_*.txt``).

    Files are opened on first use and closed by :meth:`close` (or the ``with`` block). An id seen
    twice in one frame is left out of that frame (which pose is which is unknown).
    """

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        if self.directory.exists() and not self.directory.is_dir():
            raise ImarkerError(f"--out {self.directory} must be a folder for --format tum (one file per marker and bundle)")
        self.directory.mkdir(parents=True, exist_ok=True)
        self._files: dict[str, IO[str]] = {}
        self._last_q: dict[str, np.ndarray] = {}

    @property
    def paths(self) -> list[Path]:
        return sorted(Path(f.name) for f in self._files.values())

    def _file(self, name: str) -> IO[str]:
        f = self._files.get(name)
        if f is None:
            f = open(self.directory / name, "w")
            what = (f"the camera in the {name.split('_')[2]}'s frame" if name.startswith("camera_in_")
                    else "pose in the camera frame")
            f.write(f"# t tx ty tz qx qy qz qw ({what}; imarker detect --format tum)\n")
            self._files[name] = f
        return f

    def _line(self, name: str, t: float, pose: Pose) -> None:
        row = pose_row(pose)
        q = np.asarray(row[3:])
        last = self._last_q.get(name)
        if last is not None and float(q @ last) < 0:  # keep the quaternion sign continuous
            q = -q
        self._last_q[name] = q
        self._file(name).write(" ".join(f"{v:.9f}" for v in [t, *row[:3], *q]) + "\n")

    def write(self, result: FrameResult) -> None:
        t = float(result.timestamp)
        for kind, key, pose, tracked, _ in _targets(result):
            stem = f"{kind}_{_safe(key)}"
            self._line(stem + ".txt", t, pose)
            self._line(f"camera_in_{stem}.txt", t, camera_in_target(pose))
            if tracked is not None:
                self._line(stem + "_tracked.txt", t, tracked)
                self._line(f"camera_in_{stem}_tracked.txt", t, camera_in_target(tracked))

    def close(self) -> None:
        for f in self._files.values():
            f.close()

    def __enter__(self) -> "TumWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class CsvWriter:
    """One CSV row per posed marker and bundle per frame (columns: :data:`CSV_COLUMNS`)."""

    def __init__(self, stream: IO[str]) -> None:
        self._stream = stream
        self._w = csv.writer(stream)
        self._w.writerow(CSV_COLUMNS)

    def write(self, result: FrameResult) -> None:
        for kind, key, pose, tracked, members in _targets(result):
            tr = pose_row(tracked) if tracked is not None else [""] * 7
            self._w.writerow([int(result.index), f"{float(result.timestamp):.9f}", kind, key,
                              *(f"{v:.9f}" for v in pose_row(pose)), f"{pose.reprojection_error_px:.4f}",
                              f"{pose.ambiguity:.4f}", *(v if v == "" else f"{v:.9f}" for v in tr),
                              " ".join(str(m) for m in members)])
        self._stream.flush()


def _pose(d: Any, where: str) -> Pose | None:
    if d is None:
        return None
    try:
        return Pose(np.asarray(d["rvec"], dtype=np.float64), np.asarray(d["tvec"], dtype=np.float64),
                    float(d["reprojection_error_px"]), float(d["ambiguity"]))
    except (KeyError, TypeError, ValueError):
        raise ImarkerError(f"{where}: a pose needs rvec, tvec, reprojection_error_px and ambiguity") from None


def read_results(path: str | Path) -> list[FrameResult]:
    """Frame results from the JSON Lines ``imarker detect --json`` (``--format json``) wrote.

    Bundles come back as :class:`imarker.bundle.BundlePose`. Raises ImarkerError naming the file
    and line for a missing file, bad JSON or a line without ``frame``/``timestamp``/``markers``.
    """
    from .bundle import BundlePose

    p = Path(path)
    if not p.is_file():
        raise ImarkerError(f"results file {p} not found; write one with imarker detect --json > FILE")
    out = []
    for n, line in enumerate(p.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        where = f"{p}:{n}"
        try:
            d = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ImarkerError(f"{where}: not JSON ({exc.msg}); expected imarker detect --json output") from None
        if not isinstance(d, dict) or not {"frame", "timestamp", "markers"} <= set(d):
            raise ImarkerError(f"{where}: a result line needs frame, timestamp and markers (imarker detect --json)")
        dets = []
        for m in d["markers"]:
            try:
                corners = np.asarray(m["corners"], dtype=np.float32).reshape(4, 2)
                dets.append(Detection(int(m["id"]), corners, str(m.get("dictionary", "")), bool(m.get("mirrored", False)),
                                      bool(m.get("inverted", False)), _pose(m.get("pose"), where), _pose(m.get("tracked_pose"), where),
                                      int(m.get("hamming", -1)), float(m.get("margin", -1.0))))
            except (KeyError, TypeError, ValueError):
                raise ImarkerError(f"{where}: a marker needs id and 4 corners") from None
        bundles = []
        for b in d.get("bundles", []):
            pose = _pose(b.get("pose"), where)
            if pose is None:
                raise ImarkerError(f"{where}: bundle {b.get('name')!r} has no pose")
            cov = np.asarray(b["covariance"], dtype=np.float64) if b.get("covariance") is not None else np.full((6, 6), np.inf)
            bundles.append(BundlePose(str(b["name"]), str(b.get("frame", b["name"])), pose, tuple(b.get("members", [])),
                                      tuple(b.get("rejected", [])), cov, _pose(b.get("tracked_pose"), where)))
        t = d.get("timings_ms", {})
        timings = StageTimings(**{k: float(v) for k, v in t.items() if k in StageTimings.__dataclass_fields__})
        out.append(FrameResult(int(d["frame"]), str(d.get("source", "")), dets, timings, timestamp=float(d["timestamp"]),
                               skipped=str(d.get("skipped", "")), bundles=bundles))
    return out

