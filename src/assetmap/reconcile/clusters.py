"""Reconciliation of placed assets: Euclidean NMS into clusters, one object per cluster,
and the choice between one large asset and several small ones it covers.

Runs every few frames and once at the end. A k-d tree over the candidates' centres
keeps each call near O(n log n), so it stays cheap as the map grows.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from enum import StrEnum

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
    distinct_overlap: float = 0.25
    """Candidates fitted to different slots are distinct objects, neither duplicates nor
    covered, when less than this share of the scene points the one explaining fewer
    explains (within ``explained_m`` of its surface) the other explains too: a chair
    tucked under a table top overlaps the table's box, not its surface."""
    explained_m: float = 0.03
    """A scene point is explained by a candidate within this of its surface, metres."""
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
        explained: sorted indices of the scene points it explains (set by the mapper),
            or None when not known.
    """

    cand_id: int
    slot_id: int
    asset: Asset
    registration: Registration
    box: OrientedBox
    retrieval_score: float = 0.0
    scores: ExplanationScores | None = None
    part: int = 0
    explained: np.ndarray | None = None

    @property
    def score(self) -> float:
        return self.scores.combined if self.scores is not None else 0.0


class DropKind(StrEnum):
    """Why reconciliation dropped a candidate."""

    NO_POINTS = "explains no points"
    DUPLICATE = "duplicate of candidate"
    REPLACED = "replaced by smaller objects"
    COVERED_BY_GROUP = "covered by the objects replacing a larger one"
    COVERED_BY_LARGER = "covered by larger candidate"
    UNSUPPORTED = "too little of its visible surface was observed"
    SEEN_THROUGH = "the sensor saw through where it would stand"


@dataclass(frozen=True)
class Drop:
    """A dropped candidate's reason.

    Attributes:
        kind: what happened.
        by: ids of the candidates responsible (the kept duplicate, the larger candidate,
            the smaller objects that replace it), empty for ``NO_POINTS``.
    """

    kind: DropKind
    by: tuple[int, ...] = ()

    def __str__(self) -> str:
        return f"{self.kind.value} {', '.join(map(str, self.by))}".strip()

    def to_dict(self) -> dict:
        return {"kind": self.kind.name.lower(), "by": list(self.by)}


@dataclass
class ReconcileResult:
    """Kept candidates (by id) and every dropped candidate's reason."""

    kept: list[Candidate]
    dropped: dict[int, Drop]  # cand_id -> reason

    def duplicates_of(self) -> dict[int, list[int]]:
        """Kept candidate id -> ids of the candidates dropped as its duplicates (the
        alternatives settling may try when it moved into free space)."""
        out: dict[int, list[int]] = {}
        for cid, drop in sorted(self.dropped.items()):
            if drop.kind is DropKind.DUPLICATE:
                out.setdefault(drop.by[0], []).append(cid)
        return out


def _pair_relations(pool: list[Candidate], cfg: ReconcileConfig) -> tuple[list[set[int]], list[list[int]]]:
    """For every candidate, the indices of its duplicates (boxes overlapping by
    ``nms_iou``, or centres within ``nms_radius_m`` with similar volumes: a small object
    next to a large one is not its duplicate) and of the smaller candidates whose centres
    lie inside its box. Vectorised over the k-d tree's near pairs; exact box tests only
    where the cheap bounds say they may hold."""
    n = len(pool)
    dups: list[set[int]] = [set() for _ in range(n)]
    covers: list[list[int]] = [[] for _ in range(n)]
    centres = np.array([c.box.center for c in pool])
    radii = np.array([float(np.linalg.norm(c.box.size)) / 2 for c in pool])
    pairs = cKDTree(centres).query_pairs(r=2 * float(radii.max()) + cfg.nms_radius_m, output_type="ndarray")
    if len(pairs) == 0:
        return dups, covers
    a, b = pairs[:, 0], pairs[:, 1]
    dist = np.linalg.norm(centres[a] - centres[b], axis=1)
    near = dist < np.maximum(radii[a] + radii[b], cfg.nms_radius_m)
    a, b, dist = a[near], b[near], dist[near]
    vol = np.array([c.box.volume for c in pool])
    corners = np.array([c.box.corners() for c in pool])
    lo, hi = corners.min(1), corners.max(1)
    ratio = np.minimum(vol[a], vol[b]) / np.maximum(np.maximum(vol[a], vol[b]), 1e-9)
    close = (ratio > 0.4) & (dist < cfg.nms_radius_m)
    touching = np.all(lo[a] <= hi[b], axis=1) & np.all(lo[b] <= hi[a], axis=1)
    for i, j, is_close, touch in zip(a.tolist(), b.tolist(), close.tolist(), touching.tolist(), strict=True):
        if _distinct(pool[i], pool[j], cfg):
            continue
        if is_close or (touch and iou3d(pool[i].box, pool[j].box) >= cfg.nms_iou):
            dups[i].add(j)
            dups[j].add(i)
        if cfg.contain_centroid and touch:
            for big, small in ((i, j), (j, i)):
                if vol[small] < 0.6 * vol[big] and pool[big].box.contains(centres[small][None])[0]:
                    covers[big].append(small)
    return dups, covers


