"""Configuration of pose refinement: tracking against the map, the gate that decides
whether a refinement is trusted, and loop closure."""

from __future__ import annotations

from dataclasses import dataclass, field

from assetmap.localization.landmarks import LandmarkConfig
from assetmap.localization.manhattan import ManhattanConfig
from assetmap.localization.tracking import OdometryPrior, TrackingConfig


@dataclass
class GateConfig:
    """When a frame's refinement is trusted; otherwise the frame keeps its odometry
    increment and is counted as not refined (``report.json`` ``frames_unrefined``)."""

    min_points: int = 300
    """Frames with fewer valid depth points (of ``max_points``) are not refined."""
    min_model_coverage: float = 0.15
    """A frame whose map surface in view has fewer voxels than this share of its points
    is counted as "no map in view" (else "poor fit") when it does not fit."""
    min_inliers: int = 250
    """Points that must match the map within ``inlier_m`` ..."""
    min_fitness: float = 0.25
    """... and the share of the frame's points they are."""
    max_rmse_m: float = 0.03
    """Root mean square residual of the inliers, metres."""
    max_free_space_fraction: float = 0.1
    """A refinement that puts more than this share of the frame's points in space the
    nearest keyframes saw empty contradicts the map ..."""
    free_space_keyframes: int = 6
    """... those nearest keyframes."""
    max_mahalanobis: float = 3.0
    """The correction from the odometry prediction, in the prediction's standard
    deviations (the motion prior): a larger one is a wrong convergence. At 5, on the
    lounge (seed 1), frames crossing open space with no wall in view were turned
    2.3 degrees off by the map over 0.76 m steps, and the trajectory slid 0.25 m sideways;
    3 kept their odometry there (strict F1 on refined poses 0.64 -> 0.75; over the
    twelve benchmark runs, docs/localization.md)."""
    max_correction_m: float = 0.25
    """A frame is never moved further than this from its prediction, metres ..."""
    max_correction_deg: float = 5.0
    """... nor turned more than this, degrees."""
    max_speed_mps: float = 1.5
    """An odometry increment faster than this is a jump: tracking then starts from the
    last pose (an odometry glitch is healed when the map agrees)."""


@dataclass
class LoopConfig:
    """Revisits: keyframes, loop detection and the pose graph."""

    enabled: bool = False
    """Detect revisits and optimise the keyframe pose graph (off by default: on the
    synthetic benchmark it changed the ATE little either way, and each re-fusion of the
    map costs 0.5-3 s, 60-190 ms per frame on the hallway, docs/localization.md)."""
    radius_m: float = 1.5
    """A keyframe is a loop candidate when this close to the current one ..."""
    max_heading_deg: float = 60.0
    """... facing within this angle of it ..."""
    min_travel_m: float = 4.0
    """... and at least this far back along the path, metres."""
    min_overlap: float = 0.3
    """Share of the current keyframe's points the candidate must see (in its image, at
    a consistent depth)."""
    max_candidates: int = 2
    """Candidates verified per keyframe (the most overlapping)."""
    icp_distance_m: float = 0.1
    """Correspondence distance of the verifying registration, metres."""
    min_fitness: float = 0.4
    """A loop is accepted when the registration matches this share of points ..."""
    max_rmse_m: float = 0.03
    """... with at most this inlier RMSE, metres ..."""
    max_correction_m: float = 0.3
    """... and moves the current keyframe relative to the candidate by at most this plus
    ``max_correction_per_m`` per metre travelled between them."""
    max_correction_per_m: float = 0.02
    """See ``max_correction_m``."""
    tracked_sigma_m: float = 0.005
    """Position uncertainty of a refined frame's increment (the pose graph's sequential
    edges), metres, plus 0.5 % of the distance travelled ..."""
    tracked_sigma_deg: float = 0.1
    """... and its yaw uncertainty, degrees (unrefined frames take the odometry prior's)."""
    loop_sigma_m: float = 0.02
    """Position uncertainty of a loop edge, metres ..."""
    loop_sigma_deg: float = 0.5
    """... and its rotation uncertainty, degrees."""
    refuse_min_m: float = 0.02
    """The map is re-fused from the keyframes when the optimisation moved one by more
    than this, metres."""


@dataclass
class LocalizationConfig:
    """Pose refinement against the map (docs/localization.md)."""

    enabled: bool = False
    """Refine every frame's pose against the fused map before fusing it (``assetmap run
    --poses refined``, the default for recorded odometry, turns this on)."""
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    """Frame-to-model alignment."""
    prior: OdometryPrior = field(default_factory=OdometryPrior)
    """The odometry's uncertainty per increment (weighs it against the map)."""
    landmarks: LandmarkConfig = field(default_factory=LandmarkConfig)
    """Which walls of the fused map become fixed landmarks."""
    manhattan: ManhattanConfig = field(default_factory=ManhattanConfig)
    """The building's axes from the first frames, and each frame's yaw observed against them."""
    gate: GateConfig = field(default_factory=GateConfig)
    """When a refinement is trusted."""
    loops: LoopConfig = field(default_factory=LoopConfig)
    """Loop closure."""
