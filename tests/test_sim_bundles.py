"""Simulator bundles and moving cameras: layouts, scene geometry, camera paths, sim: options."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from imarker.sim.scene import bundle_layout, bundle_pose_of, camera_path, make_bundle_scene, scene_from_camera
from imarker.sim.source import open_sim_source
from imarker.types import ImarkerError


def _r(rvec) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0]


def test_plane_bundle_members_lie_on_one_plane_at_the_layout_offsets():
    scene = make_bundle_scene("plane", setup="printed", markers=4, size=0.05, spacing=1.6, distance=0.7, width=320, height=240)
    layout = bundle_layout("plane", markers=4, size=0.05, spacing=1.6)
    t = bundle_pose_of(scene, layout)
    assert np.linalg.norm(t[:3, 3]) == pytest.approx(0.7)
    for m, e in zip(scene.markers, layout["layout"]):
        assert m.id == e["id"]
        np.testing.assert_allclose(t[:3, :3].T @ (np.asarray(m.tvec) - t[:3, 3]), [e["x"], e["y"], e["z"]], atol=1e-9)
        np.testing.assert_allclose(_r(m.rvec), t[:3, :3], atol=1e-9)
    assert abs(layout["layout"][0]["x"]) == pytest.approx(0.04)


def test_box_bundle_faces_all_look_at_the_camera():
    scene = make_bundle_scene("box", setup="printed", markers=3, size=0.05, width=320, height=240)
    assert len(scene.markers) == 3 and len(scene.boards) == 3
    for m in scene.markers:
        normal = _r(m.rvec)[:, 2]
        to_camera = -np.asarray(m.tvec) / np.linalg.norm(m.tvec)
        assert normal @ to_camera > 0.3  # seen from the front, not edge-on
    faces = [_r(m.rvec)[:, 2] for m in scene.markers]
    assert abs(faces[0] @ faces[1]) < 1e-9 and abs(faces[0] @ faces[2]) < 1e-9  # perpendicular faces


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"shape": "sphere"}, "bundle shape"),
        ({"shape": "box", "markers": 6}, "one per face"),
        ({"shape": "plane", "spacing": 0.5}, "spacing >= 1"),
    ],
)
def test_bad_bundle_arguments_are_rejected(kwargs, match):
    with pytest.raises(ImarkerError, match=match):
        bundle_layout(**kwargs)


def test_camera_path_arc_keeps_looking_at_the_centre():
    path = camera_path(5, radius=0.6, sweep_deg=40.0, fps=10.0)
    assert [t for t, _ in path] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    centre = np.array([0.0, 0.0, 0.6])
    for _, t in path:
        np.testing.assert_allclose(np.linalg.norm(t[:3, 3] - centre), 0.6, atol=1e-12)
        view = t[:3, :3].T @ (centre - t[:3, 3])  # the centre in camera coordinates
        np.testing.assert_allclose(view / np.linalg.norm(view), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(path[2][1], np.eye(4), atol=1e-12)
    with pytest.raises(ImarkerError, match="frames must be >= 1"):
        camera_path(0)
    with pytest.raises(ImarkerError, match="camera path"):
        camera_path(3, kind="spiral")


def test_scene_from_camera_moves_markers_into_the_new_camera_frame():
    scene = make_bundle_scene("plane", setup="printed", markers=2, size=0.05, width=320, height=240)
    _, t_wc = camera_path(3, radius=0.6, sweep_deg=30.0)[0]
    moved = scene_from_camera(scene, t_wc)
    for a, b in zip(scene.markers, moved.markers):
        world = np.eye(4)
        world[:3, :3], world[:3, 3] = _r(a.rvec), a.tvec
        cam = np.linalg.inv(t_wc) @ world
        np.testing.assert_allclose(b.tvec, cam[:3, 3], atol=1e-12)
    with pytest.raises(ImarkerError, match="rigid transform"):
        scene_from_camera(scene, np.eye(3))


def test_sim_uri_with_bundle_and_path_renders_a_moving_sequence():
    src = open_sim_source("setup=printed,bundle=plane,markers=2,size=0.05,width=160,height=120,path=arc,sweep=20,frames=2", {})
    frames = list(src)
    assert len(frames) == 2 and frames[0].image.shape == (120, 160, 3)
    assert "camera_pose" in frames[1].meta and not np.allclose(frames[0].meta["camera_pose"], frames[1].meta["camera_pose"])
    assert frames[1].timestamp == pytest.approx(1 / 30.0)
    with pytest.raises(ImarkerError, match="setup=static or printed"):
        open_sim_source("setup=dual,path=arc,frames=2", {})
