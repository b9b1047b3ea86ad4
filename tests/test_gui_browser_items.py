"""Browser tests of what a GUI user meets first: inline errors that clear, readable detection
labels, mask views that are masks (and grey views that say so), an export that asks before it
overwrites, and the eyedropper's hint when the sampled region is a marker."""

from __future__ import annotations

import numpy as np

import test_gui_browser as base
from imarker.config import PipelineConfig, with_overrides
from imarker.drawing import label_layout
from imarker.types import Detection, Pose

# the fixtures and helpers of the GUI's browser tests
browser, gui, page, truth = base.browser, base.gui, base.page, base.truth
SIM, UV, _drag, last_meta, wait_frames = base.SIM, base.UV, base._drag, base.last_meta, base.wait_frames


def _pause(page):
    page.click("#pause")
    page.wait_for_function("window.imarker.stats.lastMeta.paused === true")


def _wait_drawn(page, view):
    """Wait until a view's canvas holds an image (it is sized when its first frame is drawn)."""
    page.wait_for_function(
        "(v) => { const c = document.querySelector(`.view.${v} canvas`); return c && c.width > 0 && c.height > 0; }",
        arg=view, timeout=15000,
    )


def _grey_levels(page, view):
    """The distinct red-channel values of a view's canvas (computed in the page), once the canvas
    holds an image (a frame is counted when it arrives; its views are drawn when decoded, a moment
    later: on a fresh install's first frames the canvas could still be 0 px wide)."""
    _wait_drawn(page, view)
    return page.evaluate(
        """(v) => { const c = document.querySelector(`.view.${v} canvas`);
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; const seen = new Set();
        for (let i = 0; i < d.length; i += 4) seen.add(d[i]); return [...seen].sort((a, b) => a - b); }""",
        view,
    )


def _dark_fraction(page, view, box, f):
    """Fraction of near-black pixels inside ``box`` (image px, scaled by ``f`` to canvas px)."""
    _wait_drawn(page, view)
    return page.evaluate(
        """([v, b]) => { const c = document.querySelector(`.view.${v} canvas`);
        const d = c.getContext('2d').getImageData(b[0], b[1], b[2] - b[0], b[3] - b[1]).data; let dark = 0;
        for (let i = 0; i < d.length; i += 4) if (Math.max(d[i], d[i + 1], d[i + 2]) < 60) dark++;
        return dark / (d.length / 4); }""",
        [view, [int(box[0] * f) + 1, int(box[1] * f) + 1, int(box[2] * f) - 1, int(box[3] * f) - 1]],
    )


def _label(page, view):
    return page.locator(f".view.{view} .label").inner_text()


def test_inline_error_is_cleared_by_an_accepted_edit_and_by_a_mode_switch(gui, page):
    srv = gui()
    page.goto(srv.url)
    wait_frames(page, 1)
    size = page.locator('[data-key="marker.size"]')
    err = size.locator(".err")

    def set_value(locator, text):  # exactly one change event (fill may fire its own as well)
        locator.evaluate("(e, v) => { e.value = v; e.dispatchEvent(new Event('change')); }", text)

    def refuse():
        set_value(size.locator("input"), "-1")
        page.wait_for_function("document.querySelector('[data-key=\"marker.size\"] .err').textContent.length > 0")
        assert "greater than 0" in err.inner_text() and "kept the previous value" in err.inner_text()
        assert size.locator("input").input_value() == "0.07"  # reverted to the accepted value

    refuse()
    blur = page.locator('[data-key="postprocess.blur_kernel"] input[type=number]')
    set_value(blur, "3")
    page.wait_for_function("window.imarker.state.flat['postprocess.blur_kernel'] === 3")
    assert err.inner_text() == ""
    refuse()
    page.select_option('[data-key="mode"] select', "thresholding")
    page.wait_for_function("window.imarker.state.flat['mode'] === 'thresholding'")
    assert err.inner_text() == ""


