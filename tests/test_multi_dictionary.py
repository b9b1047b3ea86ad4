"""Several dictionaries in one run: one candidate search, every id reported with its dictionary in
each output (library, CLI text/JSON/CSV/TUM, ROS frames, GUI edits)."""

from __future__ import annotations

import csv
import io
import json
import logging

import cv2
import numpy as np
import pytest

from imarker.cli.main import main
from imarker.config import MarkerParams, RecognitionParams
from imarker.recognition import MarkerDetector
from imarker.results_io import CsvWriter, TumWriter
from imarker.types import Detection, FrameResult, ImarkerError, Pose, StageTimings


def _two_dictionary_image() -> np.ndarray:
    """(480, 640) grey: 4X4_50 id 3 on the left, APRILTAG_36H11 id 5 on the right, 8 px cells, white margins."""
    img = np.full((480, 640), 150, np.uint8)
    for (x, y), (name, marker_id) in zip([(80, 150), (380, 150)], [(cv2.aruco.DICT_4X4_50, 3), (cv2.aruco.DICT_APRILTAG_36h11, 5)]):
        d = cv2.aruco.getPredefinedDictionary(name)
        side = (d.markerSize + 2) * 20
        code = cv2.copyMakeBorder(cv2.aruco.generateImageMarker(d, marker_id, side), 20, 20, 20, 20, cv2.BORDER_CONSTANT, value=255)
        img[y : y + code.shape[0], x : x + code.shape[1]] = code
    return cv2.GaussianBlur(img, (0, 0), 0.7)


def test_one_candidate_search_reads_every_dictionary_and_reports_each_id_with_its_own():
    img = _two_dictionary_image()
    det = MarkerDetector(MarkerParams(dictionary=["4x4_50", "apriltag_36h11"]), binary_input=False)
    got = det.opencv.find(img)  # the one contour search: each decode says its dictionary
    assert sorted(zip(got.dictionary_indices(), (i for i, _ in got.decoded))) == [(0, 3), (1, 5)]
    found = det.detect(img)
    assert sorted((d.dictionary, d.id) for d in found) == [("DICT_4X4_50", 3), ("DICT_APRILTAG_36H11", 5)]
    alone = [MarkerDetector(MarkerParams(dictionary=n), binary_input=False).detect(img) for n in ("4x4_50", "apriltag_36h11")]
    for d in found:  # the same corners as the one-dictionary runs
        twin = next(a for run in alone for a in run if a.id == d.id and a.dictionary == d.dictionary)
        np.testing.assert_allclose(d.corners, twin.corners, atol=1e-3)


def test_a_place_two_dictionaries_read_is_reported_once_in_the_dictionary_least_likely_to_match_by_chance(caplog):
    """4X4_50 is the start of 4X4_100: a 4X4_50 marker reads in both; reported once, as 4X4_50."""
    img = _two_dictionary_image()
    det = MarkerDetector(MarkerParams(dictionary=["4x4_100", "4x4_50"]), RecognitionParams(), binary_input=False)
    with caplog.at_level(logging.WARNING, logger="imarker"):
        found = det.detect(img)
    assert [(d.dictionary, d.id) for d in found] == [("DICT_4X4_50", 3)]
    assert "4X4_50 id 3 also reads as 4X4_100 id 3; kept 4X4_50" in caplog.text


def test_cli_reports_each_id_with_its_dictionary_in_text_and_json(tmp_path, capsys):
    path = tmp_path / "two.png"
    cv2.imwrite(str(path), _two_dictionary_image())
    base = ["detect", str(path), "--mode", "printed", "--dictionary", "4x4_50,apriltag_36h11"]
    assert main(base) == 0
    out = capsys.readouterr().out
    assert "4X4_50 id 3" in out and "APRILTAG_36H11 id 5" in out
    assert main([*base, "--format", "json"]) == 0
    markers = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["markers"]
    assert sorted((m["dictionary"], m["id"]) for m in markers) == [("DICT_4X4_50", 3), ("DICT_APRILTAG_36H11", 5)]


