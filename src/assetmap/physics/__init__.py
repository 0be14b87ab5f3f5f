"""Physics settling of maps (PyBullet by default) and physical-plausibility metrics.

Typical use::

    from assetmap.physics import SettleConfig, settle_with_reranking, walls_to_structure

    walls = walls_to_structure(scene_map.metadata["walls"], floor_z, 2.5, inside_xy=camera_xy)
    result = settle_with_reranking(scene_map, library.mesh, rerank, SettleConfig(cache_dir=lib_root / ".collision"),
                                   structure=walls, object_points=points_by_object_id)
    result.scene_map            # settled poses and boxes; objects that could not be settled dropped
    result.records              # per object: status, reason, support, translation_m, rotation_deg, ...
    result.report()             # plausibility before / after (map.json's metadata["physics"])
    result.timings.to_dict()    # wall-clock seconds (timings.json)
"""

from __future__ import annotations

from assetmap.physics.bodies import MeshFor, build_bodies, make_physics, object_box
from assetmap.physics.collision import ColliderCache, ConvexParts, decompose, mesh_hash
from assetmap.physics.config import DecompositionConfig, SettleConfig
from assetmap.physics.plausibility import (
    ObjectPlausibility,
    Plausibility,
    plausibility,
    settle_report,
)
from assetmap.physics.protocol import (
    FLOOR,
    ClosestPoint,
    ContactQueries,
    Physics,
    RigidBody,
    SimulationOutcome,
    Structure,
    Wall,
    structure_key,
)
from assetmap.physics.settle import (
    FreeSpace,
    ObjectRecord,
    Rerank,
    RestCheck,
    RoundRecord,
    SettleResult,
    SettleTimings,
    Status,
    rest_check,
    settle,
    settle_with_reranking,
)
from assetmap.physics.walls import walls_to_structure

__all__ = [
    "FLOOR",
    "ClosestPoint",
    "ColliderCache",
    "ContactQueries",
    "ConvexParts",
    "DecompositionConfig",
    "FreeSpace",
    "MeshFor",
    "ObjectPlausibility",
    "ObjectRecord",
    "Physics",
    "Plausibility",
    "Rerank",
    "RestCheck",
    "RigidBody",
    "RoundRecord",
    "SettleConfig",
    "SettleResult",
    "SettleTimings",
    "SimulationOutcome",
    "Status",
    "Structure",
    "Wall",
    "build_bodies",
    "decompose",
    "make_physics",
    "mesh_hash",
    "object_box",
    "plausibility",
    "rest_check",
    "settle",
    "settle_report",
    "settle_with_reranking",
    "structure_key",
    "walls_to_structure",
]
