"""Settling as a stage, and the map assembly it works on.

``assemble_map`` turns the kept candidates into map objects (ids in slot order). A
``Settler`` backend settles that map: ``pybullet`` forward-simulates it
(:mod:`assetmap.physics.settle`) and hands objects that moved into free space back to
reconciliation, which puts the next-best candidate of the object's cluster in its place
under the same object id (the paper's footnote on re-ranking); ``none`` keeps the
reconciled poses.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from assetmap.backends import Availability, package_missing
from assetmap.reconcile.clusters import Candidate
from assetmap.types import MapObject, SceneMap

log = logging.getLogger(__name__)


@dataclass
class PlacedMap:
    """A map and, for each of its objects, the candidate it came from.

    Attributes:
        scene: the map.
        candidates: object id -> the candidate placed as that object.
    """

    scene: SceneMap
    candidates: dict[int, Candidate] = field(default_factory=dict)


def map_object(object_id: int, c: Candidate, frames: list[int], n_points: int) -> MapObject:
    """The map object of a candidate (``frames``/``n_points``: its slot's evidence)."""
    return MapObject(
        object_id=object_id,
        asset_id=c.asset.asset_id,
        category=c.asset.category,
        label=c.asset.label,
        T_world_object=c.registration.T_world_asset,
        scale=c.registration.scale,
        box=c.box,
        confidence=float(np.clip(c.registration.fitness, 0.0, 1.0)),
        asset_path=str(c.asset.mesh_path) if c.asset.mesh_path else "",
        provenance={
            "slot_id": c.slot_id,
            "part": c.part,
            "frames": list(frames),
            "n_points": n_points,
            "retrieval_score": c.retrieval_score,
            "fitness": c.registration.fitness,
            "rmse": c.registration.rmse,
            "coverage": c.registration.coverage,
            "scores": c.scores.to_dict() if c.scores is not None else None,
        },
    )


SlotEvidence = Callable[[int], tuple[list[int], int]]
"""Slot id -> (frames that observed it, its number of points)."""


def assemble_map(kept: list[Candidate], evidence: SlotEvidence, metadata: dict[str, Any],
                 ids: Mapping[int, int] | None = None) -> PlacedMap:
    """The map of the kept candidates. Object ids follow (slot id, part) order unless
    ``ids`` (candidate id -> object id) fixes some of them."""
    ordered = sorted(kept, key=lambda c: (c.slot_id, c.part))
    taken = set((ids or {}).values())
    free = (i for i in range(len(ordered) + len(taken)) if i not in taken)
    objects, placed = [], {}
    for c in ordered:
        oid = (ids or {}).get(c.cand_id)
        if oid is None:
            oid = next(free)
        frames, n_points = evidence(c.slot_id)
        objects.append(map_object(oid, c, frames, n_points))
        placed[oid] = c
    objects.sort(key=lambda o: o.object_id)
    return PlacedMap(SceneMap(objects=objects, metadata=dict(metadata)), placed)


@dataclass
class SettleOutcome:
    """What a settler did.

    Attributes:
        scene: the settled map.
        report: JSON-able record of what settling did (no wall-clock times).
        timings: wall-clock seconds by part, for timings.json.
    """

    scene: SceneMap
    report: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)


class Settler(Protocol):
    """A physics backend of the settle stage."""

    name: str

    def settle(self, placed: PlacedMap, request: SettleRequest) -> SettleOutcome:
        ...


@dataclass
class SettleRequest:
    """What a settler needs from the run.

    Attributes:
        mesh_for: asset id -> mesh (asset frame).
        slot_points: slot id -> (N, 3) world points observed for it.
        evidence: slot id -> (frames that observed it, its number of points).
        alternatives: kept candidate id -> the duplicates reconciliation suppressed for it.
        floor_z: the floor height, metres (world z).
        walls: the wall planes (``metadata.walls`` dicts).
        cameras_xy: (K, 2) camera positions (inside the room: which side of a wall it is).
        free_space: (N, 3) world points -> (N,) bool observed empty, or None.
        room: shapely geometry of the observed floor, or None.
        cache_dir: where colliders are cached (the library's ``.collision``), or None.
    """

    mesh_for: Callable[[str], Any]
    slot_points: Callable[[int], np.ndarray]
    evidence: SlotEvidence
    alternatives: Mapping[int, list[Candidate]]
    floor_z: float
    walls: list[dict] = field(default_factory=list)
    cameras_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    free_space: Callable[[np.ndarray], np.ndarray] | None = None
    room: Any = None
    cache_dir: Path | None = None


