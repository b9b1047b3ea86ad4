"""Evaluation harness: the quick (CI) variant of every experiment, checked for sane numbers."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from imarker.cli.main import main
from imarker.evaluation.experiments import Condition, RangeJob, corner_radial_bias, range_search, run_named, score_condition
from imarker.evaluation.report import markdown_table, write_csv, write_report
from imarker.types import ImarkerError


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    results = {r.name: r for r in run_named("all", quick=True, seed=0)}
    path = write_report(list(results.values()), out)
    return results, out, path


def _rows(results, name, table):
    return results[name].tables[table]


def test_quick_report_has_every_table_and_plot(quick):
    results, out, path = quick
    text = path.read_text()
    for name in ("pose-vs-angle", "range-vs-angle", "low-light", "profile"):
        assert (out / f"{name}.png").stat().st_size > 1000
        assert f"]({name}.png)" in text
    assert "The paper's numbers" in text and "Ours (simulated)" in text
    with open(out / "low-light-low_light.csv") as fh:
        assert len(list(csv.DictReader(fh))) == 4  # 2 levels x 2 markers, still camera


def test_pose_errors_are_bounded_wherever_a_marker_is_detected(quick):
    # the paper's claims "pose error grows from 0 to 75 deg" and "iMarker within a few percent
    # of printed" do not hold on the calibrated simulator: docs/results.md (1) gives the measured
    # reasons (sub-mm errors set by the residual corner bias, printed edges encoded with gamma 2.2
    # against recognition's edge_gamma 1.6; no shared mocap term), so no test claims them
    results, _, _ = quick
    rows = _rows(results, "pose-vs-angle", "pose")
    assert {r["angle_deg"]: r for r in rows if r["marker"] == "printed"}[0]["detection_rate"] == 1.0
    for r in rows:
        if r["detection_rate"] > 0:
            assert 0 <= r["translation_error_mm"] < 50 and r["corner_rmse_px"] < 3
            assert abs(r["corner_bias_px"]) <= r["corner_rmse_px"] + 1e-9


def test_corner_radial_bias_is_negative_for_a_shrunken_marker():
    truth = np.array([[10.0, 10.0], [50.0, 10.0], [50.0, 50.0], [10.0, 50.0]])
    shrunk = truth + np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]]) * 0.5
    assert corner_radial_bias(shrunk, truth) == pytest.approx(-0.5 * np.sqrt(2))
    assert corner_radial_bias(truth + 3.0, truth) == pytest.approx(0.0, abs=1e-12)  # a shift is no bias


def test_printed_range_is_not_below_imarker_range_at_equal_size(quick):
    # the paper: printed always farther. With the own quad search the static iMarker reaches the
    # printed marker's range in the quick protocol (both limited by pixels; docs/results.md)
    results, _, _ = quick
    rng = {(r["marker"], r["angle_deg"]): r["max_range_m"] for r in _rows(results, "range-vs-angle", "range")}
    for a in (0, 60):
        assert rng[("printed-7cm", a)] >= rng[("imarker-static-7cm", a)]
        assert rng[("printed-7cm", a)] >= rng[("printed-6cm", a)]
    assert rng[("printed-7cm", 0)] > rng[("printed-7cm", 60)]


def test_printed_detection_falls_with_lux(quick):
    # the paper's protocol (still camera); the simulated RGB camera loses the printed marker only
    # below 1 lux, the paper's below 10 lux (docs/results.md: the measured gap)
    results, _, _ = quick
    rows = {(r["marker"], r["lux"]): r for r in _rows(results, "low-light", "low_light")}
    assert all(r["protocol"] == "still" for r in rows.values())
    assert rows[("printed", 0.5)]["detection_rate"] < rows[("printed", 15.0)]["detection_rate"]
    assert rows[("printed", 15.0)]["detection_rate"] == 1.0


def test_ir_imarker_detected_at_every_lux_level(quick):
    results, _, _ = quick
    rows = {(r["marker"], r["lux"]): r for r in _rows(results, "low-light", "low_light")}
    assert rows[("imarker-ir", 15.0)]["detection_rate"] > 0.9 and rows[("imarker-ir", 0.5)]["detection_rate"] > 0.9
    for r in rows.values():
        assert r["detection_low"] <= r["detection_rate"] <= r["detection_high"]


def test_profile_reports_five_stages_per_variant(quick):
    results, _, _ = quick
    rows = _rows(results, "profile", "profile")
    assert [r["variant"] for r in rows] == ["UV static", "visible static", "visible dynamic", "dual"]
    for r in rows:
        assert r["frames"] >= 3 and r["acquisition_median_ms"] > 0
        assert r["total_median_ms"] >= r["recognition_median_ms"]
        assert r["total_p95_ms"] >= r["total_median_ms"]


def test_score_condition_rows_carry_labels_and_errors():
    rows = score_condition(Condition("printed", {"width": 320, "height": 240, "distance": 0.4, "size": 0.07}, 2, 1, {"tag": "x"}))
    assert len(rows) == 2 and all(r["tag"] == "x" and r["detected"] for r in rows)
    assert all(r["translation_error_mm"] < 20 for r in rows)


def test_range_search_brackets_the_limit():
    r = range_search(RangeJob("printed", 0.07, 0.0, 2, 0, 0.15, {"width": 320, "height": 240}))
    assert 0 < r["range_low_m"] < r["range_high_m"] <= r["range_low_m"] * 1.15 + 1e-9


def test_unknown_experiment_and_bad_sizes_are_errors():
    with pytest.raises(ImarkerError, match="unknown experiment 'nope'"):
        run_named("nope")
    with pytest.raises(ImarkerError, match="frames must be >= 1"):
        run_named("pose-vs-angle", frames=-1)
    with pytest.raises(ImarkerError, match="at least one experiment"):
        write_report([], "unused")


def test_markdown_and_csv_writers(tmp_path):
    rows = [{"a": 1, "b": 0.12345}, {"a": 2, "b": float("nan")}]
    md = markdown_table(rows, [("a", "A", "d"), ("b", "B", ".2f")])
    assert "| A | B |" in md and "| 1 | 0.12 |" in md and "n/a" in md
    assert markdown_table([]) == "_(no rows)_\n"
    write_csv(rows + [{"c": "x"}], tmp_path / "t.csv")
    assert (tmp_path / "t.csv").read_text().splitlines()[0] == "a,b,c"


def test_cli_evaluate_quick_single_experiment(tmp_path, capsys):
    rc = main(["evaluate", "low-light", "--quick", "--frames", "2", "--out", str(tmp_path)])
    assert rc == 0 and "wrote" in capsys.readouterr().out
    assert (tmp_path / "low-light.png").is_file() and (tmp_path / "report.md").is_file()


def test_cli_evaluate_without_experiment_prints_help(capsys):
    assert main(["evaluate"]) == 2
    assert "evaluate needs an EXPERIMENT" in capsys.readouterr().err
