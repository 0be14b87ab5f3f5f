"""Fusion: every mapped frame goes into the run's world state, which the later stages
(and the planner, through the written run) read.

- the world volume (:mod:`assetmap.fusion.volume`): the TSDF and its keyframes;
- the floor grid (:mod:`assetmap.fusion.floor_grid`): observed floor, free space and
  obstacles on the floor plan, written as ``floor_grid.npz``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from assetmap.fusion.floor_grid import FloorGrid, FloorGridConfig, estimate_floor_z
from assetmap.fusion.volume import VolumeConfig, WorldVolume
from assetmap.geometry.camera import unproject_depth
from assetmap.types import Frame


class FusionStage:
    """Owns the world volume and the floor grid of a run."""

    def __init__(self, volume: VolumeConfig, floor: FloorGridConfig, floor_stride: int = 4):
        self.volume = WorldVolume(volume)
        self.floor = FloorGrid(floor)
        self.floor_stride = floor_stride

    def integrate(self, frame: Frame, max_depth_m: float, floor_z: float | None) -> None:
        """Fuse one frame; ``floor_z`` is the run's floor height so far (None: this
        frame's own estimate, or no floor evidence from it)."""
        self.volume.integrate(frame, max_depth_m)
        pts = unproject_depth(np.where(frame.depth_m < max_depth_m, frame.depth_m, 0), frame.intrinsics,
                              T_world_cam=frame.T_world_cam, stride=self.floor_stride)
        z = floor_z if floor_z is not None else estimate_floor_z(pts, float(frame.T_world_cam[2, 3]))
        if z is not None and len(pts):
            self.floor.integrate(pts, frame.T_world_cam, float(z))

    def free_space(self, points_world: np.ndarray) -> np.ndarray:
        """(N,) bool: world points the sensor saw through in most of the keyframes that
        had them in view (observed empty)."""
        return self.volume.seen_empty(points_world)

    def room(self):
        """The observed floor as one shapely geometry (world xy), or None before any."""
        from shapely import unary_union

        from assetmap.export.structure import floor_polygons

        if self.floor.shape[0] == 0:
            return None
        polys = floor_polygons(self.floor)
        if not polys:
            return None
        return unary_union([p.__class__(p.exterior) for p in polys])  # holes (furniture) filled

    def state_arrays(self) -> dict[str, Any]:
        return {**{f"volume/{k}": v for k, v in self.volume.state_arrays().items()},
                **{f"floor/{k}": v for k, v in self.floor.state().items()}}

    def load_state(self, arrays: dict[str, np.ndarray]) -> None:
        def part(prefix: str) -> dict[str, np.ndarray]:
            return {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}

        self.volume.load_state(part("volume/"))
        self.floor = FloorGrid.from_state(part("floor/"), source="checkpoint floor grid")
