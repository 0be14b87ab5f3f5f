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

from assetmap.fusion.volume import WorldVolume
from assetmap.reconcile.clusters import Candidate, Drop, DropKind
from assetmap.registration.model import ModelCache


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
        cfg = self.config
        model = self.models.get(c.asset.asset_id)
        local = model.sub_points[:: max(1, len(model.sub_points) // cfg.samples)]
        T = c.registration.T_world_asset
        world = (local * c.registration.scale) @ T[:3, :3].T + T[:3, 3]
        seen = self.volume.free_space(world, near=c.box.center, max_keyframes=cfg.max_keyframes)
        if seen.in_view.sum() < cfg.min_in_view:
            return None
        if seen.fraction() > cfg.max_seen_through:
            return Drop(DropKind.SEEN_THROUGH)
        return None
