"""Physical plausibility of a map: interpenetrations, floating objects, support gaps.

All numbers come from the physics backend's contact queries on the convex-decomposed
mesh colliders (the same ones settling uses), at the map's poses, without simulating:
pairs whose axis-aligned bounds overlap are measured (penetration depth by EPA), the
floor from the colliders' lowest vertices, the support gap as the distance down to the
floor or to the nearest object below (a contact normal pointing up).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from assetmap.physics.bodies import MeshFor, build_bodies, make_physics, memoized
from assetmap.physics.collision import ColliderCache
from assetmap.physics.config import SettleConfig
from assetmap.physics.protocol import (
    ClosestPoint,
    ContactQueries,
    Physics,
    RigidBody,
    Structure,
    structure_key,
)
from assetmap.physics.solve import structure_aabb as _structure_aabb
from assetmap.types import SceneMap

if TYPE_CHECKING:
    from assetmap.physics.settle import SettleResult

__all__ = ["ObjectPlausibility", "Plausibility", "measure_plausibility", "plausibility", "settle_report"]

#: Pairs deeper than this count as interpenetrating, metres.
PENETRATION_TOLERANCE_M = 0.005
#: Objects whose support gap exceeds this count as floating, metres (METRICS.md: 2 cm).
FLOATING_THRESHOLD_M = 0.02
#: How far down the support of an object is looked for, metres...
_SUPPORT_QUERY_M = 0.5
#: ...and how upward a contact normal must be to count as support.
_SUPPORT_NORMAL_Z = 0.5


@dataclass(frozen=True)
class ObjectPlausibility:
    """One object's contacts.

    Attributes:
        penetration_m: deepest penetration into another object or the structure, metres.
        floor_penetration_m: depth below the floor plane, metres.
        support_gap_m: distance down to its support (floor or object below), metres.
    """

    penetration_m: float = 0.0
    floor_penetration_m: float = 0.0
    support_gap_m: float = 0.0

    def to_dict(self) -> dict[str, float]:
        return {"penetration_m": self.penetration_m, "floor_penetration_m": self.floor_penetration_m,
                "support_gap_m": self.support_gap_m}


@dataclass
class Plausibility:
    """Interpenetrations and floating objects of a map (mesh colliders).

    Attributes:
        n_objects: objects measured.
        pairs: (id_a, id_b, depth_m) of every pair deeper than the tolerance, deepest first.
        max_penetration_m: deepest object pair (tolerance not applied), metres.
        max_floor_penetration_m: deepest object below the floor, metres.
        max_structure_penetration_m: deepest object into the structure (walls), metres.
        floating: (id, gap_m) of every object above the floating threshold, largest first.
        max_support_gap_m: largest support gap, metres.
        n_floor_penetrating: objects deeper than the tolerance into the floor.
        per_object: object id -> its contacts.
        penetration_tolerance_m, floating_threshold_m: the thresholds used.
    """

    n_objects: int
    pairs: list[tuple[int, int, float]]
    max_penetration_m: float
    max_floor_penetration_m: float
    max_structure_penetration_m: float
    floating: list[tuple[int, float]]
    max_support_gap_m: float
    n_floor_penetrating: int
    per_object: dict[int, ObjectPlausibility] = field(default_factory=dict)
    penetration_tolerance_m: float = PENETRATION_TOLERANCE_M
    floating_threshold_m: float = FLOATING_THRESHOLD_M

    @property
    def n_interpenetrating_pairs(self) -> int:
        return len(self.pairs)

    @property
    def n_floating(self) -> int:
        return len(self.floating)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (keys read by ``assetmap eval``'s physics table)."""
        return {
            "n_objects": self.n_objects,
            "n_interpenetrating_pairs": self.n_interpenetrating_pairs,
            "interpenetrating_pairs": [{"a": a, "b": b, "depth_m": d} for a, b, d in self.pairs],
            "max_penetration_m": self.max_penetration_m,
            "n_floor_penetrating": self.n_floor_penetrating,
            "max_floor_penetration_m": self.max_floor_penetration_m,
            "max_structure_penetration_m": self.max_structure_penetration_m,
            "n_floating": self.n_floating,
            "floating": [{"id": k, "gap_m": g} for k, g in self.floating],
            "max_support_gap_m": self.max_support_gap_m,
            "penetration_tolerance_m": self.penetration_tolerance_m,
            "floating_threshold_m": self.floating_threshold_m,
        }


