"""Drawing of detections (outlines, ids, axes) on a copy of an image. Never used by the core."""

from __future__ import annotations

import cv2
import numpy as np

from .types import CameraIntrinsics, Detection, Frame, FrameResult, ImarkerError

__all__ = ["DEBUG_VIEWS", "debug_views", "draw_detections", "to_bgr"]

#: the debug views of a processed frame, in display order: the input, the reveal output, the
#: detector input (see :class:`~imarker.types.FrameResult`) and the annotated input
DEBUG_VIEWS = ("raw", "revealed", "detector_input", "detections")


def to_bgr(image: np.ndarray) -> np.ndarray:
    """A BGR copy of a grey or BGR image."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or not (
        image.ndim == 2 or (image.ndim == 3 and image.shape[2] in (1, 3))
    ):
        shape = getattr(image, "shape", None)
        raise ImarkerError(f"image must be a (H, W) or (H, W, 3) uint8 array, got {type(image).__name__} {shape}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    return image.copy()


def draw_detections(
    image: np.ndarray,
    detections: list[Detection],
    intrinsics: CameraIntrinsics | None = None,
    axis_length: float | None = None,
    sizes: dict[int, float] | None = None,
    default_size: float = 0.07,
) -> np.ndarray:
    """Annotated BGR copy of ``image``: quad outlines, the first corner, ids and (with a pose and
    intrinsics) the marker axes (x red, y green, z blue, half the marker side long)."""
    out = to_bgr(image)
    scale = max(1, round(max(out.shape[:2]) / 800))
    for d in detections:
        c = np.asarray(d.corners, dtype=np.float32)
        pts = np.round(c).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(out, [pts], True, (0, 255, 0), 2 * scale, cv2.LINE_AA)
        cv2.circle(out, tuple(int(v) for v in np.round(c[0])), 3 * scale, (0, 0, 255), -1, cv2.LINE_AA)
        label = f"id {d.id}" + (" (mirrored)" if d.mirrored else "")
        if d.pose is not None:
            label += f" {d.pose.distance:.2f} m"
        org = (int(c[:, 0].min()), int(c[:, 1].min()) - 6 * scale)
        cv2.putText(out, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale, (0, 0, 0), 3 * scale, cv2.LINE_AA)
        cv2.putText(out, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale, (255, 255, 255), scale, cv2.LINE_AA)
        if d.pose is not None and intrinsics is not None:
            size = (sizes or {}).get(d.id, default_size)
            length = axis_length if axis_length is not None else 0.5 * size
            cv2.drawFrameAxes(out, intrinsics.matrix, intrinsics.distortion, d.pose.rvec, d.pose.tvec, length, 2 * scale)
    return out


def debug_views(
    frame: Frame,
    result: FrameResult,
    views=DEBUG_VIEWS,
    intrinsics: CameraIntrinsics | None = None,
    sizes: dict[int, float] | None = None,
    default_size: float = 0.07,
) -> dict[str, np.ndarray]:
    """The requested :data:`DEBUG_VIEWS` of one processed frame as uint8 images, in the order asked.

    ``revealed`` and ``detector_input`` are present only when the pipeline kept them
    (``keep_images=True``) and the frame was not skipped; ``detections`` is drawn with
    :func:`draw_detections` (axes only with ``intrinsics``). The one builder of debug images for
    the CLI's ``--save-dir``, the GUI, the ROS node and the bag writer.

    Raises
    ------
    ImarkerError
        If a view name is not one of :data:`DEBUG_VIEWS`.
    """
    out: dict[str, np.ndarray] = {}
    for v in views:
        if v == "raw":
            out[v] = frame.image
        elif v == "revealed":
            if result.revealed is not None:
                out[v] = result.revealed
        elif v == "detector_input":
            if result.detector_input is not None:
                out[v] = result.detector_input
        elif v == "detections":
            out[v] = draw_detections(frame.image, result.detections, intrinsics, sizes=sizes, default_size=default_size)
        else:
            raise ImarkerError(f"unknown debug view {v!r}; choose from {', '.join(DEBUG_VIEWS)}")
    return out
