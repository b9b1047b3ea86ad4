"""The calibration the node poses with, ROS-free: camera_info's or the camera file's, fitted to each image size.

The node keeps one :class:`NodeCalibration`: the ``camera`` parameter's file gives a start value,
each changed ``camera_info`` replaces it (:meth:`NodeCalibration.camera_info`), and every image
asks for the intrinsics of its own size (:meth:`NodeCalibration.fitted`, through
:func:`image_geometry`, the one size check of :func:`imarker.camera.fit_intrinsics`).

Example
-------
>>> cal = NodeCalibration(None)
>>> cal.camera_info([500.0, 0, 320, 0, 500, 240, 0, 0, 1], [0.0] * 5, [0.0] * 12, 640, 480, rectified=False)
'calibrated'
>>> intr, note = cal.fitted(320, 240)
>>> round(intr.matrix[0, 0]), note.startswith("info: ")
(250, True)
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..camera import fit_intrinsics, intrinsics_from_camera_info
from ..types import CameraIntrinsics, ImarkerError

__all__ = ["image_geometry", "NodeCalibration"]


def image_geometry(calib: CameraIntrinsics | None, width: int, height: int) -> tuple[CameraIntrinsics | None, str]:
    """The intrinsics valid for a ``width`` x ``height`` image, and a note.

    :func:`imarker.camera.fit_intrinsics` (the check the CLI, library and GUI make) as the node
    needs it: ``(calib, "")`` when the sizes match (or the calibrated size is unknown), the scaled
    intrinsics and an ``"info: ..."`` note for an exact integer binning, and ``(None, "error: ...")``
    for any other size (no pose is published; ids and corners are).
    """
    if calib is None:
        return None, ""
    try:
        fitted, note = fit_intrinsics(calib, width, height)
    except ImarkerError as exc:
        return None, f"error: {exc}; no pose is published until they match"
    return fitted, (f"info: {note}" if note else "")


class NodeCalibration:
    """camera_info's calibration (when it is calibrated) or else the ``camera`` file's, and the
    intrinsics fitted to each image size (remembered per size and calibration).

    Parameters
    ----------
    file : CameraIntrinsics or None
        The ``camera`` parameter's calibration (None: no file).
    """

    def __init__(self, file: CameraIntrinsics | None) -> None:
        self.file = file
        self.info: CameraIntrinsics | None = None  #: from camera_info
        self.info_key: tuple | None = None  #: the last camera_info taken (None: none yet)
        self._fitted: dict[tuple, tuple[CameraIntrinsics | None, str]] = {}

    @property
    def intrinsics(self) -> CameraIntrinsics | None:
        """The calibration used for poses: camera_info's, else the file's; None = no pose."""
        return self.info if self.info is not None else self.file

    def set_file(self, file: CameraIntrinsics | None) -> None:
        """The ``camera`` file's calibration (after a parameter change); sizes are fitted again."""
        self.file = file
        self._fitted.clear()

    def camera_info(self, k: Sequence[float], d: Sequence[float], p: Sequence[float], width: int, height: int,
                    rectified: bool) -> str:
        """Take a camera_info's fields (``rectified``: P gives the camera matrix, no distortion).

        Returns ``"unchanged"`` (the one already taken), ``"uncalibrated"`` (K, or P when
        ``rectified``, is all zeros: no camera_info calibration) or ``"calibrated"``.

        Raises
        ------
        ImarkerError
            When the fields give no valid calibration (the camera_info calibration is dropped).
        """
        key = (tuple(k), tuple(d), tuple(p), int(width), int(height), bool(rectified))
        if key == self.info_key:
            return "unchanged"
        self.info_key = key
        self._fitted.clear()
        self.info = None
        if not np.any(np.asarray(p if rectified else k, dtype=np.float64)):
            return "uncalibrated"
        self.info = intrinsics_from_camera_info(k, d, width, height, p=p, rectified=rectified)
        return "calibrated"

    def fitted(self, width: int, height: int) -> tuple[CameraIntrinsics | None, str]:
        """The intrinsics for a ``width`` x ``height`` image (:func:`image_geometry`) and a note:
        ``"error: ..."`` each time the size does not fit (no pose), ``"info: ..."`` the first time
        a binned size is scaled, else ``""``."""
        calib = self.intrinsics
        key = (id(calib), int(width), int(height))
        first = key not in self._fitted
        if first:
            self._fitted[key] = image_geometry(calib, width, height)
        intr, note = self._fitted[key]
        if note.startswith("error: ") or (first and note):
            return intr, note
        return intr, ""
