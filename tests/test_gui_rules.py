"""The GUI's request rules (imarker.gui.rules) and the eyedropper hint, on plain data without aiohttp."""

from __future__ import annotations

import numpy as np
import pytest

from imarker.config import PipelineConfig, flatten_config, with_overrides
from imarker.gui.controls import control_specs, path_keys
from imarker.gui.eyedropper import image_for_seq, marker_cells_hint
from imarker.gui.rules import (
    FileExists,
    check_changes,
    check_overwrite,
    check_eyedropper_mode,
    check_session_options,
    client_views,
    eyedropper_request,
    file_name,
    is_read_only,
    keep_read_only,
    reset_changes,
    views_grew,
)
from imarker.types import ImarkerError, Mode

READ_ONLY = path_keys()


def test_read_only_covers_the_file_keys_and_their_children():
    assert set(READ_ONLY) == {"camera", "reveal.spatial.rig", "map.file"}
    assert is_read_only("camera", READ_ONLY) and is_read_only("reveal.spatial.rig.x", READ_ONLY)
    assert not is_read_only("cameras", READ_ONLY) and not is_read_only("reveal.spatial.rig_scale", READ_ONLY)


def test_check_changes_returns_editable_changes_and_refuses_file_keys():
    assert check_changes({"changes": {"postprocess.blur_kernel": 3}}, READ_ONLY) == {"postprocess.blur_kernel": 3}
    with pytest.raises(ImarkerError, match="command line"):
        check_changes({"changes": {"reveal.spatial.rig": "/etc/passwd"}}, READ_ONLY)
    for bad in ({}, {"changes": {}}, {"changes": [1]}):
        with pytest.raises(ImarkerError, match="changes"):
            check_changes(bad, READ_ONLY)


def test_keep_read_only_keeps_unset_paths_and_refuses_new_ones():
    current = {**flatten_config(PipelineConfig()), "camera": "cam.yaml"}
    uploaded = flatten_config(PipelineConfig())  # camera unset
    assert keep_read_only(uploaded, current, READ_ONLY) == {"camera": "cam.yaml", "reveal.spatial.rig": None, "map.file": None}
    assert keep_read_only({**uploaded, "camera": "cam.yaml"}, current, READ_ONLY) == {"reveal.spatial.rig": None, "map.file": None}
    with pytest.raises(ImarkerError, match="camera='/etc/shadow'"):
        keep_read_only({**uploaded, "camera": "/etc/shadow"}, current, READ_ONLY)


def test_eyedropper_request_and_mode_rule():
    assert eyedropper_request({"region": [1, 2], "seq": 7}) == ([1, 2], 7)
    assert eyedropper_request({"region": [1, 2, 3, 4], "seq": "7"}) == ([1, 2, 3, 4], None)
    with pytest.raises(ImarkerError, match="region must be"):
        eyedropper_request({"region": "1,2"})
    check_eyedropper_mode(Mode.MASKING)
    check_eyedropper_mode("masking")
    with pytest.raises(ImarkerError, match="switch the mode to masking"):
        check_eyedropper_mode(Mode.THRESHOLDING)


def test_file_name_uses_the_given_name_or_a_dated_default():
    assert file_name({"name": "my marker"}, "imarker") == "my_marker"
    assert file_name({}, "snapshot", now=0.0).startswith("snapshot-19")
    with pytest.raises(ImarkerError, match="plain file name"):
        file_name({"name": "../x"}, "imarker")


def test_client_views_keeps_known_views_and_sane_widths():
    known = ("raw", "revealed")
    assert client_views({"type": "views", "views": ["raw", "nope"], "width": 320.5}, known) == ({"raw"}, 320)
    assert client_views({"type": "views", "views": ["revealed"], "width": 3}, known) == ({"revealed"}, None)
    assert client_views({"type": "ack"}, known) is None
    assert client_views({"type": "views", "views": "raw"}, known) is None


def test_check_overwrite_refuses_to_replace_a_different_file_unless_confirmed(tmp_path):
    path = tmp_path / "cfg.yaml"
    check_overwrite(path, {}, "new")  # new file: fine
    path.write_text("old")
    with pytest.raises(FileExists, match="cfg.yaml already exists"):
        check_overwrite(path, {}, "new")
    with pytest.raises(FileExists):
        check_overwrite(path, {"overwrite": "yes"}, "new")  # only the JSON boolean confirms
    check_overwrite(path, {"overwrite": True}, "new")
    check_overwrite(path, {}, "old")  # the same text again loses nothing


def test_marker_cells_hint_names_the_marker_under_the_region():
    quad = np.float32([[100, 100], [160, 100], [160, 160], [100, 160]])
    assert "marker 7's cells" in marker_cells_hint((480, 640, 3), [110, 110, 150, 150], {7: quad})
    assert "marker 7" in marker_cells_hint((480, 640, 3), [130, 130], {7: quad})
    assert marker_cells_hint((480, 640, 3), [170, 100, 200, 160], {7: quad}) == ""  # the board beside it
    assert marker_cells_hint((480, 640, 3), [130, 130], {}) == ""
    with pytest.raises(ImarkerError, match="outside"):
        marker_cells_hint((480, 640, 3), [9999, 9999], {7: quad})


def test_reset_changes_give_the_defaults_back_for_all_or_one_section_and_keep_mode_and_files():
    section_of = {s["key"]: s["section"] for s in control_specs()}
    defaults = flatten_config(PipelineConfig())
    current = flatten_config(with_overrides(PipelineConfig(), {
        "mode": "printed", "camera": "cam.yaml", "recognition.edge_points": 9, "postprocess.blur_kernel": 3}))
    keep = {"mode", "camera", "reveal.spatial.rig", "map.file"}
    assert reset_changes({}, current, defaults, section_of, keep) == {"recognition.edge_points": 14, "postprocess.blur_kernel": 0}
    assert reset_changes({"section": "recognition"}, current, defaults, section_of, keep) == {"recognition.edge_points": 14}
    assert reset_changes({"section": "general"}, current, defaults, section_of, keep) == {}  # mode and camera stay
    with pytest.raises(ImarkerError, match=r"section must be one of .*recognition.*, got 'nope'"):
        reset_changes({"section": "nope"}, current, defaults, section_of, keep)


def test_views_grew_when_a_view_is_added_or_shown_wider_only():
    a, ab = frozenset({"input"}), frozenset({"input", "revealed"})
    assert views_grew(a, None, ab, None) and views_grew(a, 400, a, 800) and views_grew(a, 400, a, None)
    assert not views_grew(ab, None, a, None) and not views_grew(a, 800, a, 400) and not views_grew(a, None, a, 400)


def test_session_options_refuse_out_of_range_values_naming_them():
    check_session_options(30.0, 80, 0.0)
    for args, name in (((0.0, 80, 1.0), "max_fps"), ((30.0, 0, 1.0), "jpeg_quality"), ((30.0, 80, -1.0), "cache_mb")):
        with pytest.raises(ImarkerError, match=name):
            check_session_options(*args)


def test_eyedropper_image_is_the_requested_frame_or_else_the_latest():
    images = [(1, np.zeros((2, 2), np.uint8)), (2, np.ones((2, 2), np.uint8))]
    assert image_for_seq(images, 1) is images[0][1]
    assert image_for_seq(images, None) is images[1][1] and image_for_seq(images, 99) is images[1][1]
    with pytest.raises(ImarkerError, match="no frame yet"):
        image_for_seq([], None)
