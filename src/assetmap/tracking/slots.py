"""Association of per-frame detections to spatial slots, in 3D.

Each slot accumulates the voxel-downsampled world points of the detections
associated with it (sum and count per voxel, so memory is bounded by the object's
surface, not by the number of frames), plus colours, the views that saw it, label
votes and a few RGB crops. A detection joins the slot whose coarse voxels it overlaps
most; one that overlaps several slots is split between them by voxel ownership; one
that overlaps none starts a new slot. Slots that come to overlap heavily (one object
first seen as two partial views) are merged.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from assetmap.geometry.voxels import pack_keys, voxel_keys
from assetmap.types import Detection, Frame, Slot

log = logging.getLogger(__name__)


@dataclass
class TrackerConfig:
    """How detections become slots."""

    voxel_m: float = 0.02
    """Resolution of a slot's accumulated points, metres."""
    assoc_voxel_m: float = 0.10
    """Coarse voxels used to measure overlap between a detection and a slot."""
    min_overlap: float = 0.2
    """A detection joins a slot when this fraction of its coarse voxels are the slot's."""
    merge_overlap: float = 0.5
    """Two slots merge when this fraction of the smaller one's coarse voxels are shared."""
    min_detection_points: int = 40
    """Detections with fewer valid points than this are ignored."""
    max_crops: int = 3
    """RGB crops kept per slot (the largest views)."""
    max_views: int = 64
    """Camera poses kept per slot (evenly thinned beyond that)."""


@dataclass
class SlotState:
    """Mutable accumulation behind a ``Slot`` (keys, sums and counts per voxel)."""

    slot_id: int
    keys: np.ndarray  # (M,) int64 packed voxel keys
    sums: np.ndarray  # (M, 3) float64 sum of points
    color_sums: np.ndarray  # (M, 3) float64 sum of colours
    counts: np.ndarray  # (M,) int64
    coarse: np.ndarray  # sorted unique packed coarse keys
    lo: np.ndarray  # (3,) bounding box of the points
    hi: np.ndarray
    frames: list[int] = field(default_factory=list)
    views: list[np.ndarray] = field(default_factory=list)
    label_votes: dict[str, float] = field(default_factory=dict)
    crops: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (area, crop)
    last_update: int = -1
    track_ids: set[int] = field(default_factory=set)
    version: int = 0  # bumped on every change, lets the mapper know what to refit

    @property
    def n_points(self) -> int:
        return int(len(self.keys))

    def points(self) -> np.ndarray:
        return (self.sums / self.counts[:, None]).astype(np.float32)

    def colors(self) -> np.ndarray:
        return np.clip(np.round(self.color_sums / self.counts[:, None]), 0, 255).astype(np.uint8)

    def to_slot(self) -> Slot:
        return Slot(
            slot_id=self.slot_id,
            points_world=self.points(),
            colors=self.colors(),
            frames=list(self.frames),
            views=[v.copy() for v in self.views],
            label_votes=dict(self.label_votes),
            crops=[c for _, c in self.crops],
            last_update=self.last_update,
            counts=self.counts.astype(np.int32),
        )


