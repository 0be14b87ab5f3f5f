"""Registration: place library assets on slot points (yaw-only FGR + ICP), re-rank, explain.

Public API::

    from assetmap.registration import RegistrationConfig, register, rank_candidates, explain
    reg = register(points_world, mesh, RegistrationConfig(), rng, views=slot.views)
    ranked = rank_candidates(slot, retriever.query(slot, k=5), library, config)
    regs = explain(slot, ModelCache(library, config), candidates_for, config)  # several assets
"""

from assetmap.registration.config import RegistrationConfig
from assetmap.registration.model import AssetModel, ModelCache
from assetmap.registration.register import (
    MIN_SLOT_POINTS,
    SlotCloud,
    is_accepted,
    prepare_slot,
    refine_scale,
    register,
    registration_score,
)
from assetmap.registration.rerank import (
    CandidateSource,
    ExplainConfig,
    explain,
    explained_mask,
    rank_candidates,
)

__all__ = [
    "MIN_SLOT_POINTS", "AssetModel", "CandidateSource", "ExplainConfig", "ModelCache", "RegistrationConfig", "SlotCloud",
    "explain", "explained_mask", "is_accepted", "prepare_slot", "rank_candidates", "refine_scale", "register",
    "registration_score",
]
