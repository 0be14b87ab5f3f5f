"""Perception: from frames to slots, the spatial evidence of putative objects.

Two kinds, both producing ``slots: dict[int, SlotState]`` for retrieval and
registration:

- ``VolumePerception`` (the embedded default, segmenter ``geometric``) segments the
  fused world volume every few frames (:mod:`assetmap.perception.volume`): far,
  partial views add up, and floor and walls are planes fitted on the whole map.
- ``FramePerception`` runs a per-frame 2D segmenter (``yoloe``, ``oracle``, the
  per-frame ``geometric-2d``) and associates its detections, structure removed, into
  3D slots with the ``SlotTracker``; floor and walls come from each frame
  (``StructureStage``).

Which one a segmenter backend feeds is its registry entry's ``kind``
(:func:`build_perception`).
"""

from __future__ import annotations

import time
from typing import Any, Protocol

import numpy as np

from assetmap import backends
from assetmap.fusion.structure import FusedStructure
from assetmap.fusion.volume import WorldVolume
from assetmap.geometry.frame_points import FrameGeometry
from assetmap.perception.protocol import FrameContext, Segmenter
from assetmap.perception.structure import FrameStructure, StructureConfig, StructureModel
from assetmap.perception.volume import (
    Component,
    VolumeSegmenterConfig,
    coarse_keys,
    segment_surface,
)
from assetmap.stages.contracts import PerceptionUpdate
from assetmap.tracking.slots import (
    SlotState,
    SlotTracker,
    TrackerConfig,
    slots_from_arrays,
    slots_to_arrays,
)
from assetmap.types import Frame


class Perception(Protocol):
    """What the mapper needs from a perception stage."""

    name: str
    slots: dict[int, SlotState]
    exclusive: frozenset[str]
    """Categories this stage labels itself: an unlabelled slot is never one of them."""

    @property
    def floor_z(self) -> float | None: ...

    def walls(self) -> list[dict]: ...

    def add(self, frame: Frame) -> PerceptionUpdate: ...

    def flush(self) -> PerceptionUpdate: ...

    def state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]: ...

    def load_state(self, state: dict[str, Any], arrays: dict[str, np.ndarray]) -> None: ...


def build_perception(config, context: backends.BuildContext) -> Perception:
    """The perception stage of the configured segmenter (``auto`` resolved)."""
    name = backends.resolve("segmenter", config.segmenter.backend, config)
    backend = backends.build("segmenter", name, config, context)
    if backends.spec("segmenter", name).kind == "volume":
        return backend
    return FramePerception(backend, config.tracker, config.structure, config.frames)


_NOTHING = PerceptionUpdate(0, 0, frozenset(), 0.0, 0.0)


def scene_points(slots: dict[int, SlotState]) -> tuple[np.ndarray, np.ndarray]:
    """All slots' points (N, 3) world and their observation counts (N,), in slot order."""
    states = [slots[k] for k in sorted(slots)]
    if not states:
        return np.zeros((0, 3), np.float32), np.zeros(0, np.int64)
    return np.vstack([s.points() for s in states]), np.concatenate([s.counts for s in states])


def slot_arrays(slots: dict[int, SlotState]) -> dict[str, np.ndarray]:
    """Every slot's points for ``slots.npz``: ``points`` (N, 3) float32 world,
    ``colors`` (N, 3) uint8, ``slot_ids`` (N,) int32, ``counts`` (N,) int32."""
    points, counts = scene_points(slots)
    states = [slots[k] for k in sorted(slots)]
    return {
        "points": points,
        "colors": np.vstack([s.colors() for s in states]) if states else np.zeros((0, 3), np.uint8),
        "slot_ids": np.repeat(np.array([s.slot_id for s in states], np.int32),
                              [s.n_points for s in states]).astype(np.int32),
        "counts": counts.astype(np.int32),
    }


# --- per-frame segmenters --------------------------------------------------------------


class StructureStage:
    """Owns a per-frame ``StructureModel`` (floor height, wall planes)."""

    def __init__(self, config: StructureConfig):
        self.model = StructureModel(config)

    def update(self, frame: Frame, geometry: FrameGeometry) -> FrameStructure:
        """Refine the floor and walls with one frame; returns the structure it sees."""
        pts = geometry.points_world[geometry.valid]
        nrm = geometry.normals_world[geometry.valid]
        self.model.update_floor(pts, nrm, camera_z=float(frame.T_world_cam[2, 3]))
        # Seeded by the frame, so a resumed run finds the same planes as an uninterrupted one.
        walls = self.model.update_walls(pts, nrm, frame.T_world_cam[:3, 3], seed=frame.index)
        return FrameStructure(self.model, walls)