def _posed(marker_id: int, dictionary: str, x: float) -> Detection:
    pose = Pose(np.array([np.pi, 0.0, 0.0]), np.array([x, 0.0, 0.6]), 0.2, 0.1)
    return Detection(marker_id, np.float32([[0, 0], [10, 0], [10, 10], [0, 10]]) + 40 * x, dictionary, pose=pose)


def test_csv_and_tum_keep_one_id_of_two_dictionaries_apart(tmp_path):
    result = FrameResult(0, "x", [_posed(3, "DICT_4X4_50", 0.1), _posed(3, "DICT_APRILTAG_36H11", 0.2)], StageTimings(), timestamp=1.0)
    stream = io.StringIO()
    CsvWriter(stream, labelled=True).write(result)
    rows = list(csv.DictReader(io.StringIO(stream.getvalue())))
    assert [r["id"] for r in rows] == ["4X4_50:3", "APRILTAG_36H11:3"]
    with TumWriter(tmp_path, labelled=True) as tum:
        tum.write(result)
    assert {p.name for p in tum.paths} >= {"marker_4X4_50_3.txt", "marker_APRILTAG_36H11_3.txt"}
    stream = io.StringIO()
    CsvWriter(stream).write(result)  # one dictionary's keys: an id seen twice is left out, as before
    assert list(csv.DictReader(io.StringIO(stream.getvalue()))) == []


def test_ros_child_frames_name_the_dictionary_when_several_are_searched():
    from imarker.rosmsg.messages import child_frame

    marker = MarkerParams(dictionary=["4x4_50", "apriltag_36h11"])
    assert child_frame(3, marker, "imarker_{dictionary}_{id}", "DICT_4X4_50") == "imarker_4x4_50_3"
    assert child_frame(3, marker, "{family}:{id}", "DICT_APRILTAG_36H11") == "tag36h11:3"
    assert child_frame(3, marker, "imarker_{id}", "DICT_4X4_50") == "imarker_3"


def test_gui_edits_cannot_name_a_custom_dictionary_file(tmp_path):
    from imarker.gui.rules import check_dictionary_files

    known = str((tmp_path / "mine.yml").resolve())
    check_dictionary_files({"marker.dictionary": ["4x4_50", known]}, ["DICT_4X4_50", known])  # kept: fine
    check_dictionary_files({"marker": {"ids": [1]}}, [])
    for value in ("/etc/other.yml", "4x4_50,x.yaml", ["rel/path.yml"]):
        with pytest.raises(ImarkerError, match="custom dictionary file .* is given on the command line"):
            check_dictionary_files({"marker.dictionary": value}, ["DICT_4X4_50", known])
    with pytest.raises(ImarkerError, match="custom dictionary file"):
        check_dictionary_files({"marker": {"dictionary": "/tmp/x.yml"}}, [])


def test_apriltag_ros_preset_names_each_detections_family_when_several_dictionaries_are_searched():
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    from imarker.rosmsg import messages as m

    ts = get_typestore(Stores.ROS2_KILTED)
    ts.register({
        **get_types_from_msg("string family\nint32 id\nint32 hamming\nfloat32 goodness\nfloat32 decision_margin\n"
                             "float64[2] centre\nfloat64[8] corners\nfloat64[9] homography\n", "apriltag_msgs/msg/AprilTagDetection"),
        **get_types_from_msg("std_msgs/Header header\napriltag_msgs/AprilTagDetection[] detections\n",
                             "apriltag_msgs/msg/AprilTagDetectionArray"),
    })
    make = m.rosbags_factory(ts)
    fields = {"family": "string", "id": "int32", "hamming": "int32", "goodness": "float", "decision_margin": "float",
              "centre": "double[2]", "corners": "double[8]", "homography": "double[9]"}
    dets = [_posed(3, "DICT_APRILTAG_36H11", 0.1), _posed(3, "DICT_APRILTAG_16H5", 0.2)]
    msg = m.apriltag_detection_array(make, m.header(make, 1.0, "cam"), dets, fields, apriltag_names=True)
    assert [(d.family, d.id) for d in msg.detections] == [("tag36h11", 3), ("tag16h5", 3)]
    msg = m.apriltag_detection_array(make, m.header(make, 1.0, "cam"), dets, fields)
    assert [d.family for d in msg.detections] == ["DICT_APRILTAG_36H11", "DICT_APRILTAG_16H5"]


