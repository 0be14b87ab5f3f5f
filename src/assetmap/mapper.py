"""The incremental mapping pipeline: frames in, an asset-centric ``SceneMap`` out.

``Mapper.add(frame)`` segments the frame, associates its detections to slots in 3D,
fits assets to slots that have gathered enough new evidence (retrieve top-k, register
each, re-rank by fit, explain the remainder with more assets) and reconciles every few
frames. ``Mapper.finish()`` refits what changed, reconciles once more, settles the
scene with physics (re-ranking clusters whose object moved into free space) and
returns the map. A batch run is a loop over ``add``; ``save_checkpoint`` /
``load_checkpoint`` let a killed run resume and produce the same map.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from assetmap.geometry.boxes import OrientedBox
from assetmap.perception.geometric import FrameGeometry, GeometricSegmenter
from assetmap.perception.protocol import Segmenter
from assetmap.perception.structure import StructureModel
from assetmap.reconcile.clusters import Candidate, reconcile
from assetmap.reconcile.hulls import HullCache
from assetmap.reconcile.scores import explanation_scores
from assetmap.tracking.slots import SlotState, SlotTracker
from assetmap.types import Frame, MapObject, Registration, SceneMap

log = logging.getLogger(__name__)

STAGES = ("segmentation", "tracking", "retrieval", "registration", "reconciliation", "settling")


@dataclass
class FrameReport:
    """What one ``add`` did: timings (s) per stage and counts."""

    index: int
    skipped: str | None = None
    detections: int = 0
    slots: int = 0
    objects: int = 0
    fitted_slots: int = 0
    timings: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "skipped": self.skipped, "detections": self.detections,
                "slots": self.slots, "objects": self.objects, "fitted_slots": self.fitted_slots,
                "timings": self.timings}


class Mapper:
    """Builds the map incrementally. See the module docstring.

    Args:
        config: the resolved ``MapperConfig``.
        library: the asset library (``AssetLibrary`` or anything with the same API).
        segmenter: a ``Segmenter``; the geometric default when None.
        retriever: a ``Retriever`` over the library's index; built (or loaded from the
            library's cache) when None.
    """

    def __init__(self, config, library, segmenter: Segmenter | None = None, retriever=None):
        import open3d as o3d

        # FGR warns on every sparse slot; our own log says what matters.
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        self.config = config
        self.library = library
        if len(library) == 0:
            raise ValueError(f"asset library {getattr(library, 'root', '')} is empty: nothing to place")
        self.structure = StructureModel(config.segmenter.structure)
        self.segmenter = segmenter or GeometricSegmenter(config.segmenter, self.structure)
        if isinstance(self.segmenter, GeometricSegmenter):
            self.structure = self.segmenter.structure
        if retriever is None:
            from assetmap.retrieval.index import Retriever

            retriever = Retriever.for_library(library, config=config.retrieval.index)
        self.retriever = retriever
        self.tracker = SlotTracker(config.tracker)
        self._reg_config = dataclasses.replace(config.registration)  # floor height filled in as found
        from assetmap.evaluation.labels import LabelCanonicalizer

        self._canonical = LabelCanonicalizer()
        self._categories = {a.category for a in library}
        self.hulls = HullCache(library)
        self.candidates: dict[int, list[Candidate]] = {}  # slot id -> its candidates
        self.kept: list[Candidate] = []
        self._alternatives: dict[int, list[Candidate]] = defaultdict(list)  # kept cand id -> its duplicates
        self._object_candidate: dict[int, Candidate] = {}  # map object id -> candidate
        self.fitted_version: dict[int, int] = {}
        self.fitted_points: dict[int, int] = {}
        self._next_cand = 0
        self.frames_seen = 0
        self.skipped: dict[str, list[int]] = defaultdict(list)
        self.reports: list[FrameReport] = []
        self._last_pose: np.ndarray | None = None
        self._last_index: int | None = None
        self._last_stamp = 0.0

    # --- per frame ---------------------------------------------------------------

    def add(self, frame: Frame) -> FrameReport:
        """Process one frame; never raises on bad frame content (it is skipped and counted)."""
        cfg = self.config
        report = FrameReport(frame.index)
        reason = self._check_frame(frame)
        if reason is not None:
            report.skipped = reason
            self.skipped[reason].append(frame.index)
            log.warning("frame %d (%s) skipped: %s", frame.index, frame.source or "-", reason)
            self.reports.append(report)
            return report
        t0 = time.perf_counter()
        stride = cfg.segmenter.stride
        geometry = FrameGeometry.compute(frame, stride, cfg.segmenter.max_range_m)
        if isinstance(self.segmenter, GeometricSegmenter):
            detections = self.segmenter.segment(frame, geometry)
            frame_walls = self.segmenter.frame_walls
        else:
            pts = geometry.points_world[geometry.valid]
            nrm = geometry.normals_world[geometry.valid]
            self.structure.update_floor(pts, nrm, camera_z=float(frame.T_world_cam[2, 3]))
            frame_walls = self.structure.update_walls(pts, nrm, frame.T_world_cam[:3, 3], seed=frame.index)
            detections = self.segmenter.segment(frame)
        t1 = time.perf_counter()
        rgb_s = frame.rgb[::stride, ::stride]
        per_det = []
        for det in detections:
            sel = det.mask[::stride, ::stride] & geometry.valid
            pts = geometry.points_world[sel]
            cols = rgb_s[sel]
            keep = ~self.structure.structure_mask(pts, frame_walls)
            per_det.append((pts[keep], cols[keep]))
        self.tracker.update(frame, detections, per_det)
        t2 = time.perf_counter()
        report.timings = {"segmentation": t1 - t0, "tracking": t2 - t1}
        self.frames_seen += 1
        if self.frames_seen % cfg.fit_every_n_frames == 0:
            report.fitted_slots = self._fit_changed(report.timings)
        if self.frames_seen % cfg.reconcile.every_n_frames == 0:
            t = time.perf_counter()
            self._reconcile()
            report.timings["reconciliation"] = time.perf_counter() - t
        report.detections = len(detections)
        report.slots = len(self.tracker.slots)
        report.objects = len(self.kept)
        self.reports.append(report)
        self._last_pose, self._last_index, self._last_stamp = frame.T_world_cam, frame.index, frame.stamp
        return report

    def _check_frame(self, frame: Frame) -> str | None:
        cfg = self.config
        if frame.valid_depth_fraction < cfg.min_valid_depth_fraction:
            return f"only {frame.valid_depth_fraction:.1%} valid depth"
        if self._last_pose is not None:
            dt = frame.stamp - self._last_stamp
            jump = float(np.linalg.norm(frame.T_world_cam[:3, 3] - self._last_pose[:3, 3]))
            allowed = cfg.max_speed_mps * dt if dt > 0 else cfg.max_speed_mps / 30.0
            if jump > max(allowed, 0.05):
                return f"pose jumped {jump:.2f} m in {dt:.2f} s since frame {self._last_index}"
        return None

    # --- fitting -----------------------------------------------------------------

    def _slot_needs_fit(self, s: SlotState) -> bool:
        cfg = self.config
        if len(s.frames) < cfg.slot_min_frames or s.n_points < cfg.slot_min_points:
            return False
        if s.slot_id not in self.fitted_version:
            return True
        if self.fitted_version[s.slot_id] == s.version:
            return False
        return s.n_points > (1.0 + cfg.refit_growth) * self.fitted_points[s.slot_id]

    def _fit_changed(self, timings: dict[str, float], force: bool = False) -> int:
        import open3d as o3d

        from assetmap.registration import explain

        n = 0
        cfg = self.config
        self._reg_config.floor_z = self.structure.floor_z
        retriever = _TimedRetriever(self.retriever)
        for sid in sorted(self.tracker.slots):
            s = self.tracker.slots[sid]
            eligible = len(s.frames) >= cfg.slot_min_frames and s.n_points >= cfg.slot_min_points
            grew = s.n_points > (1.0 + cfg.final_refit_growth) * self.fitted_points.get(sid, 0)
            if not (self._slot_needs_fit(s) or (force and eligible and grew)):
                continue
            slot = s.to_slot()
            category = None
            if cfg.retrieval.label_filter and slot.label is not None:
                category = self._canonical(slot.label)
                if category not in self._categories:
                    # A labelled object of a kind the library has no assets for (a plant).
                    self.candidates[sid] = []
                    self.fitted_version[sid], self.fitted_points[sid] = s.version, s.n_points
                    continue
            t = time.perf_counter()
            retriever.scores.clear()
            try:
                # Seeded by the slot (ours and Open3D's global generator, which FGR's
                # tuple test draws from), so a resumed run refits a slot exactly as the
                # uninterrupted one.
                o3d.utility.random.seed(sid)
                regs = explain(slot, self.library, retriever, self._reg_config, explain_config=cfg.explain,
                               rng=np.random.default_rng(sid), category=category)
            except ValueError as e:
                log.debug("slot %d not fitted: %s", sid, e)
                regs = []
            timings["fit_total"] = timings.get("fit_total", 0.0) + time.perf_counter() - t
            self.candidates[sid] = [self._candidate(sid, part, reg, retriever.scores.get(reg.asset_id, 0.0))
                                    for part, reg in enumerate(regs)]
            self.fitted_version[sid] = s.version
            self.fitted_points[sid] = s.n_points
            n += 1
        timings["retrieval"] = timings.get("retrieval", 0.0) + retriever.elapsed
        timings["registration"] = timings.get("registration", 0.0) + max(
            0.0, timings.get("fit_total", 0.0) - retriever.elapsed)
        # Slots merged away lose their candidates.
        for sid in list(self.candidates):
            if sid not in self.tracker.slots:
                del self.candidates[sid]
        return n

    def _candidate(self, slot_id: int, part: int, reg: Registration, retrieval_score: float,
                   cand_id: int | None = None) -> Candidate:
        """A candidate with its placed box; a new id unless ``cand_id`` (a restored one) is given."""
        if cand_id is None:
            cand_id = self._next_cand
            self._next_cand += 1
        asset = self.library[reg.asset_id]
        box = placed_box(asset.extents, reg.T_world_asset, reg.scale, self.hulls.box_offset(asset.asset_id))
        return Candidate(cand_id, slot_id, asset, reg, box, retrieval_score, part=part)

    # --- reconciliation ---------------------------------------------------------

    def scene_points(self) -> tuple[np.ndarray, np.ndarray]:
        """All slots' points (N, 3) world and their observation counts (N,)."""
        states = [self.tracker.slots[k] for k in sorted(self.tracker.slots)]
        if not states:
            return np.zeros((0, 3), np.float32), np.zeros(0, np.int64)
        return np.vstack([s.points() for s in states]), np.concatenate([s.counts for s in states])

    def _reconcile(self) -> None:
        pts, _ = self.scene_points()
        all_cands = [c for sid in sorted(self.candidates) for c in self.candidates[sid]]
        if not all_cands:
            self.kept = []
            return
        from scipy.spatial import cKDTree

        tree = cKDTree(pts) if len(pts) else None
        for c in all_cands:
            if tree is None:
                c.scores = None
                continue
            radius = float(np.linalg.norm(c.box.size) / 2 + 0.05)
            idx = np.asarray(tree.query_ball_point(c.box.center, radius), dtype=np.int64)
            eq, vol = self.hulls.hull(c.asset.asset_id, c.registration.scale)
            c.scores = explanation_scores(pts[idx], eq, vol, c.registration.T_world_asset,
                                          self.config.reconcile.scores)
        if not self.config.reconcile.enabled:  # ablation: every fitted candidate stays
            self.kept, self._alternatives = list(all_cands), defaultdict(list)
            return
        result = reconcile(all_cands, self.config.reconcile)
        self.kept = result.kept
        by_id = {c.cand_id: c for c in all_cands}
        self._alternatives = defaultdict(list)
        for cid, reason in result.dropped.items():
            if reason.startswith("duplicate of candidate "):
                self._alternatives[int(reason.rsplit(" ", 1)[1])].append(by_id[cid])

    # --- the end -----------------------------------------------------------------

    def finish(self) -> SceneMap:
        """Fit what changed, reconcile, settle, and return the map."""
        timings: dict[str, float] = {}
        t = time.perf_counter()
        self._fit_changed(timings, force=True)
        t1 = time.perf_counter()
        self._reconcile()
        t2 = time.perf_counter()
        scene = self._scene_map()
        settle_info: dict[str, Any] = {}
        if self.config.settle is not None and scene.objects:
            scene, settle_info = self._settle(scene)
        t3 = time.perf_counter()
        self.finish_timings = {"fit": t1 - t, "reconciliation": t2 - t1, "settling": t3 - t2} | timings
        scene.metadata["settling"] = settle_info
        return scene

    def slot_arrays(self) -> dict[str, np.ndarray]:
        """Every slot's points for ``slots.npz``: ``points`` (N, 3) float32 world,
        ``colors`` (N, 3) uint8, ``slot_ids`` (N,) int32, ``counts`` (N,) int32."""
        points, counts = self.scene_points()
        states = [self.tracker.slots[k] for k in sorted(self.tracker.slots)]
        return {
            "points": points,
            "colors": np.vstack([s.colors() for s in states]) if states else np.zeros((0, 3), np.uint8),
            "slot_ids": np.repeat(np.array([s.slot_id for s in states], np.int32),
                                  [s.n_points for s in states]).astype(np.int32),
            "counts": counts.astype(np.int32),
        }

    def _settle(self, scene: SceneMap) -> tuple[SceneMap, dict[str, Any]]:
        """Settle with physics; an object that moved into free space is replaced by the
        next-best candidate of its cluster, and the scene settled again (the paper's
        footnote on re-ranking)."""
        from assetmap.physics.settle import settle_with_reranking

        cfg = dataclasses.replace(self.config.settle, floor_z=float(self.structure.floor_z or 0.0))
        if cfg.cache_dir is None and getattr(self.library, "root", None) is not None:
            cfg.cache_dir = Path(self.library.root) / ".collision"
        by_object = {o.object_id: self.tracker.slots[o.provenance["slot_id"]].points()
                     for o in scene.objects if o.provenance.get("slot_id") in self.tracker.slots}
        tried: set[int] = set()

        def rerank(settled: SceneMap, moved: list[int]) -> SceneMap | None:
            changed = False
            for oid in moved:
                kept = self._object_candidate.get(oid)
                if kept is None:
                    continue
                tried.add(kept.cand_id)
                alternatives = sorted(
                    (c for c in self._alternatives.get(kept.cand_id, []) if c.cand_id not in tried),
                    key=lambda c: (-c.score, c.cand_id))
                if not alternatives:
                    continue
                alt = alternatives[0]
                tried.add(alt.cand_id)
                self.kept = [alt if c.cand_id == kept.cand_id else c for c in self.kept]
                changed = True
                log.info("object %d (%s) moved into free space; trying %s instead", oid, kept.asset.asset_id,
                         alt.asset.asset_id)
            return self._scene_map() if changed else None

        from assetmap.physics.plausibility import settle_report

        result = settle_with_reranking(scene, self.library.mesh, rerank, cfg, object_points=by_object)
        settled = result.scene_map
        # Interpenetration and floating before and after, read by `assetmap eval`.
        settled.metadata["physics"] = settle_report(scene, result, self.library.mesh, cfg)
        return settled, result.to_dict()

    def _scene_map(self) -> SceneMap:
        objects = []
        self._object_candidate = {}
        for i, c in enumerate(sorted(self.kept, key=lambda c: (c.slot_id, c.part))):
            self._object_candidate[i] = c
            s = self.tracker.slots.get(c.slot_id)
            objects.append(MapObject(
                object_id=i,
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
                    "frames": list(s.frames) if s is not None else [],
                    "n_points": s.n_points if s is not None else 0,
                    "retrieval_score": c.retrieval_score,
                    "fitness": c.registration.fitness,
                    "rmse": c.registration.rmse,
                    "coverage": c.registration.coverage,
                    "scores": c.scores.to_dict() if c.scores is not None else None,
                },
            ))
        meta = {
            "frames_processed": self.frames_seen,
            "frames_skipped": {k: v for k, v in self.skipped.items()},
            "slots": len(self.tracker.slots),
            "candidates": sum(len(v) for v in self.candidates.values()),
            "floor_z": self.structure.floor_z,
            "walls": [w.to_dict() for w in self.structure.walls],
            "backends": {"segmenter": getattr(self.segmenter, "name", type(self.segmenter).__name__),
                         "embedder": getattr(self.retriever.embedder, "name", "?")},
        }
        return SceneMap(objects=objects, metadata=meta)

    # --- checkpoints -------------------------------------------------------------

    def save_checkpoint(self, path: str | Path, next_frame: int) -> Path:
        """Write the mapper's state (slots, structure, candidates' slot versions) to NPZ + JSON."""
        import json

        from assetmap.io.atomic import write_json, write_npz

        path = Path(path)
        write_npz(path.with_suffix(".npz"), self.tracker.state_arrays())
        state = {
            "schema": "assetmap.checkpoint/1",
            "next_frame": next_frame,
            "frames_seen": self.frames_seen,
            "structure": self.structure.to_dict(),
            "labels": self.tracker.state_labels(),
            "skipped": dict(self.skipped),
            "last_pose": None if self._last_pose is None else self._last_pose.tolist(),
            "last_index": self._last_index,
            "last_stamp": self._last_stamp,
            "reports": [r.to_dict() for r in self.reports],
            "next_candidate": self._next_cand,
            "fits": {
                str(sid): {
                    "version": self.fitted_version[sid],
                    "points": self.fitted_points[sid],
                    "candidates": [_candidate_to_dict(c) for c in self.candidates.get(sid, [])],
                }
                for sid in sorted(self.fitted_version)
            },
        }
        json.dumps(state)  # fail before writing anything partial
        return write_json(path.with_suffix(".json"), state)

    def load_checkpoint(self, path: str | Path) -> int:
        """Restore a checkpoint; returns the index of the next frame to process.

        The fitted candidates are restored too, so the resumed run refits exactly the
        slots the uninterrupted run would have refitted.
        """
        from assetmap.io.atomic import read_json

        path = Path(path)
        state = read_json(path.with_suffix(".json"), "checkpoint")
        with np.load(path.with_suffix(".npz")) as z:
            arrays = {k: z[k] for k in z.files}
        self.tracker.load_state(arrays, state["labels"])
        self.structure.load_dict(state["structure"])
        self.frames_seen = int(state["frames_seen"])
        self.skipped = defaultdict(list, {k: list(v) for k, v in state["skipped"].items()})
        self._last_pose = None if state["last_pose"] is None else np.asarray(state["last_pose"])
        self._last_index = state["last_index"]
        self._last_stamp = float(state["last_stamp"])
        self.reports = [FrameReport(r["index"], r["skipped"], r["detections"], r["slots"], r["objects"],
                                    r["fitted_slots"], r["timings"]) for r in state["reports"]]
        self.candidates, self.fitted_version, self.fitted_points, self.kept = {}, {}, {}, []
        self._next_cand = int(state["next_candidate"])
        for sid_str, fit in state["fits"].items():
            sid = int(sid_str)
            self.fitted_version[sid] = int(fit["version"])
            self.fitted_points[sid] = int(fit["points"])
            self.candidates[sid] = [self._candidate_from_dict(sid, d) for d in fit["candidates"]]
        return int(state["next_frame"])

    def _candidate_from_dict(self, slot_id: int, d: dict[str, Any]) -> Candidate:
        reg = Registration(d["asset_id"], np.asarray(d["T_world_asset"]), np.asarray(d["scale"]),
                           d["fitness"], d["rmse"], d["coverage"])
        return self._candidate(slot_id, int(d["part"]), reg, float(d["retrieval_score"]), cand_id=int(d["cand_id"]))


