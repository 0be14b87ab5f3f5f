"""Re-rank retrieved candidates by registration, and explain a slot with several assets."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from assetmap.geometry.se3 import yaw_of
from assetmap.registration.config import RegistrationConfig
from assetmap.registration.model import ModelCache
from assetmap.registration.register import (
    MIN_SLOT_POINTS,
    is_accepted,
    prepare_slot,
    refine_scale,
    register_coarse,
    register_finish,
    registration_score,
)
from assetmap.types import AssetMatch, Registration, Slot

log = logging.getLogger(__name__)

__all__ = ["CandidateSource", "Evidence", "ExplainConfig", "explain", "explained_mask", "rank_candidates"]


@dataclass
class ExplainConfig:
    """Explaining one slot with several assets (chairs tucked under a table)."""

    k: int = 5
    """Candidates retrieved (and registered) per round."""
    per_category_k: int = 1
    """Extra best candidates of each category, so a mixed slot still gets every kind tried."""
    max_objects: int = 3
    """Most assets fitted to one slot."""
    min_remainder_fraction: float = 0.25
    """Fit again only if more than this fraction of the slot's points is left unexplained."""
    min_remainder_points: int = 60
    """... and the largest connected cluster of the remainder has at least this many points."""
    cluster_link_m: float = 0.05
    """Points closer than this are connected when clustering the remainder, metres."""


def rank_candidates(slot: Slot, matches: list[AssetMatch], library, config: RegistrationConfig | None = None,
                    rng: np.random.Generator | None = None, cache: ModelCache | None = None,
                    points_world: np.ndarray | None = None, evidence: Evidence | None = None,
                    hints: dict[str, np.ndarray] | None = None) -> list[Registration]:
    """Register each retrieved candidate to the slot and sort them by how well they explain it.

    Args:
        slot: the slot (its points and views are used).
        matches: retrieved candidates (e.g. ``Retriever.query(slot, k=5)``).
        library: the asset library (``mesh(asset_id)``), or anything :class:`ModelCache` takes.
        config: registration settings.
        rng: random generator; deterministic given a seed.
        cache: sampled asset models to reuse across calls (default: a new one for this call).
        points_world: register these points instead of ``slot.points_world`` (a remainder).
        evidence: what the world volume says against a placement (:class:`Evidence`): its
            ``penalty`` weighs each score, its ``free`` space shrinks the scaled ones.
        hints: asset id -> (4, 4) T_world_asset known beforehand (an asset made from this
            slot's points, where it was made): one more start of that asset's registration.

    Returns:
        Accepted registrations (fitness >= ``min_fitness``, not seen through), best
        :func:`~assetmap.registration.register.registration_score` first; the
        ``config.scale_candidates`` best at unit scale have their per-axis scale fitted to
        the slot before they are judged (``config.fit_scale``).
    """
    config = config or RegistrationConfig()
    rng = rng if rng is not None else np.random.default_rng(0)
    cache = cache or ModelCache(library, config)
    pts = slot.points_world if points_world is None else points_world
    cloud = prepare_slot(pts, config, slot.views, rng, name=f"slot {slot.slot_id}")
    # Every candidate's coarse stage, then the fine stage for the best few only.
    hints = hints or {}
    coarse = [(register_coarse(cloud, cache.get(m.asset_id), config, _yaw_and_t(hints.get(m.asset_id))), m)
              for m in matches]
    if config.prefilter_keep > 0:
        coarse = sorted(coarse, key=lambda c: (-c[0].score, c[1].rank))[: config.prefilter_keep]
    best_similarity = max((m.score for m in matches), default=1.0)

    def score_of(reg: Registration, m: AssetMatch) -> float:
        score = registration_score(reg, config) * (evidence.penalty(reg) if evidence is not None else 1.0)
        if config.retrieval_weight > 0 and best_similarity > 0:
            # The embedding compares whole shapes; the fit, only where points are.
            score *= max(m.score / best_similarity, 0.0) ** config.retrieval_weight
        return score

    finished = []
    for fit, m in coarse:
        reg = register_finish(cloud, cache.get(m.asset_id), fit, config, m.asset_id)
        finished.append((score_of(reg, m), m.rank, reg, m))
    finished.sort(key=lambda s: (-s[0], s[1]))
    if config.fit_scale:
        # The best few at their own size get their per-axis scale fitted, and are judged
        # at it: furniture that is not a library asset has other proportions (a square
        # table 30 % wider than the library's explains a quarter of its points unscaled,
        # nearly three quarters scaled). The scale range and its prior keep a stretched asset of
        # the wrong kind from covering what a better-shaped one explains.
        free = evidence.free if evidence is not None else None
        for i in range(min(config.scale_candidates, len(finished))):
            _, rank, reg, m = finished[i]
            scaled = refine_scale(cloud, cache.get(reg.asset_id), reg, config, rng, free)
            if scaled is not reg:
                finished[i] = (score_of(scaled, m), rank, scaled, m)
        finished.sort(key=lambda s: (-s[0], s[1]))
    ranked = []
    for score, _, reg, m in finished:
        if not is_accepted(reg, config):
            log.debug("slot %s: %s rejected (fitness %.2f)", slot.slot_id, m.asset_id, reg.fitness)
        elif score <= 0.0:
            log.debug("slot %s: %s rejected (seen through, or nothing of it observed)", slot.slot_id, m.asset_id)
        else:
            ranked.append(reg)
    return ranked


