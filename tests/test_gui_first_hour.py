"""Browser tests of the GUI's first hour (issue 25): recognition knobs split into basic and advanced,
reset to defaults, out-of-range values refused (not clamped), the camera model of sim poses named,
and table rows in id order."""

from __future__ import annotations

import test_gui_browser as base
from imarker.config import PipelineConfig, with_overrides
from imarker.gui.controls import control_specs

# the fixtures and helpers of the GUI's browser tests
browser, gui, page = base.browser, base.gui, base.page
SIM, UV, last_meta, wait_frames, wait_state = base.SIM, base.UV, base.last_meta, base.wait_frames, base.wait_state


def _set_value(locator, text):  # exactly one change event
    locator.evaluate("(e, v) => { e.value = v; e.dispatchEvent(new Event('change')); }", text)


def test_advanced_recognition_knobs_are_folded_away_until_asked_for(gui, page):
    srv = gui()
    page.goto(srv.url)
    wait_frames(page, 1)
    specs = [s for s in control_specs() if s["section"] == "recognition"]
    basic = [s["key"] for s in specs if s["level"] == "basic"]
    advanced = [s["key"] for s in specs if s["level"] == "advanced"]
    assert len(basic) <= 8 and len(advanced) >= 20
    for key in basic:
        assert page.locator(f'[data-key="{key}"]').is_visible(), key
    for key in advanced:
        assert not page.locator(f'[data-key="{key}"]').is_visible(), key
    box = page.locator('[data-advanced="recognition"]')
    assert box.locator("summary").inner_text() == f"advanced ({len(advanced)})"
    box.locator("summary").click()
    for key in advanced:
        assert page.locator(f'[data-key="{key}"]').is_visible(), key


def test_reset_puts_the_defaults_back_and_keeps_the_mode(gui, page):
    srv = gui(UV, with_overrides(PipelineConfig(), {"mode": "thresholding", "recognition.edge_points": 9}))
    page.goto(srv.url)
    wait_frames(page, 1)
    _set_value(page.locator('[data-key="postprocess.blur_kernel"] input[type=number]'), "3")
    wait_state(page, "postprocess.blur_kernel", 3)
    # one section: recognition's edge_points back to its default, the blur kept
    page.locator('[data-section="recognition"] button.reset').click()
    wait_state(page, "recognition.edge_points", PipelineConfig().recognition.edge_points)
    assert srv.session.config.postprocess.blur_kernel == 3
    assert "reset recognition to the defaults (1 value changed)" in page.inner_text("#message")
    # everything: the blur too; the mode stays
    page.click("#reset")
    wait_state(page, "postprocess.blur_kernel", 0)
    assert srv.session.config.mode.value == "thresholding"
    assert page.locator('[data-key="postprocess.blur_kernel"] input[type=number]').input_value() == "0"


def test_out_of_range_values_are_refused_not_clamped(gui, page):
    srv = gui(UV, with_overrides(PipelineConfig(), {"mode": "thresholding"}))
    page.goto(srv.url)
    wait_frames(page, 1)
    row = page.locator('[data-key="postprocess.threshold_value"]')
    _set_value(row.locator("input[type=number]"), "300")
    page.wait_for_function("document.querySelector('[data-key=\"postprocess.threshold_value\"] .err').textContent.length > 0")
    assert "less than or equal to 255" in row.locator(".err").inner_text()
    assert srv.session.config.postprocess.threshold_value == 40  # not 255
    assert row.locator("input[type=number]").input_value() == "40"
    rng = page.locator('[data-key="reveal.thresholding.range"]')
    rng.locator("input[type=checkbox]").check()
    wait_state(page, "reveal.thresholding.range", [0, 255])
    _set_value(rng.locator("input[type=number]").nth(1), "300")
    page.wait_for_function("document.querySelector('[data-key=\"reveal.thresholding.range\"] .err').textContent.length > 0")
    assert "<= 255, got 0,300" in rng.locator(".err").inner_text()
    assert srv.session.config.reveal.thresholding.range == (0, 255)


def test_camera_names_the_simulators_model_while_sim_poses_are_shown(gui, page):
    srv = gui()
    page.goto(srv.url)
    wait_frames(page, 2)
    assert any(m.get("pose") for m in last_meta(page)["markers"])  # poses from the simulator's camera
    shown = page.locator('[data-key="camera"] input').input_value()
    assert shown != "(none)" and "source's own" in shown and "640x480" in shown


def test_detection_rows_are_in_id_order_on_every_frame(gui, page):
    srv = gui()
    page.goto(srv.url)
    for _ in range(4):
        wait_frames(page, 1)
        ids = [int(t.split()[0]) for t in page.locator("#detections tbody tr td:first-child").all_inner_texts()]
        assert len(ids) >= 3 and ids == sorted(ids), ids
    assert srv.session.current()["markers"] == sorted(srv.session.current()["markers"], key=lambda m: m["id"])