def _candidate_to_dict(c: Candidate) -> dict[str, Any]:
    r = c.registration
    return {"cand_id": c.cand_id, "part": c.part, "retrieval_score": c.retrieval_score, "asset_id": r.asset_id,
            "T_world_asset": r.T_world_asset.tolist(), "scale": r.scale.tolist(), "fitness": r.fitness,
            "rmse": r.rmse, "coverage": r.coverage}


class _TimedRetriever:
    """Wraps a retriever to time its queries and remember each asset's best score."""

    def __init__(self, retriever):
        self.inner = retriever
        self.embedder = retriever.embedder
        self.elapsed = 0.0
        self.scores: dict[str, float] = {}

    def __getattr__(self, name: str):
        return getattr(self.inner, name)

    def _record(self, matches):
        for m in matches:
            self.scores[m.asset_id] = max(self.scores.get(m.asset_id, -np.inf), m.score)
        return matches

    def query(self, *args, **kwargs):
        t = time.perf_counter()
        out = self._record(self.inner.query(*args, **kwargs))
        self.elapsed += time.perf_counter() - t
        return out

    def query_points(self, *args, **kwargs):
        t = time.perf_counter()
        out = self._record(self.inner.query_points(*args, **kwargs))
        self.elapsed += time.perf_counter() - t
        return out


def placed_box(extents: np.ndarray, T_world_asset: np.ndarray, scale: np.ndarray,
               box_offset: np.ndarray | None = None) -> OrientedBox:
    """World box of an asset (axis-aligned extents in its own frame) at a pose and scale.

    ``box_offset`` is the centre of the asset's bounding box in its own frame (default:
    the footprint centre at half height, the library's origin convention).
    """
    size = np.asarray(extents, float) * np.asarray(scale, float)
    centre_local = (np.array([0.0, 0.0, extents[2] / 2]) if box_offset is None else box_offset) * scale
    centre = T_world_asset[:3, :3] @ centre_local + T_world_asset[:3, 3]
    return OrientedBox(centre, size, T_world_asset[:3, :3])

