"""Reconciliation: scoring placed assets against the points and choosing among them."""

from assetmap.reconcile.clusters import (
    Candidate,
    Drop,
    DropKind,
    ReconcileConfig,
    ReconcileResult,
    reconcile,
)
from assetmap.reconcile.scores import (
    ExplanationScores,
    ScoreConfig,
    explanation_scores,
    points_in_hull,
)

__all__ = [
    "Candidate",
    "Drop",
    "DropKind",
    "ExplanationScores",
    "ReconcileConfig",
    "ReconcileResult",
    "ScoreConfig",
    "explanation_scores",
    "points_in_hull",
    "reconcile",
]
