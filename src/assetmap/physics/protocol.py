"""What a physics backend is given and what it returns.

A backend holds rigid bodies built from the map (one per object, with its convex
collider, pose, scale and mass) on a floor plane among static structure (walls), and
offers two things:

- :meth:`Physics.queries`: a live scene for *contact queries* (closest points and
  penetration depth between two bodies, after moving one), which the settling
  optimisation (:mod:`assetmap.physics.solve`) and the plausibility metrics run on;
- :meth:`Physics.simulate`: a forward simulation under gravity (the rest check: a
  settled scene must stay where it is, and a scene that explodes shows high speeds).

The PyBullet backend is the default; another engine (MuJoCo, PhysX) only has to
implement :class:`Physics`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import trimesh

from assetmap.geometry.boxes import OrientedBox
from assetmap.physics.collision import ConvexParts

__all__ = [
    "FLOOR",
    "BodyKey",
    "ClosestPoint",
    "ContactQueries",
    "Physics",
    "RigidBody",
    "SimulationOutcome",
    "Structure",
    "Wall",
    "structure_key",
]


@dataclass(frozen=True)
class Wall:
    """A wall as a static collider: a thin box, and the side of it the room is on.

    Settling pushes an object out of a wall along ``inward`` only, so an object pressed
    into a wall comes back into the room instead of going through it.

    Attributes:
        box: the wall's box, world frame (usually behind the observed wall plane).
        inward: (3,) horizontal unit vector pointing from the wall into the room.
    """

    box: OrientedBox
    inward: np.ndarray

    def __post_init__(self) -> None:
        inward = np.asarray(self.inward, dtype=np.float64).reshape(-1)
        if inward.shape != (3,) or not np.all(np.isfinite(inward)):
            raise ValueError(f"Wall: inward must be a finite (3,) vector, got {inward.tolist()}")
        inward = np.array([inward[0], inward[1], 0.0])
        norm = float(np.linalg.norm(inward))
        if norm < 1e-9:
            raise ValueError("Wall: inward must have a horizontal component")
        object.__setattr__(self, "inward", inward / norm)


#: Static structure in the world frame: a box (pillar), a wall (a box with a room side)
#: or a triangle mesh.
Structure = OrientedBox | Wall | trimesh.Trimesh

#: A body in a contact query: an object id, :data:`FLOOR`, or ``structure_key(k)``
#: for the k-th structure element.
BodyKey = int | str

FLOOR = "floor"


def structure_key(k: int) -> str:
    """The :data:`BodyKey` of the ``k``-th element of the structure list."""
    return f"structure:{k}"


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
        hull_vertices: (V, 3) vertices of the collider's convex parts, asset frame,
            scale 1, metres (for bounds and floor contact without the engine).
    """

    key: int
    parts: ConvexParts
    T_world_object: np.ndarray
    scale: np.ndarray
    mass_kg: float
    static: bool = False
    upright: bool = True
    hull_vertices: np.ndarray | None = None


@dataclass(frozen=True)
class ClosestPoint:
    """The closest (or deepest) points of two bodies.

    Attributes:
        distance_m: signed geometric distance, metres (negative: penetration depth),
            with the engine's collision margins removed.
        normal: (3,) unit vector from body b towards body a: moving a along it by
            ``-distance_m`` (or b against it) separates them.
        point_a: (3,) world point on a's surface.
        point_b: (3,) world point on b's surface.
    """

    distance_m: float
    normal: np.ndarray
    point_a: np.ndarray
    point_b: np.ndarray


class ContactQueries(Protocol):
    """A live scene of bodies that can be moved and queried (nothing is simulated)."""

    def set_pose(self, key: int, T_world_object: np.ndarray) -> None:
        """Move object ``key`` to the (4, 4) asset-to-world pose."""
        ...

    def closest(self, a: BodyKey, b: BodyKey, max_distance_m: float = 0.0) -> list[ClosestPoint]:
        """Closest points of bodies a and b closer than ``max_distance_m`` (empty when farther)."""
        ...

    def close(self) -> None:
        """Release the engine's resources."""
        ...

    def __enter__(self) -> ContactQueries: ...

    def __exit__(self, *exc: object) -> None: ...


@dataclass
class SimulationOutcome:
    """Final poses of a forward simulation and the speeds seen on the way.

    Attributes:
        T_world_object: object id -> (4, 4) final asset-to-world pose.
        max_speed_mps: object id -> highest linear speed of the body, m/s (static: 0).
        simulated_time_s: simulated seconds.
        steps: physics steps taken.
        wall_time_s: wall-clock seconds of the simulation, without building colliders.
    """

    T_world_object: dict[int, np.ndarray]
    max_speed_mps: dict[int, float]
    simulated_time_s: float
    steps: int
    wall_time_s: float


@runtime_checkable
class Physics(Protocol):
    """A rigid-body engine: contact queries and forward simulation."""

    name: str

    def queries(self, bodies: Sequence[RigidBody], structure: Sequence[Structure] = ()) -> ContactQueries:
        """A live scene of the bodies (at their poses), the floor and the structure."""
        ...

    def simulate(self, bodies: Sequence[RigidBody], structure: Sequence[Structure] = (),
                 duration_s: float = 1.0) -> SimulationOutcome:
        """Simulate under gravity for ``duration_s`` from the bodies' poses."""
        ...
