"""Shared types and the conventions every imarker module follows.

Conventions (stated once, here):

- Images are numpy arrays in OpenCV layout: ``(H, W, 3) uint8`` in **BGR** order, or ``(H, W)``
  uint8 for single-channel (grey, UV, IR) frames.
- Hue follows OpenCV: **0-179** (degrees / 2); saturation and value are 0-255.
- Pixel coordinates have their origin at the **centre of the top-left pixel**, x to the right,
  y down (OpenCV's convention).
- Marker corners are ``(4, 2) float32`` in OpenCV's order: **clockwise from the marker's
  top-left** corner as seen from the front: top-left, top-right, bottom-right, bottom-left.
  A mirrored marker (seen from behind through glass) keeps the marker's own corner order, which
  then runs counter-clockwise in the image.
- Lengths are **metres**, angles radians unless a name ends in ``_deg``, times in seconds
  unless a name ends in ``_ms``.
- The marker frame has its origin at the marker centre, x to the right, y up along the marker's
  face and **z out of the marker face, toward the camera** (OpenCV's IPPE_SQUARE object points).
- The camera frame is OpenCV's: x right, y down, z forward.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

__all__ = [
    "ImarkerError",
    "Mode",
    "Polarization",
    "CameraIntrinsics",
    "Pose",
    "Detection",
    "StageTimings",
    "StageClock",
    "STAGES",
    "Frame",
    "FrameResult",
    "check_image",
    "reading_order",
    "OWN",
    "OwnValue",
]


class ImarkerError(ValueError):
    """Bad input or bad configuration; the message names the argument and the fix.

    Front ends print it as a single ``error: ...`` line (exit status 2) without a traceback.
    """


def check_image(image: Any, name: str = "image", color: bool | None = None, min_side: int = 1, why: str = "") -> np.ndarray:
    """The one image check: an 8-bit ``(H, W)`` grey or ``(H, W, 3)`` BGR numpy array.

    ``color=True`` requires 3 channels (``why`` ends that message), False one; ``(H, W, 1)`` is
    returned as ``(H, W)`` (a view). ``min_side``: the smallest width and height allowed, px.
    Raises ImarkerError naming ``name`` and the fix.
    """
    if not isinstance(image, np.ndarray):
        raise ImarkerError(f"{name} must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ImarkerError(f"{name} must be uint8, got {image.dtype}; convert with cv2.convertScaleAbs or astype")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
        raise ImarkerError(f"{name} must be (H, W) or (H, W, 3), got shape {image.shape}")
    if image.shape[0] < min_side or image.shape[1] < min_side:
        raise ImarkerError(f"{name} is too small ({image.shape[1]}x{image.shape[0]} px); need at least {min_side}x{min_side}")
    if color is False and image.ndim != 2:
        raise ImarkerError(f"{name} must be a single-channel (H, W) grey image, got shape {image.shape}; "
                           "convert with cv2.cvtColor(..., cv2.COLOR_BGR2GRAY)")
    if color is True and image.ndim != 3:
        raise ImarkerError(f"{name} must be a colour (H, W, 3) BGR image{why}")
    return image


class Mode(str, enum.Enum):
    """How the hidden pattern is revealed; one value per sensor setup."""

    MASKING = "masking"  #: static single-vision, visible range: HSV colour masking
    THRESHOLDING = "thresholding"  #: static single-vision, UV/IR: grey-level range
    TEMPORAL = "temporal"  #: dynamic single-vision: subtraction of consecutive frames
    SPATIAL = "spatial"  #: dual-vision: subtraction of the aligned second view
    PRINTED = "printed"  #: no revealing: plain detection (the baseline)

    @classmethod
    def parse(cls, value: "Mode | str") -> "Mode":
        """Return the mode named by ``value`` (case-insensitive).

        Raises
        ------
        ImarkerError
            If the name is unknown; the message lists the valid names.
        """
        if isinstance(value, Mode):
            return value
        try:
            return cls(str(value).strip().lower())
        except ValueError:
            valid = ", ".join(m.value for m in cls)
            raise ImarkerError(f"mode must be one of {valid}, got {value!r}") from None

    @property
    def needs_pair(self) -> bool:
        """True when each processed item is two synchronized views."""
        return self is Mode.SPATIAL


class Polarization(str, enum.Enum):
    """State of a switchable polarizer for one frame (dynamic single-vision)."""

    ON = "on"
    OFF = "off"
    UNDEFINED = "undefined"  #: liquid crystal still relaxing: partial polarization
    UNKNOWN = "unknown"  #: no trigger information


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics with OpenCV's distortion model.

    Parameters
    ----------
    matrix : (3, 3) float64
        Camera matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` in pixels.
    distortion : (N,) float64
        OpenCV distortion coefficients (k1, k2, p1, p2[, k3, ...]); N in {0, 4, 5, 8, 12, 14}.
    width, height : int
        Image size the calibration is valid for, in pixels (0 when unknown).
    """

    matrix: np.ndarray
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))
    width: int = 0
    height: int = 0

    def __post_init__(self) -> None:
        try:
            k = np.asarray(self.matrix, dtype=np.float64)
            d = np.asarray(self.distortion, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise ImarkerError("camera matrix and distortion must be arrays of numbers, got "
                               f"{type(self.matrix).__name__} and {type(self.distortion).__name__}") from None
        for name in ("width", "height"):
            v = getattr(self, name)
            whole = isinstance(v, (int, np.integer)) or (isinstance(v, (float, np.floating)) and math.isfinite(v) and v == int(v))
            if isinstance(v, bool) or not whole:
                raise ImarkerError(f"CameraIntrinsics {name} must be an integer number of px (0 = unknown), got {v!r}")
            object.__setattr__(self, name, int(v))
        if k.shape != (3, 3):
            raise ImarkerError(f"camera matrix must be 3x3, got shape {k.shape}")
        if not np.all(np.isfinite(k)) or not np.all(np.isfinite(d)):
            raise ImarkerError("camera calibration contains NaN or infinite values; recalibrate the camera")
        if k[0, 0] <= 0 or k[1, 1] <= 0:
            raise ImarkerError(
                f"camera focal lengths must be positive, got fx={k[0, 0]}, fy={k[1, 1]}; "
                "check the calibration file"
            )
        if d.size not in (0, 4, 5, 8, 12, 14):
            raise ImarkerError(f"distortion must have 0, 4, 5, 8, 12 or 14 coefficients, got {d.size}")
        if self.width < 0 or self.height < 0:
            raise ImarkerError(f"image size must be non-negative, got {self.width}x{self.height}")
        object.__setattr__(self, "matrix", k)
        object.__setattr__(self, "distortion", d)

    @property
    def fx(self) -> float:
        return float(self.matrix[0, 0])

    @property
    def fy(self) -> float:
        return float(self.matrix[1, 1])

    @property
    def cx(self) -> float:
        return float(self.matrix[0, 2])

    @property
    def cy(self) -> float:
        return float(self.matrix[1, 2])

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> "CameraIntrinsics":
        """Ideal camera (no distortion, principal point at the centre) from a horizontal FOV."""
        if width <= 0 or height <= 0:
            raise ImarkerError(f"width and height must be positive, got {width}x{height}")
        if not 0 < hfov_deg < 180:
            raise ImarkerError(f"hfov_deg must be in (0, 180), got {hfov_deg}")
        f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        k = np.array([[f, 0, (width - 1) / 2.0], [0, f, (height - 1) / 2.0], [0, 0, 1]])
        return cls(k, np.zeros(5), width, height)

    def scaled(self, width: int, height: int) -> "CameraIntrinsics":
        """The same camera at another resolution (binning/resizing)."""
        if self.width <= 0 or self.height <= 0:
            raise ImarkerError("cannot rescale intrinsics whose image size is unknown")
        sx, sy = width / self.width, height / self.height
        k = self.matrix.copy()
        k[0, :] *= sx
        k[1, :] *= sy
        return CameraIntrinsics(k, self.distortion.copy(), width, height)

    def to_dict(self) -> dict[str, Any]:
        return {
            "matrix": self.matrix.tolist(),
            "distortion": self.distortion.tolist(),
            "width": self.width,
            "height": self.height,
        }


class _Deferred:
    """A dataclass field whose value may be given as a zero-argument callable, called on the
    field's first read and replaced by what it returns (``Pose.covariance``: a frame's
    covariances are computed in one pass when a consumer first reads one, not for every frame)."""

    def __set_name__(self, owner: type, name: str) -> None:
        self._slot = "_" + name

    def __get__(self, obj: Any, owner: type | None = None) -> Any:
        if obj is None:
            return None  # the field's default
        value = obj.__dict__.get(self._slot)
        if callable(value):
            value = value()
            obj.__dict__[self._slot] = value
        return value

    def __set__(self, obj: Any, value: Any) -> None:
        obj.__dict__[self._slot] = value


@dataclass(frozen=True)
class Pose:
    """6DoF pose of a marker in the camera frame.

    ``rvec``/``tvec`` map marker-frame points into the camera frame (OpenCV convention);
    ``tvec`` in metres. ``ambiguity`` is the ratio of the best to the second-best IPPE solution's
    reprojection error (0 = unambiguous, near 1 = the two flips fit equally well).
    """

    rvec: np.ndarray  # (3,) float64, Rodrigues vector
    tvec: np.ndarray  # (3,) float64, metres
    reprojection_error_px: float
    ambiguity: float
    alternative_rvec: np.ndarray | None = None
    alternative_tvec: np.ndarray | None = None
    #: (6, 6) covariance over (rvec, tvec), rad^2 and m^2 (:func:`imarker.pose.pose_covariances`);
    #: None = not estimated. May be given as a zero-argument callable returning it: it is then
    #: computed on first read (:func:`imarker.pose.estimate_poses` defers it so)
    covariance: np.ndarray | None = _Deferred()  # type: ignore[assignment]

    @property
    def rotation_matrix(self) -> np.ndarray:
        import cv2

        r, _ = cv2.Rodrigues(np.asarray(self.rvec, dtype=np.float64))
        return r

    @property
    def distance(self) -> float:
        """Distance from the camera centre to the marker centre, metres."""
        return float(np.linalg.norm(self.tvec))

    def to_dict(self) -> dict[str, Any]:
        return {
            "rvec": [float(v) for v in np.asarray(self.rvec).reshape(3)],
            "tvec": [float(v) for v in np.asarray(self.tvec).reshape(3)],
            "reprojection_error_px": float(self.reprojection_error_px),
            "ambiguity": float(self.ambiguity),
            **({"covariance": np.asarray(self.covariance, np.float64).tolist()}
               if self.covariance is not None and np.all(np.isfinite(self.covariance)) else {}),
        }


@dataclass(frozen=True)
class Detection:
    """One decoded marker.

    ``corners`` is ``(4, 2) float32`` in the pixel coordinates of the first source, in the
    marker's own corner order (see the module docstring). ``pose`` is None until
    :func:`imarker.pose.estimate_pose` is applied (and stays None without intrinsics).
    """

    id: int
    corners: np.ndarray
    dictionary: str
    mirrored: bool = False
    inverted: bool = False  #: decoded as white-on-black (CSR cells formed the white cells)
    pose: Pose | None = None
    tracked_pose: Pose | None = None  #: pose after flip rejection and filtering (tracking on)
    #: code bits read wrong: the inner cells read at ``corners`` against the dictionary code of
    #: ``id`` (apriltag's ``hamming``); -1 = not measured
    hamming: int = -1
    #: decision margin 0..1: the code cell nearest the black/white threshold, its distance from it
    #: on the side the code expects over half the black/white contrast (0 when any bit reads wrong;
    #: :func:`imarker.recognition.decode_confidence`); -1 = not measured
    margin: float = -1.0

    @property
    def center(self) -> np.ndarray:
        return np.asarray(self.corners, dtype=np.float64).mean(axis=0)

    @property
    def side_px(self) -> float:
        """Mean side length of the quad, pixels."""
        c = np.asarray(self.corners, dtype=np.float64)
        return float(np.linalg.norm(c - c[[1, 2, 3, 0]], axis=1).mean())

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": int(self.id),
            "corners": [[float(x), float(y)] for x, y in np.asarray(self.corners).reshape(4, 2)],
            "pose": None if self.pose is None else self.pose.to_dict(),
            "dictionary": self.dictionary,
            "mirrored": bool(self.mirrored),
            "inverted": bool(self.inverted),
            "hamming": int(self.hamming),
            "margin": round(float(self.margin), 4),
            **({"tracked_pose": self.tracked_pose.to_dict()} if self.tracked_pose is not None else {}),
        }


