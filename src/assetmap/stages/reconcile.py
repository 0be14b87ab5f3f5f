"""Reconciliation as a stage: drop the candidates without evidence (``evidence``: support
and free space, :mod:`assetmap.stages.evidence`), score the others against the observed
points (the paper's density and distribution), then keep one per cluster (``reconcile``).

Keeps the last result: the kept candidates, and for each the duplicates it suppressed
(the alternatives settling may try when a kept object moves into free space).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from assetmap.reconcile.clusters import Candidate, Drop, ReconcileConfig, ReconcileResult, reconcile
from assetmap.reconcile.hulls import HullCache
from assetmap.reconcile.scores import explanation_scores
from assetmap.registration.model import ModelCache
from assetmap.registration.rerank import explained_mask


class ReconcileStage:
    """Scores and reconciles candidates; ``kept`` and ``alternatives`` hold the last result."""

    def __init__(self, config: ReconcileConfig, hulls: HullCache,
                 evidence: Callable[[Candidate], Drop | None] | None = None, models: ModelCache | None = None):
        self.config = config
        self.hulls = hulls
        self.evidence = evidence
        self.models = models  # the assets' surfaces: which points each candidate explains
        self.kept: list[Candidate] = []
        self.alternatives: dict[int, list[Candidate]] = {}
        self.result = ReconcileResult([], {})

    def run(self, candidates: list[Candidate], points_world: np.ndarray) -> list[Candidate]:
        """Score ``candidates`` against (N, 3) world points, reconcile, return the kept."""
        lacking: dict[int, Drop] = {}
        if self.evidence is not None and self.config.enabled:
            for c in candidates:
                why = self.evidence(c)
                if why is not None:
                    lacking[c.cand_id] = why
            candidates = [c for c in candidates if c.cand_id not in lacking]
        self._score(candidates, points_world)
        if not candidates:
            self.kept, self.alternatives, self.result = [], {}, ReconcileResult([], lacking)
            return self.kept
        if not self.config.enabled:  # ablation: every fitted candidate stays
            self.kept, self.alternatives = list(candidates), {}
            self.result = ReconcileResult(list(candidates), {})
            return self.kept
        self.result = reconcile(candidates, self.config)
        self.result.dropped.update(lacking)
        self.kept = self.result.kept
        by_id = {c.cand_id: c for c in candidates}
        self.alternatives = {kept: [by_id[c] for c in dups]
                             for kept, dups in self.result.duplicates_of().items()}
        return self.kept

    def _score(self, candidates: list[Candidate], pts: np.ndarray) -> None:
        tree = cKDTree(pts) if len(pts) else None
        for c in candidates:
            if tree is None:
                c.scores, c.explained = None, None
                continue
            radius = float(np.linalg.norm(c.box.size) / 2 + 0.05)
            idx = np.asarray(tree.query_ball_point(c.box.center, radius), dtype=np.int64)
            eq, vol = self.hulls.hull(c.asset.asset_id, c.registration.scale)
            c.scores = explanation_scores(pts[idx], eq, vol, c.registration.T_world_asset, self.config.scores)
            if self.models is not None:
                near = explained_mask(pts[idx], c.registration, self.models, self.config.explained_m)
                c.explained = np.sort(idx[near])

    def replace(self, old: Candidate, new: Candidate) -> None:
        """Put ``new`` (an alternative of ``old``) in ``old``'s place among the kept."""
        self.kept = [new if c.cand_id == old.cand_id else c for c in self.kept]