class NoSettler:
    """Physics ``none``: the reconciled poses are the map's."""

    name = "none"

    @classmethod
    def availability(cls, config) -> Availability:
        return Availability(True)

    @classmethod
    def from_config(cls, config, context) -> NoSettler:
        return cls()

    def settle(self, placed: PlacedMap, request: SettleRequest) -> SettleOutcome:
        return SettleOutcome(placed.scene)


class PyBulletSettler:
    """Physics ``pybullet``: settle with re-ranking of objects that moved into free space."""

    name = "pybullet"

    def __init__(self, config):
        self.config = config  # SettleConfig

    @classmethod
    def availability(cls, config) -> Availability:
        missing = package_missing("pybullet")
        if missing:
            return Availability(False, f"package {missing!r} is not installed", "pip install pybullet")
        return Availability(True)

    @classmethod
    def from_config(cls, config, context) -> PyBulletSettler:
        from assetmap.physics.config import SettleConfig

        return cls(config.settle or SettleConfig())

    def settle(self, placed: PlacedMap, request: SettleRequest) -> SettleOutcome:
        from assetmap.physics.settle import settle_with_reranking
        from assetmap.physics.walls import walls_to_structure

        if not placed.scene.objects:
            return SettleOutcome(placed.scene)
        cfg = dataclasses.replace(self.config, floor_z=request.floor_z)
        if cfg.cache_dir is None:
            cfg.cache_dir = request.cache_dir
        current = placed
        tried: set[int] = set()

        def rerank(settled: SceneMap, unresolved: list[int]) -> SceneMap | None:
            nonlocal current
            replaced: dict[int, Candidate] = {}
            for oid in unresolved:
                kept = current.candidates.get(oid)
                if kept is None:
                    continue
                tried.add(kept.cand_id)
                options = sorted((c for c in request.alternatives.get(kept.cand_id, []) if c.cand_id not in tried),
                                 key=lambda c: (-c.score, c.cand_id))
                if not options:
                    continue
                alt = options[0]
                tried.add(alt.cand_id)
                replaced[oid] = alt
                log.info("object %d (%s) could not be settled within the motion caps; trying %s instead", oid,
                         kept.asset.asset_id, alt.asset.asset_id)
            if not replaced:
                return None
            # The other objects and the replaced ones keep their ids, so the points each
            # object is judged by stay its own slot's.
            kept_now = {oid: replaced.get(oid, c) for oid, c in current.candidates.items()}
            ids = {c.cand_id: oid for oid, c in kept_now.items()}
            current = assemble_map(list(kept_now.values()), request.evidence, placed.scene.metadata, ids)
            return current.scene

        height = max([w["z_range"][1] for w in request.walls if "z_range" in w] + [2.5]) - request.floor_z
        structure = walls_to_structure(request.walls, request.floor_z, height, inside_xy=request.cameras_xy) \
            if request.walls and len(request.cameras_xy) else []
        result = settle_with_reranking(placed.scene, request.mesh_for, rerank, cfg, structure,
                                       object_points=_ObjectPoints(lambda: current, request.slot_points),
                                       free_space=request.free_space, room=request.room)
        settled = result.scene_map
        settled.metadata["physics"] = result.report()
        return SettleOutcome(settled, result.to_dict(), {f"settle_{k}": v for k, v in result.timings.to_dict().items()})


class _ObjectPoints(Mapping):
    """Object id -> its slot's observed points, for whichever map is current (ids stay
    with their objects when re-ranking replaces one)."""

    def __init__(self, current: Callable[[], PlacedMap], slot_points: Callable[[int], np.ndarray]):
        self._current, self._slot_points = current, slot_points

    def __getitem__(self, object_id: int) -> np.ndarray:
        return self._slot_points(self._current().candidates[object_id].slot_id)

    def __iter__(self) -> Iterator[int]:
        return iter(sorted(self._current().candidates))

    def __len__(self) -> int:
        return len(self._current().candidates)