def measure_plausibility(queries: ContactQueries, bodies: Sequence[RigidBody], structure: Sequence[Structure] = (),
                         *, floor_z: float = 0.0, penetration_tolerance_m: float = PENETRATION_TOLERANCE_M,
                         floating_threshold_m: float = FLOATING_THRESHOLD_M) -> Plausibility:
    """:class:`Plausibility` of ``bodies`` at their poses, measured in ``queries`` (which
    hold them, among possibly others, and ``structure``); moves them there first."""
    keys = [b.key for b in bodies]
    for b in bodies:
        queries.set_pose(b.key, b.T_world_object)
    boxes = np.empty((len(bodies), 2, 3))
    for i, b in enumerate(bodies):
        v = b.hull_vertices * b.scale @ b.T_world_object[:3, :3].T + b.T_world_object[:3, 3]
        boxes[i] = v.min(0), v.max(0)
    lo, hi = boxes[:, 0], boxes[:, 1]
    overlap = np.all((lo[:, None] <= hi[None]) & (lo[None] <= hi[:, None]), axis=2)
    below = np.all((lo[:, None, :2] <= hi[None, :, :2]) & (lo[None, :, :2] <= hi[:, None, :2]), axis=2)
    structure_boxes = [_structure_aabb(s) for s in structure]
    deepest = dict.fromkeys(keys, 0.0)
    pairs: list[tuple[int, int, float]] = []
    structure_depth: dict[int, float] = {}
    for i, a in enumerate(keys):
        for j in np.nonzero(overlap[i, i + 1:])[0] + i + 1:
            d = _depth(queries.closest(a, keys[j], 0.0))
            if d > 0:
                pairs.append((a, keys[j], d))
                deepest[a] = max(deepest[a], d)
                deepest[keys[j]] = max(deepest[keys[j]], d)
        for s_idx, sb in enumerate(structure_boxes):
            if np.all(lo[i] <= sb[1]) and np.all(sb[0] <= hi[i]):
                d = _depth(queries.closest(a, structure_key(s_idx), 0.0))
                if d > 0:
                    structure_depth[a] = max(structure_depth.get(a, 0.0), d)
                    deepest[a] = max(deepest[a], d)
    per_object = {}
    for i, a in enumerate(keys):
        floor_gap = float(lo[i, 2] - floor_z)
        gap = floor_gap
        for j in np.nonzero(below[i])[0]:
            if j == i or lo[j, 2] >= lo[i, 2] + 1e-3:
                continue
            for c in queries.closest(a, keys[j], _SUPPORT_QUERY_M):
                if c.normal[2] > _SUPPORT_NORMAL_Z:
                    gap = min(gap, c.distance_m)
        per_object[a] = ObjectPlausibility(deepest[a], max(0.0, -floor_gap), max(0.0, gap))
    pairs.sort(key=lambda t: (-t[2], t[0], t[1]))
    floating = sorted(((k, p.support_gap_m) for k, p in per_object.items() if p.support_gap_m > floating_threshold_m),
                      key=lambda e: (-e[1], e[0]))
    floor = [p.floor_penetration_m for p in per_object.values()]
    return Plausibility(
        n_objects=len(bodies),
        pairs=[(a, b, d) for a, b, d in pairs if d > penetration_tolerance_m],
        max_penetration_m=max((d for _, _, d in pairs), default=0.0),
        max_floor_penetration_m=max(floor, default=0.0),
        max_structure_penetration_m=max(structure_depth.values(), default=0.0),
        floating=floating,
        max_support_gap_m=max((p.support_gap_m for p in per_object.values()), default=0.0),
        n_floor_penetrating=sum(1 for d in floor if d > penetration_tolerance_m),
        per_object=per_object,
        penetration_tolerance_m=penetration_tolerance_m,
        floating_threshold_m=floating_threshold_m,
    )


def _depth(points: list[ClosestPoint]) -> float:
    return max(0.0, -min((c.distance_m for c in points), default=0.0))


def plausibility(
    scene_map: SceneMap,
    mesh_for: MeshFor,
    config: SettleConfig | None = None,
    structure: Sequence[Structure] | None = None,
    *,
    penetration_tolerance_m: float = PENETRATION_TOLERANCE_M,
    floating_threshold_m: float = FLOATING_THRESHOLD_M,
    colliders: ColliderCache | None = None,
    physics: Physics | None = None,
) -> Plausibility:
    """Interpenetrating pairs, penetration depths and floating objects of a map.

    An object pair interpenetrates when its colliders overlap deeper than
    ``penetration_tolerance_m``; an object floats when the gap down to its support
    (the floor, or the nearest object below it) exceeds ``floating_threshold_m``.
    """
    config = config or SettleConfig()
    colliders = colliders or ColliderCache(config.cache_dir, config.decomposition)
    physics = physics or make_physics(config)
    bodies, _ = build_bodies(scene_map, memoized(mesh_for), config, colliders)
    structure = list(structure or ())
    with physics.queries(bodies, structure) as queries:
        return measure_plausibility(queries, bodies, structure, floor_z=config.floor_z,
                                    penetration_tolerance_m=penetration_tolerance_m,
                                    floating_threshold_m=floating_threshold_m)


def settle_report(before: SceneMap, result: SettleResult, mesh_for: MeshFor | None = None,
                  config: SettleConfig | None = None, structure: Sequence[Structure] | None = None) -> dict[str, Any]:
    """``result.report()``: plausibility before and after settling and what settling did.

    Kept for callers of the earlier signature: the result already carries both
    measurements (made on the structure it was settled with), so only ``result`` is read.
    """
    return result.report()
