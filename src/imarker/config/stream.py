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
        if isinstance(v, bool):
            return "on" if v else "off"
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
        description="frames between searches of each border strip while tracking; 1 = every frame. The side edges' "
        "searches fall a frame after the top and bottom ones, so a diagonal pan's two inflow strips take turns (one strip "
        "per frame instead of two every other frame: on the 90-frame masking pan, 3 px/frame, consecutive runs, median CPU "
        "ms 2.8 -> 2.3, printed 2.3 -> 2.4 within noise, detection rate and corner error unchanged). A marker entering is "
        "found at most border_every - 1 frames after it becomes wholly visible, or border_travel of its side further in where a "
        "slow pan makes that longer (tests/test_streaming.py holds both bounds "
        "against the full search). Measured before the stagger (same run per sequence, every 1/2/3: median CPU ms, detection "
        "rate, entering latency in frames): "
        "simulated 1024x768 masking pan, 90 frames at 3 px/frame, 2 entries: 9.0/8.2/8.0 ms, 1.000/1.000/0.998, "
        "latency 0,0 / 0,0 / 1,0 (full search 0.996); 80 frames at 6 px/frame, 12 markers, 4 entries: masking 15.6/14.0/12.4 ms, "
        "temporal 15.7/13.5/13.0 ms, printed 14.0/13.0/12.2 ms, detection rate 1.000 and latency 0 in each",
    )
    border_travel: float = Field(
        0.1, ge=0.0, le=1.0,
        description="how far the scene may move into a border edge between two searches of its strip, in sides of the "
        "smallest tracked marker (about 0.7 of a 7-cell marker's cells at 0.1): an edge the scene enters at v px/frame "
        "is searched every max(border_every, travel // v) frames, so the border search costs what the motion brings in, "
        "and a marker entering is found at most this far in after it is wholly visible; the strip widens to hold it "
        "(border_sides plus this). 0 = every border_every frames at any speed. Measured on the simulated 1024x768 pans (sixth "
        "session, interleaved A/B in one run, 3 runs each, median CPU ms 0 -> 0.1, detection rate; corner error equal): 90 "
        "frames at 3 px/frame (left edge every 3 frames, top every 10) masking 1.68 -> 1.15 (1.000 -> 0.999), printed "
        "1.59 -> 1.07 (1.000 -> 0.992: two markers found 2 frames later), thresholding 0.89 -> 0.67, temporal 2.86 -> "
        "2.77, spatial 3.41 -> 2.95 (1.000 -> 0.999); 80 frames at 6 px/frame masking 1.68 -> 1.53, printed 1.97 -> 1.69, "
        "spatial 3.15 -> 2.93, rates equal. 0.25 lost 1.1 % of the masking pan's detections (one marker found 6 frames later)",
    )
    search_side_px: float = Field(
        40.0, ge=16.0, le=400.0,
        description="the border strip is downscaled until the smallest tracked marker's side is this many "
        "px (ArUco 3's minimum marker size); markers found there are decoded again at full resolution",
    )
    track_refine: Literal["auto", "subpix", "edges"] = Field(
        "auto",
        description="corner refinement of the tracked markers from their predicted corners: edges = the detector's "
        "edge-line fit (recognition.refine_corners_batch, one vectorised call for every track), subpix = "
        "cv2.cornerSubPix (one call per search size), auto = edges. Measured on the 90-frame simulated pans of "
        "benchmarks/throughput.py (same run, with recognition's gamma-linearised edge centroid), mean corner error and "
        "median ms edges/subpix/full search: masking 0.081/0.159/0.084 px, 15.3/10.0/23.9 ms; thresholding "
        "0.64/1.28/0.92 px, 7.5/4.6/11.0 ms; on a small 24-frame temporal pan 1.59/1.78/1.59 px; on the real "
        "pupil-rotation photos (10 deg/frame) subpix lands up to 2.1 px from the full search's edge fit",
    )
    track_search_out: float = Field(
        0.5, ge=0.2, le=2.0,
        description="how far outside a tracked marker its edge-line fit searches for the outline, in marker cells (a "
        "full search's is recognition.edge_search_out, 0.9: a detector's corners may be further off than a prediction, "
        "whose correction is held under 0.2 cells + 1 px). Measured on the simulated 1024x768 pans (interleaved A/B, 3 "
        "runs each, median CPU ms 0.9 -> 0.5, detection rate and mean corner error): 90 frames at 3 px/frame masking "
        "1.66 -> 1.53 (0.0815 -> 0.0816 px), printed 1.59 -> 1.46 (0.0761 -> 0.0762), spatial 3.31 -> 3.24 (0.1201 "
        "both), temporal 2.54 -> 2.46 (0.4845 both); 80 frames at 6 px/frame masking 1.85 -> 1.75 (0.0951 both), printed "
        "1.71 -> 1.60 (0.0902 both), temporal 2.75 -> 2.67 (0.7434 -> 0.7424); detection rates equal",
    )
    window_motion: Literal["tracks", "ecc"] = Field(
        "tracks",
        description="temporal mode between full searches (with window_reveal): the reference frame is laid over "
        "the current one by the tracked markers' mean image motion (tracks) instead of ECC on the whole frame "
        "(ecc, ~3 ms at 1024x768); full searches always use the revealer's own alignment. Measured on the 90-frame "
        "simulated temporal pan (same run): tracks 12.4 ms, rate 0.989, corner error 0.54 px; ecc 16.3 ms, 0.989, "
        "1.79 px; tracking off 16.9 ms, 0.985, 1.79 px (ECC finds no texture there and leaves the frames unaligned)",
    )
    turn_strips: bool = Field(
        True,
        description="paste the left and right border strips into the search mosaic turned a quarter (they then "
        "share a row with the top or bottom strip: a ~3x smaller mosaic to reveal and search); off = upright. "
        "Measured on the 90-frame simulated pans (same run): masking 13.4 against 15.7 ms, printed 7.3 against "
        "7.9 ms, detection rate and corner error unchanged",
    )
    window_reveal: bool = Field(
        True,
        description="temporal and spatial modes between full searches: compute the difference image only in the "
        "searched windows (the reference or second view warped into each window) instead of the whole frame; "
        "off = the whole frame is revealed and the windows cut from it. Masking, thresholding and printed always "
        "reveal only the windows. Measured on the 90-frame simulated pans of benchmarks/throughput.py (3 px/frame, "
        "same run, CPU ms median): spatial 16.7 on / 18.8 off / 19.5 tracking off, detection rate 0.996 each, "
        "corner error 0.167/0.165/0.173 px",
    )
    reidentify_inside_px: float = Field(
        2.0, ge=0.0, le=100.0,
        description="a tracked marker predicted at least this many px (plus reidentify_inside_sides of its side) inside "
        "the image is re-identified from its predicted corners; nearer the edge it is detected again in a padded window",
    )
    reidentify_inside_sides: float = Field(
        0.0, ge=0.0, le=2.0,
        description="the part of the re-identification's distance from the image edge that grows with the marker, in "
        "marker sides. Measured on the simulated 1024x768 pans (fifth session, interleaved in one run, 3 runs each, median "
        "CPU ms 0.2 -> 0, detection rate and mean corner error equal to 4 decimals in every mode): 90 frames at 3 px/frame "
        "masking 1.86 -> 1.74, thresholding 0.83 -> 0.79, temporal 3.17 -> 3.11, spatial 3.67 -> 3.56 (0.1203 -> 0.1201 px), "
        "printed 2.04 -> 1.96; 80 frames at 6 px/frame masking 2.03 -> 1.98, temporal 2.83 -> 2.76, spatial 3.58 -> 3.53. "
        "(0.2 was chosen when spatial corners landed worse near the edge, 0.124 against 0.120 px, before a tracked window "
        "held the edge fit's reach)",
    )
    drop_outside_px: float | None = Field(
        2.0, ge=0.0, le=100.0,
        description="a tracked marker predicted more than this many px outside the image is no longer searched until "
        "the border strips find it whole again (a quad cut by the image edge cannot be decoded); None = searched in a "
        "window until it is a window's margin outside. Measured on the 90-frame simulated pans (3 px/frame, interleaved per "
        "mode, median / mean CPU ms None against 2): masking 13.1/16.4 against 12.8/15.5, thresholding 7.3/8.3 against "
        "6.9/7.4, temporal 18.4/19.7 against 17.8/18.5, spatial 12.1/14.9 against 11.9/13.8, printed 11.8/12.8 against "
        "11.5/12.0; detection rate and corner error unchanged in every mode",
    )
    blank_known: bool = Field(
        True,
        description="clear the markers already found in a frame (grown by one cell plus 2 px) from the border "
        "strips' binary detector input before the strip search (masking, temporal, spatial): they are not detected "
        "and decoded a second time; grey detector inputs (printed, adaptive thresholding) are searched as they are. "
        "Measured on the 90-frame simulated pans (3 px/frame, interleaved in one run, median CPU ms off/on): masking 12.5/12.3, "
        "temporal 17.6/16.6, spatial 17.8/16.4; detection rate and corner error unchanged (0.991/0.081 px, 0.996/0.49, "
        "0.996/0.120)",
    )
    min_scale: float = Field(0.25, gt=0.0, le=1.0, description="lowest downscaling factor of the border search")
    prefetch: int = Field(
        2, ge=0, le=64,
        description="frames read ahead in a reader thread by imarker batch (sources.capture.ThreadedCapture, "
        "drop='never': acquisition overlapped with processing, no frame lost); 0 = read in the processing thread",
    )

