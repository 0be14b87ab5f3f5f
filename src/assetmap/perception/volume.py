"""The embedded default segmenter: objects are the parts of the fused map that are not
the building, found as connected components of the world TSDF.

Every few frames, on the TSDF's surface voxels (:mod:`assetmap.fusion.volume`):

1. the floor and walls are refitted on the whole fused surface
   (:class:`~assetmap.fusion.structure.FusedStructure`) and removed;
2. the remaining surface is connected through the TSDF's occupied shell (the voxels on
   or just behind a surface, within ``shell_link_voxels`` of object surface), so the
   legs, seat and back of a chair seen from knee height become one part, while a chair
   standing 10 cm from a table stays apart;
3. each component is classified: a thin vertical slab parallel to a wall, close to its
   plane, of a door's size, is a **door** (a leaf recessed in, or standing out of, the
   wall); other thin wall-parallel parts (strips, frames, pictures) are structure and
   never fitted; parts wider than ``max_extent_m`` are structure; the rest are objects;
4. components become slots, keeping the id of the slot they overlap most, so that a slot
   grows as far, partial views add up and is refitted when its evidence changed.

Needs no weights: depth, poses and intrinsics are enough.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from assetmap.fusion.structure import FusedStructure, FusedStructureConfig, Wall
from assetmap.fusion.volume import SurfaceVoxels
from assetmap.geometry.voxels import pack_keys, voxel_keys

log = logging.getLogger(__name__)

# Packed-key offsets of the 13 "forward" neighbours of a voxel (the other 13 are their
# negatives): pack_keys is linear in each coordinate.
_OFFSETS = np.array([(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)
                     if (dx, dy, dz) > (0, 0, 0)], np.int64)
_PACKED_OFFSETS = (_OFFSETS[:, 0] << 42) + (_OFFSETS[:, 1] << 21) + _OFFSETS[:, 2]


@dataclass
class VolumeSegmenterConfig:
    """The fused-map segmenter."""

    every_n_frames: int = 5
    """Frames between updates of the structure and the slots."""
    shell_link_voxels: float = 2.0
    """Occupied voxels within this many voxels of object surface connect it."""
    min_voxels: int = 40
    """Smallest component kept, in surface voxels."""
    min_extent_m: float = 0.15
    """Smallest largest-dimension of a component kept, metres."""
    max_extent_m: float = 4.0
    """Components wider than this are structure."""
    wall_attached_m: float = 0.15
    """A component whose points all lie within this of a wall plane (either side) and
    that is thin across it ..."""
    thin_m: float = 0.12
    """... (thinner than this) is wall-attached: a door if door-sized, else structure."""
    door_width_m: tuple[float, float] = (0.55, 1.5)
    """Width range of a door leaf, metres."""
    door_height_m: tuple[float, float] = (1.6, 2.6)
    """Height range of the top of a door leaf above the floor, metres."""
    door_max_bottom_m: float = 0.35
    """A door leaf reaches down to within this of the floor, metres."""
    min_overlap: float = 0.3
    """A component keeps a slot's id when it shares this fraction of the smaller one's voxels."""
    structure: FusedStructureConfig = field(default_factory=FusedStructureConfig)
    """Floor and walls of the fused map."""


@dataclass
class Component:
    """A part of the fused map: its surface voxels and what it is.

    Attributes:
        surface: its surface voxels.
        kind: ``object`` or ``door``.
    """

    surface: SurfaceVoxels
    kind: str = "object"


def segment_surface(surface: SurfaceVoxels, occupied_world: np.ndarray, structure: FusedStructure,
                    voxel_m: float, config: VolumeSegmenterConfig) -> list[Component]:
    """The objects and doors of the fused map (see the module docstring).

    Args:
        surface: every surface voxel of the map.
        occupied_world: (M, 3) world positions of the occupied voxels.
        structure: the fitted floor and walls.
        voxel_m: the TSDF voxel size.
        config: segmentation parameters.
    """
    if len(surface) == 0:
        return []
    objects = surface.select(~structure.mask(surface.points))
    if len(objects) == 0:
        return []
    link = _shell(objects.points, occupied_world, structure, voxel_m * config.shell_link_voxels)
    nodes = np.unique(np.concatenate([objects.keys, pack_keys(np.round(link / voxel_m).astype(np.int64))]))
    labels = _components(nodes)
    comp = labels[np.searchsorted(nodes, objects.keys)]
    out = []
    for lab in np.unique(comp):
        part = objects.select(comp == lab)
        if len(part) < config.min_voxels:
            continue
        kind = _classify(part, structure, config)
        if kind is not None:
            out.append(Component(part, kind))
    return out


def _shell(object_points: np.ndarray, occupied: np.ndarray, structure: FusedStructure,
           radius_m: float) -> np.ndarray:
    """The occupied voxels that are not structure: above the floor, below the ceiling,
    off the wall planes, and, in the shell behind a wall's surface, only those within
    ``radius_m`` of object surface (a door leaf recessed in the wall)."""
    if len(occupied) == 0:
        return occupied
    cfg = structure.config
    floor = structure.floor_z or 0.0
    z = occupied[:, 2]
    keep = (z > floor + cfg.floor_margin_m) & (z < floor + cfg.max_object_height_m)
    behind = np.zeros(len(occupied), bool)
    for w in structure.walls:
        d = w.distance(occupied)
        near = keep & (d < cfg.wall_band_m) & (d > -structure_depth_m)
        if near.any():
            hit = w.in_segments(occupied[near] @ w.tangent, margin=0.05)
            idx = np.flatnonzero(near)[hit]
            wall = np.abs(d[idx]) < cfg.wall_band_m
            keep[idx[wall]] = False
            behind[idx[~wall]] = True
    cand = occupied[behind & keep]
    if len(cand) and len(object_points):
        dist, _ = cKDTree(object_points).query(cand, distance_upper_bound=radius_m)
        keep[np.flatnonzero(behind & keep)[~np.isfinite(dist)]] = False
    return occupied[keep]


structure_depth_m = 0.25
"""How deep behind a wall's surface its TSDF shell (and the wall itself) reaches."""


