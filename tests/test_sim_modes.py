"""Every reveal mode of the core decodes the right ids on matching simulated scenes, across a
sweep of poses, and fails for the right reasons. These tests use the pipeline on the simulator
(the simulator itself never imports the pipeline)."""

from __future__ import annotations

import pytest

from imarker.config import PipelineConfig, with_overrides
from imarker.pipeline import Pipeline
from imarker.sim import make_scene
from imarker.sim.source import SimSource

CASES = [
    ("static", "visible", "masking"),
    ("printed", "visible", "printed"),
    ("static", "uv", "thresholding"),
    ("static", "ir", "thresholding"),
    ("dynamic", "visible", "temporal"),
    ("dual", "visible", "spatial"),
]


def decoded(scene, mode: str, frames: int = 3, view_unpolarized: bool = False, **overrides):
    src = SimSource(scene, frames=frames, seed=1)
    pipe = Pipeline(with_overrides(PipelineConfig(), {"mode": mode, **overrides}), intrinsics=src.intrinsics)
    out = []
    for f in src:
        if view_unpolarized:
            from imarker.sim import render_frame

            f.image = render_frame(scene, rng=1, index=f.index, view="unpolarized")[0]
        r = pipe.process(f)
        if not r.skipped:
            out.append(sorted(d.id for d in r.detections))
    return out


@pytest.mark.parametrize("setup,variant,mode", CASES)
@pytest.mark.parametrize("angle,roll,distance", [(0, 0, 0.5), (40, 20, 0.6), (60, -35, 0.5)])
def test_mode_decodes_the_true_ids_across_poses(setup, variant, mode, angle, roll, distance):
    # the ideal marker and camera (realism="clean"): the geometry sweep; the calibrated scenes,
    # where masking and UV thresholding lose markers, are measured in
    # test_calibrated_scenes_decode_where_the_pipeline_holds and docs/results.md
    sc = make_scene(setup, variant, width=640, height=480, angle=angle, roll=roll, distance=distance, markers=1,
                    realism="clean")
    truth = sorted(m.id for m in sc.markers)
    results = decoded(sc, mode)
    assert results, "every frame was skipped"
    hits = sum(r == truth for r in results)
    assert hits >= len(results) - 1, results


def test_several_markers_decode_in_the_default_sim_scene():
    sc = make_scene(width=640, height=480, markers=4, distance=0.55)
    results = decoded(sc, "masking", frames=2)
    truth = {m.id for m in sc.markers}
    assert all(set(r) <= truth and len(set(r)) >= 3 for r in results), results
    assert set().union(*map(set, results)) == truth


@pytest.mark.parametrize("mode", ["printed", "masking"])
def test_unpolarized_view_of_a_camouflaged_marker_decodes_nothing(mode):
    sc = make_scene("static", "visible", width=640, height=480, markers=1, distance=0.5)
    results = decoded(sc, mode, frames=2, view_unpolarized=True)
    assert all(r == [] for r in results), results


def test_dual_scene_without_the_second_view_decodes_nothing_in_printed_mode():
    # the transmitted view alone (CSR passes, board passes): the marker is camouflaged
    sc = make_scene("dual", "visible", width=640, height=480, markers=1, distance=0.5)
    # with OpenCV's contour search and the escalation of its quads: nothing. (The coarse negative
    # search and the own quad search find the faint outline the calibrated renderer leaves: the
    # true id, never another.)
    results = decoded(sc, "printed", frames=1, **{"recognition.escalation.coarse_factor": 0, "recognition.candidates": "opencv"})
    assert results == [[]], results
    truth = {m.id for m in sc.markers}
    assert set(decoded(sc, "printed", frames=1)[0]) <= truth


@pytest.mark.parametrize(
    "setup,variant,mode,angle,distance",
    [
        ("printed", "visible", "printed", 60, 0.5),
        ("static", "ir", "thresholding", 60, 0.5),
        ("dual", "visible", "spatial", 60, 0.5),
        ("dynamic", "visible", "temporal", 40, 0.6),
        ("static", "visible", "masking", 0, 0.5),
        ("static", "uv", "thresholding", 0, 0.3),
    ],
)
def test_calibrated_scenes_decode_where_the_pipeline_holds(setup, variant, mode, angle, distance):
    # measured on the calibrated simulator (640x480, 3 frames): these decode; masking at 40-60 deg
    # and UV thresholding of a 65 px marker at 0.5 m do not (docs/results.md, "Modes on calibrated scenes")
    sc = make_scene(setup, variant, width=640, height=480, angle=angle, distance=distance, markers=1)
    results = decoded(sc, mode, frames=3)
    assert results and sum(r == [sc.markers[0].id] for r in results) >= len(results) - 1, results


def test_uv_thresholding_decodes_12_of_12_frames_of_the_calibrated_sweep():
    # the calibrated UV scene at the sweep's poses and at 0.3 m, 3 frames each
    ok = tot = 0
    for angle, roll, distance in [(0, 0, 0.5), (40, 20, 0.6), (60, -35, 0.5), (0, 0, 0.3)]:
        sc = make_scene("static", "uv", width=640, height=480, angle=angle, roll=roll, distance=distance, markers=1)
        results = decoded(sc, "thresholding", frames=3)
        tot += len(results)
        ok += sum(r == [sc.markers[0].id] for r in results)
    assert (ok, tot) == (12, 12)
