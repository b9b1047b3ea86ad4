"""Offline sources: image files, lists of images, folders (sorted by name) and video files."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Iterator

import cv2
import numpy as np

from ..fileio import decode_image
from ..types import Frame, ImarkerError
from .base import Source

__all__ = ["IMAGE_EXTENSIONS", "VIDEO_EXTENSIONS", "BAG_EXTENSIONS", "read_image", "ImageListSource", "VideoSource", "open_path"]

IMAGE_EXTENSIONS = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm", ".pnm", ".jp2", ".exr"}
VIDEO_EXTENSIONS = {".mp4", ".avi", ".mkv", ".mov", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv", ".flv", ".ogv", ".mjpeg", ".mjpg"}
BAG_EXTENSIONS = {".mcap", ".db3", ".bag"}

def read_image(path: str | Path) -> np.ndarray:
    """Read an image file as BGR uint8 (grey files stay (H, W)).

    Raises
    ------
    ImarkerError
        If the file is missing or is not a decodable image.
    """
    p = Path(path)
    if not p.is_file():
        raise ImarkerError(f"image file not found: {p}")
    try:
        data = np.fromfile(str(p), dtype=np.uint8)
    except OSError as exc:
        raise ImarkerError(f"cannot read image file {p}: {exc.strerror or exc}") from None
    img = decode_image(data, str(p))
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise ImarkerError(f"{p} has pixel type {img.dtype}; convert it to 8-bit")
    if img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    return img


class ImageListSource(Source):
    """Frames from image files in the given order (a folder is sorted by name)."""

    sequence = False  #: independent photos, unless the user says otherwise (stream.tracking)
    kind = "image files"

    def __init__(self, paths: list[str | Path], name: str | None = None, fps: float = 30.0) -> None:
        paths = [Path(p) for p in paths]
        if not paths:
            raise ImarkerError("no image files given")
        for p in paths:
            if not p.is_file():
                raise ImarkerError(f"image file not found: {p}")
        super().__init__(name or (str(paths[0]) if len(paths) == 1 else f"{paths[0]} (+{len(paths) - 1})"))
        self.paths = paths
        self.fps = fps

    @property
    def length(self) -> int:
        return len(self.paths)

    def _frames(self) -> Iterator[Frame]:
        for i, p in enumerate(self.paths):
            t0 = time.perf_counter()
            try:
                img = read_image(p)
            except ImarkerError as exc:
                if len(self.paths) == 1:
                    raise
                # one bad file in a folder must not hide the good ones after it
                self.lose(f"skipped frame {i}: {exc}")
                continue
            yield Frame(img, index=i, timestamp=i / self.fps, source=str(p), acquisition_ms=(time.perf_counter() - t0) * 1000.0)


class VideoSource(Source):
    """Frames from a video file through OpenCV's VideoCapture."""

    kind = "video file"

    def __init__(self, path: str | Path) -> None:
        p = Path(path)
        if not p.is_file():
            raise ImarkerError(f"video file not found: {p}")
        super().__init__(str(p))
        self.path = p
        # FFmpeg prints several lines per corrupt frame; the source reports lost frames itself
        # (one warning with the count). AV_LOG_QUIET; set the variable to debug FFmpeg.
        os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
        cap = cv2.VideoCapture(str(p))
        try:
            if not cap.isOpened():
                raise ImarkerError(f"{p} is not a readable video")
            count = cap.get(cv2.CAP_PROP_FRAME_COUNT)
            self._count = int(count) if np.isfinite(count) and 0 < count < 2**31 else 0
            fps = float(cap.get(cv2.CAP_PROP_FPS))
            # a broken header can claim 0, NaN or inf frames per second
            self.fps = fps if np.isfinite(fps) and 0 < fps < 10_000 else 30.0
            ok, _ = cap.read()
        finally:
            cap.release()
        if not ok:
            raise ImarkerError(f"video {p} has no frames")

    @property
    def length(self) -> int | None:
        return self._count if self._count > 0 else None

    def _frames(self) -> Iterator[Frame]:
        cap = cv2.VideoCapture(str(self.path))
        try:
            i = 0
            failed: list[int] = []
            consecutive = 0
            while True:
                t0 = time.perf_counter()
                ok, img = cap.read()
                if not ok:
                    # A corrupt frame in the middle: the decoder resumes at the next one, so go
                    # on up to the header's frame count (a lying header stops after 100 misses).
                    if i < self._count and consecutive < 100:
                        failed.append(i)
                        i += 1
                        consecutive += 1
                        continue
                    missing = len(failed) + max(self._count - i, 0)
                    if missing:
                        shown = ", ".join(str(f) for f in failed[:10]) + (", ..." if len(failed) > 10 else "")
                        self.lose(f"video {self.path}: {missing} of {max(self._count, i)} frames could not be decoded"
                                   + (f" (frames {shown})" if failed else ""))
                    return
                consecutive = 0
                pos = cap.get(cv2.CAP_PROP_POS_MSEC)
                ts = pos / 1000.0 if pos > 0 else i / self.fps
                yield Frame(img, index=i, timestamp=ts, source=str(self.path), acquisition_ms=(time.perf_counter() - t0) * 1000.0)
                i += 1
        finally:
            cap.release()


def _is_bag_dir(p: Path) -> bool:
    return p.is_dir() and (p / "metadata.yaml").is_file()


def open_path(spec: str, options: dict[str, Any]) -> Source:
    """Open a file-system path: image, folder of images, video, or ROS bag."""
    p = Path(spec)
    if not p.exists():
        raise ImarkerError(f"source not found: {spec}; pass an image, a folder, a video, a bag or a URI such as sim:")
    if p.suffix.lower() in BAG_EXTENSIONS or _is_bag_dir(p):
        from .bag import open_bag_source

        return open_bag_source(p, options)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_EXTENSIONS)
        if not files:
            raise ImarkerError(f"folder {p} holds no image files ({', '.join(sorted(IMAGE_EXTENSIONS))})")
        src = ImageListSource(files, name=str(p))
        return src
    ext = p.suffix.lower()
    if ext in VIDEO_EXTENSIONS:
        return VideoSource(p)
    if ext in IMAGE_EXTENSIONS:
        return ImageListSource([p])
    # Unknown extension: try as an image, then as a video, before giving up.
    try:
        read_image(p)
    except ImarkerError:
        pass
    else:
        return ImageListSource([p])
    cap = cv2.VideoCapture(str(p))
    ok = cap.isOpened() and cap.read()[0]
    cap.release()
    if ok:
        return VideoSource(p)
    raise ImarkerError(f"{p} is neither an image nor a video that OpenCV can read")
