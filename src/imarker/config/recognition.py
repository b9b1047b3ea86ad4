"""Parameters of marker recognition: which markers, the candidate search, the escalation
pass and the corner refinement."""

from __future__ import annotations

import re
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator

from .base import _Model, _odd_or_zero, renamed_key, renamed_value

__all__ = ["MAX_IDS", "MarkerParams", "EscalationParams", "RetryParams", "OwnQuadParams", "RecognitionParams"]


#: most entries of marker.ids, marker.sizes and marker.frames (the largest dictionary,
#: DICT_APRILTAG_36h10, has 2320 ids); 100k ids made each GUI export block for 8-15 s
MAX_IDS = 4096
_FRAME_NAME = re.compile(r"[A-Za-z0-9_./-]{1,200}")


class MarkerParams(_Model):
    """Which markers to look for and their physical sizes."""

    dictionary: str = Field(
        "DICT_ARUCO_ORIGINAL",
        description="ArUco/AprilTag dictionary (4x4_50, apriltag_36h11), a custom dictionary .yml in OpenCV's format, "
        "or several (a list or comma-separated), searched together",
    )
    size: float = Field(0.07, gt=0, le=1000, description="default marker side length (black border, outer edge), metres")
    sizes: dict[int, float] = Field(default_factory=dict, max_length=MAX_IDS, description="per-id side lengths, metres")
    ids: list[int] = Field(default_factory=list, max_length=MAX_IDS, description="ids to report; empty = all")
    frames: dict[int, str] = Field(default_factory=dict, max_length=MAX_IDS, description="per-id TF child frame names")
    allow_mirrored: bool = Field(False, description="also decode mirror-image markers (seen from behind glass)")
    corner_noise_px: float = Field(
        0.2, ge=0, le=10,
        description="corner noise (std per image coordinate) behind each pose's covariance and the floor of a bundle's, px; 0 = none",
    )

    @field_validator("dictionary", mode="before")
    @classmethod
    def _dictionary(cls, v: Any) -> str:
        # one canonical string (comma-separated when several): a ROS string parameter, a GUI text
        # field and a CLI flag carry it as they carry one name
        from ..dictionaries import resolve_dictionaries

        return ",".join(resolve_dictionaries(v))

    @field_validator("sizes")
    @classmethod
    def _sizes(cls, v: dict[int, float]) -> dict[int, float]:
        for k, s in v.items():
            if not s > 0:
                raise ValueError(f"marker size for id {k} must be > 0 metres, got {s}")
            if not s <= 1000:
                raise ValueError(f"marker size for id {k} must be at most 1000 metres, got {s}")
        return v

    @field_validator("ids")
    @classmethod
    def _ids(cls, v: list[int]) -> list[int]:
        bad = [i for i in v if not 0 <= i < 2**31]
        if bad:
            raise ValueError(f"marker ids must be in 0-{2**31 - 1}, got {bad[:5]}")
        return v

    @field_validator("frames")
    @classmethod
    def _frames(cls, v: dict[int, str]) -> dict[int, str]:
        bad = {k: f for k, f in v.items() if not _FRAME_NAME.fullmatch(f)}
        if bad:
            raise ValueError(f"TF frame names must be 1-200 characters of letters, digits, _ / . -, got {bad}")
        return v

    @property
    def dictionaries(self) -> tuple[str, ...]:
        """The canonical names of the dictionaries searched, in the order given."""
        return tuple(self.dictionary.split(","))

    def size_of(self, marker_id: int) -> float:
        """Side length of ``marker_id`` in metres."""
        return float(self.sizes.get(int(marker_id), self.size))


