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
    """Forward simulation of a map until its objects rest (the paper's "settling")."""

    backend: str = "pybullet"
    """Physics engine; "pybullet" (DIRECT mode, CPU) is the only one built in."""
    time_step_s: float = 1.0 / 240.0
    """Fixed simulation step, seconds."""
    max_time_s: float = 3.0
    """Simulated time limit of the gravity phase, seconds."""
    depenetration_max_time_s: float = 0.5
    """Simulated time limit of the gravity-free de-penetration phase, seconds."""
    depenetration_tolerance_m: float = 0.002
    """De-penetration ends once no contact is deeper than this, metres."""
    solver_iterations: int = 50
    """Contact solver iterations per step (PyBullet's default; fewer is faster and softer)."""
    max_lift_m: float = 0.15
    """An object still interlocked after de-penetration (a monitor's stand through a
    desk top) is lifted out of its support by up to this much, metres."""
    max_speed_mps: float = 5.0
    """Speeds are clamped to this (m/s): a guard against explosions, logged when used."""
    rest_linear_mps: float = 0.02
    """An object rests when its speed stays below this, m/s..."""
    rest_angular_radps: float = 0.1
    """...and its angular speed below this, rad/s."""
    rest_window_s: float = 0.1
    """For this long (simulated seconds), checked for all objects at once."""
    upright: bool = True
    """Keep yaw-only objects upright (roll and pitch locked; yaw and translation free)."""
    densities_kg_m3: dict[str, float] = field(default_factory=_default_densities)
    """Density of the convex collider volume per category, kg/m^3 ("other" for unknown)."""
    min_mass_kg: float = 0.2
    """Lower bound on an object's mass, kg."""
    static_categories: tuple[str, ...] = ("door",)
    """Categories that never move (doors sit in walls)."""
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
    free_space_threshold: float = 0.5
    """An object moved into free space when the fraction of its observed points still
    inside its (padded) box drops below this times the fraction before settling."""
    free_space_margin_m: float = 0.03
    """Padding of the object's box when counting observed points inside it, metres."""
    cache_dir: Path | None = None
    """Where convex decompositions are cached (e.g. ``<library>/.collision``); None = per call."""
    decomposition: DecompositionConfig = field(default_factory=DecompositionConfig)
    """Convex decomposition settings of the colliders."""

    def __post_init__(self) -> None:
        if self.time_step_s <= 0 or self.max_time_s <= 0:
            raise ValueError("SettleConfig: time_step_s and max_time_s must be positive")
        if self.backend != "pybullet":
            raise ValueError(f"SettleConfig: unknown physics backend {self.backend!r} (known: 'pybullet')")
        if any(d <= 0 for d in self.densities_kg_m3.values()):
            raise ValueError("SettleConfig: densities must be positive")
        if self.cache_dir is not None:
            self.cache_dir = Path(self.cache_dir)

    def density(self, category: str) -> float:
        """Collider density of a category, kg/m^3."""
        d = self.densities_kg_m3
        return float(d.get(category, d.get("other", 300.0)))
