"""Parameters of the pose stages over the detections: marker maps (bundles) and pose tracking."""

from __future__ import annotations

from pydantic import Field

from .base import _Model

__all__ = ["MapParams", "TrackingParams"]


class MapParams(_Model):
    """Marker maps (bundles): one pose per visible bundle from all its members' corners.

    Defaults measured on rendered 640x480 printed bundles (5 cm members at 0.7 m; plane at 0 and
    30 deg, box; 3 seeds each): under the best IPPE pose of one member, the other members' RMS
    reprojection error is 0.018 of their side (median), 0.048 at most; after refinement a member's
    RMS error is 0.24 px (median), 0.44 px at most. A member whose corners are 7 px off is rejected.
    """

    file: str | None = Field(None, description="marker-map YAML file (imarker layout or apriltag_ros tag_bundles); None = no bundles")
    min_members: int = Field(1, ge=1, le=1000, description="fewest visible members for a bundle pose")
    seed_inlier_fraction: float = Field(
        0.1, gt=0, le=1,
        description="a member agrees with a seed pose when its RMS reprojection error is below this share of its side, px/px"
    )
    outlier_px: float = Field(
        3.0, gt=0, le=1e6, description="after refinement, a member whose RMS reprojection error exceeds this is rejected, px"
    )
    alternative_min_deg: float = Field(
        5.0, gt=0, le=180,
        description="a refined seed whose rotation differs by more than this is the bundle's alternative (flip) solution, deg",
    )
    corner_offset: bool = Field(
        True,
        description="with 2+ members, fit one corner offset common to all members with the pose, removing the depth bias of corners "
        "inside the outline (docs/tuning.md)",
    )
    corner_offset_max_px: float = Field(
        2.0, gt=0, le=100, description="a fitted common corner offset larger than this is not believed (the plain pose is kept), px"
    )
    corner_offset_iterations: int = Field(10, ge=1, le=100, description="Gauss-Newton iterations of the corner-offset fit")


class TrackingParams(_Model):
    """Pose over time, per marker id and per bundle: flip rejection and a constant-velocity filter.

    The frontal test (``corner_noise_px``, ``frontal_margin``) has a physical scale instead of a
    tuned angle: noise alone gives a face-on square's IPPE pair a separation of about
    4 sqrt(noise / side) rad (Monte Carlo). On 15 rendered sequences (masking, printed, UV
    thresholding; 27-150 px sides; 40 and 300 lux; static and turning through 0 deg at 0.4 and
    4 deg/frame; ``benchmarks/flip_sequences.py``) the median random corner error was 0.05-0.22 px
    (pooled median 0.14, 75th percentile 0.22; 0.03-0.20 after the edge-centroid corners); with 0.2
    the tracked error at 0 deg is 0.05-0.3 deg on every static sequence (raw 2.0-7.0 deg). The
    merge alone took a tilt smaller than the noise tilt (about 2 sqrt(noise / side) rad, 4-7 deg
    for a 30-55 px marker) to face-on: a static 5 deg marker was tracked at 5.0 deg (raw 1.4-1.6);
    the branch evidence over frames (``evidence_*``) picks the tilt direction the frames agree on
    (docs/maps.md, tracking). The filter gains alpha 0.5 / beta 0.15:
    0.4 / 0.05 lagged 3.3 deg behind a camera turning 3.6 deg/frame, 0.5 / 0.15 lags 0.9-1.0 deg
    (``benchmarks/bundle_sequences.py``). On the real turntable set (pupil-rotation, 10 deg steps)
    the 8 deg jump threshold restarts the filter on every step but one.
    """

    enabled: bool = Field(False, description="track poses; outputs keep the raw pose and add tracked_pose")
    ambiguity_threshold: float = Field(
        0.3, ge=0, le=1,
        description="outside the frontal test, at or above this IPPE ambiguity the prediction may pick the alternative solution "
        "(when it is nearer it by more than the frontal threshold)",
    )
    corner_noise_px: float = Field(
        0.2, ge=0, le=100,
        description="random corner error the frontal test assumes, px: an IPPE pair closer than this noise explains is merged to its "
        "mean; 0 = never merge (docs/tuning.md)",
    )
    frontal_margin: float = Field(
        1.3, gt=0, le=100,
        description="the frontal test's threshold in units of 4 sqrt(corner_noise_px / side_px) rad: 1.30 is the 95th "
        "percentile of the separation noise gives a face-on square (Monte Carlo, IPPE_SQUARE), 1.44 the 99th",
    )
    evidence_ratio: float = Field(
        3.0, ge=0, le=1e6,
        description="within the frontal test, a tilt direction whose running branch evidence (a ratio) reaches this replaces the pair's "
        "mean: lower decides sooner, more often wrongly (docs/tuning.md)",
    )
    evidence_frames: float = Field(
        5.0, gt=0, le=1e4,
        description="time constant of the branch evidence, frames: longer keeps a turning marker on its old tilt direction through "
        "face-on (docs/tuning.md)",
    )
    evidence_min_frames: int = Field(
        5, ge=1, le=100000,
        description="frames of a track before its branch evidence may pick a tilt direction: 3 left 0 deg UV at 0.43 deg "
        "median (5: 0.31; one seed's evidence was 8.8 after 3 frames)",
    )
    filter: bool = Field(True, description="constant-velocity filter on position and rotation")
    alpha: float = Field(0.5, gt=0, le=1, description="filter gain on the pose innovation (1 = no smoothing)")
    beta: float = Field(0.15, ge=0, le=1, description="filter gain on the velocity innovation (0 = constant position)")
    jump_m: float = Field(0.05, gt=0, le=1000, description="an innovation larger than this resets the track, m")
    jump_deg: float = Field(8.0, gt=0, le=180, description="a rotation innovation larger than this resets the track, deg")
    max_gap_s: float = Field(0.5, gt=0, le=86400, description="a track not updated for this long restarts, s")

