"""What the GUI sends a client: the debug views of one processed frame, encoded at the size shown
(JPEG; lossless PNG for 0/255 masks), the frame's metadata, and snapshots of every view."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..config import PipelineConfig, config_to_dict
from ..drawing import DEBUG_VIEWS, debug_views
from ..fileio import write_image, write_text
from ..pipeline import Pipeline
from ..types import Frame, FrameResult, ImarkerError
from .files import output_path

__all__ = ["VIEWS", "Packet", "render_views", "result_meta", "encode_views", "frame_meta", "write_snapshot", "intrinsics_origin"]

#: the views the page can show, in display order (:data:`imarker.drawing.DEBUG_VIEWS`)
VIEWS = DEBUG_VIEWS


@dataclass
class Packet:
    """One published frame: JSON metadata and the encoded images of the views being watched
    (JPEG; lossless PNG for 0/255 masks, so a mask stays a mask in the page)."""

    seq: int
    meta: dict[str, Any]
    jpegs: dict[str, bytes] = field(default_factory=dict)


def render_views(frame: Frame, result: FrameResult, pipe: Pipeline, views) -> dict[str, np.ndarray]:
    """The requested views of one processed frame as uint8 images (missing ones left out)."""
    m = pipe.config.marker
    return debug_views(frame, result, views, pipe.intrinsics, sizes=m.sizes, default_size=m.size)


def result_meta(result: FrameResult) -> dict[str, Any]:
    """``result`` as JSON-able metadata, with each marker's distance and the total time."""
    meta = result.to_dict()
    for d, out in zip(result.detections, meta["markers"]):
        out["distance"] = None if d.pose is None else d.pose.distance
    meta["timings_ms"]["total"] = round(result.timings.total, 4)
    return meta


def binary_views(result: FrameResult) -> dict[str, bool]:
    """Which of the mask-like views hold a 0/255 mask for this result."""
    return {"revealed": result.revealed_is_binary, "detector_input": result.detector_input_is_binary}


def encode_views(frame: Frame, result: FrameResult, pipe: Pipeline, views, max_width: int | None,
                 jpeg_quality: int) -> dict[str, bytes]:
    """The ``views`` of one processed frame encoded no wider than ``max_width`` px (None: full
    size): masks as PNG, the rest as JPEG of ``jpeg_quality``. Raises ImarkerError if encoding fails."""
    jpegs = {}
    binary = binary_views(result)
    for view, img in render_views(frame, result, pipe, sorted(views)).items():
        mask = binary.get(view, False)
        if max_width is not None and img.shape[1] > max_width:
            # encode at the size shown: a quarter of the pixels for a side-by-side grid
            size = (max_width, max(1, round(img.shape[0] * max_width / img.shape[1])))
            img = cv2.resize(img, size, interpolation=cv2.INTER_NEAREST if mask else cv2.INTER_AREA)
        if mask:
            ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        else:
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
        if not ok:
            raise ImarkerError(f"image encoding of the {view} view failed")
        jpegs[view] = buf.tobytes()
    return jpegs


def frame_meta(base: dict[str, Any], frame: Frame, result: FrameResult, seq: int, encode_s: float) -> dict[str, Any]:
    """The metadata of one published frame: the session's ``base`` state, the result, the frame's
    size and times, and ``encode_s`` (s) spent encoding its views."""
    meta = dict(base)
    meta.update(result_meta(result))
    h, w = frame.image.shape[:2]
    meta.update(
        seq=seq,
        width=w,
        height=h,
        encode_ms=round(encode_s * 1000.0, 3),
        t_acquired=frame.meta.get("gui_acquired", time.time()),
        t_published=time.time(),
        skipped=result.skipped,
        binary_views=binary_views(result),
        info={k: v for k, v in result.info.items() if isinstance(v, (int, float, str, bool))},
    )
    return meta


def write_snapshot(out_dir: str | Path, name: str, frame: Frame, result: FrameResult, pipe: Pipeline,
                   config: PipelineConfig) -> list[str]:
    """Write every view (PNG) and the result JSON (with ``config``) of one frame; returns file names."""
    written = []
    for view, img in render_views(frame, result, pipe, VIEWS).items():
        path = output_path(out_dir, f"{name}_{view}", ".png")
        write_image(path, img)  # atomic; raises ImarkerError naming the path
        written.append(path.name)
    path = output_path(out_dir, name, ".json")
    doc = {**result_meta(result), "config": config_to_dict(config)}
    write_text(path, json.dumps(doc, indent=2))
    written.append(path.name)
    return written


def intrinsics_origin(pipe: Pipeline, source_name: str) -> str:
    """Where the poses' camera model comes from: the ``camera`` file, the source's own model
    (the simulator's, a RealSense's, a bag's camera_info), or ``""`` (no poses)."""
    k = pipe.intrinsics
    if pipe.config.camera:
        return str(pipe.config.camera)
    if k is None:
        return ""
    return f"the source's own ({source_name}, {k.width}x{k.height})"
