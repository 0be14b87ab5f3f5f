"""Configuration of physics settling and of the convex decomposition of colliders."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


def _default_densities() -> dict[str, float]:
    # Densities of the *convex collider volume*, not of solid material: furniture is
    # mostly air inside its hull, so these are well below wood (~600 kg/m^3).
    return {
        "chair": 300.0,
        "table": 350.0,
        "storage": 400.0,
        "door": 500.0,
        "monitor": 600.0,
        "clutter": 300.0,
        "other": 300.0,
    }


@dataclass
class DecompositionConfig:
    """How each asset mesh becomes a set of convex collision parts."""

    method: str = "coacd"
    """"coacd" (default, falls back to V-HACD then the convex hull), "vhacd" or "hull"."""
    split_components: bool = True
    """Decompose per connected component: a convex component (most parts of modelled
    furniture: boards, legs, cushions) is its own hull; only the others go to ``method``."""
    component_tolerance: float = 0.05
    """A component whose volume is within this fraction of its hull's counts as convex."""
    max_components: int = 128
    """Above this many components the mesh is decomposed as a whole."""
    threshold: float = 0.05
    """CoACD concavity threshold (smaller = more, tighter parts, slower)."""
    max_convex_hulls: int = 16
    """Upper bound on the number of convex parts per asset (-1 = no bound)."""
    resolution: int = 2000
    """CoACD sampling resolution of the mesh surface."""
    preprocess_resolution: int = 50
    """CoACD voxel resolution of the manifold pre-processing."""
    mcts_iterations: int = 100
    """CoACD Monte-Carlo tree search iterations per cut."""
    mcts_nodes: int = 20
    """CoACD Monte-Carlo tree search nodes per level."""
    mcts_max_depth: int = 3
    """CoACD Monte-Carlo tree search depth."""
    seed: int = 0
    """CoACD random seed (the decomposition is deterministic given it)."""
    convex_tolerance: float = 0.01
    """A mesh whose volume is within this fraction of its hull's is used as one hull."""

    def fingerprint(self) -> str:
        """Short string of the settings that change the result (part of the cache key)."""
        return (
            f"{self.method}|{self.threshold:g}|{self.max_convex_hulls}|{self.resolution}|"
            f"{self.preprocess_resolution}|{self.mcts_iterations}|{self.mcts_nodes}|"
            f"{self.mcts_max_depth}|{self.seed}|{self.convex_tolerance:g}|"
            f"{int(self.split_components)}|{self.component_tolerance:g}|{self.max_components}"
        )

    @classmethod
    def coarse(cls) -> DecompositionConfig:
        """Fast, coarse settings (tests, quick looks): about 1 s per concave asset."""
        return cls(threshold=0.1, max_convex_hulls=8, resolution=500, preprocess_resolution=30,
                   mcts_iterations=40, mcts_nodes=10, mcts_max_depth=2)


