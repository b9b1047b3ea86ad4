"""Recognition on real camera photos of printed tags (../shared/real-printed/, never copied into the
repository) and on the iMarker authors' real captures (../shared/real/).

These are a development split: the claims are relative to plain OpenCV and AprilTag 3 on the same
photos in the same run, zero false positives, and the pose against the set's stated geometry.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from conftest import REAL_DIR

from imarker.config import MarkerParams, PipelineConfig, RecognitionParams, with_overrides
from imarker.pipeline import Pipeline
from imarker.pose import estimate_pose
from imarker.recognition import MarkerDetector
from imarker.types import CameraIntrinsics, Frame

PRINTED_DIR = Path(__file__).resolve().parents[2] / "shared" / "real-printed"
SWAT = PRINTED_DIR / "swat-mapping"
PUPIL = PRINTED_DIR / "pupil-rotation"

pytestmark = pytest.mark.skipif(not PRINTED_DIR.is_dir(), reason=f"real printed-tag photos not found at {PRINTED_DIR}")


def _score(found: list[int], truth: set[int]) -> tuple[int, int]:
    hits = set(found) & truth
    return len(hits), len(found) - len(hits)


@pytest.fixture(scope="module")
def swat():
    truth = {}
    for line in (SWAT / "groundtruth.txt").read_text().splitlines():
        parts = line.split()
        if parts:
            truth[parts[0]] = {int(p) for p in parts[1:]}
    greys = {n: cv2.imread(str(SWAT / n), cv2.IMREAD_GRAYSCALE) for n in sorted(truth)}
    assert all(g is not None for g in greys.values())
    return greys, truth


def _recall(detect, greys, truth) -> tuple[int, int, int]:
    tp = fp = 0
    for n, g in greys.items():
        a, b = _score(detect(g), truth[n])
        tp, fp = tp + a, fp + b
    return tp, fp, sum(len(t) for t in truth.values())


def test_printed_mode_recall_on_the_corridor_photos_is_at_least_opencv_and_95_percent_of_apriltag3(swat):
    greys, truth = swat
    pipe = Pipeline(PipelineConfig(mode="printed", marker=MarkerParams(dictionary="apriltag_36h11")))
    ours, our_fp, total = _recall(lambda g: [d.id for d in pipe.process(Frame(g)).detections], greys, truth)
    cv = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36H11), cv2.aruco.DetectorParameters())

    def opencv(g):
        ids = cv.detectMarkers(g)[1]
        return [] if ids is None else [int(i) for i in ids.ravel()]

    theirs, _, _ = _recall(opencv, greys, truth)
    assert our_fp == 0
    assert ours >= theirs, f"imarker {ours}/{total} < OpenCV {theirs}/{total}"
    apriltag = pytest.importorskip("pupil_apriltags", reason="pupil-apriltags (dev extra) gives the AprilTag 3 reference")
    at = apriltag.Detector(families="tag36h11", nthreads=1, quad_decimate=1.0)
    at3, _, _ = _recall(lambda g: [int(r.tag_id) for r in at.detect(g)], greys, truth)
    assert ours >= 0.95 * at3, f"imarker {ours}/{total} < 95 % of AprilTag 3's {at3}/{total}"


def test_escalation_pass_adds_recall_on_the_corridor_photos_without_false_positives(swat):
    greys, truth = swat
    marker = MarkerParams(dictionary="apriltag_36h11")
    full = MarkerDetector(marker, RecognitionParams(), binary_input=False)
    plain = MarkerDetector(marker, RecognitionParams(escalate="off"), binary_input=False)
    with_escalation, fp, _ = _recall(lambda g: [d.id for d in full.detect(g)], greys, truth)
    without, fp_off, _ = _recall(lambda g: [d.id for d in plain.detect(g)], greys, truth)
    assert fp == 0 and fp_off == 0
    assert with_escalation > without
    assert full.last_timings["escalation"] >= 0.0 and set(full.last_timings) == {"candidates", "escalation", "refinement"}


@pytest.fixture(scope="module")
def pupil():
    info = yaml.safe_load((PUPIL / "test_info.yaml").read_text())["rotation_test"]
    k = np.array(info["K"], np.float64).reshape(3, 3)
    intr = CameraIntrinsics(k, np.zeros(5), int(info["width"]), int(info["height"]))
    shots = []
    for name in info["files"]:
        angle = float(name.rsplit("_", 1)[1][: -len(".png")])
        g = cv2.imread(str(PUPIL / name), cv2.IMREAD_GRAYSCALE)
        assert g is not None, name
        shots.append((angle, g))
    return info, intr, shots


def test_rotated_tag_is_found_in_every_photo_with_the_stated_rotation_and_apriltag3s_position(pupil):
    """The set states the tag's pose in its scene frame: rotation about the tag's own z axis from
    -70 to 70 degrees at a fixed place (the scene's z: the tag turns away from the camera). The
    camera's pose in that frame is not given, so the rotation between each photo and the 0-degree
    one is checked against the stated angle, and
    the position against AprilTag 3's pose from the same photos and intrinsics (within 1.5 % of
    the 0.2 m range; both detectors see the tag's centre drift 14 mm across the set: the stand's
    axis is not through the tag's centre)."""
    info, intr, shots = pupil
    det = MarkerDetector(MarkerParams(dictionary="apriltag_36h11"), binary_input=False)
    apriltag = pytest.importorskip("pupil_apriltags", reason="pupil-apriltags (dev extra) gives the AprilTag 3 reference")
    at = apriltag.Detector(families="tag36h11", nthreads=1, quad_decimate=1.0)
    k = intr.matrix
    size = float(info["tag_size"])
    poses = {}
    for angle, g in shots:
        found = det.detect(g)
        assert [d.id for d in found] == [76], angle
        poses[angle] = estimate_pose(found[0].corners, size, intr)
        ref = at.detect(g, estimate_tag_pose=True, camera_params=(k[0, 0], k[1, 1], k[0, 2], k[1, 2]), tag_size=size)
        t_ref = ref[0].pose_t.ravel()
        assert np.linalg.norm(poses[angle].tvec.ravel() - t_ref) < 0.015 * np.linalg.norm(t_ref), angle
    r0 = cv2.Rodrigues(poses[0.0].rvec)[0]
    for angle, p in poses.items():
        if abs(angle) < 20:
            continue  # near fronto-parallel a 60 px tag's tilt is ambiguous (AprilTag 3: 3.5 deg off at -10, 2.8 at -20)
        rel = r0.T @ cv2.Rodrigues(p.rvec)[0]
        turned = np.degrees(np.arccos(np.clip((np.trace(rel) - 1.0) / 2.0, -1.0, 1.0)))
        assert abs(turned - abs(angle)) < 4.0, (angle, turned)


def _real(name: str) -> np.ndarray:
    img = cv2.imread(str(REAL_DIR / name), cv2.IMREAD_GRAYSCALE)
    assert img is not None, name
    return img


@pytest.mark.skipif(not REAL_DIR.is_dir(), reason=f"real captures not found at {REAL_DIR}")
@pytest.mark.parametrize(
    "dictionary", ["DICT_ARUCO_ORIGINAL", "DICT_4X4_1000", "DICT_6X6_250", "DICT_ARUCO_MIP_36H12", "DICT_APRILTAG_36H11",
                   # several dictionaries in one run, sharing one candidate search and one random-match bound
                   "DICT_4X4_50,DICT_APRILTAG_36H11", "DICT_ARUCO_ORIGINAL,DICT_APRILTAG_36H11",
                   "DICT_ARUCO_ORIGINAL,DICT_4X4_1000,DICT_6X6_250,DICT_ARUCO_MIP_36H12,DICT_APRILTAG_36H11"]
)
def test_no_marker_is_reported_in_marker_free_real_scenes(dictionary):
    """Textured real scenes without these codes: a window view (sky, trees, roofs; the right panel
    of uv-marker-on-glass.png, and the left one below the marker: a 10 px 4X4_1000 "code" there was
    reported until small dense-dictionary decodes needed an exact direct read), a cluttered lab (marker-detected-4.png), a corridor
    (invisible_marker.jpg, without the torch-lit panel's marker: an ARUCO_MIP_36H12 id 177, read at hamming 0 at its hand-found
    corners, whose white border merges with the brighter cabinet beside it), a hand against a window (ir-marker-in-hand.jpg)."""
    corridor = _real("invisible_marker.jpg")
    scenes = [
        _real("uv-marker-on-glass.png")[:, 515:],
        _real("uv-marker-on-glass.png")[430:, :510],
        _real("marker-detected-4.png"),
        corridor[:, :850],
        corridor[:185, 850:],
        corridor[255:, 850:],
        _real("ir-marker-in-hand.jpg"),
    ]
    det = MarkerDetector(MarkerParams(dictionary=dictionary, allow_mirrored=True), binary_input=False)
    for k, g in enumerate(scenes):
        assert det.detect(g) == [], (dictionary, k)


@pytest.mark.skipif(not REAL_DIR.is_dir(), reason=f"real captures not found at {REAL_DIR}")
def test_real_uv_capture_of_a_mirrored_mip_36h12_code_decodes_through_the_coarse_negative_search():
    """marker-detected-3.png, UV panel: a grey CSR code with dark cells, darker than its torch-lit
    surround, seen mirrored. Its outline only closes with a threshold window near the marker's size
    (OpenCV: the negative with an 83 px window); the coarse search finds it at 4x 23 px."""
    img = cv2.imread(str(REAL_DIR / "marker-detected-3.png"))[123:378, 344:679]
    cfg = PipelineConfig(mode="thresholding", marker=MarkerParams(dictionary="DICT_ARUCO_MIP_36H12", allow_mirrored=True))
    found = Pipeline(cfg).process(Frame(img)).detections
    assert [(d.id, d.mirrored) for d in found] == [(177, True)]
    assert np.linalg.norm(found[0].center - np.array([200.0, 102.0])) < 6.0 and 85.0 < found[0].side_px < 110.0
    # without the coarse negative, the own search's half-resolution quad read at aligned grids finds it too
    own = Pipeline(with_overrides(cfg, {"recognition.escalation.coarse_factor": 0})).process(Frame(img)).detections
    assert [(d.id, d.mirrored) for d in own] == [(177, True)] and np.linalg.norm(own[0].center - np.array([200.0, 102.0])) < 6.0
    off = Pipeline(with_overrides(cfg, {"recognition.escalation.coarse_factor": 0, "recognition.own.align_grow": 0,
                                        "recognition.own.align_shift": 0}))
    assert off.process(Frame(img)).detections == []


def _paste_marker(img: np.ndarray, dictionary, marker_id: int, centre, side: float, tilt: float, roll: float, shade: float) -> np.ndarray:
    """Print ``marker_id`` of ``dictionary`` (a one-cell white margin about it) onto the real grey
    photo ``img`` in place: ``side`` px across, foreshortened by a ``tilt`` (deg) about its vertical
    axis with perspective (the near edge taller), rolled by ``roll`` deg, its white ``shade`` (0..1)
    of the paper. Returns the marker's outer corners (4, 2) px, clockwise from its top-left."""
    cells, cell = dictionary.markerSize + 2, 20
    s = (cells + 2) * cell
    sheet = np.full((s, s), 255, np.uint8)
    sheet[cell:-cell, cell:-cell] = cv2.aruco.generateImageMarker(dictionary, marker_id, cells * cell)
    h = side / 2
    sq = np.array([[-h, -h], [h, -h], [h, h], [-h, h]]) * [np.cos(np.radians(tilt)), 1.0]
    sq[:, 1] *= 1 + 0.2 * np.sign(sq[:, 0]) * np.sin(np.radians(tilt))
    r = np.radians(roll)
    dst = (sq @ np.array([[np.cos(r), np.sin(r)], [-np.sin(r), np.cos(r)]]) + centre).astype(np.float32)
    src = np.float32([[cell, cell], [s - cell, cell], [s - cell, s - cell], [cell, s - cell]])
    hom = cv2.getPerspectiveTransform(src, dst)
    size = img.shape[1::-1]
    paper = cv2.warpPerspective(sheet, hom, size, flags=cv2.INTER_AREA).astype(np.float32) * shade
    alpha = cv2.warpPerspective(np.full_like(sheet, 255), hom, size).astype(np.float32) / 255.0
    img[:] = np.clip(img * (1.0 - alpha) + paper * alpha, 0, 255).astype(np.uint8)
    return dst


def _photographed(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The composite as a camera sees it: defocus blur (sigma 0.9 px) and sensor noise (sigma 3)."""
    out = cv2.GaussianBlur(img, (0, 0), 0.9).astype(np.float32) + rng.normal(0.0, 3.0, img.shape)
    return np.clip(out, 0, 255).astype(np.uint8)


def _printed_markers(img, dictionary, ids, rng, spots) -> list[tuple[int, np.ndarray]]:
    """``ids`` printed at ``spots`` (fractions of the image), random size 45-80 px, tilt up to 50 deg, roll."""
    h, w = img.shape
    out = []
    for marker_id, (fx, fy) in zip(ids, spots):
        corners = _paste_marker(img, dictionary, marker_id, np.array([fx * w, fy * h]), rng.uniform(45, 80),
                                rng.uniform(-50, 50), rng.uniform(0, 360), rng.uniform(0.7, 1.0))
        out.append((int(marker_id), corners))
    return out


def _matches(found, truth, dictionary: str) -> bool:
    """Every truth marker found once, in ``dictionary``, within 2 px at every corner (up to rotation)."""
    mine = [d for d in found if d.dictionary == dictionary]
    if len(mine) != len(truth):
        return False
    for marker_id, corners in truth:
        hit = [d for d in mine if d.id == marker_id and np.abs(d.corners - corners).max() < 2.0]
        if len(hit) != 1:
            return False
    return True


#: where the printed markers may go on a corridor photo (the upper wall and the floor)
_SPOTS = [(0.1, 0.14), (0.37, 0.13), (0.63, 0.13), (0.9, 0.14), (0.12, 0.85), (0.5, 0.86), (0.88, 0.85)]


def test_two_dictionary_run_decodes_a_mixed_real_scene_without_false_positives(swat):
    """Corridor photos with their real 36h11 tags, 4X4_50 markers printed into them (perspective,
    blur, noise): one run over ``[4x4_50, apriltag_36h11]`` reports every printed marker with its
    dictionary, the real tags the 36h11-only run finds (all in the set's truth), nothing else."""
    greys, truth = swat
    rng = np.random.default_rng(25)
    d4 = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    # black-on-white prints: one polarity. (With both, OpenCV's inverted search keeps a group's
    # smallest contour: the white inside of a tilted 4X4_50 id 12 read as an inverted id 17, in
    # a 4x4-only run as well; a recognition issue of its own, not of the shared search)
    rp = RecognitionParams(both_polarities=False)
    both = MarkerDetector(MarkerParams(dictionary=["4x4_50", "apriltag_36h11"]), rp, binary_input=False)
    tags_only = MarkerDetector(MarkerParams(dictionary="apriltag_36h11"), rp, binary_input=False)
    names = sorted(greys)[::6]
    tags = 0
    for n in names:
        img = greys[n].copy()
        # (the spots clear of the photo's own tags: none printed over them)
        at = [d.center for d in tags_only.detect(img)]
        h, w = img.shape
        spots = [s for s in _SPOTS if all(np.hypot(s[0] * w - c[0], s[1] * h - c[1]) > 120 for c in at)]
        printed = _printed_markers(img, d4, rng.choice(np.arange(1, 50), len(spots), replace=False), rng, spots)
        photo = _photographed(img, rng)
        found = both.detect(photo)
        assert _matches(found, printed, "DICT_4X4_50"), (n, sorted((d.dictionary, d.id) for d in found))
        real = sorted(d.id for d in found if d.dictionary == "DICT_APRILTAG_36H11")
        # every tag the 36h11-only run finds (the shared search found one more, 17 on IMG_1428), none out of the truth
        assert {d.id for d in tags_only.detect(photo)} <= set(real) <= truth[n], n
        assert {d.dictionary for d in found} <= {"DICT_4X4_50", "DICT_APRILTAG_36H11"}
        tags += len(real)
    assert tags >= len(names)  # the real tags are found too, not only the printed markers


def test_custom_dictionary_yaml_and_a_predefined_one_decode_a_real_scene_without_false_positives(tmp_path):
    """The ArUco tutorial's custom-dictionary case (its photo is not in ../shared: the scene is
    made here): a 35-marker 6x6 dictionary from ``extendDictionary`` written as OpenCV's YAML,
    its markers and ARUCO_ORIGINAL ones printed into the real rotation-stand photos (whose 36h11
    tag is in neither dictionary). One run over ``[the file, aruco_original]`` reports each
    printed marker with its dictionary and nothing else."""
    from imarker.dictionaries import write_dictionary_file

    custom = cv2.aruco.extendDictionary(35, 6, randomSeed=25)
    path = write_dictionary_file(tmp_path / "tutorial_dict.yml", custom)
    det = MarkerDetector(MarkerParams(dictionary=[str(path), "aruco_original"], allow_mirrored=True), binary_input=False)
    original = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_ARUCO_ORIGINAL)
    rng = np.random.default_rng(7)
    spots = [(0.15, 0.15), (0.85, 0.15), (0.15, 0.85), (0.85, 0.85), (0.5, 0.12), (0.5, 0.88)]
    for angle in (-60, -20, 30, 70):
        img = cv2.imread(str(PUPIL / f"test_image_rotation_{angle}.png"), cv2.IMREAD_GRAYSCALE)
        ours = _printed_markers(img, custom, rng.choice(35, 3, replace=False), rng, spots[:3])
        theirs = _printed_markers(img, original, rng.choice(np.arange(1, 1000), 3, replace=False), rng, spots[3:])
        found = det.detect(_photographed(img, rng))
        assert _matches(found, ours, str(path.resolve())), (angle, sorted((d.dictionary, d.id) for d in found))
        assert _matches(found, theirs, "DICT_ARUCO_ORIGINAL"), (angle, sorted((d.dictionary, d.id) for d in found))
        assert len(found) == 6, angle


@pytest.mark.skipif(not REAL_DIR.is_dir(), reason=f"real captures not found at {REAL_DIR}")
def test_real_uv_torch_capture_decodes_through_the_own_search_and_the_unlit_panel_gives_nothing():
    """uv-marker-torch.png: a transparent mirror-image ARUCO_MIP_36H12 code (id 177, white border,
    ~180 px, CSR glitter, a glowing cut edge) on a door frame, lit by a UV torch (right panel) and
    unlit (left). The own quad search finds its outline; OpenCV's search of that quad's crop,
    despeckled and negated, at its own scale, decodes it (OpenCV's whole-frame search does not)."""
    img = cv2.imread(str(REAL_DIR / "uv-marker-torch.png"))
    cfg = PipelineConfig(mode="thresholding", marker=MarkerParams(dictionary="DICT_ARUCO_MIP_36H12", allow_mirrored=True))
    cfg = with_overrides(cfg, {"reveal.thresholding.channel": "blue"})
    lit = Pipeline(cfg).process(Frame(np.ascontiguousarray(img[:, 512:]))).detections
    assert [(d.id, d.mirrored, d.inverted) for d in lit] == [(177, True, True)]
    assert np.linalg.norm(lit[0].center - np.array([360.0, 333.0])) < 10.0 and 150.0 < lit[0].side_px < 200.0
    assert Pipeline(cfg).process(Frame(np.ascontiguousarray(img[:, :502]))).detections == []
    opencv = Pipeline(with_overrides(cfg, {"recognition.candidates": "opencv"}))
    assert opencv.process(Frame(np.ascontiguousarray(img[:, 512:]))).detections == []


@pytest.mark.skipif(not REAL_DIR.is_dir(), reason=f"real captures not found at {REAL_DIR}")
def test_the_dual_vision_captures_second_view_decodes_with_the_own_search_where_opencvs_does_not():
    """marker-detected-2.png, camera 2: a CSR pane, white-bordered, with dark cells, in low light (the
    paper's dictionary, ARUCO_ORIGINAL; its three cells match id 2 turned a quarter). OpenCV's contour
    search finds no outline; the own search's does and the cells read id 2 without a corrected bit.
    (The spatial difference of the two views keeps the cells but cancels the white border: only a faint,
    broken double line of misregistration marks the pane's edge; the spatial mode searches the views
    for the outline, below.)"""
    view = cv2.cvtColor(np.ascontiguousarray(cv2.imread(str(REAL_DIR / "marker-detected-2.png"))[91:400, 346:680]), cv2.COLOR_BGR2GRAY)
    marker = MarkerParams(dictionary="DICT_ARUCO_ORIGINAL", allow_mirrored=True)
    assert MarkerDetector(marker, RecognitionParams(candidates="opencv"), binary_input=False).detect(view) == []
    (d,) = MarkerDetector(marker, binary_input=False).detect(view)
    assert (d.id, d.inverted, d.mirrored, d.hamming) == (2, True, False, 0)
    assert np.linalg.norm(d.center - np.array([155.5, 144.5])) < 4.0 and 55.0 < d.side_px < 68.0


@pytest.mark.skipif(not REAL_DIR.is_dir(), reason=f"real captures not found at {REAL_DIR}")
def test_the_ir_lit_corridor_marker_whose_border_merges_with_the_cabinet_decodes_from_an_open_side_quad():
    """invisible_marker.jpg, UV/IR camera with the torch (top right): an ARUCO_MIP_36H12 code (id 177,
    white border, ~40 px, cells of 5 px) on a cabinet's edge. Its border is as bright as the lit
    cabinet beside it along its right side, so no outline of its own closes; three sides and the
    cabinet's straight edge make the open-side quad it decodes from. Unlit, and in the phone's
    panels, nothing."""
    img = cv2.imread(str(REAL_DIR / "invisible_marker.jpg"))
    cfg = PipelineConfig(mode="thresholding", marker=MarkerParams(dictionary="DICT_ARUCO_MIP_36H12", allow_mirrored=True))
    lit = Pipeline(cfg).process(Frame(np.ascontiguousarray(img[40:360, 530:1024]))).detections
    assert [(d.id, d.inverted, d.mirrored) for d in lit] == [(177, True, False)]
    assert np.linalg.norm(lit[0].center - np.array([354.5, 180.0])) < 3.0 and 35.0 < lit[0].side_px < 45.0
    for panel in (img[40:360, 0:520], img[360:, 0:520], img[360:, 530:1024]):
        assert Pipeline(cfg).process(Frame(np.ascontiguousarray(panel))).detections == []
    closed_only = Pipeline(with_overrides(cfg, {"recognition.own.open_sides": False}))
    assert closed_only.process(Frame(np.ascontiguousarray(img[40:360, 530:1024]))).detections == []


@pytest.mark.skipif(not REAL_DIR.is_dir(), reason=f"real captures not found at {REAL_DIR}")
def test_the_dual_vision_capture_decodes_in_the_spatial_mode_from_the_outline_its_views_show():
    """marker-detected-2.png as the pair it is (camera 1, camera 2): their aligned difference keeps the
    three cells and cancels the pane's white border; the own search finds the outline in the views
    (``recognition.own.views``) and the cells read id 2 in the difference, in either order."""
    im = cv2.imread(str(REAL_DIR / "marker-detected-2.png"))
    one = np.ascontiguousarray(im[91:400, 0:336])
    two = np.ascontiguousarray(cv2.resize(im[91:400, 346:680], (336, 309)))
    cfg = PipelineConfig(mode="spatial", marker=MarkerParams(dictionary="DICT_ARUCO_ORIGINAL", ids=[2]))
    for first, second in ((one, two), (two, one)):
        (d,) = Pipeline(cfg).process(Frame(first, second=second)).detections
        assert d.id == 2 and np.linalg.norm(d.center - np.array([157.0, 144.0])) < 4.0
        blind = Pipeline(with_overrides(cfg, {"recognition.own.views": False}))
        assert blind.process(Frame(first, second=second)).detections == []