def _yaw_and_t(T: np.ndarray | None) -> tuple[float, np.ndarray] | None:
    """(yaw, translation) of a z-up T_world_asset, or None."""
    if T is None:
        return None
    T = np.asarray(T, np.float64)
    return yaw_of(T), T[:3, 3].copy()


def explained_mask(points_world: np.ndarray, reg: Registration, cache: ModelCache,
                   distance_m: float) -> np.ndarray:
    """(N,) bool: points within ``distance_m`` of the registered asset's surface."""
    model = cache.get(reg.asset_id)
    T = reg.T_world_asset
    q = (np.asarray(points_world, dtype=np.float64) - T[:3, 3]) @ T[:3, :3] / reg.scale
    dist, _ = model.tree.query(q, distance_upper_bound=distance_m / float(np.min(reg.scale)))
    return np.isfinite(dist)


def _largest_cluster(points: np.ndarray, link_m: float) -> np.ndarray:
    """Indices of the largest connected cluster (points linked when closer than ``link_m``)."""
    if len(points) == 0:
        return np.zeros(0, int)
    pairs = cKDTree(points).query_pairs(link_m, output_type="ndarray")
    n = len(points)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) if len(pairs) else \
        coo_matrix((n, n))
    _, labels = connected_components(graph, directed=False)
    return np.flatnonzero(labels == np.bincount(labels).argmax())


CandidateSource = Callable[[np.ndarray], list[AssetMatch]]
"""Indices into a slot's points (those still to explain) -> candidate assets for them."""


class Evidence(Protocol):
    """What the observed free space says against placements."""

    def penalty(self, reg: Registration) -> float:
        """Factor in [0, 1] on the registration's score (1: nothing against it; 0: free
        space contradicts it, it is not placed)."""
        ...

    def free(self, points_world: np.ndarray) -> np.ndarray:
        """(N,) bool: which (N, 3) world points the sensor saw through."""
        ...


def explain(slot: Slot, cache: ModelCache, candidates_for: CandidateSource,
            config: RegistrationConfig | None = None, explain_config: ExplainConfig | None = None,
            rng: np.random.Generator | None = None, evidence: Evidence | None = None,
            hints: dict[str, np.ndarray] | None = None) -> list[Registration]:
    """Explain a slot with one or several assets.

    Ask ``candidates_for`` (retrieval) for candidates of the points still to explain,
    fit the best; remove the slot points it explains (within ``inlier_m``); while the
    unexplained remainder is large (fraction and size of its largest connected cluster),
    ask again for that cluster and fit again. Returns the accepted registrations in the
    order they were fitted (may be empty). Reconciliation chooses between one large
    asset and several small ones. ``evidence`` weighs the ranking and ``hints`` add known
    poses (:func:`rank_candidates`).
    """
    config = config or RegistrationConfig()
    ec = explain_config or ExplainConfig()
    rng = rng if rng is not None else np.random.default_rng(0)
    if slot.n_points < MIN_SLOT_POINTS:
        raise ValueError(f"slot {slot.slot_id}: too few points to explain ({slot.n_points}, need {MIN_SLOT_POINTS})")
    pts = np.asarray(slot.points_world, dtype=np.float64)
    remaining = np.arange(len(pts))
    out: list[Registration] = []
    while len(out) < ec.max_objects and len(remaining) >= MIN_SLOT_POINTS:
        sub_pts = pts[remaining]
        matches = candidates_for(remaining)
        if not matches:
            break
        ranked = rank_candidates(slot, matches, cache.library, config, rng, cache, points_world=sub_pts,
                                 evidence=evidence, hints=hints)
        if not ranked:
            break
        best = ranked[0]
        out.append(best)
        left = remaining[~explained_mask(sub_pts, best, cache, config.inlier_m)]
        if len(left) <= ec.min_remainder_fraction * len(pts):
            break
        cluster = left[_largest_cluster(pts[left], ec.cluster_link_m)]
        if len(cluster) < ec.min_remainder_points:
            break
        log.debug("slot %s: %d of %d points unexplained after %s; fitting again",
                  slot.slot_id, len(left), len(pts), best.asset_id)
        remaining = cluster
    return out