@dataclass
class SettleConfig:
    """Settling: a constrained correction of a map that is already nearly right.

    Objects are de-penetrated by the smallest motion (horizontal, plus a small yaw),
    dropped or lifted onto their support, and never moved more than the caps; anything
    that would need more is not moved (re-ranked or dropped, with the reason). The
    result is checked at rest by a forward simulation (see docs/physics.md).
    """

    backend: str = "pybullet"
    """Physics engine; "pybullet" (DIRECT mode, CPU) is the only one built in."""
    max_translation_m: float = 0.15
    """Largest translation settling may give an object, metres."""
    max_rotation_deg: float = 10.0
    """Largest yaw change settling may give an object, degrees."""
    penetration_tolerance_m: float = 0.002
    """Contacts shallower than this are resting contact, not penetration, metres."""
    max_penetration_m: float = 0.005
    """A pair still deeper than this after de-penetration cannot be settled within the
    caps: the object with less evidence is re-ranked or dropped, metres."""
    max_sweeps: int = 60
    """Sweeps over the penetrating pairs of the de-penetration (each pair re-measured)."""
    yaw_stiffness: float = 2.0
    """Cost of turning relative to sliding (multiplies each object's yaw inertia):
    larger keeps headings, smaller lets contacts turn objects more."""
    points_weight: float = 0.05
    """Soft constraint of the observed points: each point holds the surface it lies on
    like a spring of this many kg-equivalent (against the object's mass), so a
    well-observed object yields less than a poorly observed one, and least across its
    observed surfaces."""
    yield_ratio: float = 2.0
    """Of two objects in contact, one with this many times the other's evidence
    (confidence x observed points its surface explains) does not move unless the other cannot."""
    max_points: int = 400
    """Observed points per object used for the soft constraint (evenly subsampled)."""
    duplicate_overlap: float = 0.5
    """Two objects of one category whose boxes share this fraction of the smaller box
    are duplicates: the one with less evidence is dropped before settling."""
    support_overlap: float = 0.3
    """An object rests on another when that one's top is within the translation cap of
    its bottom and covers at least this fraction of its footprint (else: the floor)."""
    free_space_tolerance: float = 0.1
    """A move is refused when it puts this much more of the object's surface (fraction
    of its samples) into observed free space (with ``free_space`` given)."""
    surface_samples: int = 256
    """Surface samples per object for the free-space test."""
    room_tolerance: float = 0.02
    """A move is refused when it puts this much more of the object's footprint (fraction
    of its area) outside the observed room (with ``room`` given)."""
    points_fit_m: float = 0.03
    """An observed point is explained by an object when it lies this close to its surface, metres."""
    points_kept: float = 0.9
    """A move is refused when the fraction of the object's observed points it explains
    falls below this times the fraction before (the observed points as a constraint)."""
    wall_points_behind: float = 0.05
    """A wall is ignored for an object when more than this fraction of the object's
    observed points lie ``points_fit_m`` or more behind it: the camera saw through the
    wall there, so the wall estimate is wrong, not the object."""
    drop_unresolved: bool = True
    """Drop objects that cannot be settled within the caps (after re-ranking found no
    better candidate); False keeps them at their pre-settling pose."""
    rest_check_s: float = 0.5
    """Simulated seconds of the rest check of the settled scene (0 = no check)."""
    rest_tolerance_m: float = 0.01
    """The rest check fails for an object that moves more than this, metres..."""
    rest_tolerance_deg: float = 2.0
    """...or turns more than this, degrees."""
    explosion_speed_mps: float = 1.0
    """An object faster than this in the rest check exploded (a 1 cm drop reaches 0.44 m/s)."""
    time_step_s: float = 1.0 / 240.0
    """Fixed simulation step of the rest check, seconds."""
    solver_iterations: int = 50
    """Contact solver iterations per simulation step (PyBullet's default)."""
    upright: bool = True
    """Keep yaw-only objects upright in the rest check (roll and pitch locked)."""
    densities_kg_m3: dict[str, float] = field(default_factory=_default_densities)
    """Density of the convex collider volume per category, kg/m^3 ("other" for unknown)."""
    min_mass_kg: float = 0.2
    """Lower bound on an object's mass, kg."""
    static_categories: tuple[str, ...] = ("door",)
    """Categories that are held where they are (doors sit in walls)."""
    friction: float = 0.8
    """Lateral friction coefficient of objects, floor and structure."""
    restitution: float = 0.0
    """Bounciness of contacts (0 = none)."""
    linear_damping: float = 0.04
    """Linear velocity damping of dynamic objects."""
    angular_damping: float = 0.3
    """Angular velocity damping of dynamic objects."""
    floor_z: float = 0.0
    """Height of the floor plane, metres (world z)."""
    cache_dir: Path | None = None
    """Where convex decompositions are cached (e.g. ``<library>/.collision``); None = per call."""
    decomposition: DecompositionConfig = field(default_factory=DecompositionConfig)
    """Convex decomposition settings of the colliders."""

    def __post_init__(self) -> None:
        if self.backend != "pybullet":
            raise ValueError(f"SettleConfig: unknown physics backend {self.backend!r} (known: 'pybullet')")
        if self.max_translation_m < 0 or self.max_rotation_deg < 0:
            raise ValueError("SettleConfig: max_translation_m and max_rotation_deg must be >= 0")
        if self.time_step_s <= 0 or self.rest_check_s < 0:
            raise ValueError("SettleConfig: time_step_s must be positive and rest_check_s >= 0")
        if self.penetration_tolerance_m < 0 or self.max_sweeps < 1:
            raise ValueError("SettleConfig: penetration_tolerance_m must be >= 0 and max_sweeps >= 1")
        if self.yaw_stiffness <= 0 or self.points_weight < 0:
            raise ValueError("SettleConfig: yaw_stiffness must be positive and points_weight >= 0")
        if any(d <= 0 for d in self.densities_kg_m3.values()):
            raise ValueError("SettleConfig: densities must be positive")
        if self.cache_dir is not None:
            self.cache_dir = Path(self.cache_dir)

    def density(self, category: str) -> float:
        """Collider density of a category, kg/m^3."""
        d = self.densities_kg_m3
        return float(d.get(category, d.get("other", 300.0)))
