"""Reconciliation of placed assets: Euclidean NMS into clusters, one object per cluster,
and the choice between one large asset and several small ones it covers.

Runs every few frames and once at the end. A k-d tree over the candidates' centres
keeps each call near O(n log n), so it stays cheap as the map grows.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from assetmap.geometry.boxes import OrientedBox, iou3d
from assetmap.reconcile.scores import ExplanationScores, ScoreConfig
from assetmap.types import Asset, Registration

log = logging.getLogger(__name__)


@dataclass
class ReconcileConfig:
    """Clustering and selection of placed assets."""

    enabled: bool = True
    """False keeps every fitted candidate (an ablation: no reconciliation)."""
    nms_radius_m: float = 0.35
    """Candidates of similar volume whose centres are closer than this are duplicates."""
    nms_iou: float = 0.15
    """... and so are candidates whose boxes overlap by at least this 3D IoU."""
    contain_centroid: bool = True
    """Compare a candidate with the smaller candidates whose centres lie inside its box
    (large-versus-small: a couch registered over two chairs and a table)."""
    group_margin: float = 1.0
    """Several small objects replace the large one covering them when their summed score
    exceeds the large one's times this factor."""
    min_score: float = 0.0
    """Candidates whose combined score is below this are dropped outright."""
    every_n_frames: int = 20
    """How often the mapper reconciles while running."""
    scores: ScoreConfig = field(default_factory=ScoreConfig)
    """Density and distribution scoring."""


@dataclass
class Candidate:
    """One placed-asset hypothesis for (part of) a slot.

    Attributes:
        cand_id: unique id within the run.
        slot_id: the slot whose points it was registered to.
        asset: the library asset.
        registration: its pose and fit.
        box: its oriented bounding box, world frame.
        retrieval_score: similarity from retrieval (higher is better).
        scores: explanation scores against the scene points (set by the mapper).
        part: index when several assets explain one slot (0 = first fit).
    """

    cand_id: int
    slot_id: int
    asset: Asset
    registration: Registration
    box: OrientedBox
    retrieval_score: float = 0.0
    scores: ExplanationScores | None = None
    part: int = 0

    @property
    def score(self) -> float:
        return self.scores.combined if self.scores is not None else 0.0


@dataclass
class ReconcileResult:
    kept: list[Candidate]
    dropped: dict[int, str]  # cand_id -> reason


def _duplicates(a: Candidate, b: Candidate, cfg: ReconcileConfig) -> bool:
    """Two hypotheses of the same object: boxes overlapping a lot, or centres close
    with similar volumes (a small object next to a large one is not its duplicate)."""
    ratio = min(a.box.volume, b.box.volume) / max(a.box.volume, b.box.volume, 1e-9)
    if ratio > 0.4 and np.linalg.norm(a.box.center - b.box.center) < cfg.nms_radius_m:
        return True
    return iou3d(a.box, b.box) >= cfg.nms_iou


def _covers(large: Candidate, small: Candidate) -> bool:
    return small.box.volume < 0.6 * large.box.volume and bool(large.box.contains(small.box.center[None])[0])


def reconcile(candidates: list[Candidate], config: ReconcileConfig) -> ReconcileResult:
    """Keep one candidate per cluster; resolve large assets covering several small ones.

    Best-first: a candidate is either replaced by two or more smaller, mutually
    distinct candidates whose centres lie inside its box and whose summed score beats
    it (a couch registered over two chairs and a table), or kept, suppressing its
    duplicates and, when it covers two or more smaller candidates, those too. A single
    smaller object inside a large one's box (a chair tucked under a table) is kept.
    Candidates must carry ``scores``; ties break on ``cand_id`` so runs are repeatable.
    """
    dropped: dict[int, str] = {}
    pool = []
    for c in candidates:
        if c.score <= max(config.min_score, 0.0):
            dropped[c.cand_id] = "explains no points"
        else:
            pool.append(c)
    if not pool:
        return ReconcileResult([], dropped)
    centres = np.array([c.box.center for c in pool])
    radii = np.array([np.linalg.norm(c.box.size) / 2 for c in pool])
    reach = float(radii.max()) * 2 + config.nms_radius_m
    neighbours = cKDTree(centres).query_ball_point(centres, r=reach)
    order = sorted(range(len(pool)), key=lambda i: (-pool[i].score, pool[i].cand_id))
    state = dict.fromkeys(range(len(pool)), "open")  # open / kept / dropped

    def drop(j: int, reason: str) -> None:
        state[j] = "dropped"
        dropped[pool[j].cand_id] = reason

    for i in order:
        if state[i] != "open":
            continue
        near = [j for j in neighbours[i] if j != i and state[j] != "dropped"]
        covered = [j for j in near if config.contain_centroid and _covers(pool[i], pool[j])]
        group = _disjoint_group(covered, pool, config)
        if len(group) >= 2 and sum(pool[j].score for j in group) > config.group_margin * pool[i].score:
            drop(i, f"replaced by {len(group)} smaller objects")
            for j in group:
                state[j] = "kept"
            for j in covered:
                if state[j] == "open":
                    drop(j, "covered by the objects replacing a larger one")
            continue
        state[i] = "kept"
        for j in near:
            if state[j] == "open" and _duplicates(pool[i], pool[j], config):
                drop(j, f"duplicate of candidate {pool[i].cand_id}")
        if len(group) >= 2:
            for j in covered:
                if state[j] == "open":
                    drop(j, f"covered by larger candidate {pool[i].cand_id}")
    kept = sorted((pool[i] for i in range(len(pool)) if state[i] == "kept"), key=lambda c: c.cand_id)
    return ReconcileResult(kept, dropped)


def _disjoint_group(indices: list[int], pool: list[Candidate], cfg: ReconcileConfig) -> list[int]:
    """Greedy best-first set of candidates that are not in one cluster with each other."""
    group: list[int] = []
    for j in sorted(indices, key=lambda j: (-pool[j].score, pool[j].cand_id)):
        if all(not _duplicates(pool[j], pool[k], cfg) for k in group):
            group.append(j)
    return group
