"""The keyframe pose graph: sequential edges from tracking, loop edges from revisits,
optimised with Open3D's ``global_optimization`` (Levenberg-Marquardt with line
processes that prune loop edges the rest of the graph contradicts).

Conventions: node ``i`` holds ``T_world_cam`` of keyframe ``i``; an edge from ``s`` to
``t`` holds ``T_t_s = inv(T_world_t) @ T_world_s`` (Open3D's: it maps source-frame
points into the target frame) and a 6 x 6 information matrix in Open3D's order
(rotation x, y, z, then translation x, y, z; world-aligned increments).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from assetmap.geometry.se3 import invert

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Edge:
    """A relative pose constraint between two keyframes.

    Attributes:
        source, target: node ids.
        T_target_source: (4, 4) source camera to target camera.
        information: (6, 6) Open3D order (rotation, translation).
        loop: a loop closure (uncertain: the optimiser may prune it).
    """

    source: int
    target: int
    T_target_source: np.ndarray
    information: np.ndarray
    loop: bool = False


def information(sigma_xyz_m: np.ndarray, sigma_rpy_rad: np.ndarray) -> np.ndarray:
    """(6, 6) diagonal information in Open3D's order from 1-sigma translations (3,)
    and rotations (3,)."""
    s = np.concatenate([np.asarray(sigma_rpy_rad, float), np.asarray(sigma_xyz_m, float)])
    return np.diag(1.0 / np.maximum(s, 1e-9) ** 2)


@dataclass
class PoseGraph:
    """Keyframe poses and the constraints between them.

    Attributes:
        frame_index: (K,) the keyframes' frame indices.
        T_world_cam: (K, 4, 4) current keyframe poses.
        edges: every constraint so far.
    """

    frame_index: list[int] = field(default_factory=list)
    T_world_cam: list[np.ndarray] = field(default_factory=list)
    edges: list[Edge] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.frame_index)

    @property
    def loops(self) -> list[Edge]:
        return [e for e in self.edges if e.loop]

    def add_node(self, frame_index: int, T_world_cam: np.ndarray, info_from_previous: np.ndarray | None) -> int:
        """Append a keyframe; ``info_from_previous`` is the information of its sequential
        edge from the previous keyframe (None: the first node, or no edge)."""
        self.frame_index.append(int(frame_index))
        self.T_world_cam.append(np.asarray(T_world_cam, np.float64).copy())
        k = len(self.frame_index) - 1
        if k > 0 and info_from_previous is not None:
            T_rel = invert(self.T_world_cam[k]) @ self.T_world_cam[k - 1]
            self.edges.append(Edge(k - 1, k, T_rel, info_from_previous))
        return k

    def add_loop(self, source: int, target: int, T_target_source: np.ndarray, info: np.ndarray) -> None:
        self.edges.append(Edge(source, target, np.asarray(T_target_source, np.float64), info, loop=True))

    def optimize(self, max_correspondence_m: float = 0.1, prune: float = 0.25) -> tuple[np.ndarray, list[bool]]:
        """Optimise; returns the new (K, 4, 4) poses (node 0 fixed) and, per loop edge,
        whether the optimiser kept it. The graph itself is not changed."""
        import open3d as o3d

        reg = o3d.pipelines.registration
        g = reg.PoseGraph()
        for T in self.T_world_cam:
            g.nodes.append(reg.PoseGraphNode(T))
        for e in self.edges:
            g.edges.append(reg.PoseGraphEdge(e.source, e.target, e.T_target_source, e.information,
                                             uncertain=e.loop))
        option = reg.GlobalOptimizationOption(max_correspondence_distance=max_correspondence_m,
                                              edge_prune_threshold=prune, reference_node=0)
        level = o3d.utility.get_verbosity_level()
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        try:
            reg.global_optimization(g, reg.GlobalOptimizationLevenbergMarquardt(),
                                    reg.GlobalOptimizationConvergenceCriteria(), option)
        finally:
            o3d.utility.set_verbosity_level(level)
        poses = np.array([np.asarray(n.pose) for n in g.nodes])
        # Pruned loop edges are removed from g.edges; match the kept ones by their ends.
        kept_pairs = {(e.source_node_id, e.target_node_id) for e in g.edges}
        kept = [(e.source, e.target) in kept_pairs for e in self.edges if e.loop]
        return poses, kept

    def set_poses(self, poses: np.ndarray) -> None:
        self.T_world_cam = [np.asarray(T, np.float64).copy() for T in poses]

    # --- checkpoint part ----------------------------------------------------------------

    def state_arrays(self) -> dict[str, np.ndarray]:
        return {
            "frame_index": np.array(self.frame_index, np.int64),
            "poses": np.array(self.T_world_cam, np.float64).reshape(-1, 4, 4),
            "edge_ends": np.array([(e.source, e.target, int(e.loop)) for e in self.edges], np.int64).reshape(-1, 3),
            "edge_T": np.array([e.T_target_source for e in self.edges], np.float64).reshape(-1, 4, 4),
            "edge_info": np.array([e.information for e in self.edges], np.float64).reshape(-1, 6, 6),
        }

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> PoseGraph:
        edges = [Edge(int(s), int(t), T, info, bool(loop)) for (s, t, loop), T, info in
                 zip(a["edge_ends"], a["edge_T"], a["edge_info"], strict=True)]
        return cls([int(i) for i in a["frame_index"]], [T for T in a["poses"]], edges)
