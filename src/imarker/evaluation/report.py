"""Reports: Markdown with tables, CSV per table, matplotlib PNG plots (Agg backend).

An :class:`ExperimentResult` holds named tables (lists of flat dicts); a plotter per experiment
(the :data:`PLOTTERS` table) draws its figure. :func:`write_report` writes one Markdown file for
one or several experiments, with the paper's published numbers beside ours.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from ..fileio import atomic_write, write_bytes, write_text
from ..types import ImarkerError

__all__ = [
    "ExperimentResult",
    "markdown_table",
    "write_csv",
    "write_report",
    "write_recorded_report",
    "PLOTTERS",
]


@dataclass
class ExperimentResult:
    """One experiment's output.

    ``tables`` maps a table name to rows (flat dicts, same keys); ``paper`` holds the paper's
    published numbers (their hardware, their data) as rows; ``columns`` optionally orders and
    formats a table's columns for the Markdown report (``{table: [(key, header, fmt), ...]}``).
    """

    name: str
    title: str
    description: str
    tables: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    paper: list[dict[str, Any]] = field(default_factory=list)
    paper_note: str = ""
    columns: dict[str, list[tuple[str, str, str]]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    params: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0


def _fmt(value: Any, fmt: str = "") -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        if math.isnan(value):
            return "n/a"
        return format(value, fmt or ".3g")
    return str(value)


def markdown_table(rows: Sequence[dict[str, Any]], columns: Sequence[tuple[str, str, str]] | None = None) -> str:
    """A GitHub Markdown table; ``columns`` = ``[(key, header, format spec), ...]`` (default: all keys)."""
    if not rows:
        return "_(no rows)_\n"
    cols = list(columns) if columns else [(k, k, "") for k in rows[0]]
    head = "| " + " | ".join(h for _, h, _ in cols) + " |"
    sep = "| " + " | ".join("---" for _ in cols) + " |"
    body = ["| " + " | ".join(_fmt(r.get(k), f) for k, _, f in cols) + " |" for r in rows]
    return "\n".join([head, sep, *body]) + "\n"


def write_csv(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Write rows (flat dicts) as CSV; the header is the union of keys in first-seen order."""
    path = Path(path)
    keys: list[str] = []
    for r in rows:
        keys.extend(k for k in r if k not in keys)
    with atomic_write(path, "w") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    return path


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise ImarkerError("plots need matplotlib; install with pip install 'imarker[eval]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _by(rows: list[dict[str, Any]], key: str) -> dict[Any, list[dict[str, Any]]]:
    out: dict[Any, list[dict[str, Any]]] = {}
    for r in rows:
        out.setdefault(r[key], []).append(r)
    return out


def plot_pose(res: ExperimentResult, path: Path) -> None:
    plt = _pyplot()
    rows = res.tables["pose"]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for (key, label), ax in zip(
        [("translation_error_mm", "translation error (mm)"), ("rotation_error_deg", "rotation error (deg)"),
         ("corner_rmse_px", "corner RMSE (px)")],
        axes,
    ):
        for marker, rs in _by(rows, "marker").items():
            rs = sorted(rs, key=lambda r: r["angle_deg"])
            ax.plot([r["angle_deg"] for r in rs], [r[key] for r in rs], marker="o", label=marker)
        ax.set_xlabel("viewing angle (deg)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Pose error vs viewing angle (ours, simulated; median over frames)")
    _save(plt, fig, path)


def _save(plt, fig, path: Path) -> None:
    import io

    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, dpi=90, format=Path(path).suffix.lstrip(".") or "png")
    plt.close(fig)
    write_bytes(path, buf.getvalue())