STAGES = ("acquisition", "preprocessing", "processing", "postprocessing", "recognition")


@dataclass
class StageTimings:
    """The paper's five stage timings for one frame, milliseconds (pose counts as recognition)."""

    acquisition: float = 0.0
    preprocessing: float = 0.0
    processing: float = 0.0
    postprocessing: float = 0.0
    recognition: float = 0.0

    @property
    def total(self) -> float:
        return self.acquisition + self.preprocessing + self.processing + self.postprocessing + self.recognition

    def to_dict(self) -> dict[str, float]:
        return {s: round(float(getattr(self, s)), 4) for s in STAGES}

    def timed(self, stage: str) -> "StageClock":
        """A context manager adding the wall time of its block (ms) to ``stage`` (the one way the
        pipeline stamps its stages)::

            with timings.timed("recognition"):
                detections = detector.detect(binary)

        Raises ImarkerError for a name not in :data:`STAGES`.
        """
        return StageClock(self, stage)


class StageClock:
    """The context manager :meth:`StageTimings.timed` returns (``time.perf_counter``, ms)."""

    __slots__ = ("_timings", "_stage", "_t0")

    def __init__(self, timings: StageTimings, stage: str) -> None:
        if stage not in STAGES:
            raise ImarkerError(f"stage must be one of {', '.join(STAGES)}, got {stage!r}")
        self._timings, self._stage, self._t0 = timings, stage, 0.0

    def __enter__(self) -> "StageClock":
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        t = self._timings
        setattr(t, self._stage, getattr(t, self._stage) + (time.perf_counter() - self._t0) * 1000.0)


