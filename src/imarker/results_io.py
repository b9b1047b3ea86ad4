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
import hashlib
import io
import json
import logging
import re
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from .fileio import ResultFile, check_output_dir
from .geometry import rvec_to_quaternion
from .pose import rotation_matrices
from .types import Detection, FrameResult, ImarkerError, Pose, StageTimings

__all__ = ["FORMATS", "CSV_HEADER", "TumWriter", "CsvWriter", "read_results", "pose_row", "camera_in_target"]

log = logging.getLogger("imarker")

#: values of ``imarker detect --format``
FORMATS = ("text", "json", "tum", "csv")

CSV_COLUMNS = [
    "frame", "timestamp", "kind", "id", "tx", "ty", "tz", "qx", "qy", "qz", "qw",
    "reprojection_error_px", "ambiguity", "tracked_tx", "tracked_ty", "tracked_tz",
    "tracked_qx", "tracked_qy", "tracked_qz", "tracked_qw", "members",
]


def pose_row(pose: Pose) -> list[float]:
    """``[tx, ty, tz, qx, qy, qz, qw]`` of a pose (metres, unit quaternion with qw >= 0)."""
    return [float(v) for v in np.asarray(pose.tvec, dtype=np.float64).reshape(3)] + rvec_to_quaternion(pose.rvec).tolist()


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


def _targets(result: FrameResult, labelled: bool = False) -> Iterator[tuple[str, str, Pose, Pose | None, list[int]]]:
    """(kind, key, pose, tracked pose, members) of each posed marker and bundle; a marker's key is
    its id, ``<dictionary>:<id>`` when ``labelled`` (a run over several dictionaries)."""
    from .dictionaries import dictionary_label

    def key(d) -> str:
        return f"{dictionary_label(d.dictionary)}:{d.id}" if labelled else str(d.id)

    counts: dict[str, int] = {}
    for d in result.detections:
        counts[key(d)] = counts.get(key(d), 0) + 1
    for d in result.detections:
        if d.pose is not None and counts[key(d)] == 1:
            yield "marker", key(d), d.pose, d.tracked_pose, []
    for b in result.bundles:
        yield "bundle", b.name, b.pose, b.tracked, list(b.members)


#: longest file stem a TUM file gets from a bundle name; longer names keep a prefix and a digest
_MAX_STEM = 120


def _tum_header(camera_in: str) -> str:
    what = f"the camera in the {camera_in}'s frame" if camera_in else "pose in the camera frame"
    return f"# t tx ty tz qx qy qz qw ({what}; imarker detect --format tum)\n"


def _stem(kind: str, key: str) -> str:
    stem = f"{kind}_{_safe(key)}"
    if len(stem) > _MAX_STEM:
        stem = stem[: _MAX_STEM - 13] + "-" + hashlib.sha1(key.encode()).hexdigest()[:12]
    return stem


