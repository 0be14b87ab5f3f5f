"""Growth: an asset made from observation for each well-observed slot the library has no
good match for, added to the library and the retrieval index, then fitted like any other.

At the end of a run, after the forced fit and a reconciliation (``Mapper.finish``):

1. **no good match**: a slot is *well observed* (``min_points`` fused points, seen by
   ``min_keyframes`` keyframes, ``min_multi_view`` of its points seen twice or more, an
   extent the last third of its views did not change by more than ``1 -
   min_stability``, a size between ``min_extent_m`` and ``max_extent_m``) and *not
   matched*: the good candidates near it (kept by reconciliation, fitness at least
   ``good_fitness``, coverage at least ``good_coverage``) explain less than
   ``min_explained`` of its points. Every candidate rejected (fitness, evidence,
   reconciliation) or none at all is the usual case. Touching slots of one object
   (boxes overlapping by ``merge_overlap``) are grown as one.
2. **an asset**: the generator (registry stage ``generator``: ``observed`` or ``sam3d``)
   makes a mesh of the :class:`~assetmap.growth.protocol.Observation`; it is written into
   the library (:mod:`assetmap.growth.writer`).
3. **incremental index**: its 8 views are rendered and embedded and added to the FAISS
   index (:meth:`AssetIndex.refresh`: only the new asset is embedded); the updated index
   is saved beside the library at the end.
4. **refit**: the slot is fitted again through the fitting stage, the new asset a
   candidate like any other (retrieval, then pose and scale registration to the points).

Before growing a slot, the slot is refitted with the assets grown so far in this run: a
second object of the same kind is mapped by the first one's asset (a later sighting in
the same run). The result (:class:`GrowthResult`) goes into the run's report.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from assetmap.growth.observed import ObservedMesherConfig
from assetmap.growth.sam3d import Sam3dConfig

log = logging.getLogger(__name__)


@dataclass
class GrowthConfig:
    """Open-set growth: assets made from observation where the library has no match."""

    enabled: bool = False
    """Grow the library (``assetmap run --grow``); off: a slot with no match stays unmapped."""
    generator: str = "observed"
    """Generator backend (see `assetmap info`): observed (a mesh carved from the fused
    observations, no weights), sam3d (SAM 3D Objects, needs its package, weights and a GPU)."""
    min_points: int = 250
    """A slot needs this many fused points (3 cm voxels) to be grown from."""
    min_keyframes: int = 3
    """... to have been seen by this many keyframes ..."""
    min_multi_view: float = 0.3
    """... with this share of its points seen by two keyframes or more ..."""
    min_stability: float = 0.8
    """... and an extent the last third of its views changed by less than 1 - this."""
    min_extent_m: float = 0.2
    """Least largest side of a slot to grow from, metres."""
    max_extent_m: float = 3.0
    """Most largest side of a slot to grow from (bigger: structure, several objects), metres."""
    good_fitness: float = 0.6
    """A kept candidate matches its slot when its fitness is at least this ..."""
    good_coverage: float = 0.25
    """... and its coverage (share of its visible surface observed) at least this."""
    min_explained: float = 0.5
    """A slot whose points the matching candidates near it explain less than this share of is grown."""
    merge_overlap: float = 0.5
    """Slots whose boxes overlap by this share of the smaller one are grown as one object."""
    max_assets: int = 10
    """Most assets grown per run."""
    max_views: int = 48
    """Keyframes given to the generator (those nearest the object)."""
    image_views: int = 3
    """Views that get an RGB image, for generators that read images (sam3d)."""
    observed: ObservedMesherConfig = field(default_factory=ObservedMesherConfig)
    """The observation mesher (generator ``observed``)."""
    sam3d: Sam3dConfig = field(default_factory=Sam3dConfig)
    """The SAM 3D Objects adapter (generator ``sam3d``)."""


@dataclass(frozen=True)
class GrownAsset:
    """One asset grown in a run.

    Attributes:
        asset_id: its id in the library.
        category: its category (the slot's label canonicalised, or ``unknown``).
        label: its label.
        slot_id: the slot it was made from (the largest, when several were merged).
        slot_ids: every slot it was made from.
        generator: the generator's name.
        points: the observed points it was made from.
        faces: faces of its mesh.
        watertight: whether its mesh is closed.
        extents: (3,) its size in the library frame, metres.
        quality: how well the slot was observed (``ObservationQuality.to_dict``).
        refit: the refitted candidate of the new asset on its slot (asset, fitness,
            coverage, rmse, scale), or None when the refit did not choose it.
    """

    asset_id: str
    category: str
    label: str
    slot_id: int
    slot_ids: tuple[int, ...]
    generator: str
    points: int
    faces: int
    watertight: bool
    extents: tuple[float, float, float]
    quality: dict[str, Any]
    refit: dict[str, Any] | None

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["slot_ids"] = list(self.slot_ids)
        d["extents"] = [round(v, 4) for v in self.extents]
        return d


@dataclass
class GrowthResult:
    """What growth did in a run.

    Attributes:
        assets: the assets grown, in order.
        matched_grown: slots mapped by an asset grown earlier in the run (slot -> asset id).
        skipped: slots considered and not grown, with the reason (slot -> reason).
        failed: slots the generator could not make a mesh of (slot -> error).
        refitted: every slot refitted.
        generated: meshes the generator made (kept or not: the cost of the timings).
        timings: seconds per step (generate, write, index, refit) and in all (not in the
            report: it holds no wall-clock time).
    """

    assets: list[GrownAsset] = field(default_factory=list)
    matched_grown: dict[int, str] = field(default_factory=dict)
    skipped: dict[int, str] = field(default_factory=dict)
    failed: dict[int, str] = field(default_factory=dict)
    refitted: list[int] = field(default_factory=list)
    generated: int = 0
    timings: dict[str, float] = field(default_factory=dict)

    def finish_timings(self) -> dict[str, float]:
        """The timings as the mapper's finish timings: ``growth`` (in all), ``growth_<step>``."""
        return {("growth" if k == "total" else f"growth_{k}"): v for k, v in self.timings.items()}

    def to_dict(self) -> dict[str, Any]:
        return {"assets": [a.to_dict() for a in self.assets],
                "matched_grown": {str(k): v for k, v in sorted(self.matched_grown.items())},
                "skipped": {str(k): v for k, v in sorted(self.skipped.items())},
                "failed": {str(k): v for k, v in sorted(self.failed.items())},
                "refitted": sorted(self.refitted), "generated": self.generated}


@dataclass
class GrowthRequest:
    """What the growth stage reads of the run at its end.

    Attributes:
        slots: every slot (``SlotState``) by id.
        kept: the candidates the last reconciliation kept.
        floor_z: floor height, metres.
        walls: the run's wall dicts.
        exclusive: categories only the segmenter's own labels give (doors found in walls).
        provenance: what the run is (its sequence and output folder), recorded with every
            asset grown.
    """

    slots: dict[int, Any]
    kept: list
    floor_z: float
    walls: list[dict]
    exclusive: frozenset[str] = frozenset()
    provenance: dict[str, Any] = field(default_factory=dict)


class GrowthStage:
    """Grows the library from a run's unmatched slots (see the module docstring).

    Args:
        config: the growth config.
        library: the run's asset library (written into).
        generator: an :class:`~assetmap.growth.protocol.AssetGenerator`.
        fitting: the run's :class:`~assetmap.stages.fitting.FittingStage` (its retrieval
            index is updated, its slots refitted).
        volume: the run's world volume (keyframes, surface normals).
        frame_reader: reads a frame by index, for generators that read images (optional).
        decomposition: the settling's collider settings: a generator's own collider parts
            are cached for them in ``<library>/.collision`` (None: no settling, nothing cached).
    """

    def __init__(self, config: GrowthConfig, library, generator, fitting, volume, frame_reader=None,
                 decomposition=None):
        self.config = config
        self.library = library
        self.generator = generator
        self.fitting = fitting
        self.volume = volume
        self.frame_reader = frame_reader
        self.decomposition = decomposition

    @classmethod
    def after_fit(cls, mapper, timings: dict[str, float]) -> GrowthResult:
        """Growth at the end of a run, from a ``Mapper``'s public state after its forced
        fit: reconcile, grow, index, refit; the step timings go into ``timings``."""
        from assetmap.stages.perception import scene_points

        kept = mapper.reconciliation.run(mapper.fitting.candidates(), scene_points(mapper.slots)[0])
        perception = mapper.perception
        request = GrowthRequest(mapper.slots, list(kept), float(perception.floor_z or 0.0), perception.walls(),
                                perception.exclusive, dict(mapper.context.run))
        stage = cls.build(mapper.config, mapper.library, mapper.fitting, mapper.context)
        result = stage.grow(request)
        if result.assets:  # an asset reconciliation does not keep maps nothing: out again
            t = time.perf_counter()
            after = mapper.reconciliation.run(mapper.fitting.candidates(), scene_points(mapper.slots)[0])
            stage.prune(result, {c.asset.asset_id for c in after}, mapper.reconciliation.result.dropped)
            result.timings["total"] += time.perf_counter() - t
        timings.update(result.finish_timings())
        return result

    @classmethod
    def build(cls, config, library, fitting, context) -> GrowthStage:
        """The stage of a run's ``MapperConfig``, with its configured generator (built
        through :mod:`assetmap.backends` from the run's ``BuildContext``)."""
        from assetmap import backends

        generator = backends.build("generator", config.growth.generator, config, context)
        return cls(config.growth, library, generator, fitting, context.volume, context.frame_reader,
                   config.settle.decomposition if config.settle is not None else None)

    def grow(self, request: GrowthRequest) -> GrowthResult:
        """Grow assets for the request's unmatched slots and refit those slots."""
        from assetmap.growth.observation import build_observation, observation_quality
        from assetmap.growth.protocol import GenerationError
        from assetmap.growth.writer import FOLDER, write_asset

        cfg = self.config
        t_start = time.perf_counter()
        result = GrowthResult()
        timings = {"generate": 0.0, "write": 0.0, "index": 0.0, "refit": 0.0}
        self.library.remove_orphans(FOLDER)
        slots = request.slots
        qualities = {sid: observation_quality(s.points(), self.volume.keyframes, s.frames) for sid, s in slots.items()}
        todo = []
        for sid in sorted(slots):
            why = self._not_growable(slots[sid], qualities[sid], request)
            if why is None:
                todo.append(sid)
            elif why != "matched":
                result.skipped[sid] = why
        grown_here: list[str] = []
        for group in self._groups(todo, slots):
            main = group[0]
            if len(result.assets) >= cfg.max_assets:
                result.skipped[main] = f"the run grew {cfg.max_assets} assets already (max_assets)"
                continue
            if self._could_match(group, slots, grown_here):
                t = time.perf_counter()
                match = self._refit(group, slots, request, result)
                timings["refit"] += time.perf_counter() - t
                if match is not None and match.registration.asset_id in grown_here and self._good(match):
                    result.matched_grown[main] = match.registration.asset_id
                    log.info("slot %d: mapped by %s, grown earlier in this run", main, match.registration.asset_id)
                    continue
            states = [slots[s] for s in group]
            label = _label(states)
            t = time.perf_counter()
            try:
                obs = build_observation(states, self.volume, request.floor_z, request.walls, label, cfg.max_views,
                                        cfg.image_views if self.generator.needs_images else 0, self.frame_reader)
                generated = self.generator.generate(obs)
                result.generated += 1
            except GenerationError as e:
                result.failed[main] = str(e)
                log.warning("slot %d: no asset made: %s", main, e)
                continue
            finally:
                timings["generate"] += time.perf_counter() - t
            category, fine = _category(label, self.library)
            t = time.perf_counter()
            written = write_asset(self.library, generated, obs, category, fine, request.provenance)
            self._cache_collider(written)
            timings["write"] += time.perf_counter() - t
            t = time.perf_counter()
            self._index(written.asset_id)
            timings["index"] += time.perf_counter() - t
            t = time.perf_counter()
            match = self._refit(group, slots, request, result, asset_id=written.asset_id,
                                known_pose=written.T_world_asset if generated.metric else None)
            timings["refit"] += time.perf_counter() - t
            if match is None:  # the usual fit did not take it: no asset that maps nothing
                t = time.perf_counter()
                self._remove(written.asset_id)
                self._index(None)
                timings["index"] += time.perf_counter() - t
                result.failed[main] = f"the refit did not choose its asset {written.asset_id} (removed again)"
                log.warning("slot %d: %s", main, result.failed[main])
                continue
            grown_here.append(written.asset_id)
            mesh = written.mesh
            result.assets.append(GrownAsset(
                written.asset_id, category, fine, main, tuple(group), generated.generator, obs.n_points,
                int(len(mesh.faces)), bool(mesh.is_watertight), tuple(float(v) for v in mesh.extents),
                qualities[main].to_dict(), _fit_record(match)))
        if grown_here:
            t = time.perf_counter()
            self.fitting.retrieval.retriever.index.save(self.library.root)
            timings["index"] += time.perf_counter() - t
        timings["total"] = time.perf_counter() - t_start
        result.timings = timings
        return result

    def prune(self, result: GrowthResult, used: set[str], dropped: dict) -> None:
        """Take the grown assets no kept candidate uses out of the library, the index and
        the slots' candidates (their reason goes into ``result.failed``)."""
        gone = [a for a in result.assets if a.asset_id not in used]
        if not gone:
            return
        for a in gone:
            why = sorted({str(dropped[c.cand_id]) for c in self.fitting.candidates()
                          if c.asset.asset_id == a.asset_id and c.cand_id in dropped})
            result.failed[a.slot_id] = (f"its asset {a.asset_id} was not kept by reconciliation "
                                        f"({'; '.join(why) or 'no candidate'}); removed again")
            log.warning("slot %d: %s", a.slot_id, result.failed[a.slot_id])
            for fit in self.fitting.fits.values():
                fit.candidates = [c for c in fit.candidates if c.asset.asset_id != a.asset_id]
            self._remove(a.asset_id)
        result.assets = [a for a in result.assets if a.asset_id in used]
        result.matched_grown = {k: v for k, v in result.matched_grown.items() if v in used}
        self._index(None)
        self.fitting.retrieval.retriever.index.save(self.library.root)

    # --- decisions ----------------------------------------------------------------------

    def _not_growable(self, s, quality, request: GrowthRequest) -> str | None:
        """Why slot ``s`` is not grown ("matched" when a candidate explains it), or None."""
        cfg = self.config
        if self._explained(s, request.kept) >= cfg.min_explained:
            return "matched"
        if quality.points < cfg.min_points:
            return f"{quality.points} points (min_points {cfg.min_points})"
        if quality.keyframes < cfg.min_keyframes:
            return f"seen by {quality.keyframes} keyframes (min_keyframes {cfg.min_keyframes})"
        size = max(quality.extent)
        if not cfg.min_extent_m <= size <= cfg.max_extent_m:
            return f"largest side {size:.2f} m (outside {cfg.min_extent_m}-{cfg.max_extent_m} m)"
        if quality.multi_view < cfg.min_multi_view:
            return f"{quality.multi_view:.0%} of its points seen twice (min_multi_view {cfg.min_multi_view:.0%})"
        if quality.stability < cfg.min_stability:
            return f"extent still changing (stability {quality.stability:.2f}, min_stability {cfg.min_stability})"
        return None

    def _good(self, c) -> bool:
        r = c.registration
        return r.fitness >= self.config.good_fitness and r.coverage >= self.config.good_coverage

    def _explained(self, s, kept: list) -> float:
        """Share of the slot's points within the inlier distance of a good kept candidate."""
        from assetmap.registration.rerank import explained_mask

        pts = s.points()
        lo, hi = pts.min(0), pts.max(0)
        hit = np.zeros(len(pts), bool)
        for c in kept:
            if not self._good(c):
                continue
            corners = c.box.corners()
            if np.any(corners.max(0) < lo - 0.05) or np.any(corners.min(0) > hi + 0.05):
                continue
            hit |= explained_mask(pts, c.registration, self.fitting.models, self.fitting.registration.inlier_m)
        return float(hit.mean()) if len(pts) else 1.0

    def _groups(self, todo: list[int], slots: dict) -> list[list[int]]:
        """``todo`` slots grouped by overlapping boxes, each group largest slot first,
        groups largest first."""
        parent = {s: s for s in todo}

        def root(s: int) -> int:
            while parent[s] != s:
                parent[s] = parent[parent[s]]
                s = parent[s]
            return s

        boxes = {s: (slots[s].points().min(0), slots[s].points().max(0)) for s in todo}
        for i, a in enumerate(todo):
            for b in todo[i + 1:]:
                (alo, ahi), (blo, bhi) = boxes[a], boxes[b]
                inter = np.prod(np.clip(np.minimum(ahi, bhi) - np.maximum(alo, blo), 0, None))
                smaller = min(np.prod(ahi - alo), np.prod(bhi - blo))
                if smaller > 0 and inter >= self.config.merge_overlap * smaller:
                    parent[root(a)] = root(b)
        groups: dict[int, list[int]] = {}
        for s in todo:
            groups.setdefault(root(s), []).append(s)
        out = [sorted(g, key=lambda s: (-slots[s].n_points, s)) for g in groups.values()]
        return sorted(out, key=lambda g: (-sum(slots[s].n_points for s in g), g[0]))

    # --- index, collider and refit -------------------------------------------------------

    def _remove(self, asset_id: str) -> None:
        """Take a grown asset out of the library and out of the run's per-asset caches: the
        next asset grown may get its id, and must not be registered with its model."""
        from assetmap.growth.writer import FOLDER

        self.library.remove_asset_folder(asset_id, FOLDER)
        self.fitting.models.forget(asset_id)
        self.fitting.hulls.forget(asset_id)

    def _cache_collider(self, written) -> None:
        """Cache the generator's collider parts as the settling's collider of the new asset
        (a reconstructed surface is minutes of convex decomposition)."""
        if not written.parts or self.decomposition is None:
            return
        from assetmap.physics.collision import ColliderCache

        cache = ColliderCache(self.library.root / ".collision", self.decomposition)
        cache.put(written.asset_id, self.library.mesh(written.asset_id), written.parts, "observed-boxes")

    def _index(self, asset_id: str | None) -> None:
        """Bring the retrieval index up to date with the library: the new asset's views
        added (nothing else is embedded), or (None) a removed asset's rows dropped."""
        retrieval = self.fitting.retrieval
        retriever = retrieval.retriever
        update = retriever.index.refresh(self.library, retriever.embedder)
        if update.embedded != ([asset_id] if asset_id else []):
            log.warning("index refresh embedded %s (expected %s)", update.embedded, asset_id)
        retriever.index = update.index
        # A new retrieval stage over the same retriever: it learns the new asset's category.
        self.fitting.retrieval = dataclasses.replace(retrieval)

    def _could_match(self, group: list[int], slots: dict, grown: list[str], tolerance: float = 0.3) -> bool:
        """Whether an asset grown earlier in the run is of the group's size (sorted
        footprint sides and height within ``tolerance``): only then is the group refitted
        before growing."""
        pts = np.vstack([slots[s].points() for s in group])
        ext = np.ptp(pts, axis=0)
        mine = np.array([*sorted(ext[:2]), ext[2]])
        for aid in grown:
            e = np.asarray(self.library[aid].extents, float)
            theirs = np.array([*sorted(e[:2]), e[2]])
            if np.all(np.abs(mine - theirs) <= tolerance * np.maximum(theirs, 0.1)):
                return True
        return False

    def _refit(self, group: list[int], slots: dict, request: GrowthRequest, result: GrowthResult,
               asset_id: str | None = None, known_pose: np.ndarray | None = None):
        """Fit ``group``'s slots again (the usual fitting: retrieval, registration); returns
        the main slot's candidate of ``asset_id`` (or its best candidate), or None.
        ``known_pose``: where the asset was made (T_world_asset) from these very
        observations, at their size: the registrations keep unit scale (a fitted scale
        could only drift from it), and the pose is one more start of the asset's fit."""
        for sid in group:
            self.fitting.fits.pop(sid, None)
        held = known_pose is not None and asset_id is not None
        self.fitting.fit(slots, request.floor_z, force=True, exclusive=request.exclusive,
                         unscaled=frozenset(group) if held else frozenset(),
                         hints={sid: {asset_id: known_pose} for sid in group} if held else None)
        result.refitted.extend(s for s in group if s not in result.refitted)
        fit = self.fitting.fits.get(group[0])
        cands = list(fit.candidates) if fit is not None else []
        if asset_id is not None:
            cands = [c for c in cands if c.registration.asset_id == asset_id]
        if not cands:
            return None
        return max(cands, key=lambda c: (c.registration.fitness, -c.cand_id))


def _label(states: list) -> str | None:
    """The slots' majority label (summed votes), or None."""
    votes: dict[str, float] = {}
    for s in states:
        for k, v in s.label_votes.items():
            votes[k] = votes.get(k, 0.0) + float(v)
    if not votes:
        return None
    return max(sorted(votes), key=lambda k: votes[k])


def _category(label: str | None, library) -> tuple[str, str]:
    """(category, fine label) of a new asset: the label's canonical category when it is
    one of the library's categories, else ``unknown``."""
    from assetmap.assets.library import CATEGORIES
    from assetmap.evaluation.labels import LabelCanonicalizer

    if label is None:
        return "unknown", "observed object"
    category = LabelCanonicalizer()(label)
    return (category if category in CATEGORIES else "unknown"), label


def _fit_record(c) -> dict[str, Any] | None:
    if c is None:
        return None
    r = c.registration
    return {"asset_id": r.asset_id, "fitness": round(float(r.fitness), 4), "coverage": round(float(r.coverage), 4),
            "rmse": round(float(r.rmse), 5), "scale": [round(float(v), 4) for v in np.atleast_1d(r.scale)]}
