"""Drawing of detections (outlines, ids, axes) on a copy of an image. Never used by the core."""

from __future__ import annotations

import cv2
import numpy as np

from .types import CameraIntrinsics, Detection, Frame, FrameResult, ImarkerError, check_image

__all__ = ["DEBUG_VIEWS", "debug_views", "draw_detections", "draw_bundles", "label_layout", "to_bgr"]

_FONT = cv2.FONT_HERSHEY_SIMPLEX
#: label text height as a fraction of the image's short side (0.04: 19 px at 480, readable when a
#: 640x480 view is shown at half size), and its floor in px
_LABEL_HEIGHT = 0.04
_LABEL_MIN_PX = 12

#: the debug views of a processed frame, in display order: the input, the reveal output, the
#: detector input (see :class:`~imarker.types.FrameResult`) and the annotated input
DEBUG_VIEWS = ("raw", "revealed", "detector_input", "detections")


def to_bgr(image: np.ndarray) -> np.ndarray:
    """A BGR copy of a grey or BGR image."""
    image = check_image(image, "image")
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
        if d.pose is not None and intrinsics is not None:
            size = (sizes or {}).get(d.id, default_size)
            length = axis_length if axis_length is not None else 0.5 * size
            cv2.drawFrameAxes(out, intrinsics.matrix, intrinsics.distortion, d.pose.rvec, d.pose.tvec, length, 2 * scale)
    for label in label_layout(detections, out.shape):  # on top of every outline and axis
        x0, y0, x1, y1 = label["box"]
        cv2.rectangle(out, (x0, y0), (x1 - 1, y1 - 1), (0, 0, 0), -1)
        for text, org in zip(label["lines"], label["origins"]):
            cv2.putText(out, text, org, _FONT, label["font_scale"], (255, 255, 255), label["thickness"], cv2.LINE_AA)
    return out


def _bbox(corners) -> tuple[int, int, int, int]:
    c = np.asarray(corners, dtype=np.float64)
    return int(c[:, 0].min()), int(c[:, 1].min()), int(np.ceil(c[:, 0].max())) + 1, int(np.ceil(c[:, 1].max())) + 1


def _overlaps(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def label_layout(detections: list[Detection], shape: tuple[int, ...]) -> list[dict]:
    """Where :func:`draw_detections` writes each marker's label, without two labels overlapping.

    A label is ``id N`` (``(m)`` when mirrored) over the distance ``0.61 m`` when posed, white on
    a black box whose text is :data:`_LABEL_HEIGHT` of the image's short side high (at least
    12 px). It sits centred above its marker, else below it, else is moved down until it is clear
    of the labels already placed and of the other markers (of the labels only, when no position
    is clear of both); boxes stay inside the image.

    Returns one dict per detection: ``lines``, ``box`` ``(x0, y0, x1, y1)`` (exclusive ends),
    ``origins`` (text baselines), ``font_scale``, ``thickness``.
    """
    h, w = shape[:2]
    text_h = max(_LABEL_MIN_PX, round(_LABEL_HEIGHT * min(h, w)))
    font_scale = text_h / cv2.getTextSize("0", _FONT, 1.0, 1)[0][1]
    thickness = max(1, round(text_h / 12))
    pad, gap = max(2, text_h // 4), max(2, text_h // 3)
    placed: list[tuple[int, int, int, int]] = []
    quads = [_bbox(d.corners) for d in detections]
    out: list[dict] = []
    for i, d in enumerate(detections):
        lines = [f"id {d.id}" + (" (m)" if d.mirrored else "")]
        if d.pose is not None:
            lines.append(f"{d.pose.distance:.2f} m")
        widths = [cv2.getTextSize(t, _FONT, font_scale, thickness)[0][0] for t in lines]
        bw = max(widths) + 2 * pad
        bh = len(lines) * text_h + (len(lines) - 1) * gap + 2 * pad
        c = np.asarray(d.corners, dtype=np.float64)
        cx = float(c[:, 0].mean())
        x0 = int(round(min(max(cx - bw / 2, 0), max(w - bw, 0))))
        tops = [int(c[:, 1].min()) - bh - 3, int(c[:, 1].max()) + 3]
        tops += [tops[-1] + k * (bh + 2) for k in range(1, 40)]
        box = None
        others = [q for j, q in enumerate(quads) if j != i]
        for obstacles in (placed + others, placed):  # clear of other markers too, if possible
            for top in tops:
                top = min(max(top, 0), max(h - bh, 0))
                cand = (x0, top, x0 + bw, top + bh)
                if not any(_overlaps(cand, o) for o in obstacles):
                    box = cand
                    break
            if box is not None:
                break
        if box is None:  # crowded beyond 40 positions: the first, even if it overlaps
            top = min(max(tops[0], 0), max(h - bh, 0))
            box = (x0, top, x0 + bw, top + bh)
        placed.append(box)
        origins = [(box[0] + pad, box[1] + pad + text_h + i * (text_h + gap)) for i in range(len(lines))]
        out.append({"lines": lines, "box": box, "origins": origins, "font_scale": font_scale, "thickness": thickness})
    return out


def draw_bundles(
    image: np.ndarray,
    bundles: list,
    detections: list[Detection],
    intrinsics: CameraIntrinsics | None,
    axis_length: float = 0.1,
) -> np.ndarray:
    """Annotated BGR copy of ``image``: the members each bundle used outlined in cyan (rejected
    ones in magenta), the bundle name, and (with intrinsics) the bundle axes ``axis_length`` m
    long, drawn with its tracked pose when there is one. ``bundles`` are
    :class:`imarker.bundle.BundlePose` objects."""
    out = to_bgr(image)
    if not bundles:
        return out
    if not axis_length > 0:
        raise ImarkerError(f"axis_length must be > 0 m, got {axis_length}")
    scale = max(1, round(max(out.shape[:2]) / 800))
    by_id = {d.id: d for d in detections}
    for b in bundles:
        for ids, colour in ((b.members, (255, 255, 0)), (b.rejected, (255, 0, 255))):
            for i in ids:
                if i in by_id:
                    pts = np.round(np.asarray(by_id[i].corners, np.float32)).astype(np.int32).reshape(-1, 1, 2)
                    cv2.polylines(out, [pts], True, colour, 3 * scale, cv2.LINE_AA)
        pose = b.tracked if b.tracked is not None else b.pose
        if intrinsics is not None:
            cv2.drawFrameAxes(out, intrinsics.matrix, intrinsics.distortion, pose.rvec, pose.tvec, axis_length, 3 * scale)
            org_pt, _ = cv2.projectPoints(np.zeros((1, 3)), pose.rvec, pose.tvec, intrinsics.matrix, intrinsics.distortion)
            org = tuple(int(v) for v in np.round(org_pt.reshape(2)) + np.array([8, 20]) * scale)
        else:
            c = np.concatenate([np.asarray(by_id[i].corners) for i in b.members if i in by_id] or [np.zeros((1, 2))])
            org = (int(c[:, 0].min()), int(c[:, 1].max()) + 18 * scale)
        label = f"{b.name} ({len(b.members)} members) {float(np.linalg.norm(pose.tvec)):.2f} m"
        cv2.putText(out, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.55 * scale, (0, 0, 0), 3 * scale, cv2.LINE_AA)
        cv2.putText(out, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.55 * scale, (255, 255, 0), scale, cv2.LINE_AA)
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
            if result.bundles:
                out[v] = draw_bundles(out[v], result.bundles, result.detections, intrinsics)
        else:
            raise ImarkerError(f"unknown debug view {v!r}; choose from {', '.join(DEBUG_VIEWS)}")
    return out
