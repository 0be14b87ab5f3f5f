"""Localization: every frame's pose refined against the fused map before it is fused.

Between the frame gate and fusion (``Mapper.add``):

1. **prediction**: the last refined pose moved by the odometry increment,
   ``T_prev_refined @ inv(T_prev_odom) @ T_odom`` (an increment faster than
   ``gate.max_speed_mps`` is a jump: its translation is dropped);
2. **compass** (:mod:`assetmap.localization.manhattan`): the building's axes measured on
   the first frames' walls; every later frame's walls, folded about them, observe its yaw
   error, which updates the prediction's yaw and its variance;
3. **tracking** (:mod:`assetmap.localization.tracking`): the frame's depth aligned to the
   TSDF rendered at the prediction, with the fused map's wall planes as landmarks, the
   odometry increment as a prior and degenerate directions left alone;
4. **gate**: the refinement is kept only when it fits (inliers, fitness, RMSE), is
   conditioned, and stays within the motion prior; otherwise the frame keeps its
   prediction and is counted under its reason (``unrefined``);
5. **revisits** (:mod:`assetmap.localization.loops`, :mod:`assetmap.localization.posegraph`):
   each new keyframe of the volume becomes a pose-graph node; a verified revisit adds a
   loop edge, the graph is optimised, the trajectory follows its keyframes, and when a
   keyframe moved more than ``loops.refuse_min_m`` the TSDF and the floor grid are
   re-fused from the keyframes (the slots follow: perception rebuilds them from the
   volume). Every such change is logged and listed in ``corrections``.

The frame handed on is a copy carrying the refined ``T_world_cam``.
"""

from __future__ import annotations

import copy
import json
import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from assetmap.fusion.floor_grid import FloorGrid
from assetmap.geometry.camera import CameraIntrinsics, unproject_depth
from assetmap.geometry.se3 import invert
from assetmap.localization import loops, manhattan
from assetmap.localization.config import LocalizationConfig
from assetmap.localization.landmarks import WallLandmarks
from assetmap.localization.posegraph import PoseGraph, information
from assetmap.localization.tracking import (
    PLANAR,
    PlaneLandmark,
    TrackResult,
    align,
    source_points,
    surface_model,
)
from assetmap.localization.trajectory import write_tum
from assetmap.types import Frame

if TYPE_CHECKING:
    from assetmap.stages.fusion import FusionStage
    from assetmap.stages.perception import Perception

log = logging.getLogger(__name__)

REFINED = "refined"
FIRST = "first frame"


