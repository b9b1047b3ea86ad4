"""imarker: detection of iMarkers, fiducial markers made of cholesteric spherical reflectors."""

from .types import CameraIntrinsics, Detection, Frame, FrameResult, ImarkerError, Mode, Polarization, Pose, StageTimings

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
]
