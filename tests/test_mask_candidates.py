"""The candidate source of revealed binary masks (recognition.mask_candidates: contours): its
border following, its exact read and its detections against OpenCV's search of the same masks."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import REAL_DIR

from imarker.config import MarkerParams, PipelineConfig, RecognitionParams, with_overrides
from imarker.dictionaries import get_dictionary
from imarker.pipeline import Pipeline
from imarker.recognition import MarkerDetector
from imarker.recognition._contours_compiled import dark_borders
from imarker.recognition.candidates import MaskContours, OpenCVCandidates, mask_quads
from imarker.recognition.decode import _exact_words
from imarker.rig import RigCalibration
from imarker.sim import make_scene, pair_homography, render_sequence
from imarker.types import Frame, ImarkerError


def _borders(lists) -> list[bytes]:
    return sorted(np.ascontiguousarray(c, np.int32).reshape(-1, 2).tobytes() for c in lists)


def _random_masks(count: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    for t in range(count):
        h, w = (int(v) for v in rng.integers(1, 48, 2))
        m = np.where(rng.random((h, w)) < rng.uniform(0.1, 0.9), 255, 0).astype(np.uint8)
        if t % 3 == 0:  # blobs and holes several pixels across
            m = cv2.resize(m, None, fx=4, fy=3, interpolation=cv2.INTER_NEAREST)
        yield m


def test_dark_borders_are_the_borders_cv2_findcontours_gives_the_masks_negative():
    for k, m in enumerate(_random_masks(400)):
        lo, hi = (1, 1 << 30) if k % 2 else (12, 60)
        points, starts = dark_borders(m, lo, hi)
        mine = [points[a:b] for a, b in zip(starts[:-1], starts[1:])]
        cs, _ = cv2.findContours(cv2.bitwise_not(m), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
        # the same point sequences, each from the same first pixel in the same direction
        assert _borders(mine) == _borders(c for c in cs if lo <= len(c) <= hi), (k, m.shape)
    blank = np.full((40, 50), 255, np.uint8)
    points, starts = dark_borders(blank, 1, 1000)
    assert points.shape == (0, 2) and starts.tolist() == [0]  # no dark pixel: no border, an empty result


def test_mask_quads_hold_the_outline_of_every_code_opencvs_search_decodes():
    # a mask with codes of both polarities and specks: each code OpenCV's contour search decodes
    # (on its adaptive threshold of the mask) is one of mask_quads' quads, corner for corner
    rng = np.random.default_rng(3)
    m = np.full((480, 640), 255, np.uint8)
    d = get_dictionary("DICT_ARUCO_ORIGINAL")
    for k, (x, y) in enumerate([(40, 40), (240, 60), (420, 250), (80, 300)]):
        code = cv2.aruco.generateImageMarker(d, 5 + k, 98)
        m[y:y + 98, x:x + 98] = code if k % 2 == 0 else 255 - code
        if k % 2:  # a dark surround for the white-bordered code
            m[y - 14:y, x - 14:x + 112] = 0
            m[y + 98:y + 112, x - 14:x + 112] = 0
            m[y - 14:y + 112, x - 14:x] = 0
            m[y - 14:y + 112, x + 98:x + 112] = 0
    m[rng.random(m.shape) < 0.002] = 0
    params = RecognitionParams()
    decoded = OpenCVCandidates(d, params, binary_input=True).search(m).decoded
    assert sorted(i for i, _ in decoded) == [5, 6, 7, 8]

    def key(q):
        return tuple(sorted(map(tuple, np.round(q).astype(int).tolist())))

    ours = {key(q) for q in mask_quads(m, params)}
    assert all(key(c) in ours for _, c in decoded)
    with pytest.raises(ImarkerError, match="mask"):
        mask_quads(np.zeros((8, 8, 3), np.uint8), params)


@pytest.mark.parametrize("name", ["DICT_ARUCO_ORIGINAL", "DICT_APRILTAG_36H11", "DICT_4X4_50", "DICT_ARUCO_MIP_36H12"])
def test_exact_read_table_agrees_with_opencvs_identify(name):
    d = get_dictionary(name)
    m = d.markerSize
    weights = 1 << np.arange(m * m, dtype=np.int64)[::-1]
    table = _exact_words(name)
    for i in range(0, len(d.bytesList), max(1, len(d.bytesList) // 60)):
        code = cv2.aruco.Dictionary.getBitsFromByteList(d.bytesList[i : i + 1], m)
        for r in range(4):
            bits = np.ascontiguousarray(np.rot90(code, r))
            found, marker_id, rot = d.identify(bits, 0.0)
            assert found and table[int(bits.ravel().astype(np.int64) @ weights)] == (int(marker_id), int(rot))
    rng = np.random.default_rng(0)
    for _ in range(300):  # patterns that are no code: neither reads them
        bits = rng.integers(0, 2, (m, m)).astype(np.uint8)
        word = int(bits.ravel().astype(np.int64) @ weights)
        assert (word in table) == bool(d.identify(bits, 0.0)[0])


def _mode_frames(mode: str, n: int = 6):
    setup, variant = {"masking": ("static", "visible"), "thresholding": ("static", "uv"), "temporal": ("dynamic", "visible"),
                      "spatial": ("dual", "visible")}[mode]
    scene = make_scene(setup, variant, width=640, height=480, distance=0.5, size=0.07)
    frames, truth = [], []
    for k, r in enumerate(render_sequence(scene, n, rng=2)):
        frames.append(Frame(r.image, index=k, timestamp=r.truth.timestamp, second=r.second, polarization=r.truth.polarization))
        truth.append({m.id: np.asarray(m.corners, np.float64) for m in r.truth.markers})
    rig = RigCalibration(pair_homography(scene.setup, 640), (640, 480), (640, 480), mirrored=True) if mode == "spatial" else None
    return frames, truth, scene.camera.intrinsics(), rig


@pytest.mark.parametrize("mode", ["masking", "thresholding", "temporal", "spatial"])
def test_mask_contours_find_the_same_markers_as_opencvs_search_with_corners_as_accurate(mode):
    frames, truth, k, rig = _mode_frames(mode)
    runs = {}
    for source in ("contours", "opencv"):
        cfg = with_overrides(PipelineConfig(mode=mode), {"recognition.mask_candidates": source, "stream.tracking": "off"})
        pipe = Pipeline(cfg, intrinsics=k, rig=rig)
        assert isinstance(pipe._detectors[True].sources[0], MaskContours if source == "contours" else OpenCVCandidates)
        runs[source] = [pipe.process(f).detections for f in frames]
    errors: dict[str, list[float]] = {"contours": [], "opencv": []}
    for ours, theirs, true in zip(runs["contours"], runs["opencv"], truth):
        assert [(d.id, d.inverted, d.mirrored) for d in ours] == [(d.id, d.inverted, d.mirrored) for d in theirs]
        for a, b in zip(ours, theirs):
            # the searches' quads differ by a pixel here and there, the edge fit takes both onto the outline
            assert np.abs(a.corners - b.corners).max() < 0.5
            for source, det in (("contours", a), ("opencv", b)):
                errors[source].append(float(np.linalg.norm(det.corners - true[det.id], axis=1).mean()))
    assert len(errors["contours"]) >= len(frames) - 1  # (the temporal stream's first frame has no reference)
    assert np.mean(errors["contours"]) <= np.mean(errors["opencv"]) + 0.02


def _marker_free_masks():
    corridor = cv2.imread(str(REAL_DIR / "invisible_marker.jpg"), cv2.IMREAD_GRAYSCALE)
    glass = cv2.imread(str(REAL_DIR / "uv-marker-on-glass.png"), cv2.IMREAD_GRAYSCALE)
    scenes = [glass[:, 515:], glass[430:, :510], cv2.imread(str(REAL_DIR / "marker-detected-4.png"), cv2.IMREAD_GRAYSCALE),
              corridor[:, :850], corridor[:185, 850:], corridor[255:, 850:],
              cv2.imread(str(REAL_DIR / "ir-marker-in-hand.jpg"), cv2.IMREAD_GRAYSCALE)]
    for g in scenes:
        g = np.ascontiguousarray(g)
        yield cv2.threshold(g, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)[1], g
        for level in (48, 96, 144, 192):
            yield cv2.threshold(g, level, 255, cv2.THRESH_BINARY)[1], g
        for window in (15, 41):
            adaptive = cv2.adaptiveThreshold(g, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, window, 5)
            yield adaptive, g
            yield cv2.morphologyEx(adaptive, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)), g


@pytest.mark.skipif(not REAL_DIR.is_dir(), reason=f"real captures not found at {REAL_DIR}")
@pytest.mark.parametrize("dictionary", ["DICT_ARUCO_ORIGINAL", "DICT_4X4_1000", "DICT_5X5_100", "DICT_6X6_250", "DICT_ARUCO_MIP_36H12",
                                        "DICT_APRILTAG_36H11", "DICT_ARUCO_ORIGINAL,DICT_4X4_50,DICT_APRILTAG_36H11"])
def test_no_marker_is_read_in_masks_of_marker_free_real_scenes(dictionary):
    """The marker-free real scenes of test_real_photos thresholded as the reveal stages threshold
    (Otsu, fixed levels, adaptive, opened), each with its grey image as the refine image."""
    names = dictionary.split(",")
    det = MarkerDetector(MarkerParams(dictionary=names if len(names) > 1 else names[0], allow_mirrored=True),
                         RecognitionParams(), binary_input=True)
    assert isinstance(det.sources[0], MaskContours)
    for k, (mask, grey) in enumerate(_marker_free_masks()):
        assert det.detect(mask, grey) == [], (dictionary, k)