def _components(nodes: np.ndarray) -> np.ndarray:
    """Labels of the 26-connected components of sorted unique packed voxel keys."""
    n = len(nodes)
    rows, cols = [], []
    for off in _PACKED_OFFSETS:
        j = np.searchsorted(nodes, nodes + off)
        j = np.minimum(j, n - 1)
        hit = nodes[j] == nodes + off
        rows.append(np.flatnonzero(hit))
        cols.append(j[hit])
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _classify(part: SurfaceVoxels, structure: FusedStructure, cfg: VolumeSegmenterConfig) -> str | None:
    """``object``, ``door``, or None for structure (too wide, or a flat part on a wall)."""
    p = part.points
    lo, hi = p.min(0), p.max(0)
    ext = hi - lo
    if ext.max() < cfg.min_extent_m or max(ext[0], ext[1]) > cfg.max_extent_m:
        return None
    floor = structure.floor_z or 0.0
    for wall in structure.walls:
        d = wall.distance(p)
        if np.percentile(np.abs(d), 95) > cfg.wall_attached_m or not _beside(wall, p):
            continue
        thickness = np.percentile(d, 95) - np.percentile(d, 5)
        facing = np.mean(np.abs(part.normals @ wall.normal) > 0.8)
        if thickness > cfg.thin_m or facing < 0.6:
            continue  # furniture against the wall, not a flat part of it
        u = p @ wall.tangent
        width = np.percentile(u, 98) - np.percentile(u, 2)
        top, bottom = np.percentile(p[:, 2], 98) - floor, np.percentile(p[:, 2], 2) - floor
        if (cfg.door_width_m[0] <= width <= cfg.door_width_m[1] and cfg.door_height_m[0] <= top <= cfg.door_height_m[1]
                and bottom <= cfg.door_max_bottom_m):
            return "door"
        return None
    return "object"


def _beside(wall: Wall, points: np.ndarray) -> bool:
    """Whether points lie along the wall's seen extent (its segments or the openings between)."""
    u = points @ wall.tangent
    a, b = wall.u_range
    return bool(np.median(u) > a - 0.5 and np.median(u) < b + 0.5)


def coarse_keys(points: np.ndarray, voxel_m: float = 0.1) -> np.ndarray:
    """Sorted unique packed keys of the coarse voxels holding ``points``."""
    return np.unique(pack_keys(voxel_keys(points, voxel_m)))