class LocalizationStage:
    """Refines frame poses against the run's world volume (see the module docstring).

    Args:
        config: the localization configuration (nothing is done unless ``enabled``).
        fusion: the run's fusion stage (its volume is the model; its volume and floor
            grid are re-fused after a loop closure).
        max_range_m: depth beyond this is not used, metres.

    Attributes:
        unrefined: reason -> indices of the frames that kept their odometry prediction.
        corrections: one entry per applied pose-graph correction (loops, moves, re-fusion).
        last_s: seconds the last ``refine`` took.
    """

    def __init__(self, config: LocalizationConfig, fusion: FusionStage, max_range_m: float):
        self.config, self.fusion, self.max_range_m = config, fusion, float(max_range_m)
        self.graph = PoseGraph()
        self.landmarks = WallLandmarks(config.landmarks)
        self.unrefined: dict[str, list[int]] = {}
        self.corrections: list[dict[str, Any]] = []
        self.last_s = 0.0
        self._index: list[int] = []
        self._stamp: list[float] = []
        self._T_odom: list[np.ndarray] = []
        self._T_refined: list[np.ndarray] = []
        self._seconds: list[float] = []  # time each refine took
        self._pending_var = np.zeros(6)  # prediction variance accumulated since the last refined frame
        self._edge_var = np.zeros(6)  # increment variance accumulated since the last keyframe
        self._travel: list[float] = []  # path length at each graph node, metres
        self._path_m = 0.0
        self._axis_var = 0.0  # the odometry's yaw variance since the first frame (the axes' budget)
        self._axes_seen = 0  # frames that tried to measure the axes
        self._axes_frames: list[list[float]] = []  # (axis, weight) of each frame that measured them
        self._axes_fixed = False
        self.compass: dict[str, Any] = {"axes_frame": None, "observed": 0, "turned_deg": 0.0}
        """The Manhattan yaw observations: the first frame that measured the axes, how many
        frames observed their yaw against them, and the sum of the turns applied (degrees)."""

    @property
    def enabled(self) -> bool:
        return self.config.enabled

    # --- per frame ------------------------------------------------------------------

    def refine(self, frame: Frame, structure: Perception | None = None) -> Frame:
        """``frame`` with its refined pose (the frame itself when disabled).
        ``structure`` is the perception stage (its ``walls()`` and ``floor_z`` are the
        landmarks), or None."""
        if not self.config.enabled:
            return frame
        t0 = time.perf_counter()
        self._sync_keyframes()
        T_odom = frame.T_world_cam
        if not self._T_refined:
            T, status = T_odom, FIRST
        else:
            T, status = self._refine(frame, T_odom, structure)
        self._measure_axes(frame, T)
        if status not in (REFINED, FIRST):
            self.unrefined.setdefault(status, []).append(frame.index)
        if self._T_refined:
            self._path_m += float(np.linalg.norm(T[:3, 3] - self._T_refined[-1][:3, 3]))
        self._index.append(frame.index)
        self._stamp.append(float(frame.stamp))
        self._T_odom.append(T_odom.copy())
        self._T_refined.append(T.copy())
        out = copy.copy(frame)
        out.T_world_cam = T.copy()
        self.last_s = time.perf_counter() - t0
        self._seconds.append(self.last_s)
        return out

    def _refine(self, frame: Frame, T_odom: np.ndarray, structure: Perception | None) -> tuple[np.ndarray, str]:
        cfg = self.config
        T_prev_odom, T_prev = self._T_odom[-1], self._T_refined[-1]
        inc = invert(T_prev_odom) @ T_odom
        dist = float(np.linalg.norm((T_odom[:3, 3] - T_prev_odom[:3, 3])[:2]))
        turn = float(np.arccos(np.clip((np.trace(inc[:3, :3]) - 1) / 2, -1.0, 1.0)))
        dt = frame.stamp - self._stamp[-1]
        dt = dt if dt > 0 else 1.0 / 30.0
        jump = float(np.linalg.norm(inc[:3, 3])) > cfg.gate.max_speed_mps * dt + 0.05
        if jump:
            # An odometry jump: keep its rotation, replace its translation by the last step's
            # (constant velocity), with a prior as wide as that step's half.
            step = invert(self._T_refined[-2]) @ T_prev if len(self._T_refined) > 1 else np.eye(4)
            T_pred = T_prev @ _with_translation(inc, step[:3, 3])
            var = self._pending_var + cfg.prior.variances(0.0, turn)
            var[:3] += (0.05 + 0.5 * float(np.linalg.norm(step[:3, 3]))) ** 2
            log.warning("frame %d (%s): odometry jumped %.2f m in %.2f s; predicted at the last step's velocity",
                        frame.index, frame.source or "-", float(np.linalg.norm(inc[:3, 3])), dt)
        else:
            T_pred = T_prev @ inc
            var = self._pending_var + cfg.prior.variances(dist, turn)
        # The odometry's yaw uncertainty since the first frame: tracked frames drift on the
        # map as well (0.3-1 degree in the first 8 frames of the hallway and the lounge).
        self._axis_var += float(cfg.prior.variances(dist, turn)[5])
        T_pred, var = self._observe_yaw(frame, T_pred, var)
        result, reason = self._track(frame, T_pred, var, structure)
        if reason is None:
            self._pending_var = np.zeros(6)
            self._edge_var += _tracked_variance(cfg, dist)
            return result.T_world_cam, REFINED
        self._pending_var = var
        self._edge_var += cfg.prior.variances(dist, turn)
        return T_pred, "odometry jump" if jump else reason

    def _measure_axes(self, frame: Frame, T_world_cam: np.ndarray) -> None:
        """Measure the building's axes on this frame's walls while the odometry's yaw since
        the first frame is still certain (``manhattan.axes_max_sigma_deg``); the estimate
        is the frames' mean weighted by the precision of each (its own and its pose's).
        When none of those frames saw walls, the first frame that does (within
        ``axes_search_frames``) sets them alone."""
        cfg = self.config.manhattan
        if not cfg.enabled or self._axes_fixed:
            return
        self._axes_seen += 1
        measured = manhattan.measure_axes(manhattan.vertical_normals(frame, T_world_cam, cfg), cfg)
        if measured is not None:
            axis, sigma = measured
            self._axes_frames.append([float(axis), float(1.0 / (sigma ** 2 + self._axis_var))])
            a = np.array(self._axes_frames)
            self.landmarks.axis_rad = float(np.angle(np.sum(a[:, 1] * np.exp(4j * a[:, 0]))) / 4) % (np.pi / 2)
            if self.compass["axes_frame"] is None:
                self.compass["axes_frame"] = int(frame.index)
            log.debug("building axes at %.2f degrees after frame %d", np.degrees(self.landmarks.axis_rad),
                      frame.index)
        window_over = (self._axis_var > np.radians(cfg.axes_max_sigma_deg) ** 2
                       or self._axes_seen >= cfg.axes_max_frames)
        if (window_over and self._axes_frames) or self._axes_seen >= cfg.axes_search_frames:
            self._axes_fixed = True

    def _observe_yaw(self, frame: Frame, T_pred: np.ndarray, var: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The prediction and its variances updated by the frame's walls' yaw against the
        building's axes (a Kalman update of yaw alone); unchanged when nothing is seen."""
        cfg = self.config.manhattan
        if not cfg.enabled or not self._axes_fixed or not self._axes_frames:
            return T_pred, var
        obs = manhattan.observe_yaw(manhattan.vertical_normals(frame, T_pred, cfg), self.landmarks.axis_rad, cfg)
        if obs is None or abs(obs.offset_rad) > cfg.max_innovation * np.sqrt(var[5] + obs.sigma_rad ** 2):
            return T_pred, var
        gain = var[5] / (var[5] + obs.sigma_rad ** 2)
        var = var.copy()
        var[5] *= 1.0 - gain
        self.compass["observed"] += 1
        self.compass["turned_deg"] += float(np.degrees(abs(gain * obs.offset_rad)))
        return manhattan.turned(T_pred, -gain * obs.offset_rad), var

    def _track(self, frame: Frame, T_pred: np.ndarray, var: np.ndarray,
               structure: Perception | None) -> tuple[TrackResult | None, str | None]:
        """Align the frame at ``T_pred``; the result, or why it is not trusted."""
        cfg, gate = self.config.tracking, self.config.gate
        pts = source_points(frame, cfg.point_stride, self.max_range_m, cfg.max_points)
        if len(pts) < gate.min_points:
            return None, "too little depth"
        model = surface_model(self.fusion.volume, frame, T_pred, cfg, self.max_range_m)
        planes = self._landmarks(structure, frame.index)
        res = align(pts, model, planes, var, cfg)
        if res.constrained == 0 and len(model):
            return res, "degenerate"
        if res.inliers + res.wall_points < gate.min_inliers:
            covered = len(model) >= gate.min_model_coverage * len(pts)
            return res, "poor fit" if covered else "no map in view"
        if res.fitness < gate.min_fitness or res.rmse_m > gate.max_rmse_m:
            return res, "poor fit"
        if self._contradicts_map(pts, res.T_world_cam):
            return res, "contradicts the map"
        idx = list(range(6)) if cfg.dof == "full" else list(PLANAR)
        mahalanobis = float(np.sqrt(np.sum(res.correction[idx] ** 2 / var[idx])))
        if (mahalanobis > gate.max_mahalanobis or np.linalg.norm(res.correction[:3]) > gate.max_correction_m
                or np.degrees(np.linalg.norm(res.correction[3:])) > gate.max_correction_deg):
            return res, "implausible correction"
        return res, None

    def _contradicts_map(self, points_cam: np.ndarray, T_world_cam: np.ndarray) -> bool:
        """Whether too many frame points, posed by ``T_world_cam``, lie where the nearest
        keyframes saw through (space observed empty): a fit that slid into a wrong place
        of a cluttered map matches a few surfaces and puts the rest in free space."""
        gate = self.config.gate
        pts = points_cam[:: max(1, len(points_cam) // 400)] @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
        seen = self.fusion.volume.free_space(pts, near=T_world_cam[:3, 3], max_keyframes=gate.free_space_keyframes)
        return float(np.count_nonzero(seen.seen_through > 0)) > gate.max_free_space_fraction * len(pts)

    def _landmarks(self, structure: Perception | None, frame_index: int) -> list[PlaneLandmark]:
        """The wall landmarks (updated from perception's walls) and, for 6-DoF tracking,
        the floor."""
        if structure is None or not self.config.tracking.walls:
            return []
        self.landmarks.update(structure.walls(), frame_index)
        out = self.landmarks.planes()
        if self.config.tracking.dof == "full" and structure.floor_z is not None:
            out.append(PlaneLandmark(np.array([0.0, 0.0, 1.0]), float(structure.floor_z)))
        return out

    # --- keyframes, loops and the pose graph -------------------------------------------

    def _sync_keyframes(self) -> None:
        """Graph nodes for the volume's new keyframes; loop detection on each."""
        kfs = self.fusion.volume.keyframes
        while len(self.graph) < len(kfs):
            k = len(self.graph)
            info = None
            if k > 0:
                info = information(np.sqrt(self._edge_var[:3]), np.sqrt(self._edge_var[3:]))
            self.graph.add_node(kfs[k].index, kfs[k].T_world_cam, info)
            self._travel.append(self._path_m)
            self._edge_var = np.zeros(6)
            if self.config.loops.enabled and k > 0:
                self._close_loops(k)

    def _close_loops(self, k: int) -> None:
        cfg = self.config.loops
        kfs = self.fusion.volume.keyframes
        travel = np.array(self._travel)
        matches = []
        for j in loops.candidates(kfs, k, travel, cfg):
            m = loops.verify(kfs, j, k, float(travel[k] - travel[j]), cfg, self.config.tracking.dof == "planar")
            if m is not None:
                matches.append(m)
        if not matches:
            return
        n_edges = len(self.graph.edges)
        for m in matches:
            self.graph.add_loop(m.new, m.old, m.T_old_new, _loop_information(self.config))
        # The line process prunes a loop edge whose residual exceeds the correction a loop
        # may make; the verification has already bounded it by the travel between the two.
        bound = cfg.max_correction_m + cfg.max_correction_per_m * float(travel[k] - travel[0])
        poses, kept = self.graph.optimize(max_correspondence_m=bound)
        new_kept = kept[-len(matches):]
        old_poses = np.array(self.graph.T_world_cam)
        moved = np.linalg.norm(poses[:, :3, 3] - old_poses[:, :3, 3], axis=1)
        if not any(new_kept) or float(moved.max()) > bound:
            del self.graph.edges[n_edges:]
            log.info("loop at keyframe %d (frame %d) rejected by the pose graph (kept %s, largest move %.3f m)",
                     k, kfs[k].index, new_kept, float(moved.max()))
            return
        # Drop the loop edges the optimiser pruned, and re-optimise without them.
        self.graph.edges[n_edges:] = [e for e, ok in zip(self.graph.edges[n_edges:], new_kept, strict=True) if ok]
        self._apply(poses, [m for m, ok in zip(matches, new_kept, strict=True) if ok], moved)

    def _apply(self, poses: np.ndarray, matches: list, moved: np.ndarray) -> None:
        """Move the keyframes, the trajectory and the last pose to optimised poses; re-fuse
        the map when a keyframe moved more than ``refuse_min_m``."""
        t0 = time.perf_counter()
        old = np.array(self.graph.T_world_cam)
        corrections = poses @ np.array([invert(T) for T in old])  # world-frame, per node
        self.graph.set_poses(poses)
        # Each trajectory pose follows the latest keyframe at or before it.
        node_frames = np.array(self.graph.frame_index)
        for i, idx in enumerate(self._index):
            n = int(np.searchsorted(node_frames, idx, side="right")) - 1
            if n >= 0:
                self._T_refined[i] = corrections[n] @ self._T_refined[i]
        volume = self.fusion.volume
        refused = bool(moved.max() > self.config.loops.refuse_min_m)
        if refused:
            volume.refuse(poses, self.max_range_m)
            self._refuse_floor()
        else:
            for kf, T in zip(volume.keyframes, poses, strict=True):
                kf.T_world_cam = T.copy()
        entry = {"keyframe": len(self.graph) - 1, "frame": int(node_frames[-1]),
                 "loops": [[int(node_frames[m.old]), int(node_frames[m.new])] for m in matches],
                 "max_move_m": float(moved.max()), "mean_move_m": float(moved.mean()),
                 "refused": refused, "seconds": time.perf_counter() - t0}
        self.corrections.append(entry)
        log.info("loop closed at frame %d with frame(s) %s: keyframes moved up to %.3f m (mean %.3f)%s",
                 entry["frame"], [a for a, _ in entry["loops"]], entry["max_move_m"], entry["mean_move_m"],
                 f"; map re-fused from {len(poses)} keyframes in {entry['seconds']:.2f} s" if refused else "")

    def _refuse_floor(self) -> None:
        """Rebuild the floor grid from the keyframes at their new poses."""
        old = self.fusion.floor
        floor = FloorGrid(old.config)
        z = getattr(old, "floor_z", None)
        for kf in self.fusion.volume.keyframes:
            d = kf.depth_m.astype(np.float32)
            K = kf.K
            intr = CameraIntrinsics(d.shape[1], d.shape[0], K[0, 0], K[1, 1], K[0, 2], K[1, 2])
            pts = unproject_depth(np.where(d < self.max_range_m, d, 0), intr, T_world_cam=kf.T_world_cam)
            if len(pts) and z is not None:
                floor.integrate(pts, kf.T_world_cam, float(z))
        self.fusion.floor = floor

    # --- outputs ----------------------------------------------------------------------

    def trajectory(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Frame indices (N,), stamps (N,) seconds, odometry and refined ``T_world_cam``
        (N, 4, 4) of every mapped frame."""
        return (np.array(self._index, np.int64), np.array(self._stamp, np.float64),
                np.array(self._T_odom, np.float64).reshape(-1, 4, 4),
                np.array(self._T_refined, np.float64).reshape(-1, 4, 4))

    def write_trajectory(self, path: str | Path) -> Path:
        """The refined trajectory as a TUM file (``docs/formats.md``)."""
        idx, stamps, _, T_ref = self.trajectory()
        header = (f"assetmap refined trajectory (T_world_cam), {len(idx)} frames, "
                  f"{sum(len(v) for v in self.unrefined.values())} kept their odometry")
        return write_tum(path, stamps, T_ref, header)

    def summary(self) -> dict[str, Any]:
        """Counts for the run report."""
        n = len(self._index)
        unrefined = sum(len(v) for v in self.unrefined.values())
        return {"frames": n, "refined": max(0, n - unrefined - (1 if n else 0)),
                "unrefined": {k: len(v) for k, v in sorted(self.unrefined.items())},
                "keyframes": len(self.graph), "loops": len(self.graph.loops),
                "wall_landmarks": len(self.landmarks.walls), "corrections": self.corrections,
                "axes_deg": None if self.landmarks.axis_rad is None else float(np.degrees(self.landmarks.axis_rad)),
                "compass": {**self.compass, "axes_frames": len(self._axes_frames)}}

    def seconds_per_frame(self) -> np.ndarray:
        """(N,) seconds each mapped frame's refinement took (loop closures included)."""
        return np.array(self._seconds, np.float64)

    # --- checkpoint part --------------------------------------------------------------

    def state_arrays(self, prefix: str = "localization/") -> dict[str, np.ndarray]:
        """Everything a resumed run needs, as arrays named ``prefix + name`` (``meta`` is a
        JSON string); nothing when disabled. ``load_state`` takes them without the prefix."""
        if not self.config.enabled:
            return {}
        idx, stamps, T_odom, T_ref = self.trajectory()
        meta = {"unrefined": self.unrefined, "corrections": self.corrections, "path_m": self._path_m,
                "landmarks": self.landmarks.to_dict(),
                "pending_var": self._pending_var.tolist(), "edge_var": self._edge_var.tolist(),
                "axis_var": self._axis_var, "axes_seen": self._axes_seen, "axes_frames": self._axes_frames,
                "axes_fixed": self._axes_fixed, "compass": self.compass}
        out = {"index": idx, "stamp": stamps, "T_odom": T_odom, "T_refined": T_ref,
               "seconds": np.array(self._seconds, np.float64), "travel": np.array(self._travel, np.float64),
               "meta": np.array(json.dumps(meta)), **{f"graph_{k}": v for k, v in self.graph.state_arrays().items()}}
        return {prefix + k: v for k, v in out.items()}

    def load_state(self, arrays: dict[str, np.ndarray]) -> None:
        if "meta" not in arrays:
            return  # a checkpoint of a run without localization
        meta = json.loads(str(arrays["meta"]))
        self._index = [int(i) for i in arrays["index"]]
        self._stamp = [float(s) for s in arrays["stamp"]]
        self._T_odom = [T for T in arrays["T_odom"]]
        self._T_refined = [T for T in arrays["T_refined"]]
        self._seconds = [float(t) for t in arrays["seconds"]]
        self._travel = [float(t) for t in arrays["travel"]]
        self.graph = PoseGraph.from_arrays({k[len("graph_"):]: v for k, v in arrays.items() if k.startswith("graph_")})
        self.unrefined = {k: list(v) for k, v in meta["unrefined"].items()}
        self.corrections = list(meta["corrections"])
        self.landmarks.load_dict(meta["landmarks"])
        self._path_m = float(meta["path_m"])
        self._pending_var = np.asarray(meta["pending_var"], float)
        self._edge_var = np.asarray(meta["edge_var"], float)
        self._axis_var = float(meta.get("axis_var", 0.0))
        self._axes_seen = int(meta.get("axes_seen", 0))
        self._axes_frames = [list(a) for a in meta.get("axes_frames", [])]
        self._axes_fixed = bool(meta.get("axes_fixed", False))
        self.compass = dict(meta.get("compass", self.compass))


def _with_translation(T: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = T.copy()
    out[:3, 3] = t
    return out


def _tracked_variance(config: LocalizationConfig, distance_m: float) -> np.ndarray:
    """(6,) variance of a refined frame's increment for the pose graph's sequential edges."""
    c = config.loops
    planar = config.tracking.dof == "planar"
    xy = c.tracked_sigma_m + 0.005 * distance_m
    yaw = np.radians(c.tracked_sigma_deg)
    fixed_m, fixed_rad = (1e-3, np.radians(0.01)) if planar else (xy, yaw)
    return np.array([xy, xy, fixed_m, fixed_rad, fixed_rad, yaw]) ** 2


def _loop_information(config: LocalizationConfig) -> np.ndarray:
    """Information of a loop edge (``loops.loop_sigma_m`` and ``loop_sigma_deg``)."""
    c = config.loops
    return information(np.full(3, c.loop_sigma_m), np.full(3, np.radians(c.loop_sigma_deg)))