class SlotTracker:
    """Keeps the slots of a run and associates each frame's detections to them."""

    def __init__(self, config: TrackerConfig | None = None):
        self.config = config or TrackerConfig()
        self.slots: dict[int, SlotState] = {}
        self._next_id = 0

    # --- public -----------------------------------------------------------------

    def update(
        self,
        frame: Frame,
        detections: list[Detection],
        points_per_detection: list[tuple[np.ndarray, np.ndarray]],
    ) -> set[int]:
        """Associate one frame's detections; returns the ids of the slots that changed.

        Args:
            frame: the frame (for its index, pose and RGB crops).
            detections: its detections.
            points_per_detection: for each detection, its (N, 3) float32 world points
                (structure already removed) and (N, 3) uint8 colours.
        """
        cfg = self.config
        changed: set[int] = set()
        by_track = {tid: s.slot_id for s in self.slots.values() for tid in s.track_ids}
        for det, (pts, cols) in zip(detections, points_per_detection, strict=True):
            if len(pts) < cfg.min_detection_points:
                continue
            coarse_all = pack_keys(voxel_keys(pts, cfg.assoc_voxel_m))
            coarse = np.unique(coarse_all)
            if det.track_id is not None and det.track_id in by_track and by_track[det.track_id] in self.slots:
                owners = [(by_track[det.track_id], 1.0)]
            else:
                owners = self._overlapping(pts, coarse)
            if not owners:
                sid = self._new_slot()
                self._add(self.slots[sid], frame, det, pts, cols)
                changed.add(sid)
                if det.track_id is not None:
                    self.slots[sid].track_ids.add(det.track_id)
                continue
            if len(owners) == 1:
                sid = owners[0][0]
                self._add(self.slots[sid], frame, det, pts, cols)
                changed.add(sid)
                if det.track_id is not None:
                    self.slots[sid].track_ids.add(det.track_id)
                continue
            # The detection spans several slots (touching objects seen as one part):
            # give each point to the slot that owns its coarse voxel, the rest to the best.
            assigned = np.full(len(pts), owners[0][0], dtype=np.int64)
            for sid, _ in owners[1:]:
                inside = np.isin(coarse_all, self.slots[sid].coarse)
                assigned[inside & ~np.isin(coarse_all, self.slots[owners[0][0]].coarse)] = sid
            for sid, _ in owners:
                sel = assigned == sid
                if np.count_nonzero(sel) >= cfg.min_detection_points // 2:
                    self._add(self.slots[sid], frame, det, pts[sel], cols[sel])
                    changed.add(sid)
        changed = self._merge_overlapping(changed)
        return changed

    def ready_slots(self, min_frames: int, min_points: int) -> list[SlotState]:
        return [s for s in self.slots.values() if len(s.frames) >= min_frames and s.n_points >= min_points]

    # --- internals --------------------------------------------------------------

    def _new_slot(self) -> int:
        sid = self._next_id
        self._next_id += 1
        self.slots[sid] = SlotState(
            slot_id=sid,
            keys=np.zeros(0, np.int64), sums=np.zeros((0, 3)), color_sums=np.zeros((0, 3)),
            counts=np.zeros(0, np.int64), coarse=np.zeros(0, np.int64),
            lo=np.full(3, np.inf), hi=np.full(3, -np.inf),
        )
        return sid

    def _overlapping(self, pts: np.ndarray, coarse: np.ndarray) -> list[tuple[int, float]]:
        """Slots sharing at least ``min_overlap`` of the detection's coarse voxels, best first."""
        lo, hi = pts.min(0), pts.max(0)
        margin = self.config.assoc_voxel_m
        if not self.slots:
            return []
        ids = np.fromiter(self.slots.keys(), dtype=np.int64, count=len(self.slots))
        bounds = np.array([np.concatenate([s.lo, s.hi]) for s in self.slots.values()])
        near = np.all(bounds[:, :3] <= hi + margin, axis=1) & np.all(bounds[:, 3:] >= lo - margin, axis=1)
        hits = []
        for sid in ids[near].tolist():
            shared = np.count_nonzero(np.isin(coarse, self.slots[sid].coarse, assume_unique=True))
            ratio = shared / len(coarse)
            if ratio >= self.config.min_overlap:
                hits.append((sid, ratio))
        hits.sort(key=lambda h: (-h[1], h[0]))
        return hits

    def _add(self, s: SlotState, frame: Frame, det: Detection, pts: np.ndarray, cols: np.ndarray) -> None:
        cfg = self.config
        keys = pack_keys(voxel_keys(pts, cfg.voxel_m))
        uniq, sums, csums, counts = _merge_voxels(
            [s.keys, keys], [s.sums, pts.astype(np.float64)], [s.color_sums, cols.astype(np.float64)],
            [s.counts, np.ones(len(keys), np.int64)],
        )
        s.keys, s.sums, s.color_sums, s.counts = uniq, sums, csums, counts
        s.coarse = np.union1d(s.coarse, pack_keys(voxel_keys(pts, cfg.assoc_voxel_m)))
        s.lo = np.minimum(s.lo, pts.min(0))
        s.hi = np.maximum(s.hi, pts.max(0))
        if not s.frames or s.frames[-1] != frame.index:
            s.frames.append(frame.index)
            s.views.append(frame.T_world_cam.copy())
            if len(s.views) > cfg.max_views:
                s.views = s.views[::2]
        if det.label is not None:
            s.label_votes[det.label] = s.label_votes.get(det.label, 0.0) + float(det.score)
        self._keep_crop(s, frame, det)
        s.last_update = frame.index
        s.version += 1

    def _keep_crop(self, s: SlotState, frame: Frame, det: Detection) -> None:
        area = det.area
        if len(s.crops) >= self.config.max_crops and area <= s.crops[-1][0]:
            return
        rows = np.flatnonzero(det.mask.any(1))
        cols = np.flatnonzero(det.mask.any(0))
        if len(rows) == 0:
            return
        crop = frame.rgb[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1].copy()
        s.crops.append((area, crop))
        s.crops.sort(key=lambda c: -c[0])
        del s.crops[self.config.max_crops :]

    def _merge_overlapping(self, changed: set[int]) -> set[int]:
        cfg = self.config
        result = set(changed)
        for sid in sorted(changed):
            a = self.slots.get(sid)
            if a is None:
                continue
            for b in list(self.slots.values()):
                if b.slot_id == a.slot_id or np.any(a.lo > b.hi) or np.any(a.hi < b.lo):
                    continue
                shared = np.count_nonzero(np.isin(a.coarse, b.coarse, assume_unique=True))
                if shared / max(1, min(len(a.coarse), len(b.coarse))) >= cfg.merge_overlap:
                    keep, drop = (a, b) if a.slot_id < b.slot_id else (b, a)
                    self._absorb(keep, drop)
                    result.discard(drop.slot_id)
                    result.add(keep.slot_id)
                    log.debug("merged slot %d into %d", drop.slot_id, keep.slot_id)
                    if drop is a:
                        break
                    a = keep
        return {r for r in result if r in self.slots}

    def _absorb(self, keep: SlotState, drop: SlotState) -> None:
        uniq, sums, csums, counts = _merge_voxels(
            [keep.keys, drop.keys], [keep.sums, drop.sums], [keep.color_sums, drop.color_sums],
            [keep.counts, drop.counts],
        )
        keep.keys, keep.sums, keep.color_sums, keep.counts = uniq, sums, csums, counts
        keep.coarse = np.union1d(keep.coarse, drop.coarse)
        keep.lo, keep.hi = np.minimum(keep.lo, drop.lo), np.maximum(keep.hi, drop.hi)
        frames = sorted(set(keep.frames) | set(drop.frames))
        pose_of = dict(zip(keep.frames, keep.views, strict=False)) | dict(zip(drop.frames, drop.views, strict=False))
        keep.frames = frames
        keep.views = [pose_of[f] for f in frames if f in pose_of][-self.config.max_views :]
        for k, v in drop.label_votes.items():
            keep.label_votes[k] = keep.label_votes.get(k, 0.0) + v
        keep.crops = sorted(keep.crops + drop.crops, key=lambda c: -c[0])[: self.config.max_crops]
        keep.track_ids |= drop.track_ids
        keep.last_update = max(keep.last_update, drop.last_update)
        keep.version += 1
        del self.slots[drop.slot_id]

    # --- checkpointing ----------------------------------------------------------

    def state_arrays(self) -> dict[str, np.ndarray]:
        """Flat arrays describing every slot, for an NPZ checkpoint."""
        return slots_to_arrays(self.slots, self._next_id)

    def state_labels(self) -> dict[str, dict[str, float]]:
        return {str(sid): s.label_votes for sid, s in self.slots.items()}

    def load_state(self, arrays: dict[str, np.ndarray], labels: dict[str, dict[str, float]]) -> None:
        self.slots, self._next_id = slots_from_arrays(arrays, labels)