class TumWriter:
    """Writes one TUM file per marker id and per bundle into ``directory`` (checked, then created).

    Every file goes through :class:`imarker.fileio.ResultFile`: each frame's line is written at
    once (a killed run leaves whole lines in the temporary file), the files take their final
    names at :meth:`close` after a clean run, and :meth:`abort` (an exception in the ``with``
    block) keeps what was written as ``*.partial``, leaving older files untouched. File names are
    unique per run: a bundle whose file name another target already took (``door/1`` and
    ``door_1``, ``door_tracked`` and ``door``'s tracked file) gets ``-2``, with a warning. An id
    seen twice in one frame is left out of that frame (which pose is which is unknown).
    """

    def __init__(self, directory: str | Path, labelled: bool = False) -> None:
        self.labelled = labelled  #: marker files named by dictionary and id (runs over several dictionaries)
        self.directory = Path(directory)
        if self.directory.exists() and not self.directory.is_dir():
            raise ImarkerError(f"--out {self.directory} must be a folder for --format tum (one file per marker and bundle)")
        check_output_dir(self.directory, "--out")
        #: (camera_in, kind, key, tracked) -> its file
        self._files: dict[tuple[bool, str, str, bool], ResultFile] = {}
        self._taken: set[str] = set()
        self._last_q: dict[tuple[bool, str, str, bool], np.ndarray] = {}
        self.partial: list[Path] = []

    @property
    def paths(self) -> list[Path]:
        return sorted(f.path for f in self._files.values())

    def _name(self, prefix: str, kind: str, key: str, tracked: bool) -> str:
        base = prefix + _stem(kind, key) + ("_tracked" if tracked else "")
        name, n = f"{base}.txt", 1
        while name in self._taken:
            n += 1
            name = f"{base}-{n}.txt"
        if n > 1:
            log.warning("%s %r: %s.txt is taken by another %s in this run; writing %s", kind, key, base,
                        "marker or bundle", name)
        self._taken.add(name)
        return name

    def _file(self, target: tuple[bool, str, str, bool]) -> ResultFile:
        f = self._files.get(target)
        if f is None:
            prefix = "camera_in_" if target[0] else ""
            f = self._files[target] = ResultFile(self.directory / self._name(prefix, *target[1:]),
                                                 _tum_header(target[1] if target[0] else ""))
        return f

    def _line(self, target: tuple[bool, str, str, bool], t: float, pose: Pose) -> None:
        row = pose_row(pose)
        q = np.asarray(row[3:])
        last = self._last_q.get(target)
        if last is not None and float(q @ last) < 0:  # keep the quaternion sign continuous
            q = -q
        self._last_q[target] = q
        self._file(target).write(" ".join(f"{v:.9f}" for v in [t, *row[:3], *q]) + "\n")

    def write(self, result: FrameResult) -> None:
        t = float(result.timestamp)
        for kind, key, pose, tracked, _ in _targets(result, self.labelled):
            self._line((False, kind, key, False), t, pose)
            self._line((True, kind, key, False), t, camera_in_target(pose))
            if tracked is not None:
                self._line((False, kind, key, True), t, tracked)
                self._line((True, kind, key, True), t, camera_in_target(tracked))

    def close(self) -> None:
        """Give every file its final name (a clean end of the run)."""
        for f in self._files.values():
            f.commit()

    def abort(self) -> list[Path]:
        """Leave every final name as it was; returns the ``.partial`` files kept."""
        self.partial = [p for p in (f.abort() for f in self._files.values()) if p is not None]
        return self.partial

    def __enter__(self) -> "TumWriter":
        return self

    def __exit__(self, exc_type: Any, *_exc: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def _csv_text(rows: list[list[Any]]) -> str:
    buf = io.StringIO(newline="")
    csv.writer(buf).writerows(rows)
    return buf.getvalue()


#: the first line of a CSV result file
CSV_HEADER = _csv_text([CSV_COLUMNS])


class CsvWriter:
    """One CSV row per posed marker and bundle per frame (columns: :data:`CSV_COLUMNS`).

    ``stream`` is anything with ``write(str)``: a text file, ``sys.stdout`` or a
    :class:`imarker.fileio.ResultFile`; each frame's rows reach it in one call.
    """

    def __init__(self, stream: Any, header: bool = True, labelled: bool = False) -> None:
        self.labelled = labelled  #: the id column as ``<dictionary>:<id>`` (runs over several dictionaries)
        self._stream = stream
        if header:  # False when the stream already holds it (a ResultFile made with CSV_HEADER)
            self._emit([CSV_COLUMNS])

    def _emit(self, rows: list[list[Any]]) -> None:
        self._stream.write(_csv_text(rows))
        flush = getattr(self._stream, "flush", None)
        if flush is not None:
            flush()

    def write(self, result: FrameResult) -> None:
        rows = []
        for kind, key, pose, tracked, members in _targets(result, self.labelled):
            tr = pose_row(tracked) if tracked is not None else [""] * 7
            rows.append([int(result.index), f"{float(result.timestamp):.9f}", kind, key,
                         *(f"{v:.9f}" for v in pose_row(pose)), f"{pose.reprojection_error_px:.4f}",
                         f"{pose.ambiguity:.4f}", *(v if v == "" else f"{v:.9f}" for v in tr),
                         " ".join(str(m) for m in members)])
        if rows:
            self._emit(rows)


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