class EscalationParams(_Model):
    """The escalation pass: a bounded second look at candidate quads that did not decode.

    OpenCV rejects a quad when its cells, read once at the contour's corners with one Otsu
    threshold, miss the dictionary. Code-like quads (grey-level contrast inside) get, in order: a
    direct read of their cells at edge-refined corners (both polarities; cell means, then cell
    medians against specks), all quads in one vectorised pass, and, for small or steeply
    foreshortened quads still undecoded, a contour search in an upscaled crop (plain, negative,
    despeckled, CLAHE). Every step is bounded: ``max_candidates`` quads and ``max_crops`` crop
    searches per pass, so the worst case per frame is one direct-read pass (~1 ms) plus
    ``max_crops`` OpenCV searches of a ~200x200 crop (~1 ms each); the time spent is in
    ``MarkerDetector.last_timings["escalation"]``.
    """

    max_candidates: int = Field(
        12, ge=0, le=200,
        description="code-like quads escalated per pass, most contrast first; bounds the pass's cost (0 = no escalation)",
    )
    min_spread: float = Field(
        8.0, ge=0, le=128,
        description="grey-level std inside a quad's inner 60 % for it to count as code-like, grey levels; "
        "grid and net cells, blobs and window panes are flatter (simulated grid/net scenes: < 5)",
    )
    inner_fraction: float = Field(0.6, gt=0, le=1, description="part of the quad (about its centre) whose spread is measured")
    min_side_factor: float = Field(
        0.5, gt=0, le=1, description="quads with a mean side under this x recognition.min_side_px are not escalated"
    )
    samples_per_cell: int = Field(
        3, ge=1, le=7, description="samples per cell and axis in the direct read (averaged: 3 -> 9 per cell)"
    )
    sample_span: float = Field(
        0.5, gt=0, le=1, description="part of each cell (about its centre) the samples cover; the rest is blur from the neighbours"
    )
    max_correction_rate: float = Field(
        0.34, ge=0, le=1,
        description="bit errors a direct read may correct, as a fraction of the dictionary's correction capacity "
        "(OpenCV's default is 0.6 for its own read); 36h11: 1 bit of 5",
    )
    max_random_match: float = Field(
        2e-4, gt=0, le=1,
        description="the direct read corrects only as many bits as keep the chance of a random pattern reading as a code below this; "
        "denser dictionaries (4x4, 16h5) are left to OpenCV (docs/tuning.md)",
    )
    max_border_errors: float = Field(
        0.1, ge=0, le=1, description="fraction of border cells a direct read may find on the wrong side of its threshold"
    )
    min_contrast: float = Field(
        7.0, ge=0, le=255, description="grey-level gap between the two cell classes of a direct read (docs/faint-codes.md)"
    )
    despeckle_kernel: int = Field(
        5,
        description="median kernel of the crop search's despeckled pass against CSR glitter and sensor specks, odd px; 0 = off "
        "(docs/tuning.md)",
    )
    edge_search_in: float = Field(
        0.5, ge=0, le=2,
        description="the edge search before a direct read reaches this many cells inside the quad "
        "(recognition.edge_search_in=0.9 here lost one 36h11 tag of 109 on the real corridor photos)",
    )
    max_crops: int = Field(
        1, ge=0, le=20, description="contour searches in upscaled crops per pass (each ~1 ms; each polarity and CLAHE counts one)"
    )
    crop_max_side_px: float = Field(
        48.0, gt=0, le=1000, description="quads with a mean side up to this many px get the crop search"
    )
    crop_steep_ratio: float = Field(
        2.0, ge=1, le=20, description="quads whose longest side is at least this x the shortest (steep views) get it too"
    )
    crop_target_side_px: float = Field(
        75.0, gt=0, le=1000, description="the crop is upscaled until its quad's short side is about this long, px"
    )
    crop_min_scale: float = Field(1.5, ge=1, le=8, description="smallest upscale factor of a crop")
    crop_max_scale: float = Field(3.0, ge=1, le=8, description="largest upscale factor of a crop")
    crop_margin: float = Field(0.75, ge=0, le=4, description="crop margin around the quad, in short sides (+4 px)")
    clahe_clip: float = Field(
        2.0, ge=0, le=40, description="CLAHE clip limit of the last crop search (faint transparent markers); 0 = skip it"
    )
    coarse_factor: float = Field(
        4.0, ge=0, le=16,
        description="grey frames with no decode: their negative, shrunk by this factor, is searched once more for large faint markers "
        "(~1/16 of a search); 0 = off (docs/tuning.md)",
    )
    coarse_window: int = Field(
        23, ge=3, le=255, description="the coarse search's one adaptive-threshold window, px of the shrunk frame"
    )

    @field_validator("despeckle_kernel")
    @classmethod
    def _kernel(cls, v: int, info) -> int:
        return _odd_or_zero(info.field_name, v)

    @model_validator(mode="after")
    def _scales(self) -> EscalationParams:
        if 0 < self.coarse_factor <= 1:
            raise ValueError(f"coarse_factor ({self.coarse_factor}) must be 0 (off) or > 1")
        if self.crop_min_scale > self.crop_max_scale:
            raise ValueError(f"crop_min_scale ({self.crop_min_scale}) must be <= crop_max_scale ({self.crop_max_scale})")
        return self


