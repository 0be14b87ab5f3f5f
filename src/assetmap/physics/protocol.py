"""What a physics backend is given and what it returns.

A backend simulates rigid bodies built from the map (one per object, with its convex
collider, pose, scale and mass) on a floor plane among static structure (walls), and
measures contacts of a scene without simulating it. The PyBullet backend is the
default; another engine (MuJoCo, PhysX) only has to implement :class:`Physics`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
import trimesh

from assetmap.geometry.boxes import OrientedBox
from assetmap.physics.collision import ConvexParts

__all__ = ["ContactReport", "Physics", "RigidBody", "SimulationOutcome", "Structure"]

#: Static structure in the world frame: a box (wall, pillar) or a triangle mesh.
Structure = OrientedBox | trimesh.Trimesh


@dataclass
class RigidBody:
    """One object as the physics engine sees it.

    Attributes:
        key: the map object's id.
        parts: convex collider of its asset (asset frame, scale 1).
        T_world_object: (4, 4) asset-to-world pose.
        scale: (3,) per-axis scale applied in the asset frame.
        mass_kg: mass (ignored for static bodies).
        static: the body never moves.
        upright: roll and pitch are locked (yaw and translation stay free).
    """

    key: int
    parts: ConvexParts
    T_world_object: np.ndarray
    scale: np.ndarray
    mass_kg: float
    static: bool = False
    upright: bool = True


@dataclass
class SimulationOutcome:
    """Final poses of a simulation and how it went.

    Attributes:
        T_world_object: object id -> (4, 4) final asset-to-world pose.
        simulated_time_s: simulated seconds, both phases.
        depenetration_time_s: simulated seconds of the gravity-free de-penetration phase.
        steps: physics steps taken.
        at_rest: every dynamic body rested before the time limit.
        max_speed_mps: highest body speed seen during the gravity phase (explosion check).
        wall_time_s: wall-clock time of the simulation, without building the colliders.
    """

    T_world_object: dict[int, np.ndarray]
    simulated_time_s: float
    depenetration_time_s: float
    steps: int
    at_rest: bool
    max_speed_mps: float
    wall_time_s: float


@dataclass
class ContactReport:
    """Contacts of a scene at its current poses (nothing simulated).

    Attributes:
        penetrations: (id_a, id_b, depth_m) for every object pair that interpenetrates.
        floor_penetration_m: object id -> depth below the floor plane (only if > 0).
        structure_penetration_m: object id -> deepest penetration into structure (if > 0).
        support_gap_m: object id -> distance down to whatever supports it (floor or an
            object below), 0 when touching or penetrating.
    """

    penetrations: list[tuple[int, int, float]] = field(default_factory=list)
    floor_penetration_m: dict[int, float] = field(default_factory=dict)
    structure_penetration_m: dict[int, float] = field(default_factory=dict)
    support_gap_m: dict[int, float] = field(default_factory=dict)


@runtime_checkable
class Physics(Protocol):
    """A rigid-body engine that settles bodies and measures contacts."""

    name: str

    def simulate(self, bodies: Sequence[RigidBody], structure: Sequence[Structure] = ()) -> SimulationOutcome:
        """De-penetrate, then fall under gravity until rest or the time limit."""
        ...

    def contacts(self, bodies: Sequence[RigidBody], structure: Sequence[Structure] = ()) -> ContactReport:
        """Interpenetrations and support gaps of the bodies where they are."""
        ...
