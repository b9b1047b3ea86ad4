"""Browser tests of the live GUI: headless Debian Chromium driven by Playwright (no downloaded browser)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from imarker.cli.common import open_sources
from imarker.cli.main import main
from imarker.config import PipelineConfig, with_overrides
from imarker.sources import open_source

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--headless", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]
SIM = "sim:width=640,height=480,frames=2"
UV = "sim:variant=uv,width=640,height=480,frames=2"

playwright_api = pytest.importorskip("playwright.sync_api")


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists():
        pytest.fail("headless tests need Debian's chromium: apt-get install -y chromium chromium-driver")
    pw = playwright_api.sync_playwright().start()
    b = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
    yield b
    b.close()
    pw.stop()


@pytest.fixture
def gui(tmp_path):
    from imarker.gui.server import GuiServer
    from imarker.gui.worker import LiveSession

    servers = []

    def start(source=SIM, cfg=None, paused=False):
        session = LiveSession(lambda mode: open_sources([source], mode), cfg or PipelineConfig(), max_fps=15, paused=paused)
        srv = GuiServer(session, port=0, out_dir=tmp_path / "out").start()
        servers.append(srv)
        return srv

    yield start
    for s in servers:
        s.stop()


@pytest.fixture
def page(browser):
    p = browser.new_page(viewport={"width": 1400, "height": 900})
    errors = []
    p.on("pageerror", lambda e: errors.append(str(e)))
    yield p
    p.close()
    assert not errors, errors


@pytest.fixture(scope="module")
def truth():
    with open_source(SIM) as src:
        frame = next(iter(src))
    return {m.id: np.asarray(m.corners) for m in frame.meta["truth"].markers}


def wait_frames(page, n=2, timeout=30000):
    start = page.evaluate("window.imarker ? window.imarker.stats.frames : 0")
    page.wait_for_function(f"window.imarker && window.imarker.stats.frames >= {start + n}", timeout=timeout)


def seq_now(page):
    return page.evaluate("window.imarker.stats.lastSeq")


def wait_new_frame(page, seq, timeout=15000):
    page.wait_for_function(f"window.imarker.stats.lastSeq > {seq}", timeout=timeout)


def wait_state(page, key, value, timeout=15000):
    """Wait until the page holds the server's answer to an edit: the re-rendered frame of a paused
    source can arrive over the websocket before the HTTP reply that carries the new state."""
    expected = json.dumps(value, separators=(",", ":"))
    page.wait_for_function("([k, v]) => JSON.stringify(window.imarker.state.flat[k]) === v", arg=[key, expected], timeout=timeout)


def view_mean(page, view):
    return page.evaluate(
        """(v) => { const c = document.querySelector(`.view.${v} canvas`);
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let s = 0;
        for (let i = 0; i < d.length; i += 4) s += d[i]; return s / (d.length / 4); }""",
        view,
    )


def last_meta(page):
    return page.evaluate("window.imarker.stats.lastMeta")


def test_page_loads_and_frames_arrive(gui, page):
    srv = gui()
    page.goto(srv.url)
    wait_frames(page, 3)
    sizes = page.evaluate(
        "[...document.querySelectorAll('.view canvas')].map(c => [c.dataset.view, c.width, c.height, c.getBoundingClientRect().width])"
    )
    assert [s[0] for s in sizes] == ["raw", "revealed", "detector_input", "detections"]
    for _, w, h, shown in sizes:  # encoded at the displayed size (never above the frame's), 4:3 kept
        assert w <= 640 and abs(w - min(640, shown)) <= 3 and abs(h - w * 3 / 4) <= 1
    assert (last_meta(page)["width"], last_meta(page)["height"]) == (640, 480)
    assert page.locator("#detections tbody tr").count() >= 3  # the default green range finds 3-4 of the 4
    assert page.locator('[data-section="reveal.masking"]').is_visible()
    assert not page.locator('[data-section="reveal.thresholding"]').is_visible()
    assert page.locator('[data-key="postprocess.threshold_value"] input[type=range]').count() == 1
    meta = last_meta(page)
    assert meta["timings_ms"]["total"] > 0 and meta["fps"] >= 0
    assert page.locator("#stats").inner_text().count("ms") >= 1


def test_moving_the_threshold_control_changes_the_next_mask(gui, page):
    # whole-frame searches: a tracked frame's mask view holds only the windows it searched
    srv = gui(UV, with_overrides(PipelineConfig(), {"mode": "thresholding", "stream.tracking": "off"}))
    page.goto(srv.url)
    wait_frames(page, 2)
    page.click("#pause")
    page.wait_for_function("window.imarker.stats.lastMeta.paused === true")
    row = page.locator('[data-key="reveal.thresholding.range"]')
    seq = seq_now(page)
    row.locator("input[type=checkbox]").check()  # fixed range 0..255
    wait_state(page, "reveal.thresholding.range", [0, 255])
    wait_new_frame(page, seq)
    before = view_mean(page, "revealed")
    seq = seq_now(page)
    row.locator("input[type=number]").nth(1).fill("90")
    row.locator("input[type=number]").nth(1).dispatch_event("change")
    wait_state(page, "reveal.thresholding.range", [0, 90])
    wait_new_frame(page, seq)
    after = view_mean(page, "revealed")
    assert abs(after - before) > 20, (before, after)


def _drag(page, view, x0, y0, x1, y1):
    box = page.locator(f".view.{view} canvas").bounding_box()
    sx = box["width"] / last_meta(page)["width"]
    page.mouse.move(box["x"] + x0 * sx, box["y"] + y0 * sx)
    page.mouse.down()
    page.mouse.move(box["x"] + (x0 + x1) / 2 * sx, box["y"] + (y0 + y1) / 2 * sx)
    page.mouse.move(box["x"] + x1 * sx, box["y"] + y1 * sx)
    page.mouse.up()


def _board_box(truth):
    """A box on the board between markers 10 and 11 (no CSR cells)."""
    a, b = truth[10], truth[11]
    return a[:, 0].max() + 6, a[:, 1].min() + 4, b[:, 0].min() - 6, a[:, 1].max() - 4


def _camouflaged_until_eyedropper(gui, page, truth):
    # wrong colour: nothing decodes (OpenCV's search of the mask alone; the own quad search would
    # find the markers in the V channel without the mask)
    srv = gui(SIM, with_overrides(PipelineConfig(), {"reveal.masking.color": "red", "recognition.candidates": "opencv"}))
    page.goto(srv.url)
    wait_frames(page, 3)
    assert last_meta(page)["markers"] == []
    page.click("#pause")
    page.wait_for_function("window.imarker.stats.lastMeta.paused === true")
    _drag(page, "raw", *_board_box(truth))
    try:
        page.wait_for_function("window.imarker.stats.lastMeta.markers.length === 4", timeout=15000)
    except Exception:
        raise AssertionError((page.inner_text("#message"), page.evaluate("window.imarker.state.flat"), _board_box(truth), last_meta(page)))
    return srv


def test_eyedropper_box_makes_a_camouflaged_marker_decode(gui, page, truth):
    _camouflaged_until_eyedropper(gui, page, truth)
    meta = last_meta(page)
    assert {m["id"] for m in meta["markers"]} == {10, 11, 12, 13}
    for m in meta["markers"]:
        assert np.max(np.abs(np.asarray(m["corners"]) - truth[m["id"]])) < 1.5
    lower = page.evaluate("window.imarker.state.flat['reveal.masking.hsv_lower']")
    assert 60 <= lower[0] <= 100  # the teal board in OpenCV's 0-179 hue scale
    assert "eyedropper" in page.inner_text("#message")


def test_exported_settings_reproduce_the_detections_in_detect(gui, page, truth, capsys):
    srv = _camouflaged_until_eyedropper(gui, page, truth)
    meta = last_meta(page)
    page.once("dialog", lambda d: d.accept("camouflaged"))
    with page.expect_download() as dl:
        page.click("#export")
    assert dl.value.suggested_filename == "camouflaged.yaml"
    path = srv.out_dir / "camouflaged.yaml"
    assert path.is_file()
    capsys.readouterr()
    assert main(["detect", SIM, "--config", str(path), "--json"]) == 0
    results = {r["frame"]: r for r in map(json.loads, capsys.readouterr().out.splitlines())}
    cli = {m["id"]: np.asarray(m["corners"]) for m in results[meta["frame"]]["markers"]}
    gui_found = {m["id"]: np.asarray(m["corners"]) for m in meta["markers"]}
    assert set(cli) == set(gui_found) == {10, 11, 12, 13}
    for i in cli:
        np.testing.assert_allclose(cli[i], gui_found[i], atol=1e-3)


def test_path_traversal_from_the_page_is_refused(gui, page):
    srv = gui()
    page.goto(srv.url)
    wait_frames(page, 1)
    statuses = page.evaluate(
        """async () => {
        const post = (p, b) => fetch(p, {method: 'POST', headers: {'Content-Type': 'application/json'}, body: JSON.stringify(b)});
        return [(await post('/api/export', {name: '../../../tmp/evil'})).status,
                (await post('/api/snapshot', {name: '..'})).status,
                (await fetch('/static/..%2f..%2fpipeline.py')).status,
                (await fetch('/static/%2e%2e/server.py')).status,
                (await post('/api/export', {name: 'fine'})).status]; }"""
    )
    assert statuses[:4] == [400, 400, 404, 404] and statuses[4] == 200
    assert sorted(p.name for p in srv.out_dir.iterdir()) == ["fine.ros.yaml", "fine.yaml"]  # CLI YAML + ROS params


def test_invalid_value_is_refused_with_the_reason(gui, page):
    srv = gui()
    page.goto(srv.url)
    wait_frames(page, 1)
    row = page.locator('[data-key="marker.size"]')
    row.locator("input").fill("-1")
    row.locator("input").dispatch_event("change")
    page.wait_for_function("document.querySelector('[data-key=\"marker.size\"] .err').textContent.length > 0")
    assert "greater than 0" in row.locator(".err").inner_text()
    assert srv.session.config.marker.size == 0.07


def test_colour_picker_uses_the_opencv_hsv_scale(gui, page):
    srv = gui()
    page.goto(srv.url)
    wait_frames(page, 1)
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (200, 3))
    got = np.asarray(page.evaluate("(c) => c.map(([r, g, b]) => window.imarker.rgbToOpenCvHsv(r, g, b))", rgb.tolist()))
    want = cv2.cvtColor(rgb[:, ::-1].astype(np.uint8).reshape(-1, 1, 3), cv2.COLOR_BGR2HSV).reshape(-1, 3).astype(int)
    dh = np.abs(got[:, 0] - want[:, 0])
    assert np.all(np.minimum(dh, 180 - dh) <= 1) and np.all(np.abs(got[:, 1:] - want[:, 1:]) <= 1)
    picker = page.locator('[data-key="hsv-range"] input[type=color]')
    picker.evaluate("(e) => { e.value = '#00ff00'; e.dispatchEvent(new Event('input')); }")
    page.wait_for_function("(window.imarker.state.flat['reveal.masking.hsv_lower'] || [0])[0] === 50")
    assert page.evaluate("window.imarker.state.flat['reveal.masking.hsv_upper']")[0] == 70


def test_tabs_encode_only_the_watched_view(gui, page):
    srv = gui()
    page.goto(srv.url)
    wait_frames(page, 1)
    page.select_option("#layout", "tabs")
    deadline = time.time() + 10
    while set(srv.session.packet.jpegs) != {"raw"}:
        assert time.time() < deadline, set(srv.session.packet.jpegs)
        time.sleep(0.05)
    page.click('#tabs button[data-view="revealed"]')
    page.wait_for_function("window.imarker.stats.imageSeq.revealed > 0")
    assert not page.locator(".view.raw").is_visible() and page.locator(".view.revealed").is_visible()
