"""Configuration of asset-to-slot registration."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass
class RegistrationConfig:
    """Yaw-only registration of an asset to a slot: FPFH + FGR initialisation, then ICP.

    The defaults follow the seed paper where measured to help (yaw-only, point-to-point
    ICP with a 3 cm distance, ~50 iterations, several yaw starts, reject below fitness
    0.10); FPFH + FGR (half-voxel correspondence distance) is available as an extra start.
    """

    voxel_m: float = 0.02
    """Voxel size of the slot points and asset samples used for ICP and scoring, metres."""
    fpfh_voxel_m: float = 0.04
    """Voxel size for FPFH features and FGR, metres (the paper used 0.01; 0.04 is ~10x faster)."""
    use_fgr: bool = False
    """Add FPFH + fast global registration's yaw as one more start. Off by default: on the
    procedural library it cost ~100 ms per object and did not improve accuracy
    (benchmarks/registration.py)."""
    fgr_max_correspondence: float = 0.5
    """FGR maximum correspondence distance, in FPFH voxels (the paper's 0.5)."""
    n_yaw_starts: int = 6
    """Uniform yaw starts in addition to FGR's (the paper used 4)."""
    icp_iterations: int = 45
    """Total yaw-only point-to-point ICP iterations of a refined start."""
    coarse_iterations: int = 15
    """Iterations every start runs (on a subsample) before the best are refined."""
    coarse_points: int = 150
    """Slot points used for the coarse iterations."""
    coarse_distances_m: tuple[float, ...] = (0.25, 0.12, 0.06)
    """Correspondence distances of the coarse iterations (evenly split), metres."""
    coarse_reference_m: float = 1.0
    """Assets with a wider footprint diagonal get coarse distances scaled by diagonal / this."""
    icp_metric: str = "point_to_plane"
    """``point_to_plane`` (on the asset's normals, plus a small point term) or ``point_to_point``."""
    plane_point_weight: float = 0.1
    """Weight of the point-to-point term in point-to-plane ICP."""
    icp_distance_m: float = 0.03
    """Correspondence distance of the refining ICP iterations (the paper's 3 cm), metres."""
    reverse_weight: float = 0.5
    """Weight of the asset -> slot pairs (visible asset samples to their nearest slot point)."""
    exact_iterations: int = 8
    """Last ICP iterations that use the exact k-d tree (earlier ones: the asset's lookup table)."""
    refine_top: int = 2
    """Starts refined with the full ICP after the coarse pass."""
    retrieval_weight: float = 0.0
    """Exponent of the candidate's retrieval similarity (relative to the slot's best) in
    its ranking score (0: the fit alone ranks)."""
    prefilter_keep: int = 4
    """Of a slot's retrieved candidates, only this many (the best after their coarse
    stage) get the fine stage (0: all)."""
    inlier_m: float = 0.03
    """A slot point is explained by the asset when closer than this to its surface, metres."""
    min_fitness: float = 0.10
    """Registrations below this fitness are rejected (the paper's 0.10)."""
    fit_z: bool = False
    """Also solve for the height (objects not standing on the floor); else z = floor height."""
    floor_z: float | None = 0.0
    """World floor height (z of the floor plane), metres; None = the slot's lowest point
    (fragile: a low camera often does not see the bottom of an object)."""
    scales: tuple[float, ...] = ()
    """Uniform scales to try around the best pose (e.g. (0.9, 1.0, 1.1)); empty = scale 1 only."""
    fit_scale: bool = True
    """Fit a per-axis scale of the best candidates to the observation (kept where it scores better)."""
    scale_candidates: int = 3
    """How many of a slot's candidates (the best at unit scale) get their scale fitted
    before the choice among them."""
    scale_range: tuple[float, float] = (0.75, 1.33)
    """Bounds of each fitted axis scale."""
    scale_prior: float = 0.03
    """Pull of the fitted scales toward 1 (0: none)."""
    scale_rounds: int = 3
    """Scale updates, each followed by a short pose ICP."""
    sample_spacing_m: float = 0.008
    """Mean spacing of the uniform surface samples of an asset mesh (cached per asset), metres."""
    max_model_samples: int = 60000
    """Cap on the surface samples drawn per asset (before voxel downsampling)."""
    max_reverse_points: int = 800
    """Asset samples (a fixed random subset) used for the asset -> slot pairs and coverage."""
    max_slot_points: int = 400
    """Slot points kept (random subset after voxel downsampling) for the fine ICP and scoring."""
    coverage_exponent: float = 0.5
    """Score = fitness * (1 - (rmse / inlier_m) ** 2) * coverage ** this."""
    camera_hfov_deg: float = 55.0
    """Horizontal field of view of the slot's cameras, for visibility (CameraIntrinsics.realsense_d435: 55)."""
    camera_vfov_deg: float = 42.0
    """Vertical field of view of the slot's cameras, degrees."""
    max_visibility_views: int = 6
    """Slot views used for the visibility of the asset's surface (spread over the list)."""
    max_range_m: float = 6.0
    """Surface farther than this from a camera does not count as visible, metres."""

    def __post_init__(self) -> None:
        for name in ("voxel_m", "fpfh_voxel_m", "icp_distance_m", "inlier_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"RegistrationConfig.{name} must be positive, got {getattr(self, name)}")
        if self.n_yaw_starts < 1 and not self.use_fgr:
            raise ValueError("RegistrationConfig: need at least one yaw start (n_yaw_starts >= 1 or use_fgr)")
        if any(s <= 0 for s in self.scales):
            raise ValueError(f"RegistrationConfig.scales must be positive, got {self.scales}")
        if self.icp_metric not in ("point_to_plane", "point_to_point"):
            raise ValueError(f"RegistrationConfig.icp_metric must be point_to_plane or point_to_point, got {self.icp_metric!r}")
        if not 0 <= self.min_fitness <= 1:
            raise ValueError(f"RegistrationConfig.min_fitness must be in [0, 1], got {self.min_fitness}")

    def to_dict(self) -> dict:
        return asdict(self)
