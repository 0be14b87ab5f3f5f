"""Fitting: retrieve candidates for the slots that gathered enough new evidence, register
them, explain each slot with one or several assets, and keep the results as candidates.

A slot is fitted once it has been seen in ``slot_min_frames`` frames with
``slot_min_points`` points, and refitted when its point count grew by ``refit_growth``
(``final_refit_growth`` at the end of the run). Every fit is seeded by its slot id, so a
resumed run refits a slot exactly as the uninterrupted one, and the slots due at once can
be shared among forked processes (``fit_workers``, :mod:`assetmap.parallel`) with the same
result.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from assetmap.assets.library import RAISED_CATEGORIES
from assetmap.geometry.boxes import OrientedBox
from assetmap.parallel import fork_map, resolve_workers
from assetmap.reconcile.clusters import Candidate
from assetmap.reconcile.hulls import HullCache
from assetmap.registration.config import RegistrationConfig
from assetmap.registration.model import ModelCache
from assetmap.registration.rerank import CandidateSource, Evidence, explain
from assetmap.stages.contracts import FitUpdate
from assetmap.stages.retrieval import NOT_IN_LIBRARY, RetrievalStage
from assetmap.tracking.slots import SlotState
from assetmap.types import Registration, Slot

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class _Job:
    """One slot to fit: its state and slot now, its retrieved candidates, how to register."""

    state: SlotState
    slot: Slot
    source: CandidateSource  # retrieval, asked by explain (its answers fill ``scores``)
    scores: dict[str, float]
    reg_config: RegistrationConfig
    slab: bool
    hints: dict[str, np.ndarray] | None


@dataclass
class SlotFit:
    """The last fit of one slot: the slot's version and size then, and its candidates."""

    version: int
    n_points: int
    candidates: list[Candidate] = field(default_factory=list)