@dataclass
class Frame:
    """One acquired item: a frame, or a synchronized pair for dual vision.

    Attributes
    ----------
    image : (H, W, 3) or (H, W) uint8
        The frame (the first, transmitted view for a pair).
    second : (H, W, 3) or (H, W) uint8 or None
        The second (reflected) view of a dual-vision pair.
    index : int
        Position in the stream, from 0.
    timestamp : float
        Capture time, seconds (source clock).
    source : str
        Human-readable origin (path, URI, topic).
    acquisition_ms : float
        Time the source spent producing this item (read, decode, wait).
    polarization : Polarization
        Switchable-polarizer state when the source knows it.
    meta : mapping
        Source-specific extras (ground truth from the simulator, device stamps).
    """

    image: np.ndarray
    index: int = 0
    timestamp: float = 0.0
    source: str = ""
    acquisition_ms: float = 0.0
    second: np.ndarray | None = None
    polarization: Polarization = Polarization.UNKNOWN
    meta: Mapping[str, Any] = field(default_factory=dict)


@dataclass
class FrameResult:
    """What the pipeline returns for one frame.

    ``skipped`` names why no detection was attempted (e.g. the first frame of a temporal stream,
    an undefined-polarization frame); it is ``""`` when the frame was processed. ``timestamp`` is
    the source's capture time in seconds (file order at the source fps, video PTS, bag stamp,
    camera clock); ``bundles`` holds one :class:`imarker.bundle.BundlePose` per visible bundle
    when a marker map is configured.

    The two intermediate images are kept only when the pipeline is asked to keep them
    (``Pipeline(keep_images=True)``); both are ``(H, W) uint8``:

    - ``revealed``: the reveal stage's output, before post-processing. A 0/255 mask in masking
      mode and for thresholding with a range or a single window; a grey difference image in
      temporal and spatial modes; the (median-filtered) grey frame for multi-window
      thresholding and printed mode. ``revealed_is_binary`` says which.
    - ``detector_input``: the image handed to the marker detector, after post-processing: 0/255
      when a threshold was applied or the reveal output was already binary, else grey (the
      detector then thresholds it itself). ``detector_input_is_binary`` says which.
    """

    index: int
    source: str
    detections: list[Detection]
    timings: StageTimings
    timestamp: float = 0.0
    skipped: str = ""
    revealed: np.ndarray | None = None
    detector_input: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)
    revealed_is_binary: bool = False
    detector_input_is_binary: bool = False
    bundles: list[Any] = field(default_factory=list)  #: imarker.bundle.BundlePose per visible bundle

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "frame": int(self.index),
            "timestamp": float(self.timestamp),
            "source": self.source,
            "markers": [d.to_dict() for d in self.detections],
            "timings_ms": self.timings.to_dict(),
        }
        if self.bundles:
            out["bundles"] = [b.to_dict() for b in self.bundles]
        if self.skipped:
            out["skipped"] = self.skipped
        return out


def reading_order(d: Detection) -> tuple[int, float, float]:
    """The sort key of a frame's detections in its outputs: by id, then by place."""
    x, y = d.corners.sum(axis=0).tolist()  # (one reduction: a frame's outputs sort every detection)
    return int(d.id), x, y


class OwnValue:
    """The default of :meth:`imarker.pipeline.Pipeline.process`'s per-frame options: the
    pipeline's own value."""

    def __repr__(self) -> str:
        return "OWN"


#: ``Pipeline.process(frame, intrinsics=OWN)``: the pipeline's own intrinsics (``Pipeline.intrinsics``)
OWN = OwnValue()
