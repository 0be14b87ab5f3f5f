"""The incremental mapping pipeline: frames in, an asset-centric ``SceneMap`` out.

``Mapper`` only schedules the stages (:mod:`assetmap.stages`):

    add(frame):  gate -> localization (pose refined) -> fusion (world volume) -> perception (slots)
                 every fit_every_n_frames:    fitting (retrieve, register, explain)
                 every reconcile.every_n_frames: reconciliation
    finish():    perception (flush) -> fitting (what changed) -> [growth] -> reconciliation
                 -> assembly -> settling

A batch run is a loop over ``add``; ``checkpoint`` / ``restore`` carry every stage's
state so a killed run resumes and produces the same map.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from assetmap import backends
from assetmap.reconcile.hulls import HullCache
from assetmap.stages.contracts import FrameReport
from assetmap.stages.evidence import EvidenceCheck
from assetmap.stages.fitting import FittingStage
from assetmap.stages.fusion import FusionStage
from assetmap.stages.gate import FrameGate
from assetmap.stages.growth import GrowthStage
from assetmap.stages.localization import LocalizationStage
from assetmap.stages.perception import build_perception, scene_points
from assetmap.stages.reconcile import ReconcileStage
from assetmap.stages.retrieval import RetrievalStage
from assetmap.stages.settle import SettleRequest, assemble_map
from assetmap.types import Frame, SceneMap

log = logging.getLogger(__name__)


class Mapper:
    """Builds the map incrementally. See the module docstring.

    Args:
        config: the resolved ``MapperConfig``; its backend names choose the segmenter,
            embedder and physics (:mod:`assetmap.backends`).
        library: the asset library (``AssetLibrary`` or anything with the same API).
        context: what backends may need beyond the config (the sequence folder for the oracle).
        retriever: a ``Retriever`` over the library's index; built (or loaded from the
            library's cache) with the configured embedder when None.
    """

    def __init__(self, config, library, context: backends.BuildContext | None = None, retriever=None):
        import open3d as o3d

        # FGR warns on every sparse slot; our own log says what matters.
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        if len(library) == 0:
            raise ValueError(f"asset library {getattr(library, 'root', '')} is empty: nothing to place")
        context = context or backends.BuildContext(library=library)
        self.config, self.library = config, library
        self.fusion = FusionStage(config.volume, config.floor_grid)
        self.localization = LocalizationStage(config.localization, self.fusion, config.frames.max_range_m)
        self.volume = context.volume = self.fusion.volume
        hulls = HullCache(library)
        self.gate = FrameGate(config.frames)
        self.perception = build_perception(config, context)
        self.fitting = FittingStage(config, library, RetrievalStage.build(config, library, context, retriever), hulls)
        evidence = EvidenceCheck(config.evidence, self.volume, self.fitting.models)
        self.fitting.evidence = evidence
        self.reconciliation = ReconcileStage(config.reconcile, hulls, evidence, self.fitting.models)
        self.settler = backends.build("physics", config.physics, config, context)
        self.frames_seen = 0
        self.reports: list[FrameReport] = []
        self.finish_timings: dict[str, float] = {}
        self.context, self.growth = context, None  # growth: finish()'s GrowthResult when enabled

    @property
    def slots(self):
        return self.perception.slots

    @property
    def kept(self):
        return self.reconciliation.kept

    @property
    def skipped(self) -> dict[str, list[int]]:
        return self.gate.skipped

    # --- per frame ---------------------------------------------------------------

    def add(self, frame: Frame) -> FrameReport:
        """Process one frame; never raises on bad frame content (it is skipped and counted)."""
        cfg = self.config
        report = FrameReport(frame.index)
        report.skipped = self.gate.check(frame)
        if report.skipped is not None:
            log.warning("frame %d (%s) skipped: %s", frame.index, frame.source or "-", report.skipped)
            self.reports.append(report)
            return report
        frame, t0 = self.localization.refine(frame, self.perception), time.perf_counter()
        self.fusion.integrate(frame, cfg.frames.max_range_m, self.perception.floor_z)
        fusion_s = time.perf_counter() - t0
        seen = self.perception.add(frame)
        report.timings = {"fusion": fusion_s, "segmentation": seen.segmentation_s, "tracking": seen.tracking_s}
        self.frames_seen += 1
        if self.frames_seen % cfg.fit_every_n_frames == 0:
            report.fitted_slots = self._fit(report.timings)
        if self.frames_seen % cfg.reconcile.every_n_frames == 0:
            t = time.perf_counter()
            self._reconcile()
            report.timings["reconciliation"] = time.perf_counter() - t
        report.detections, report.slots, report.objects = seen.detections, len(self.slots), len(self.kept)
        self.reports.append(report)
        return report

    def _fit(self, timings: dict[str, float], force: bool = False) -> int:
        update = self.fitting.fit(self.slots, self.perception.floor_z, force, self.perception.exclusive)
        for key, value in (("retrieval", update.retrieval_s), ("registration", update.registration_s),
                           ("fit_total", update.total_s)):
            timings[key] = timings.get(key, 0.0) + value
        return len(update.fitted)

    def _reconcile(self) -> None:
        points, _ = scene_points(self.slots)
        self.reconciliation.run(self.fitting.candidates(), points)

    # --- the end -----------------------------------------------------------------

    def finish(self) -> SceneMap:
        """Fit what changed, reconcile, settle, and return the map."""
        timings: dict[str, float] = {}
        t = time.perf_counter()
        self.perception.flush()
        self._fit(timings, force=True)
        self.growth = GrowthStage.after_fit(self, timings) if self.config.growth.enabled else None
        t1 = time.perf_counter()
        self._reconcile()
        t2 = time.perf_counter()
        placed = assemble_map(self.kept, self._evidence, self._metadata())
        slots = self.slots
        request = SettleRequest(
            mesh_for=self.library.mesh, slot_points=lambda sid: slots[sid].points(), evidence=self._evidence,
            alternatives=self.reconciliation.alternatives, floor_z=float(self.perception.floor_z or 0.0),
            walls=self.perception.walls(), cameras_xy=self.fusion.floor.camera_positions[:, :2],
            free_space=self.fusion.free_space, room=self.fusion.room(),
            cache_dir=Path(self.library.root) / ".collision" if getattr(self.library, "root", None) else None)
        outcome = self.settler.settle(placed, request)
        self.finish_timings = {"fit": t1 - t - timings.get("growth", 0.0), "reconciliation": t2 - t1,
                               "settling": time.perf_counter() - t2} | timings | outcome.timings
        outcome.scene.metadata["settling"] = outcome.report
        return outcome.scene

    def _evidence(self, slot_id: int) -> tuple[list[int], int]:
        s = self.slots.get(slot_id)
        return (list(s.frames), s.n_points) if s is not None else ([], 0)

    def _metadata(self) -> dict[str, Any]:
        return {
            "frames_processed": self.frames_seen,
            "frames_skipped": dict(self.skipped),
            "slots": len(self.slots),
            "candidates": len(self.fitting.candidates()),
            "floor_z": self.perception.floor_z,
            "walls": self.perception.walls(),
            **({"growth": self.growth.to_dict()} if self.growth is not None else {}),
            "backends": {"segmenter": self.perception.name, "embedder": self.fitting.retrieval.embedder_name,
                         "physics": self.settler.name},
        }

    # --- checkpoints -------------------------------------------------------------

    def checkpoint(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """Every stage's state: a JSON-able part and named arrays."""
        perception, arrays = self.perception.state()
        state = {
            "frames_seen": self.frames_seen,
            "gate": self.gate.state(),
            "perception": perception,
            "fitting": self.fitting.state(),
            "reports": [r.to_dict() for r in self.reports],
        }
        fusion = {f"fusion/{k}": v for k, v in self.fusion.state_arrays().items()} | self.localization.state_arrays()
        return state, {**{f"perception/{k}": v for k, v in arrays.items()}, **fusion}

    def restore(self, state: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        """Restore a ``checkpoint``; the fitted candidates too, so the resumed run refits
        exactly the slots the uninterrupted run would have refitted."""
        def part(prefix: str) -> dict[str, np.ndarray]:
            return {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}

        self.fusion.load_state(part("fusion/"))
        self.localization.load_state(part("localization/"))
        self.perception.load_state(state["perception"], part("perception/"))
        self.gate.load_state(state["gate"])
        self.fitting.load_state(state["fitting"])
        self.frames_seen = int(state["frames_seen"])
        self.reports = [FrameReport.from_dict(r) for r in state["reports"]]
