"""Unit tests of imarker.sources.files and the path side of open_source."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from imarker.sources import open_source
from imarker.sources.files import ImageListSource, VideoSource, read_image
from imarker.sources.pair import PairSource
from imarker.types import ImarkerError


def _img(value: int, shape=(24, 32, 3)) -> np.ndarray:
    return np.full(shape, value, np.uint8)


def _write(path, value, shape=(24, 32, 3)):
    cv2.imwrite(str(path), _img(value, shape))
    return path


def test_read_image_keeps_bgr_and_grey_layouts(tmp_path):
    bgr = np.zeros((10, 12, 3), np.uint8)
    bgr[..., 2] = 200
    cv2.imwrite(str(tmp_path / "c.png"), bgr)
    np.testing.assert_array_equal(read_image(tmp_path / "c.png"), bgr)
    cv2.imwrite(str(tmp_path / "g.png"), bgr[..., 2])
    assert read_image(tmp_path / "g.png").shape == (10, 12)


def test_read_image_converts_16_bit_and_alpha(tmp_path):
    cv2.imwrite(str(tmp_path / "w.png"), np.full((8, 8), 40000, np.uint16))
    img = read_image(tmp_path / "w.png")
    assert img.dtype == np.uint8 and int(img[0, 0]) == 40000 >> 8
    cv2.imwrite(str(tmp_path / "a.png"), np.full((8, 8, 4), 90, np.uint8))
    assert read_image(tmp_path / "a.png").shape == (8, 8, 3)


def test_read_image_missing_and_not_an_image(tmp_path):
    with pytest.raises(ImarkerError, match="image file not found: .*nope.png"):
        read_image(tmp_path / "nope.png")
    bad = tmp_path / "fake.png"
    bad.write_text("this is not a PNG")
    with pytest.raises(ImarkerError, match="fake.png is not a readable image"):
        read_image(bad)


def test_single_image_source(tmp_path):
    p = _write(tmp_path / "a.png", 10)
    with open_source(str(p)) as src:
        frames = list(src)
    assert len(src) == 1 and len(frames) == 1
    assert frames[0].source == str(p) and frames[0].index == 0 and frames[0].acquisition_ms > 0
    assert int(frames[0].image[0, 0, 0]) == 10


def test_list_of_images_keeps_the_given_order(tmp_path):
    paths = [_write(tmp_path / f"{n}.png", v) for n, v in (("b", 20), ("a", 10), ("c", 30))]
    src = open_source([str(p) for p in paths])
    frames = list(src)
    assert [int(f.image[0, 0, 0]) for f in frames] == [20, 10, 30]
    assert [f.index for f in frames] == [0, 1, 2] and src.length == 3
    assert all(f.acquisition_ms > 0 for f in frames)
    assert frames[1].timestamp > frames[0].timestamp


def test_folder_is_sorted_by_name_and_skips_other_files(tmp_path):
    for name, v in (("frame_002.png", 2), ("frame_000.png", 0), ("frame_001.jpg", 1)):
        _write(tmp_path / name, v * 50)
    (tmp_path / "notes.txt").write_text("not an image")
    frames = list(open_source(str(tmp_path)))
    assert [f.source.rsplit("/", 1)[-1] for f in frames] == ["frame_000.png", "frame_001.jpg", "frame_002.png"]
    assert [round(int(f.image[0, 0, 0]) / 50) for f in frames] == [0, 1, 2]


def test_empty_folder_is_an_error(tmp_path):
    (tmp_path / "x.txt").write_text("")
    with pytest.raises(ImarkerError, match="holds no image files"):
        open_source(str(tmp_path))


def _video(path, n, size=(64, 48)):
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, size)
    assert vw.isOpened()
    for i in range(n):
        vw.write(np.full((size[1], size[0], 3), 20 + 40 * i, np.uint8))
    vw.release()
    return path


def test_video_source_yields_every_frame_in_order(tmp_path):
    p = _video(tmp_path / "v.avi", 5)
    src = open_source(str(p))
    assert isinstance(src, VideoSource) and src.length == 5
    frames = list(src)
    assert len(frames) == 5 and [f.index for f in frames] == list(range(5))
    means = [float(f.image.mean()) for f in frames]
    assert means == sorted(means) and abs(means[0] - 20) < 5
    assert all(f.acquisition_ms > 0 for f in frames) and frames[0].image.shape == (48, 64, 3)


def test_video_with_no_frames_is_an_error(tmp_path):
    p = _video(tmp_path / "empty.avi", 0)
    with pytest.raises(ImarkerError, match=r"(has no frames|not a readable video)"):
        open_source(str(p))


def test_non_video_file_with_a_video_extension_is_an_error(tmp_path):
    p = tmp_path / "junk.mp4"
    p.write_bytes(b"\x00\x01junk" * 100)
    with pytest.raises(ImarkerError, match="junk.mp4"):
        open_source(str(p))


def test_unknown_extension_is_sniffed_as_an_image(tmp_path):
    ok, buf = cv2.imencode(".png", _img(77))
    p = tmp_path / "frame.data"
    p.write_bytes(buf.tobytes())
    frames = list(open_source(str(p)))
    assert int(frames[0].image[0, 0, 0]) == 77


def test_file_that_is_neither_image_nor_video_is_an_error(tmp_path):
    p = tmp_path / "readme.txt"
    p.write_text("hello")
    with pytest.raises(ImarkerError, match="readme.txt is neither an image nor a video"):
        open_source(str(p))


def test_missing_path_is_an_error(tmp_path):
    with pytest.raises(ImarkerError, match="source not found: .*gone.png"):
        open_source(str(tmp_path / "gone.png"))
    with pytest.raises(ImarkerError, match="image file not found"):
        ImageListSource([tmp_path / "gone.png"])
    with pytest.raises(ImarkerError, match="no image files given"):
        ImageListSource([])
    with pytest.raises(ImarkerError, match="no source given"):
        open_source([])


def test_image_that_is_not_an_image_fails_when_read(tmp_path):
    bad = tmp_path / "bad.jpg"
    bad.write_text("not a jpeg")
    src = open_source(str(bad))
    with pytest.raises(ImarkerError, match="bad.jpg is not a readable image"):
        list(src)


def test_pair_of_files_gives_frames_with_a_second_view(tmp_path):
    a = _write(tmp_path / "a.png", 10)
    b = _write(tmp_path / "b.png", 90)
    src = open_source([str(a), str(b)], pair=True)
    assert isinstance(src, PairSource) and src.is_pair and src.length == 1
    (f,) = list(src)
    assert int(f.image[0, 0, 0]) == 10 and int(f.second[0, 0, 0]) == 90 and f.acquisition_ms > 0


def test_pair_with_different_sizes_is_an_error_or_resized_on_request(tmp_path):
    a = _write(tmp_path / "a.png", 10, (24, 32, 3))
    b = _write(tmp_path / "b.png", 90, (12, 16, 3))
    with pytest.raises(ImarkerError, match=r"views differ in size \(32x24 vs 16x12\)"):
        list(open_source([str(a), str(b)], pair=True))
    (f,) = list(open_source([str(a), str(b)], pair=True, resize_second=True))
    assert f.second.shape == f.image.shape


def test_pair_needs_exactly_two_sources(tmp_path):
    a = _write(tmp_path / "a.png", 10)
    with pytest.raises(ImarkerError, match="needs exactly two sources"):
        open_source([str(a)], pair=True)
