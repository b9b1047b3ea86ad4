"""imarker: detection of iMarkers, fiducial markers made of cholesteric spherical reflectors."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

# OpenCV's own cap on the pixels an image file may claim (read once, when cv2 loads): formats
# whose header imarker.fileio does not read are refused at 134 MP too (fileio.MAX_IMAGE_PIXELS).
os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", str(2**27))

__version__ = "0.1.0"

__all__ = [
    "CameraIntrinsics",
    "Detection",
    "Frame",
    "FrameResult",
    "ImarkerError",
    "Mode",
    "Polarization",
    "Pose",
    "StageTimings",
    "__version__",
    "detect",
]

if TYPE_CHECKING:  # pragma: no cover
    from .api import detect
    from .types import CameraIntrinsics, Detection, Frame, FrameResult, ImarkerError, Mode, Polarization, Pose, StageTimings


def __getattr__(name: str) -> Any:
    # The public types are imported on first use (PEP 562), so ``import imarker.cli.main``
    # costs no numpy: the CLI imports everything heavy inside main(), where Ctrl-C during
    # start-up is caught instead of printing a KeyboardInterrupt traceback.
    if name == "detect":
        from .api import detect

        return detect
    if name in __all__ and name != "__version__":
        from . import types

        return getattr(types, name)
    raise AttributeError(f"module 'imarker' has no attribute {name!r}")