def plot_range(res: ExperimentResult, path: Path) -> None:
    plt = _pyplot()
    rows = res.tables["range"]
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for marker, rs in _by(rows, "marker").items():
        rs = sorted(rs, key=lambda r: r["angle_deg"])
        x = [r["angle_deg"] for r in rs]
        ax.plot(x, [r["max_range_m"] for r in rs], marker="o", label=marker)
        ax.fill_between(x, [r["range_low_m"] for r in rs], [r["range_high_m"] for r in rs], alpha=0.2)
    ax.set_xlabel("viewing angle (deg)")
    ax.set_ylabel("max detection range (m), >= 90 % detected")
    ax.set_title("Maximum detection range (ours, simulated)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(plt, fig, path)


def plot_low_light(res: ExperimentResult, path: Path) -> None:
    plt = _pyplot()
    rows = res.tables["low_light"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(f"{r['marker']} ({r.get('protocol', 'still')})", []).append(r)
    levels = sorted({r["lux"] for r in rows}, reverse=True)
    width = 0.8 / max(1, len(groups))
    for (key, label), ax in zip([("detection", "detection rate"), ("false_positive", "false-positive rate")], axes):
        for g, (marker, rs) in enumerate(groups.items()):
            by_lux = {r["lux"]: r for r in rs}
            xs = [i + (g - (len(groups) - 1) / 2) * width for i in range(len(levels))]
            vals = [by_lux[lv][f"{key}_rate"] for lv in levels]
            err = [
                [v - by_lux[lv][f"{key}_low"] for v, lv in zip(vals, levels)],
                [by_lux[lv][f"{key}_high"] - v for v, lv in zip(vals, levels)],
            ]
            ax.bar(xs, vals, width, yerr=err, capsize=3, label=marker)
        ax.set_xticks(range(len(levels)))
        ax.set_xticklabels([f"{lv:g} lux" for lv in levels])
        ax.set_ylim(0, 1.05)
        ax.set_ylabel(f"{label} (95 % Wilson CI)")
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend(fontsize=8)
    fig.suptitle("Low light (ours, simulated)")
    _save(plt, fig, path)


def plot_profile(res: ExperimentResult, path: Path) -> None:
    from ..types import STAGES

    plt = _pyplot()
    rows = res.tables["profile"]
    fig, ax = plt.subplots(figsize=(7, 4))
    names = [r["variant"] for r in rows]
    bottom = [0.0] * len(rows)
    for stage in STAGES:
        vals = [r[f"{stage}_median_ms"] for r in rows]
        ax.bar(names, vals, bottom=bottom, label=stage)
        bottom = [b + v for b, v in zip(bottom, vals)]
    ax.set_ylabel("median ms per frame")
    ax.set_title("Stage timings (ours, 1024x768, single thread)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    _save(plt, fig, path)


#: experiment name -> plotter(result, png path)
PLOTTERS: dict[str, Callable[[ExperimentResult, Path], None]] = {
    "pose-vs-angle": plot_pose,
    "range-vs-angle": plot_range,
    "low-light": plot_low_light,
    "profile": plot_profile,
}


def _section(res: ExperimentResult, out: Path, images: str) -> list[str]:
    lines = [f"## {res.title}", "", res.description, ""]
    if res.params:
        lines += ["Parameters: " + ", ".join(f"`{k}={v}`" for k, v in res.params.items()) + f"; run time {res.seconds:.0f} s.", ""]
    for tname, rows in res.tables.items():
        write_csv(rows, out / f"{res.name}-{tname}.csv")
        lines += [f"**Ours (simulated)**: `{res.name}-{tname}.csv`", "", markdown_table(rows, res.columns.get(tname))]
    plotter = PLOTTERS.get(res.name)
    if plotter is not None:
        png = f"{res.name}.png"
        plotter(res, out / png)
        lines += [f"![{res.title}]({images}{png})", ""]
    if res.paper:
        lines += ["**The paper's numbers** (their hardware and recorded data, not ours):", "", markdown_table(res.paper)]
        if res.paper_note:
            lines += [res.paper_note, ""]
    for note in res.notes:
        lines += [f"- {note}"]
    if res.notes:
        lines.append("")
    return lines


def write_report(results: ExperimentResult | Sequence[ExperimentResult], out: str | Path, images: str = "") -> Path:
    """Write ``report.md`` plus one CSV per table and one PNG per experiment into ``out``.

    ``images`` is a prefix for image links (e.g. ``"results/"`` when the Markdown lives one
    folder above the PNGs). Returns the Markdown path.
    """
    if isinstance(results, ExperimentResult):
        results = [results]
    if not results:
        raise ImarkerError("write_report needs at least one experiment result")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    lines = [
        "# imarker evaluation report",
        "",
        "Numbers labelled **ours** come from this implementation on simulated scenes that follow the paper's "
        "protocol (`imarker.sim`); numbers labelled **the paper's** are the published ones, measured on the "
        "authors' hardware and recordings. They are side by side for orientation, not as a like-for-like match.",
        "",
    ]
    for res in results:
        lines += _section(res, out, images)
    path = out / "report.md"
    write_text(path, "\n".join(lines))
    return path


def write_recorded_report(ev, out: str | Path, title: str = "Recorded evaluation") -> Path:
    """``report.md``, ``frames.csv`` (per frame) and ``summary.json`` of a recorded evaluation."""
    import json

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(ev.rows, out / "frames.csv")
    write_text(out / "summary.json", json.dumps(ev.summary, indent=2, default=float) + "\n")
    s = ev.summary
    rows = [
        {"metric": "detection rate", **{k: s["detection_rate"][k] for k in ("rate", "low", "high", "k", "n")}},
        {"metric": "false-positive rate", **{k: s["false_positive_rate"][k] for k in ("rate", "low", "high", "k", "n")}},
    ]
    err = [{"metric": name, **{k: s[name][k] for k in ("n", "median", "mean", "p95", "max")}}
           for name in ("translation_error_mm", "rotation_error_deg", "corner_rmse_px")]
    text = [f"# {title}", "", f"{s['frames']} frames, {s['with_truth']} with ground truth.", "",
            markdown_table(rows), "", markdown_table(err), ""]
    path = out / "report.md"
    write_text(path, "\n".join(text))
    return path