class OwnQuadParams(_Model):
    """imarker's own candidate quad search (:mod:`imarker.recognition.quads`; measurements in docs/faint-codes.md)."""

    tile: int = Field(
        2, ge=1, le=16, description="binarisation tile, px; the min/max window spans 3 x 3 tiles (small: a 1-cell quiet zone stays apart)",
    )
    min_contrast: float = Field(8.0, ge=1, le=128, description="grey levels a pixel's window must span to be called dark or bright")
    median: bool = Field(True, description="a 3 x 3 median first: isolated glitter specks up to 2 x 2 px vanish")
    decimate: float = Field(1.0, ge=1, le=4, description="search a copy shrunk by this factor; corners are refined at full resolution")
    max_rms: float = Field(0.06, gt=0, le=0.5, description="a side's rms distance from its line, fraction of the mean side (+0.7 px)")
    coarse_decimate: float = Field(
        2.0, ge=0, le=8,
        description="a second search on a copy shrunk by this factor finds large codes whose border is wider than the window; 0 = off",
    )
    coarse_min_side_px: float = Field(
        40.0, ge=0, le=10000, description="smallest mean side the second search keeps, px (smaller: the first's)",
    )
    max_quads: int = Field(40, ge=0, le=500, description="own quads read per pass, most inner contrast first; bounds the cost")
    min_spread: float = Field(
        4.0, ge=0, le=128, description="grey-level std inside an own quad's inner 60 % for it to be read, grey levels",
    )
    max_crops: int = Field(
        4, ge=0, le=20, description="OpenCV searches in crops of unread own quads per pass (each polarity and despeckle one)",
    )
    inset_cells: float = Field(
        1.0, ge=0, le=3, description="each own quad is also read this many cells inside (a quiet zone merged with the border); 0 = off",
    )
    edge_search_out: float = Field(
        0.35, ge=0, le=2, description="an own decode's edge fit reaches this many cells outside its outline (glow: further out)",
    )
    open_sides: bool = Field(
        True, description="also quads with three sides on a region's outline, the fourth along its straight edge (a merged border side)",
    )
    open_side_eps: float = Field(2.5, gt=0, le=10, description="open-side quads: outline simplification tolerance, px (searched image)")
    open_side_turn: float = Field(
        15.0, gt=0, le=45, description="open-side quads: largest turn between the fourth side and the outline beyond its ends, degrees",
    )
    open_side_max: int = Field(200, ge=1, le=5000, description="open-side quads kept per image and class (dark, bright); bounds the cost")
    views: bool = Field(
        True, description="also search the reveal's views (dual vision: the outline their difference cancels); cells read in the reveal",
    )
    faint_spread: float = Field(
        22.0, ge=0, le=128,
        description="auto: the own search also runs where a decoded marker's inner grey-level std in the searched image is below "
        "this, grey levels; 0 = off (docs/tuning.md)",
    )
    align_grow: float = Field(
        0.25, ge=0, le=2, description="an unread own quad is read with its grid grown and shrunk by up to this many cells; 0 = off",
    )
    align_shift: float = Field(
        0.25, ge=0, le=1, description="and shifted by up to this many cells along each axis (the aligned read); 0 = off",
    )
    align_step: float = Field(0.25, ge=0.05, le=1, description="step of the aligned read's grow and shift, cells")
    align_despeckled: bool = Field(True, description="the aligned read also reads a 3 x 3 median of the image (glitter on 2-5 px cells)")

    @model_validator(mode="after")
    def _coarse(self) -> OwnQuadParams:
        if 0 < self.coarse_decimate <= 1:
            raise ValueError(f"coarse_decimate ({self.coarse_decimate}) must be 0 (off) or > 1")
        return self