class FramePerception:
    """A per-frame segmenter feeding the slot tracker."""

    exclusive: frozenset[str] = frozenset()

    def __init__(self, segmenter: Segmenter, tracker: TrackerConfig, structure: StructureConfig, frames):
        self.segmenter = segmenter
        self.name = segmenter.name
        self.tracker = SlotTracker(tracker)
        self.structure = StructureStage(structure)
        self.frames = frames

    @property
    def slots(self) -> dict[int, SlotState]:
        return self.tracker.slots

    @property
    def floor_z(self) -> float | None:
        return self.structure.model.floor_z

    def walls(self) -> list[dict]:
        return [w.to_dict() for w in self.structure.model.walls]

    def add(self, frame: Frame) -> PerceptionUpdate:
        t0 = time.perf_counter()
        g = FrameGeometry.compute(frame, self.frames.stride, self.frames.max_range_m)
        context = FrameContext(g, self.structure.update(frame, g))
        detections = self.segmenter.segment(frame, context)
        t1 = time.perf_counter()
        rgb = frame.rgb[:: g.stride, :: g.stride]
        per_detection = []
        for det in detections:
            sel = det.mask[:: g.stride, :: g.stride] & g.valid
            pts = g.points_world[sel]
            keep = ~context.structure.mask(pts)
            per_detection.append((pts[keep], rgb[sel][keep]))
        changed = self.tracker.update(frame, detections, per_detection)
        associated = sum(len(p) >= self.tracker.config.min_detection_points for p, _ in per_detection)
        return PerceptionUpdate(len(detections), int(associated), frozenset(changed), t1 - t0,
                                time.perf_counter() - t1)

    def flush(self) -> PerceptionUpdate:
        return _NOTHING

    def state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return ({"labels": self.tracker.state_labels(), "structure": self.structure.model.to_dict()},
                self.tracker.state_arrays())

    def load_state(self, state: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        self.tracker.load_state(arrays, state["labels"])
        self.structure.model.load_dict(state["structure"])


# --- the fused volume ------------------------------------------------------------------


class VolumePerception:
    """Slots from the segments of the world volume (see the module docstring)."""

    name = "geometric"
    exclusive = frozenset({"door"})  # doors are found in the walls

    def __init__(self, config: VolumeSegmenterConfig, volume: WorldVolume):
        self.config = config
        self.volume = volume
        self.structure = FusedStructure(config.structure)
        self.slots: dict[int, SlotState] = {}
        self.doors: set[int] = set()
        self._next_id = 0
        self._frames = 0

    @classmethod
    def availability(cls, config) -> backends.Availability:
        return backends.Availability(True)

    @classmethod
    def from_config(cls, config, context: backends.BuildContext) -> VolumePerception:
        if context.volume is None:
            raise ValueError("segmenter 'geometric' needs the run's world volume")
        return cls(config.segmenter.geometric, context.volume)

    @property
    def floor_z(self) -> float | None:
        return self.structure.floor_z

    def walls(self) -> list[dict]:
        return [w.to_dict() for w in self.structure.walls]

    def add(self, frame: Frame) -> PerceptionUpdate:
        self._frames += 1
        if self._frames % self.config.every_n_frames:
            return _NOTHING
        return self.flush()

    def flush(self) -> PerceptionUpdate:
        """Bring the structure and the slots up to date with everything integrated.

        Only the region that changed is segmented again: the blocks fused since the last
        update, their neighbours, and the slots reaching into them (and so on, until no
        other slot shares their blocks); the other slots stay as they are. When the floor
        or the walls moved, everything is segmented again.
        """
        t0 = time.perf_counter()
        vol = self.volume
        changed_blocks = vol.update_surface()
        if not changed_blocks:
            return _NOTHING
        cams = np.array([k.T_world_cam[:3, 3] for k in vol.keyframes]).reshape(-1, 3)
        before = self.structure.signature()
        self.structure.update(vol.surface, cams, seed=self._frames)
        keep: dict[int, SlotState] = {}
        if self.config.incremental and self.slots and self.structure.signature() == before:
            blocks, keep = self._region(np.array(sorted(changed_blocks), np.int64))
            surface = vol.surface.select(np.isin(vol.surface.blocks, blocks))
            occupied = vol.occupied_points(blocks)
        else:
            surface, occupied = vol.surface, vol.occupied_points()
        components = segment_surface(surface, occupied, self.structure, vol.config.voxel_m, self.config,
                                     whole=vol.surface)
        t1 = time.perf_counter()
        changed = self._match(components, keep)
        return PerceptionUpdate(len(components), len(components), frozenset(changed), t1 - t0,
                                time.perf_counter() - t1)

    def _region(self, changed_blocks: np.ndarray) -> tuple[np.ndarray, dict[int, SlotState]]:
        """The blocks to segment again (the changed ones grown by one block, plus every
        block of a slot that reaches into them, closed over slots sharing blocks) and the
        slots that stay untouched."""
        vol = self.volume
        region = _grow_blocks(changed_blocks)
        slot_blocks = {sid: vol.blocks_of(s.keys) for sid, s in self.slots.items()}
        touched: set[int] = set()
        while True:
            new = {sid for sid, b in slot_blocks.items()
                   if sid not in touched and np.isin(b, region, assume_unique=True).any()}
            if not new:
                break
            touched |= new
            region = np.union1d(region, np.concatenate([slot_blocks[sid] for sid in new]))
        return region, {sid: s for sid, s in self.slots.items() if sid not in touched}

    def _match(self, components: list[Component], keep: dict[int, SlotState]) -> set[int]:
        """Give each component the id of the (re-segmented) slot it overlaps most, else a
        new one; the ``keep`` slots stay as they are."""
        keys = [np.sort(c.surface.keys) for c in components]
        pairs = []
        previous = {sid: s for sid, s in self.slots.items() if sid not in keep}
        if previous:
            ids = sorted(previous)
            all_keys = np.concatenate([previous[i].keys for i in ids])
            owner = np.repeat(ids, [previous[i].n_points for i in ids])
            order = np.argsort(all_keys, kind="stable")
            all_keys, owner = all_keys[order], owner[order]
            for ci, k in enumerate(keys):
                j = np.minimum(np.searchsorted(all_keys, k), len(all_keys) - 1)
                hit = all_keys[j] == k
                sids, counts = np.unique(owner[j[hit]], return_counts=True)
                for sid, n in zip(sids.tolist(), counts.tolist(), strict=True):
                    if n >= self.config.min_overlap * min(len(k), previous[sid].n_points):
                        pairs.append((-n, ci, sid))
        pairs.sort()
        assigned: dict[int, int] = {}
        used: set[int] = set()
        for _, ci, sid in pairs:
            if ci not in assigned and sid not in used:
                assigned[ci] = sid
                used.add(sid)
        slots, doors, changed = dict(keep), self.doors & set(keep), set()
        for ci, comp in enumerate(components):
            sid = assigned.get(ci)
            if sid is None:
                sid, self._next_id = self._next_id, self._next_id + 1
            old = previous.get(sid)
            if old is not None and np.array_equal(old.keys, keys[ci]):
                slots[sid] = old
            else:
                slots[sid] = self._slot(sid, comp, keys[ci], 0 if old is None else old.version + 1)
                changed.add(sid)
            if comp.kind == "door":
                doors.add(sid)
        self.slots, self.doors = dict(sorted(slots.items())), doors
        return changed

    def _slot(self, sid: int, comp: Component, keys: np.ndarray, version: int) -> SlotState:
        s = comp.surface
        order = np.argsort(s.keys)
        w = s.weights[order].astype(np.float64)
        pts = s.points[order].astype(np.float64)
        sample = pts[:: max(1, len(pts) // 64)]
        seen = self.volume.keyframes_seeing(sample)
        return SlotState(
            slot_id=sid, keys=keys, sums=pts * w[:, None], color_sums=s.colors[order].astype(np.float64) * w[:, None],
            counts=s.weights[order].astype(np.int64), coarse=coarse_keys(pts), lo=pts.min(0), hi=pts.max(0),
            frames=[k.index for k in seen], views=[k.T_world_cam.copy() for k in seen],
            label_votes={"door": 1.0} if comp.kind == "door" else {},
            last_update=self._frames, version=version)

    def state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        meta = {"structure": self.structure.to_dict(), "labels": {str(k): s.label_votes for k, s in self.slots.items()},
                "doors": sorted(self.doors), "frames": self._frames}
        return meta, slots_to_arrays(self.slots, self._next_id)

    def load_state(self, state: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        self.structure.load_dict(state["structure"])
        self.slots, self._next_id = slots_from_arrays(arrays, state["labels"])
        self.doors = set(state["doors"])
        self._frames = int(state["frames"])


def _grow_blocks(blocks: np.ndarray) -> np.ndarray:
    """Sorted unique packed block keys of ``blocks`` and their 26 neighbours."""
    from assetmap.geometry.voxels import pack_keys, unpack_keys

    ijk = unpack_keys(blocks)
    offsets = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)], np.int64)
    return np.unique(pack_keys((ijk[:, None, :] + offsets[None]).reshape(-1, 3)))
