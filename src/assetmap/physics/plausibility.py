"""Physical plausibility of a map: interpenetrations, floating objects, settle motion.

All numbers come from the physics backend's collision queries on the convex colliders
(the same ones settling uses), at the map's poses, without simulating. The result is
a plain JSON-able dict for the evaluation report.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from assetmap.physics.collision import ColliderCache
from assetmap.physics.config import SettleConfig
from assetmap.physics.protocol import Physics, Structure
from assetmap.physics.settle import MeshFor, SettleResult, build_bodies, make_physics, memoized
from assetmap.types import SceneMap

__all__ = ["plausibility", "settle_report"]


def plausibility(
    scene_map: SceneMap,
    mesh_for: MeshFor,
    config: SettleConfig | None = None,
    structure: Sequence[Structure] | None = None,
    *,
    penetration_tolerance_m: float = 0.005,
    floating_threshold_m: float = 0.02,
    colliders: ColliderCache | None = None,
    physics: Physics | None = None,
) -> dict[str, Any]:
    """Interpenetrating pairs, penetration depths and floating objects of a map.

    An object pair interpenetrates when its colliders overlap deeper than
    ``penetration_tolerance_m``; an object floats when the gap down to its support
    (the floor, or the nearest object below it) exceeds ``floating_threshold_m``.

    Returns:
        A JSON-able dict: ``n_objects``, ``n_interpenetrating_pairs``,
        ``interpenetrating_pairs`` ([{a, b, depth_m}], deepest first),
        ``max_penetration_m`` (over all pairs, tolerance not applied),
        ``n_floor_penetrating``, ``max_floor_penetration_m``, ``max_structure_penetration_m``,
        ``n_floating``, ``floating`` ([{id, gap_m}]), ``max_support_gap_m`` and the two thresholds.
    """
    config = config or SettleConfig()
    colliders = colliders or ColliderCache(config.cache_dir, config.decomposition)
    physics = physics or make_physics(config)
    bodies, _ = build_bodies(scene_map, memoized(mesh_for), config, colliders)
    report = physics.contacts(bodies, list(structure or ()))
    pairs = sorted(report.penetrations, key=lambda t: -t[2])
    deep = [{"a": a, "b": b, "depth_m": d} for a, b, d in pairs if d > penetration_tolerance_m]
    floating = sorted(
        ({"id": k, "gap_m": g} for k, g in report.support_gap_m.items() if g > floating_threshold_m),
        key=lambda e: -e["gap_m"])
    floor = [d for d in report.floor_penetration_m.values() if d > penetration_tolerance_m]
    return {
        "n_objects": len(bodies),
        "n_interpenetrating_pairs": len(deep),
        "interpenetrating_pairs": deep,
        "max_penetration_m": max((d for _, _, d in pairs), default=0.0),
        "n_floor_penetrating": len(floor),
        "max_floor_penetration_m": max(report.floor_penetration_m.values(), default=0.0),
        "max_structure_penetration_m": max(report.structure_penetration_m.values(), default=0.0),
        "n_floating": len(floating),
        "floating": floating,
        "max_support_gap_m": max(report.support_gap_m.values(), default=0.0),
        "penetration_tolerance_m": penetration_tolerance_m,
        "floating_threshold_m": floating_threshold_m,
    }


def settle_report(
    before: SceneMap,
    result: SettleResult,
    mesh_for: MeshFor,
    config: SettleConfig | None = None,
    structure: Sequence[Structure] | None = None,
    *,
    colliders: ColliderCache | None = None,
    **thresholds: float,
) -> dict[str, Any]:
    """Plausibility before and after settling, and how much settling moved things.

    ``thresholds`` are passed to :func:`plausibility` (``penetration_tolerance_m``,
    ``floating_threshold_m``).
    """
    config = config or SettleConfig()
    colliders = colliders or ColliderCache(config.cache_dir, config.decomposition)
    summary = result.to_dict()
    summary.pop("motions")
    summary.pop("history")
    return {
        "before": plausibility(before, mesh_for, config, structure, colliders=colliders, **thresholds),
        "after": plausibility(result.scene_map, mesh_for, config, structure, colliders=colliders, **thresholds),
        "settle": summary,
    }
