"""Parameters of the stream shortcuts: searching near the markers of the last frames."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, field_validator

from .base import _Model

__all__ = ["StreamParams"]


_TRUE_FALSE = {"true": "on", "yes": "on", "1": "on", "false": "off", "no": "off", "0": "off"}


class StreamParams(_Model):
    """Shortcuts for streams (video, cameras, bags): search near the markers of the last frames.

    ``tracking: auto`` (the default) turns them on where the source is a sequence of one scene (a
    video, a camera, a bag, a ROS topic, a ``sim:`` sequence) and leaves them off for independent
    stills (a folder or a list of photos), which must be searched whole every time; the front ends
    decide (:func:`resolve_tracking`) and say which is in effect; a :class:`imarker.pipeline.Pipeline`
    given ``auto`` alone, without a source, searches whole frames. Measured with
    the defaults below on simulated 1024x768 pans (90 frames, 3 px/frame, six markers entering
    and leaving; ``benchmarks/throughput.py --compare``, sixth session, two runs), tracking against
    the full search per frame: detection rate within 1 % (masking 1.000 vs 0.996, temporal 1.000
    vs 0.992, spatial 1.000 vs 0.996, thresholding 0.341 both, printed 0.992 vs 1.000: two entering
    markers found two frames later), mean corner error equal or lower (masking 0.082 vs 0.084 px,
    thresholding 0.64 vs 0.92, temporal 0.48 vs 1.76, spatial 0.120 vs 0.122, printed 0.076 vs
    0.083), median time 2.2x (temporal) to 5.9x (masking) lower; against OpenCV's default
    ``detectMarkers`` on the grey frames 2.3x (spatial), 2.8x (temporal), 3.3x (masking), 4.2x
    (printed), 5.7x (thresholding). On the real-printed photos played as sequences: the same
    107/107 (swat-mapping, where tracking keeps failing and backs off) and 15/15 ids
    (pupil-rotation, 4x faster, corners within 0.30 px of the full search), no false ids.
    """

    tracking: Literal["auto", "on", "off"] = Field(
        "auto",
        description="search windows around the last frames' markers between full searches: on, off, or auto "
        "(on for video, cameras, bags, ROS topics and sim:, off for photo folders and lists); true/false = on/off",
    )

    @field_validator("tracking", mode="before")
    @classmethod
    def _tracking(cls, v: Any) -> Any:
        # (YAML booleans: _Model._yaml_switches; these are the words of ROS and GUI strings)
        if isinstance(v, str) and v.strip().lower() in _TRUE_FALSE:
            return _TRUE_FALSE[v.strip().lower()]
        return v

    @property
    def tracking_on(self) -> bool:
        """Whether the shortcuts are in effect (``auto`` undecided counts as off)."""
        return self.tracking == "on"

    full_every: int = Field(
        10, ge=1, le=1000,
        description="frames between full-resolution searches while tracking (a lost marker or an empty frame "
        "triggers one at once); a new marker away from the border is found within this many frames",
    )
    own_every: int = Field(
        4, ge=1, le=100,
        description="after this many frames with nothing tracked, the own quad search (recognition.candidates) runs on every "
        "n-th frame only: a new faint marker then waits at most n - 1 frames (docs/tuning.md)",
    )
    window_margin: float = Field(
        0.3, ge=0.2, le=5.0,
        description="padding around a tracked marker's predicted quad, in marker sides (the quiet zone and "
        "the prediction error must fit inside)",
    )
    motion_margin: float = Field(
        2.0, ge=0.0, le=10.0,
        description="extra padding per px/frame of the marker's last motion, in frames of motion "
        "(absorbs acceleration between frames)",
    )
    border_sides: float = Field(
        1.2, ge=0.0, le=10.0,
        description="width of the border strip searched for entering markers, in sides of the largest "
        "tracked marker (plus twice the fastest motion, px); 0 = no border search (new markers wait for a full search)",
    )
    inflow_only: bool = Field(
        True,
        description="search only the border strips where the scene enters (opposite to the tracked markers' mean "
        "image motion; all four while it is below still_px): a pan brings markers in on one or two sides",
    )
    still_px: float = Field(0.5, ge=0.0, le=50.0, description="image motion below this (px/frame) counts as no motion for inflow_only")
    border_every: int = Field(
        2, ge=1, le=100,
        description="frames between searches of each border strip while tracking; 1 = every frame: fewer searches save time, entering "
        "markers are found later (docs/tuning.md)",
    )
    border_travel: float = Field(
        0.1, ge=0.0, le=1.0,
        description="how far the scene may move into a border edge between searches of its strip, in smallest marker sides: more saves "
        "searches, finds entering markers later (docs/tuning.md)",
    )
    search_side_px: float = Field(
        40.0, ge=16.0, le=400.0,
        description="the border strip is downscaled until the smallest tracked marker's side is this many "
        "px (ArUco 3's minimum marker size); markers found there are decoded again at full resolution",
    )
    track_refine: Literal["auto", "subpix", "edges"] = Field(
        "auto",
        description="corner refinement of the tracked markers: edges = the detector's edge-line fit (auto), subpix = cv2.cornerSubPix, "
        "faster but coarser (docs/tuning.md)",
    )
    track_search_out: float = Field(
        0.5, ge=0.2, le=2.0,
        description="how far outside a tracked marker its edge-line fit looks for the outline, in cells (a full search's: 0.9): less is "
        "faster (docs/tuning.md)",
    )
    window_motion: Literal["tracks", "ecc"] = Field(
        "tracks",
        description="temporal mode between full searches: the reference frame is laid over the current one by the tracks' mean motion "
        "(tracks) or by ECC (ecc, ~3 ms) (docs/tuning.md)",
    )
    turn_strips: bool = Field(
        True,
        description="paste the left and right border strips into the search mosaic turned a quarter (a ~3x smaller mosaic to search); off"
        " = upright (docs/tuning.md)",
    )
    window_reveal: bool = Field(
        True,
        description="temporal and spatial modes between full searches: compute the difference image only in the searched windows; off = "
        "the whole frame (docs/tuning.md)",
    )
    reidentify_inside_px: float = Field(
        2.0, ge=0.0, le=100.0,
        description="a tracked marker predicted at least this many px (plus reidentify_inside_sides) inside the image is re-identified "
        "from its predicted corners, else searched in a window",
    )
    reidentify_inside_sides: float = Field(
        0.0, ge=0.0, le=2.0,
        description="the part of the re-identification's distance from the image edge that grows with the marker, in marker sides "
        "(docs/tuning.md)",
    )
    drop_outside_px: float | None = Field(
        2.0, ge=0.0, le=100.0,
        description="a tracked marker predicted more than this many px outside the image waits for the border strips; None = searched "
        "until a window's margin outside (docs/tuning.md)",
    )
    blank_known: bool = Field(
        True,
        description="clear the markers already found from the border strips' binary detector input, so they are not detected twice; grey "
        "inputs are searched as they are (docs/tuning.md)",
    )
    min_scale: float = Field(0.25, gt=0.0, le=1.0, description="lowest downscaling factor of the border search")
    prefetch: int = Field(
        2, ge=0, le=64,
        description="frames read ahead in a reader thread by imarker batch (sources.capture.ThreadedCapture, "
        "drop='never': acquisition overlapped with processing, no frame lost); 0 = read in the processing thread",
    )

