"""Reconciliation: scoring placed assets against the points and choosing among them."""

from assetmap.reconcile.clusters import Candidate, ReconcileConfig, ReconcileResult, reconcile
from assetmap.reconcile.scores import (
    ExplanationScores,
    ScoreConfig,
    explanation_scores,
    points_in_hull,
)

__all__ = [
    "Candidate",
    "ExplanationScores",
    "ReconcileConfig",
    "ReconcileResult",
    "ScoreConfig",
    "explanation_scores",
    "points_in_hull",
    "reconcile",
]