class FittingStage:
    """Owns every slot's candidates (see the module docstring).

    Args:
        config: the ``MapperConfig`` (slot readiness, registration, explanation).
        library: the asset library.
        retrieval: the retrieval stage.
        hulls: the library's hull cache (candidate boxes).
    """

    def __init__(self, config, library, retrieval: RetrievalStage, hulls: HullCache,
                 evidence: Evidence | None = None):
        self.config = config
        self.evidence = evidence  # what free space says against a placement (ranking, scale)
        self.library = library
        self.retrieval = retrieval
        self.hulls = hulls
        self.registration = dataclasses.replace(config.registration)  # floor height set per pass
        self.models = ModelCache(library, self.registration)
        self.fits: dict[int, SlotFit] = {}
        self._next_cand = 0

    def candidates(self) -> list[Candidate]:
        """Every slot's candidates, by slot id then fit order."""
        return [c for sid in sorted(self.fits) for c in self.fits[sid].candidates]

    def _due(self, s: SlotState, force: bool) -> bool:
        cfg = self.config
        if len(s.frames) < cfg.slot_min_frames or s.n_points < cfg.slot_min_points:
            return False
        fit = self.fits.get(s.slot_id)
        if fit is None:
            return True
        growth = cfg.final_refit_growth if force else cfg.refit_growth
        if fit.version == s.version:
            return False
        # Grown, or shrunk (a fused-map part split off), by the growth fraction.
        return s.n_points > (1.0 + growth) * fit.n_points or fit.n_points > (1.0 + growth) * s.n_points

    def fit(self, slots: dict[int, SlotState], floor_z: float | None, force: bool = False,
            exclusive: frozenset[str] = frozenset(), unscaled: frozenset[int] = frozenset(),
            hints: dict[int, dict[str, np.ndarray]] | None = None) -> FitUpdate:
        """Fit the slots that are due (``force``: the end of the run's rule); slots merged
        away lose their candidates. ``exclusive``: categories only slots labelled so may
        take (the segmenter finds them itself). ``unscaled``: slots whose registrations
        keep unit scale. ``hints``: slot -> asset id -> T_world_asset known beforehand
        (one more registration start, :func:`~assetmap.registration.rerank.rank_candidates`)."""
        self.registration.floor_z = floor_z
        # Registration stands every asset on the floor (unless it solves for height too):
        # a monitor placed there is wrong by construction, so none is tried.
        unplaceable = frozenset() if self.registration.fit_z else RAISED_CATEGORIES
        t_start, r_start = time.perf_counter(), self.retrieval.elapsed_s
        jobs = []
        for sid in sorted(slots):
            s = slots[sid]
            if not self._due(s, force):
                continue
            slot = s.to_slot()
            category = self.retrieval.category_for(slot)
            if category == NOT_IN_LIBRARY or category in unplaceable:
                self.fits[sid] = SlotFit(s.version, s.n_points)
                continue
            source, scores = self.retrieval.candidates_for(slot, category, floor_z, exclusive | unplaceable)
            slab = category in exclusive  # a door found in a wall: its own proportions, facing the room
            hold = slab or sid in unscaled
            reg_config = dataclasses.replace(self.registration, fit_scale=False) if hold else self.registration
            jobs.append(_Job(s, slot, source, scores, reg_config, slab, (hints or {}).get(sid)))
        # The slots' fits are independent (each seeded by its slot): shared among processes.
        if len(jobs) > 1 and resolve_workers(self.config.fit_workers) > 1:
            self._prepare_models(jobs)
        r_jobs = self.retrieval.elapsed_s
        explained = fork_map(self._explain, jobs, self.config.fit_workers, cost=lambda j: len(j.slot.points_world))
        self.retrieval.elapsed_s = r_jobs + sum(e[2] for e in explained)  # the workers' queries too
        for job, (regs, scores, _) in zip(jobs, explained, strict=True):
            sid = job.state.slot_id
            if job.slab:
                regs = [_facing_views(r, job.slot.views) for r in regs]
            self.fits[sid] = SlotFit(job.state.version, job.state.n_points, [
                self._candidate(sid, part, reg, scores.get(reg.asset_id, 0.0)) for part, reg in enumerate(regs)])
        fitted = [job.state.slot_id for job in jobs]
        for sid in [k for k in self.fits if k not in slots]:
            del self.fits[sid]
        total = time.perf_counter() - t_start
        retrieval_s = self.retrieval.elapsed_s - r_start
        return FitUpdate(tuple(fitted), retrieval_s, max(0.0, total - retrieval_s))

    def _prepare_models(self, jobs: list[_Job]) -> None:
        """Build the models of every job's first candidates here, before the fit workers
        are forked: they inherit them (a model a worker builds is gone with it). Asking
        the candidate source now changes nothing: it answers the same again."""
        for job in jobs:
            for m in job.source(np.arange(job.slot.n_points)):
                try:
                    self.models.get(m.asset_id).prepare()
                except ValueError:
                    pass  # not in the library: the fit says so itself

    def _explain(self, job: _Job) -> tuple[list[Registration], dict[str, float], float]:
        """One slot's registrations (:func:`~assetmap.registration.rerank.explain`), the
        retrieval scores its candidate source gathered, and the seconds it spent in retrieval."""
        import open3d as o3d

        sid, r_start = job.state.slot_id, self.retrieval.elapsed_s
        # Seeded by the slot (ours and Open3D's global generator, which FGR's tuple test
        # draws from), so a resumed run refits a slot exactly as the uninterrupted one,
        # in whichever process fits it.
        o3d.utility.random.seed(sid)
        try:
            regs = explain(job.slot, self.models, job.source, job.reg_config, self.config.explain,
                           np.random.default_rng(sid), self.evidence, job.hints)
        except ValueError as e:
            log.debug("slot %d not fitted: %s", sid, e)
            regs = []
        return regs, job.scores, self.retrieval.elapsed_s - r_start

    def _candidate(self, slot_id: int, part: int, reg: Registration, retrieval_score: float,
                   cand_id: int | None = None) -> Candidate:
        """A candidate with its placed box; a new id unless ``cand_id`` (a restored one) is given."""
        if cand_id is None:
            cand_id = self._next_cand
            self._next_cand += 1
        asset = self.library[reg.asset_id]
        box = placed_box(asset.extents, reg.T_world_asset, reg.scale, self.hulls.box_offset(asset.asset_id))
        return Candidate(cand_id, slot_id, asset, reg, box, retrieval_score, part=part)

    # --- checkpoint part ----------------------------------------------------------

    def state(self) -> dict[str, Any]:
        return {
            "next_candidate": self._next_cand,
            "fits": {str(sid): {"version": f.version, "points": f.n_points,
                                "candidates": [_candidate_to_dict(c) for c in f.candidates]}
                     for sid, f in sorted(self.fits.items())},
        }

    def load_state(self, state: dict[str, Any]) -> None:
        self._next_cand = int(state["next_candidate"])
        self.fits = {}
        for sid_str, f in state["fits"].items():
            sid = int(sid_str)
            cands = []
            for d in f["candidates"]:
                reg = Registration(d["asset_id"], np.asarray(d["T_world_asset"]), np.asarray(d["scale"]),
                                   d["fitness"], d["rmse"], d["coverage"])
                cands.append(self._candidate(sid, int(d["part"]), reg, float(d["retrieval_score"]),
                                             cand_id=int(d["cand_id"])))
            self.fits[sid] = SlotFit(int(f["version"]), int(f["points"]), cands)


def _candidate_to_dict(c: Candidate) -> dict[str, Any]:
    r = c.registration
    return {"cand_id": c.cand_id, "part": c.part, "retrieval_score": c.retrieval_score, "asset_id": r.asset_id,
            "T_world_asset": r.T_world_asset.tolist(), "scale": r.scale.tolist(), "fitness": r.fitness,
            "rmse": r.rmse, "coverage": r.coverage}


def _facing_views(reg: Registration, views: list[np.ndarray]) -> Registration:
    """A slab-like asset (a door leaf: the same from both sides) turned so its front (+x)
    faces the cameras that saw it, the side a room-facing convention expects."""
    if not views:
        return reg
    T = reg.T_world_asset
    toward = np.mean([v[:3, 3] for v in views], axis=0) - T[:3, 3]
    if float(T[:2, 0] @ toward[:2]) >= 0:
        return reg
    flipped = T.copy()
    flipped[:3, :2] = -flipped[:3, :2]  # yaw + pi about the asset origin (the footprint centre)
    return dataclasses.replace(reg, T_world_asset=flipped)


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