def test_detection_labels_are_readable_and_apart_at_display_size(gui, page):
    srv = gui()
    page.goto(srv.url)
    wait_frames(page, 3)
    meta = last_meta(page)
    assert len(meta["markers"]) >= 3
    shown = page.evaluate("document.querySelector('.view.detections canvas').getBoundingClientRect().width")
    scale = shown / meta["width"]
    dets = [Detection(m["id"], np.asarray(m["corners"], np.float32), m["dictionary"],
                      pose=None if m["pose"] is None else Pose(np.asarray(m["pose"]["rvec"]), np.asarray(m["pose"]["tvec"]),
                                                              m["pose"]["reprojection_error_px"], m["pose"]["ambiguity"]))
            for m in meta["markers"]]
    layout = label_layout(dets, (meta["height"], meta["width"]))
    rows = [(lab["origins"][1][1] - lab["origins"][0][1]) if len(lab["origins"]) > 1 else None for lab in layout]
    text_px = max(12, round(0.04 * min(meta["height"], meta["width"])))
    assert text_px * scale >= 9, (text_px, scale)  # at least 9 CSS px of text on screen
    assert all(r is None or r >= text_px for r in rows)
    boxes = [lab["box"] for lab in layout]
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert not (a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]), (a, b)
    # the streamed detections view carries the labels: dark boxes where the layout puts them
    f = page.evaluate("document.querySelector('.view.detections canvas').width") / meta["width"]
    for box in boxes:
        assert _dark_fraction(page, "detections", box, f) > 0.4, box


def test_reveal_mask_view_is_binary_and_grey_views_are_labelled_grey(gui, page):
    # whole-frame searches: a tracked frame's views hold only what it searched (blank where markers
    # were re-identified without a reveal)
    srv = gui(cfg=with_overrides(PipelineConfig(), {"stream.tracking": "off"}))
    page.goto(srv.url)
    wait_frames(page, 2)
    assert _label(page, "revealed") == "reveal mask"
    assert _grey_levels(page, "revealed") == [0, 255]
    srv2 = gui(UV, with_overrides(PipelineConfig(), {"mode": "thresholding", "stream.tracking": "off"}))
    page.goto(srv2.url)
    wait_frames(page, 2)
    assert _label(page, "revealed") == "revealed (grey)" and _label(page, "detector_input") == "detector input (grey)"
    assert len(_grey_levels(page, "revealed")) > 16


def test_export_asks_before_overwriting_an_existing_file(gui, page):
    srv = gui()
    page.goto(srv.url)
    wait_frames(page, 1)
    answers = iter([("prompt", "dup"), ("prompt", "dup"), ("confirm", False), ("prompt", "dup"), ("confirm", True)])
    seen = []

    def on_dialog(d):
        kind, answer = next(answers)
        seen.append((d.type, d.message))
        assert d.type == kind
        d.accept(answer) if kind == "prompt" else (d.accept() if answer else d.dismiss())

    page.on("dialog", on_dialog)
    page.click("#export")
    page.wait_for_function("document.querySelector('#message').textContent.startsWith('exported dup.yaml')")
    path = srv.out_dir / "dup.yaml"
    first = path.read_text()
    page.evaluate("window.imarker.setParams({'postprocess.close_kernel': 5})")
    page.wait_for_function("window.imarker.state.flat['postprocess.close_kernel'] === 5")
    page.click("#export")
    page.wait_for_function("document.querySelector('#message').textContent.startsWith('not exported')")
    assert "already exists" in seen[2][1] and path.read_text() == first
    page.click("#export")
    page.wait_for_function("document.querySelector('#message').textContent.startsWith('exported dup.yaml')")
    assert path.read_text() != first and "close_kernel: 5" in path.read_text()
    assert [k for k, _ in seen] == ["prompt", "prompt", "confirm", "prompt", "confirm"]


def test_eyedropper_hints_when_the_region_is_the_markers_cells(gui, page, truth):
    srv = gui()
    page.goto(srv.url)
    wait_frames(page, 3)
    _pause(page)
    page.select_option("#tool", "eyedropper")
    c = truth[10]
    _drag(page, "raw", c[:, 0].min() + 8, c[:, 1].min() + 8, c[:, 0].max() - 8, c[:, 1].max() - 8)
    page.wait_for_function("document.querySelector('#message').textContent.includes('hint')")
    assert "marker 10's cells" in page.inner_text("#message") and "board" in page.inner_text("#message")
    a, b = truth[10], truth[11]
    _drag(page, "raw", a[:, 0].max() + 6, a[:, 1].min() + 4, b[:, 0].min() - 6, a[:, 1].max() - 4)  # the board
    page.wait_for_function("!document.querySelector('#message').textContent.includes('hint')")
    assert page.inner_text("#message").startswith("eyedropper: HSV")
