"""The simulator's ground truth: each marker's true corners and pose per frame, and a rendered frame."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import math
from typing import Callable

import cv2
import numpy as np

from ..geometry import matrix_to_rvec
from ..types import CameraIntrinsics, Polarization
from .canvas import project_h

__all__ = ["MarkerTruth", "FrameTruth", "Rendered", "marker_corners", "object_corners", "truth_markers"]

_OBJ = None


def object_corners(size: float) -> np.ndarray:
    h = size / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def marker_corners(rvec, tvec, size: float, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Image corners ``(4, 2) float64`` of a marker (OpenCV order, distortion applied): exactly
    ``cv2.projectPoints`` of the IPPE_SQUARE object points."""
    pts, _ = cv2.projectPoints(
        object_corners(size), np.asarray(rvec, float), np.asarray(tvec, float), intrinsics.matrix, intrinsics.distortion
    )
    return pts.reshape(4, 2)


@dataclass(frozen=True)
class MarkerTruth:
    """Ground truth of one marker in one frame (first view)."""

    id: int
    dictionary: str
    size: float  #: m
    corners: np.ndarray  #: (4, 2) float64, OpenCV order, first-view pixels
    rvec: np.ndarray  #: (3,) marker -> camera, at this frame
    tvec: np.ndarray  #: (3,) m
    kind: str  #: imarker | printed
    csr_cells: str
    visible_fraction: float  #: share of the marker's area inside the image and not occluded
    view_angle_deg: float  #: angle between the marker normal and the line of sight
    corners_second: np.ndarray | None = None  #: dual: corners in the second view

    @property
    def distance(self) -> float:
        return float(np.linalg.norm(self.tvec))

    def to_dict(self) -> dict[str, Any]:
        d = {
            "id": int(self.id),
            "dictionary": self.dictionary,
            "size": float(self.size),
            "corners": np.asarray(self.corners).round(4).tolist(),
            "rvec": [float(x) for x in self.rvec],
            "tvec": [float(x) for x in self.tvec],
            "kind": self.kind,
            "csr_cells": self.csr_cells,
            "visible_fraction": round(float(self.visible_fraction), 4),
            "view_angle_deg": round(float(self.view_angle_deg), 3),
        }
        if self.corners_second is not None:
            d["corners_second"] = np.asarray(self.corners_second).round(4).tolist()
        return d


@dataclass(frozen=True)
class FrameTruth:
    """Ground truth of one rendered frame (or pair)."""

    index: int
    timestamp: float  #: s, start of the frame period
    polarization: Polarization  #: dynamic: from the LC state; UNKNOWN otherwise
    lc_swap: float | None  #: dynamic: mean fraction of handedness swapped by the LC over the exposure
    exposure_ms: float
    gain: float
    markers: tuple[MarkerTruth, ...]
    homography: np.ndarray | None = None  #: dual: 3x3, x_first ~ H @ x_second
    second_timestamp: float | None = None  #: dual: capture time of the second view
    view: str = "sensor"  #: sensor | unpolarized
    mean_electrons: float = 0.0  #: mean collected signal, e- per pixel (first view)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "index": int(self.index),
            "timestamp": round(float(self.timestamp), 9),
            "polarization": self.polarization.value,
            "lc_swap": None if self.lc_swap is None else round(float(self.lc_swap), 5),
            "exposure_ms": round(float(self.exposure_ms), 5),
            "gain": round(float(self.gain), 5),
            "mean_electrons": round(float(self.mean_electrons), 3),
            "view": self.view,
            "markers": [m.to_dict() for m in self.markers],
        }
        if self.homography is not None:
            d["homography"] = np.asarray(self.homography).tolist()
            d["second_timestamp"] = self.second_timestamp
        return d


class Rendered(tuple):
    """``(image, second, truth)``; ``second`` is None unless the setup is dual."""

    __slots__ = ()

    def __new__(cls, image: np.ndarray, second: np.ndarray | None, truth: FrameTruth):
        return super().__new__(cls, (image, second, truth))

    @property
    def image(self) -> np.ndarray:
        return self[0]

    @property
    def second(self) -> np.ndarray | None:
        return self[1]

    @property
    def truth(self) -> FrameTruth:
        return self[2]


def truth_markers(scene, intr: CameraIntrinsics, rotation_at: Callable[[float], np.ndarray], index: int,
                  hom: np.ndarray | None) -> tuple[MarkerTruth, ...]:
    """Every marker's truth in frame ``index`` of ``scene`` seen through ``intr`` (width, height
    set): ``rotation_at(t_frames)`` is the camera jitter; ``hom`` the dual rig's homography (None:
    one view)."""
    w, h = intr.width, intr.height
    rot = rotation_at(float(index))
    out = []
    occ = None
    if scene.occluders:
        occ = np.zeros((h, w), np.uint8)
        for oc in scene.occluders:
            cv2.fillPoly(occ, [np.round(np.asarray(oc.points_px) * 16).astype(np.int32)], 1, cv2.LINE_8, shift=4)
    for m in scene.markers:
        r = rot @ m.rotation
        t = rot @ np.asarray(m.tvec, float)
        rvec = matrix_to_rvec(r)
        corners = marker_corners(rvec, t, m.size, intr)
        # visible share of the marker area (inside the image, not occluded)
        poly = np.zeros((h, w), np.uint8)
        cv2.fillConvexPoly(poly, np.round(corners * 16).astype(np.int32), 1, cv2.LINE_8, shift=4)
        area_in = float(poly.sum())
        d1, d2 = corners[2] - corners[0], corners[3] - corners[1]
        area = 0.5 * abs(float(d1[0] * d2[1] - d1[1] * d2[0]))
        vis = area_in if occ is None else float((poly & (1 - occ)).sum())
        frac = 0.0 if area <= 0 else min(1.0, vis / area)
        los = -t / np.linalg.norm(t)
        ang = math.degrees(math.acos(min(1.0, abs(float(np.dot(r[:, 2], los))))))
        c2 = None
        if hom is not None:
            tf = index + scene.setup.sync_offset_frames
            rot2 = rotation_at(tf)
            r2 = rot2 @ m.rotation
            t2 = rot2 @ np.asarray(m.tvec, float)
            c1b = marker_corners(matrix_to_rvec(r2), t2, m.size, intr)
            c2 = project_h(np.linalg.inv(hom), c1b)
        out.append(
            MarkerTruth(
                id=m.id, dictionary=m.dictionary, size=m.size, corners=corners, rvec=rvec, tvec=t,
                kind=m.kind, csr_cells=m.csr_cells, visible_fraction=frac, view_angle_deg=ang, corners_second=c2,
            )
        )
    return tuple(out)
