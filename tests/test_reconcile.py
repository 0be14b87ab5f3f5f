"""Reconciliation: NMS clusters, large-versus-small, and the explanation scores."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from assetmap.geometry import OrientedBox, yaw_transform
from assetmap.reconcile import (
    Candidate,
    DropKind,
    ExplanationScores,
    ReconcileConfig,
    ScoreConfig,
    explanation_scores,
    reconcile,
)
from assetmap.types import Asset, Registration


def cand(cid: int, center, size, score: float, category: str = "chair") -> Candidate:
    size = np.asarray(size, float)
    asset = Asset(f"a{cid}", category, category, None, None, size)
    T = yaw_transform(0.0, [center[0], center[1], 0.0])
    box = OrientedBox([center[0], center[1], size[2] / 2], size, np.eye(3))
    return Candidate(cid, cid, asset, Registration(asset.asset_id, T, 1.0, 0.5, 0.01), box,
                     scores=ExplanationScores(100, 0.5, 0.5, score))


def kept_ids(cands, **kw) -> list[int]:
    return [c.cand_id for c in reconcile(cands, ReconcileConfig(**kw)).kept]


def test_duplicates_keep_the_best_scored():
    cands = [cand(0, (0, 0), (0.6, 0.6, 0.9), 10), cand(1, (0.1, 0.05), (0.6, 0.6, 0.9), 30),
             cand(2, (3, 0), (0.6, 0.6, 0.9), 5)]
    assert kept_ids(cands) == [1, 2]


def test_couch_over_two_chairs_and_a_table():
    couch = cand(0, (0, 0), (2.2, 0.9, 0.85), 100, "chair")
    parts = [cand(1, (-0.75, 0), (0.6, 0.6, 0.85), 45), cand(2, (0.75, 0), (0.6, 0.6, 0.85), 45),
             cand(3, (0, 0.05), (0.5, 0.5, 0.5), 30, "table")]
    # The parts together explain the points better: the couch goes.
    assert kept_ids([couch, *parts]) == [1, 2, 3]
    # A couch that explains much more than its parts stays, and absorbs them.
    couch.scores = ExplanationScores(300, 0.8, 0.8, 400)
    assert kept_ids([couch, *parts]) == [0]


def test_chair_tucked_under_a_table_survives():
    table = cand(0, (0, 0), (1.6, 0.8, 0.75), 80, "table")
    chair = cand(1, (0.0, 0.3), (0.5, 0.5, 0.9), 30)
    assert kept_ids([table, chair]) == [0, 1]


def test_chairs_tucked_under_a_table_of_another_slot_are_distinct_when_they_explain_other_points():
    """Two chairs under a table top: their boxes overlap the table's (IoU above the NMS
    threshold) and their centres lie inside it, but each explains points the table's
    surface does not, so neither is the table's duplicate nor covered by it."""
    table = cand(0, (0, 0), (1.2, 1.2, 0.75), 100, "table")
    chairs = [cand(1, (-0.3, 0.2), (0.5, 0.55, 0.85), 30), cand(2, (0.3, -0.2), (0.5, 0.55, 0.85), 30)]
    assert kept_ids([table, *chairs]) == [0]  # what the boxes alone say
    table.explained = np.arange(0, 400)
    chairs[0].explained = np.arange(380, 600)  # 20 of its 220 points on the table's surface
    chairs[1].explained = np.arange(600, 800)
    assert kept_ids([table, *chairs]) == [0, 1, 2]
    # A chair whose points are the table's (a second hypothesis for them) is still a duplicate.
    chairs[1].explained = np.arange(100, 300)
    assert kept_ids([table, *chairs]) == [0, 1]
    # Parts of one slot are compared by their boxes, whatever they explain.
    chairs[0].slot_id = table.slot_id
    assert kept_ids([table, *chairs]) == [0]


def test_unscored_candidates_are_dropped_with_a_reason():
    c = cand(0, (0, 0), (0.5, 0.5, 0.5), 0.0)
    res = reconcile([c], ReconcileConfig())
    assert res.kept == [] and res.dropped[0].kind is DropKind.NO_POINTS
    assert "no points" in str(res.dropped[0])


def test_scores_prefer_a_well_placed_asset():
    rng = np.random.default_rng(0)
    # Points on the surface of a 0.5 m cube standing on the floor at the origin.
    face = rng.uniform(-0.25, 0.25, (3000, 2))
    pts = np.concatenate([np.c_[face[:1000], np.full(1000, 0.5)],
                          np.c_[np.full(1000, 0.25), face[1000:2000, 0], face[1000:2000, 1] + 0.25],
                          np.c_[face[2000:, 0], np.full(1000, -0.25), face[2000:, 1] + 0.25]])
    hull_pts = np.array([[x, y, z] for x in (-0.25, 0.25) for y in (-0.25, 0.25) for z in (0, 0.5)])
    hull = ConvexHull(hull_pts)
    cfg = ScoreConfig(voxel_m=0.05, variant="code")
    good = explanation_scores(pts, hull.equations, hull.volume, yaw_transform(0, [0, 0, 0]), cfg)
    shifted = explanation_scores(pts, hull.equations, hull.volume, yaw_transform(0, [-0.3, 0, 0]), cfg)
    assert good.n_points == pytest.approx(3000, abs=30)
    assert shifted.n_points < good.n_points / 2
    assert good.combined > 2 * shifted.combined
    paper = explanation_scores(pts, hull.equations, hull.volume, np.eye(4), ScoreConfig(variant="paper"))
    assert 0 < paper.density < 1 and paper.distribution <= 1