def slots_to_arrays(slots: dict[int, SlotState], next_id: int) -> dict[str, np.ndarray]:
    """Flat arrays describing ``slots`` (label votes go in the JSON part)."""
    out: dict[str, np.ndarray] = {"next_id": np.array([next_id])}
    for sid, s in slots.items():
        p = f"s{sid}_"
        out[p + "keys"], out[p + "sums"], out[p + "csums"], out[p + "counts"] = s.keys, s.sums, s.color_sums, s.counts
        out[p + "coarse"], out[p + "lohi"] = s.coarse, np.vstack([s.lo, s.hi])
        out[p + "frames"] = np.asarray(s.frames, np.int64)
        out[p + "views"] = np.asarray(s.views, np.float64).reshape(-1, 4, 4)
        out[p + "meta"] = np.array([s.last_update, s.version])
        out[p + "tracks"] = np.asarray(sorted(s.track_ids), np.int64)
        for i, (area, crop) in enumerate(s.crops):
            out[p + f"crop{i}_{area}"] = crop
    return out


def slots_from_arrays(arrays: dict[str, np.ndarray],
                      labels: dict[str, dict[str, float]]) -> tuple[dict[int, SlotState], int]:
    """The slots and next slot id ``slots_to_arrays`` wrote."""
    slots = {}
    sids = sorted({int(k[1:].split("_")[0]) for k in arrays if k.startswith("s") and k.endswith("_keys")})
    for sid in sids:
        p = f"s{sid}_"
        lohi = arrays[p + "lohi"]
        crops = sorted(
            ((int(k.rsplit("_", 1)[1]), arrays[k]) for k in arrays if k.startswith(p + "crop")),
            key=lambda c: -c[0],
        )
        meta = arrays[p + "meta"]
        slots[sid] = SlotState(
            slot_id=sid, keys=arrays[p + "keys"], sums=arrays[p + "sums"], color_sums=arrays[p + "csums"],
            counts=arrays[p + "counts"], coarse=arrays[p + "coarse"], lo=lohi[0], hi=lohi[1],
            frames=arrays[p + "frames"].tolist(), views=list(arrays[p + "views"]),
            label_votes=dict(labels.get(str(sid), {})), crops=crops,
            last_update=int(meta[0]), track_ids=set(arrays[p + "tracks"].tolist()), version=int(meta[1]),
        )
    return slots, int(arrays["next_id"][0])


def _merge_voxels(keys, sums, color_sums, counts):
    """Sum per-voxel accumulations that share packed keys."""
    all_keys = np.concatenate(keys)
    uniq, inverse = np.unique(all_keys, return_inverse=True)
    n = len(uniq)
    sums_all, csums_all = np.vstack(sums), np.vstack(color_sums)
    out_sums = np.stack([np.bincount(inverse, weights=sums_all[:, i], minlength=n) for i in range(3)], 1)
    out_csums = np.stack([np.bincount(inverse, weights=csums_all[:, i], minlength=n) for i in range(3)], 1)
    out_counts = np.bincount(inverse, weights=np.concatenate(counts), minlength=n).astype(np.int64)
    return uniq, out_sums, out_csums, out_counts