class RecognitionParams(_Model):
    """Marker detection on the binary (or grey) image: OpenCV's contour search, the escalation
    pass for quads that did not decode, edge-line corner refinement, rejection rules."""

    candidates: Literal["auto", "both", "own", "opencv"] = Field(
        "auto",
        description="quad sources: auto = imarker's own search (faint, speckled codes) on the grey image where OpenCV's decodes nothing "
        "or only faint codes (own.faint_spread); both; own; opencv",
    )
    own: OwnQuadParams = Field(OwnQuadParams(), description="imarker's own candidate quad search (faint, speckled codes)")
    escalate: Literal["auto", "off"] = Field(
        "auto",
        description="auto = code-like quads that did not decode get the escalation pass (recognition.escalation: direct "
        "read, despeckled read, upscaled-crop search); off = OpenCV's read only, faster, fewer faint codes",
    )
    corner_refinement: Literal["edges", "contour", "none"] = Field(
        "edges",
        description="edges = lines fitted to the four outer edges on the grey image (cornerSubPix where that fails); contour = "
        "OpenCV's contour refinement",
    )
    min_side_px: float = Field(
        8.0, gt=0, le=10000,
        description="smallest marker side to accept, px (AprilTag 3 decodes 36h11 tags of ~8 px; 12 px lost every tag "
        "of a 320x240 photo of 30 small tags)",
    )
    candidate_side_factor: float = Field(
        0.9, gt=0, le=1,
        description="OpenCV's contour search keeps quads down to this x min_side_px (~7 px: refinement may grow them)",
    )
    decimate: float = Field(
        1.0, ge=1, le=4,
        description="grey frames: search candidates on the frame shrunk by this factor (AprilTag's quad_decimate), "
        "refine corners and read undecoded quads at full resolution; 1 = full-resolution search",
    )
    reject_uniform: bool = Field(
        True, description="reject codes whose inner bits are all equal (blob false positives), unless listed in marker.ids"
    )
    both_polarities: bool = Field(True, description="decode black-on-white and white-on-black markers")
    grey_window_min: int = Field(
        13, ge=3, le=255,
        description="smallest adaptive-threshold window on grey frames, px (OpenCV's default 3): more windows find a few more tags at "
        "more time (docs/tuning.md)",
    )
    grey_window_max: int = Field(
        13, ge=3, le=255, description="largest adaptive-threshold window on grey frames, px (OpenCV's default: 23)"
    )
    grey_window_step: int = Field(16, ge=1, le=255, description="window step on grey frames, px (OpenCV's default: 10)")
    binary_window: int = Field(
        15, ge=3, le=255, description="the one thresholding window of OpenCV's search on revealed binary masks (mask_candidates opencv, "
        "the escalation's crops), px",
    )
    mask_candidates: Literal["contours", "opencv"] = Field(
        "contours",
        description="quad source of revealed binary masks: contours = their outlines traced directly and read by the direct read; "
        "opencv = OpenCV's detectMarkers on the mask (docs/tuning.md)",
    )
    binary_crop: bool = Field(
        True,
        description="with mask_candidates opencv, search only the bounding box of a binary input's foreground (the same detections "
        "in less time); off = the whole image (docs/tuning.md)",
    )
    polygon_accuracy: float = Field(
        0.05, gt=0, le=0.5, description="polygon approximation tolerance, fraction of the contour's perimeter (OpenCV's default 0.03)"
    )
    min_corner_distance: float = Field(
        0.05, ge=0, le=0.5, description="smallest corner distance, fraction of the perimeter (OpenCV's default 0.05)"
    )
    edge_points: int = Field(14, ge=6, le=64, description="points per side in the edge-line refinement")
    edge_search_in: float = Field(
        0.5, ge=0, le=2,
        description="edge search reaches this many cells inside the quad: further in sharpens simulated corners but moves face-on ones "
        "(docs/tuning.md)",
    )
    edge_search_out: float = Field(0.9, ge=0, le=2, description="edge search reaches this many cells outside the quad")
    edge_gamma: float = Field(
        1.6, ge=0.2, le=5,
        description="edges are located on grey levels linearised as (v / 255) ** edge_gamma, so gamma encoding does not pull corners "
        "inside; 1 = off; difference images are left linear (docs/tuning.md)",
    )
    edge_peak_px: float = Field(
        2.5, gt=0, le=5,
        description="each edge point is the centroid of its step's gradient within this many px of the maximum: narrower truncates "
        "blurred steps (docs/tuning.md)",
    )
    edge_peak_floor: float = Field(
        0.25, ge=0, lt=1, description="the centroid keeps the contiguous gradient samples above this fraction of the maximum"
    )
    edge_peak_cells: float = Field(
        0.3, gt=0, le=2,
        description="the edge centroid also stays within this many cells of the gradient maximum, leaving out a second step just outside "
        "the code (a UV sheet's margin) (docs/tuning.md)",
    )
    edge_max_shift: float = Field(
        1.2, ge=0, le=5, description="an edge-refined corner may move this many cells (at least 1.5 px); else cornerSubPix"
    )
    edge_step_px: float = Field(
        0.5, ge=0.1, le=2,
        description="spacing of the edge search's samples along each side's normal, px: finer costs more samples without better "
        "corners (docs/tuning.md)",
    )
    edge_min_step: float = Field(
        2.0, ge=0, le=255, description="a point of the edge line counts only when its step exceeds this many grey levels "
        "(the gradient over one px); 6 lost a masking frame of 24 and a UV frame of 24 on calibrated simulated scenes"
    )
    edge_weight_fraction: float = Field(
        0.3, ge=0, le=1,
        description="an edge point counts only when its step is at least this fraction of its side's strongest, so points on a "
        "glare or a shadow drop out (docs/tuning.md)",
    )
    edge_min_points: int = Field(
        6, ge=2, le=64, description="points each side needs for its line (a refit after outlier rejection: one fewer); else "
        "the corner falls back to cornerSubPix",
    )
    edge_outlier_medians: float = Field(
        3.125, gt=0, le=20,
        description="an edge point farther from its side's first line than this many median residuals is dropped and the line refitted: "
        "lower drops more good points (docs/tuning.md)",
    )
    edge_outlier_floor_px: float = Field(
        0.5, ge=0, le=10,
            description="the edge refit drops a point only when it is also at least this many px off its line (sharp straight edges leave"
            " ~0.05 px)",
    )
    escalation: EscalationParams = Field(
        EscalationParams(), description="the escalation pass: a bounded second look at code-like quads that did not decode")

    @model_validator(mode="before")
    @classmethod
    def _renamed(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for key, value in data.items():
                message = renamed_key(f"recognition.{key}") or renamed_value(f"recognition.{key}", value)
                if message:
                    raise ValueError(message)
        return data

    @model_validator(mode="after")
    def _windows(self) -> RecognitionParams:
        if self.candidates == "own" and self.escalate == "off":
            raise ValueError("candidates 'own' needs escalate 'auto': the own quads are read by the escalation pass")
        if self.grey_window_min > self.grey_window_max:
            raise ValueError(f"grey_window_min ({self.grey_window_min}) must be <= grey_window_max ({self.grey_window_max})")
        return self


#: the escalation pass's parameters under their old name (``recognition.retry`` is now ``recognition.escalation``)
RetryParams = EscalationParams