TUTORIAL = __import__("pathlib").Path(__file__).parent / "fixtures" / "opencv-tutorial"


def _opencv_found(grey: np.ndarray, dictionary: cv2.aruco.Dictionary) -> dict[int, np.ndarray]:
    corners, ids, _ = cv2.aruco.ArucoDetector(dictionary).detectMarkers(grey)
    return {} if ids is None else {int(i): c.reshape(4, 2).mean(axis=0) for i, c in zip(ids.ravel(), corners)}


def test_the_aruco_tutorials_custom_dictionary_file_decodes_its_board_photo_and_a_two_dictionary_run_its_mixed_scene():
    # OpenCV's tutorial files (tests/fixtures/opencv-tutorial/README.md): tutorial_dict.yml, a
    # 35-marker 6x6 custom dictionary; gbmarkersaxis.jpg, a 5 x 7 grid board of it (ids 0-34, the
    # tutorial's output with outlines drawn); singlemarkersoriginal.jpg, six DICT_6X6_250 markers.
    # The mixed scene is the two photos side by side.
    yml = str(TUTORIAL / "tutorial_dict.yml")
    board = cv2.imread(str(TUTORIAL / "gbmarkersaxis.jpg"), cv2.IMREAD_GRAYSCALE)
    singles = cv2.imread(str(TUTORIAL / "singlemarkersoriginal.jpg"), cv2.IMREAD_GRAYSCALE)
    fs = cv2.FileStorage(yml, cv2.FILE_STORAGE_READ)
    custom = cv2.aruco.Dictionary()
    custom.readDictionary(fs.root())
    cv_board = _opencv_found(board, custom)
    cv_singles = _opencv_found(singles, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250))
    assert len(cv_board) == 5 and set(cv_singles) == {23, 40, 62, 98, 124, 203}  # OpenCV's own search and read
    alone = MarkerDetector(MarkerParams(dictionary=yml), binary_input=False).detect(board)
    assert len(alone) >= 2 * len(cv_board) and {d.id for d in alone} <= set(range(35))
    for d in alone:  # where OpenCV's read found a marker too, the same id
        near = [i for i, c in cv_board.items() if np.linalg.norm(c - d.center) < 0.5 * d.side_px]
        assert near in ([], [d.id]), (d.id, near)
    # a 5 x 7 board: one id per place, ids in rows, so a row's ids (id // 5) fall left to right
    rows: dict[int, list[tuple[float, int]]] = {}
    for d in alone:
        rows.setdefault(d.id // 5, []).append((float(d.center[0]), d.id))
    assert all([i for _, i in sorted(r)] == sorted(i for _, i in r) for r in rows.values())
    mixed = np.hstack([board, singles])
    found = MarkerDetector(MarkerParams(dictionary=[yml, "DICT_6X6_250"]), binary_input=False).detect(mixed)
    left = {(d.dictionary, d.id) for d in found if d.center[0] < board.shape[1]}
    right = {(d.dictionary, d.id) for d in found if d.center[0] >= board.shape[1]}
    assert {i for _, i in left} == {d.id for d in alone} and all(name.endswith("tutorial_dict.yml") for name, _ in left)
    assert right == {("DICT_6X6_250", i) for i in cv_singles}  # the singles: 6X6_250 only, every one