def reconcile(candidates: list[Candidate], config: ReconcileConfig) -> ReconcileResult:
    """Keep one candidate per cluster; resolve large assets covering several small ones.

    Best-first: a candidate is either replaced by two or more smaller, mutually
    distinct candidates whose centres lie inside its box and whose summed score beats
    it (a couch registered over two chairs and a table), or kept, suppressing its
    duplicates and, when it covers two or more smaller candidates, those too. A single
    smaller object inside a large one's box (a chair tucked under a table) is kept.
    Candidates must carry ``scores``; ties break on ``cand_id`` so runs are repeatable.
    """
    dropped: dict[int, Drop] = {}
    pool = []
    for c in candidates:
        if c.score <= max(config.min_score, 0.0):
            dropped[c.cand_id] = Drop(DropKind.NO_POINTS)
        else:
            pool.append(c)
    if not pool:
        return ReconcileResult([], dropped)
    dups, covers = _pair_relations(pool, config)
    order = sorted(range(len(pool)), key=lambda i: (-pool[i].score, pool[i].cand_id))
    state = dict.fromkeys(range(len(pool)), "open")  # open / kept / dropped

    def drop(j: int, reason: Drop) -> None:
        state[j] = "dropped"
        dropped[pool[j].cand_id] = reason

    for i in order:
        if state[i] != "open":
            continue
        covered = [j for j in covers[i] if state[j] != "dropped"]
        group = _disjoint_group(covered, pool, dups)
        if len(group) >= 2 and sum(pool[j].score for j in group) > config.group_margin * pool[i].score:
            drop(i, Drop(DropKind.REPLACED, tuple(sorted(pool[j].cand_id for j in group))))
            for j in group:
                state[j] = "kept"
            for j in covered:
                if state[j] == "open":
                    drop(j, Drop(DropKind.COVERED_BY_GROUP, (pool[i].cand_id,)))
            continue
        state[i] = "kept"
        for j in sorted(dups[i]):
            if state[j] == "open":
                drop(j, Drop(DropKind.DUPLICATE, (pool[i].cand_id,)))
        if len(group) >= 2:
            for j in covered:
                if state[j] == "open":
                    drop(j, Drop(DropKind.COVERED_BY_LARGER, (pool[i].cand_id,)))
    kept = sorted((pool[i] for i in range(len(pool)) if state[i] == "kept"), key=lambda c: c.cand_id)
    return ReconcileResult(kept, dropped)


def _distinct(a: Candidate, b: Candidate, cfg: ReconcileConfig) -> bool:
    """Whether two candidates of different slots explain different scene points."""
    if a.slot_id == b.slot_id or a.explained is None or b.explained is None:
        return False
    fewer = min(len(a.explained), len(b.explained))
    if fewer == 0:
        return False
    shared = len(np.intersect1d(a.explained, b.explained, assume_unique=True))
    return shared < cfg.distinct_overlap * fewer


def _disjoint_group(indices: list[int], pool: list[Candidate], dups: list[set[int]]) -> list[int]:
    """Greedy best-first set of candidates none of which duplicates another."""
    group: list[int] = []
    for j in sorted(indices, key=lambda j: (-pool[j].score, pool[j].cand_id)):
        if not any(k in dups[j] for k in group):
            group.append(j)
    return group
