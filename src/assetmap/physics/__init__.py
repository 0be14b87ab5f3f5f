"""Physics settling of maps (PyBullet by default) and physical-plausibility metrics.

Typical use::

    from assetmap.physics import SettleConfig, settle, plausibility

    result = settle(scene_map, library.mesh, SettleConfig(cache_dir=lib_root / ".collision"),
                    object_points={o.object_id: slot_points[o.object_id] for o in scene_map.objects})
    result.scene_map            # settled poses and boxes
    result.moved_to_free_space  # ids for the reconciliation to re-rank
"""

from __future__ import annotations

from assetmap.physics.collision import ColliderCache, ConvexParts, decompose, mesh_hash
from assetmap.physics.config import DecompositionConfig, SettleConfig
from assetmap.physics.plausibility import plausibility, settle_report
from assetmap.physics.protocol import (
    ContactReport,
    Physics,
    RigidBody,
    SimulationOutcome,
    Structure,
)
from assetmap.physics.settle import (
    MeshFor,
    ObjectMotion,
    Rerank,
    SettleResult,
    build_bodies,
    make_physics,
    object_box,
    settle,
    settle_with_reranking,
)

__all__ = [
    "ColliderCache",
    "ContactReport",
    "ConvexParts",
    "DecompositionConfig",
    "MeshFor",
    "ObjectMotion",
    "Physics",
    "Rerank",
    "RigidBody",
    "SettleConfig",
    "SettleResult",
    "SimulationOutcome",
    "Structure",
    "build_bodies",
    "decompose",
    "make_physics",
    "mesh_hash",
    "object_box",
    "plausibility",
    "settle",
    "settle_report",
    "settle_with_reranking",
]
