"""No object without evidence: a placed asset must be supported by observed points over
its visible surface, and no observed ray may pass through it.

Two tests per candidate, before reconciliation chooses among them:

- **support**: the registration's coverage (the share of the asset surface its slot's
  cameras should have seen that has an observed point within the inlier distance) is at
  least ``min_coverage``;
- **free space**: of the asset's surface samples, projected into the world volume's
  keyframes, at most ``max_seen_through`` of the in-view observations saw depth well
  behind them: the sensor looked through where the asset would stand.

Storage units and monitors fitted on wall strips, chairs placed in free space, and
assets much larger than the object they explain all fail one of the two.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from assetmap.fusion.volume import WorldVolume
from assetmap.reconcile.clusters import Candidate, Drop, DropKind
from assetmap.registration.model import ModelCache
from assetmap.types import Registration


@dataclass
class EvidenceConfig:
    """The evidence a placed asset needs."""

    enabled: bool = True
    """Test candidates for support and free space (False: an ablation)."""
    min_coverage: float = 0.0
    """Least share of the asset's visible surface with an observed point near it (0: not
    tested; on the benchmark correct fits reached as low as 0.13, wrong ones 0.2)."""
    max_seen_through: float = 0.15
    """Most share of the in-view observations of the asset's surface that saw through it."""
    min_in_view: int = 30
    """Fewest in-view observations of its surface samples to judge free space."""
    samples: int = 200
    """Surface samples of the asset tested against the keyframes."""
    max_keyframes: int = 48
    """Keyframes (nearest to the candidate) tested per candidate."""


class EvidenceCheck:
    """Tests candidates against the world volume; results are cached per candidate until
    a new keyframe arrives (new evidence)."""

    def __init__(self, config: EvidenceConfig, volume: WorldVolume, models: ModelCache):
        self.config = config
        self.volume = volume
        self.models = models
        self._cache: dict[int, tuple[int, Drop | None]] = {}

    def __call__(self, c: Candidate) -> Drop | None:
        """Why ``c`` lacks evidence, or None."""
        cfg = self.config
        if not cfg.enabled:
            return None
        if c.registration.coverage < cfg.min_coverage:
            return Drop(DropKind.UNSUPPORTED)
        n_kf = len(self.volume.keyframes)
        cached = self._cache.get(c.cand_id)
        if cached is not None and cached[0] == n_kf:  # exact: a resumed run decides alike
            return cached[1]
        result = self._free_space(c)
        self._cache[c.cand_id] = (n_kf, result)
        return result

    def _free_space(self, c: Candidate) -> Drop | None:
        seen = self.seen_through(c.registration)
        if seen is not None and seen > self.config.max_seen_through:
            return Drop(DropKind.SEEN_THROUGH)
        return None

    def seen_through(self, reg: Registration) -> float | None:
        """Share of the in-view observations of a placed asset's surface that saw through
        it, or None with too few observations to judge."""
        cfg = self.config
        model = self.models.get(reg.asset_id)
        local = model.sub_points[:: max(1, len(model.sub_points) // cfg.samples)]
        T = reg.T_world_asset
        world = (local * reg.scale) @ T[:3, :3].T + T[:3, 3]
        seen = self.volume.free_space(world, near=world.mean(axis=0), max_keyframes=cfg.max_keyframes)
        if seen.in_view.sum() < cfg.min_in_view:
            return None
        return seen.fraction()

    def free(self, points_world: np.ndarray) -> np.ndarray:
        """(N,) bool: world points the sensor saw through in most keyframes that had them
        in view."""
        return self.volume.seen_empty(points_world, self.config.max_keyframes)

    def penalty(self, reg: Registration) -> float:
        """Factor in [0, 1] on a registration's score for ranking: 1 when nothing was seen
        through it, falling to 0.5 at the rejection threshold, so that among a slot's
        candidates the one free space contradicts least wins (an airy chair over a solid
        cabinet of the same size); 0 beyond the threshold (reconciliation would drop it,
        so the slot's next candidate is chosen instead)."""
        if not self.config.enabled:
            return 1.0
        seen = self.seen_through(reg)
        if seen is None:
            return 1.0
        if seen > self.config.max_seen_through:
            return 0.0
        return float(1.0 - seen / (2 * self.config.max_seen_through))
