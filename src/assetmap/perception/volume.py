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
   never fitted; parts wider than ``max_extent_m`` are structure, and so are tall narrow
   columns (a wall's end at a doorway, a pillar); the rest are objects;
4. components become slots, keeping the id of the slot they overlap most, so that a slot
   grows as far, partial views add up and is refitted when its evidence changed.

Needs no weights: depth, poses and intrinsics are enough.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from assetmap.fusion.structure import FusedStructure, FusedStructureConfig, Wall
from assetmap.fusion.volume import SurfaceVoxels
from assetmap.geometry.voxels import pack_keys, unpack_keys, voxel_keys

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
    incremental: bool = False
    """Segment again only where the volume changed (and the slots reaching into it); a
    full pass when the floor or the walls moved. About half the segmentation time, but off
    by default: on the unseen office (seed 0) it found fewer objects than the full pass
    (strict F1 0.78 against 0.94), slots near the edge of a changed region being cut."""
    shell_link_voxels: float = 2.0
    """Occupied voxels within this many voxels of object surface connect it."""
    min_voxels: int = 40
    """Smallest component kept, in surface voxels."""
    min_extent_m: float = 0.15
    """Smallest largest-dimension of a component kept, metres."""
    max_extent_m: float = 4.0
    """Components wider than this are structure."""
    column_height_m: float = 1.5
    """A component reaching higher than this above the floor ..."""
    column_width_m: float = 0.28
    """... and narrower than this across both axes of its footprint is a column of the
    building, not furniture: a wall's end at a doorway (its end face and edges, as thick as
    the wall), a pillar, a door jamb, a pipe."""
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
    door_depth_m: float = 0.3
    """A door (leaf and frame) lies within this of its wall's plane, metres."""
    door_max_offset_m: float = 0.03
    """... with its median at most this far in front of the plane (in or behind it)."""
    door_colour_distance: float = 45.0
    """A flush leaf differs from its wall by at least this RGB distance (0-255)."""
    top_height_m: tuple[float, float] = (0.55, 1.2)
    """Heights above the floor of a table top that things tucked under it are split off."""
    min_top_area_m2: float = 0.1
    """Smallest horizontal patch that is a table top, square metres."""
    top_close_cells: int = 3
    """Gaps of up to this many 5 cm cells in a table top's observed patch are closed."""
    top_min_width_cells: int = 7
    """A table top is somewhere at least this many 5 cm cells wide (odd; a sofa's back is not)."""
    min_split_width_m: float = 0.25
    """Below a table top, only parts at least this wide (a chair, not a leg) are split off."""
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
                    voxel_m: float, config: VolumeSegmenterConfig,
                    whole: SurfaceVoxels | None = None) -> list[Component]:
    """The objects and doors of the fused map (see the module docstring).

    Args:
        surface: the surface voxels to segment (every one of the map, or a region).
        occupied_world: (M, 3) world positions of the occupied voxels (of that region).
        structure: the fitted floor and walls.
        voxel_m: the TSDF voxel size.
        config: segmentation parameters.
        whole: every surface voxel of the map when ``surface`` is a region: doors flush
            with a wall are found on whole walls, and those reaching into the region are
            returned whole.
    """
    if len(surface) == 0:
        return []
    whole = surface if whole is None else whole
    doors = [k for k in _flush_doors(whole, structure.mask(whole.points, whole.normals), structure, config)
             if whole is surface or np.isin(k, surface.keys).any()]
    door_keys = np.concatenate(doors) if doors else np.zeros(0, np.int64)
    out = [Component(whole.select(np.isin(whole.keys, keys)), "door") for keys in doors]
    in_door = np.isin(surface.keys, door_keys)
    objects = surface.select(~structure.mask(surface.points, surface.normals) & ~in_door)
    if len(objects) == 0:
        return out
    link = _shell(objects.points, occupied_world, structure, voxel_m * config.shell_link_voxels)
    nodes = np.unique(np.concatenate([objects.keys, pack_keys(np.round(link / voxel_m).astype(np.int64))]))
    # What lies behind a wall's plane (a recessed leaf) never connects to what stands in
    # front of it (a bench beside the door).
    behind = _behind_walls(unpack_keys(nodes) * voxel_m, structure)
    labels = np.empty(len(nodes), np.int64)
    labels[~behind] = _components(nodes[~behind]) if (~behind).any() else 0
    if behind.any():
        labels[behind] = _components(nodes[behind]) + len(nodes)
    comp = labels[np.searchsorted(nodes, objects.keys)]
    order = np.argsort(comp, kind="stable")
    uniq, starts, counts = np.unique(comp[order], return_index=True, return_counts=True)
    for lab, start, count in zip(uniq, starts, counts, strict=True):
        if count < config.min_voxels:
            continue
        part = objects.select(np.sort(order[start:start + count]))
        kind = _classify(part, structure, config)
        if kind is None:
            continue
        pieces = [part]
        if kind == "object":
            pieces = _split_at_top(part, nodes[labels == lab], structure.floor_z or 0.0, voxel_m, config)
        out.extend(Component(p, kind) for p in pieces)
    return out


def _split_at_top(part: SurfaceVoxels, nodes: np.ndarray, floor: float, voxel_m: float,
                  cfg: VolumeSegmenterConfig) -> list[SurfaceVoxels]:
    """Split the objects standing under or against a table top off it.

    The top is the largest horizontal patch at a table's height. Below it, between seat
    height and the top, the part falls apart into seeds: the table's legs or pedestal
    (thin, or inside the top's footprint and reaching up to it) and whatever else stands
    there (a chair tucked under the top or pushed against its edge: wide). Every other
    voxel joins the nearest seed on the floor plan (a chair's back and legs join its
    seat), the top's slab joins the table. A lone chair is never split: its back has no
    table top to be cut from, and its seat and legs are one seed.
    """
    from scipy.spatial import cKDTree

    horizontal = (np.abs(part.normals[:, 2]) > 0.85) & (part.points[:, 2] > floor + cfg.top_height_m[0]) \
        & (part.points[:, 2] < floor + cfg.top_height_m[1])
    if np.count_nonzero(horizontal) < 8:
        return [part]
    z = part.points[horizontal, 2]
    hist, edges = np.histogram(z, bins=np.arange(z.min(), z.max() + 0.04, 0.02))
    h = float(edges[int(np.argmax(np.convolve(hist, np.ones(3), "same")))] + 0.01)
    cell = 0.05
    # A top above the camera is seen from below and at its edges only, sparsely: its
    # cells are closed over gaps of up to 15 cm before its area is measured.
    footprint = _largest_region(part.points[horizontal & (np.abs(part.points[:, 2] - h) < 0.04), :2], cell,
                                cfg.min_top_area_m2, close=cfg.top_close_cells, min_width=cfg.top_min_width_cells)
    if footprint is None:
        return [part]
    pos = unpack_keys(nodes) * voxel_m
    inside = _in_cells(pos[:, :2], footprint, cell)
    # The slab reaches 10 cm past the observed footprint: the top's rim, seen edge-on.
    slab = _in_cells(pos[:, :2], _grown(footprint, 2), cell) & (np.abs(pos[:, 2] - h) <= 0.06)
    band = ~slab & (pos[:, 2] > floor + 0.25) & (pos[:, 2] < h - 0.08)
    if not band.any() or not slab.any():
        return [part]
    graph = _graph(nodes)
    slab_neighbours = np.zeros(len(nodes), bool)
    slab_neighbours[graph[np.flatnonzero(slab)].indices] = True
    band_idx = np.flatnonzero(band)
    band_labels = _components(nodes[band_idx])
    seed_of = np.full(len(nodes), -1)  # node -> seed (0: the table)
    own = 0
    for lab in np.unique(band_labels):
        idx = band_idx[band_labels == lab]
        p = pos[idx]
        wide = float(np.max(np.ptp(p[:, :2], axis=0))) >= cfg.min_split_width_m
        under_top = np.mean(inside[idx]) >= 0.85 and slab_neighbours[idx].any()
        if len(idx) >= 15 and wide and not under_top:
            own += 1
            seed_of[idx] = own
        else:
            seed_of[idx] = 0
    if own == 0:
        return [part]
    seeded = np.flatnonzero(seed_of >= 0)
    rest = np.flatnonzero((seed_of < 0) & ~slab)
    seed_of[slab] = 0
    if len(rest):
        dist, j = cKDTree(pos[seeded, :2]).query(pos[rest, :2], distance_upper_bound=0.4)
        ok = np.isfinite(dist)
        seed_of[rest[ok]] = seed_of[seeded[j[ok]]]
        seed_of[rest[~ok]] = 0
    voxel_seed = seed_of[np.searchsorted(nodes, part.keys)]
    pieces, table = [], voxel_seed == 0
    for k in range(1, own + 1):
        members = voxel_seed == k
        if np.count_nonzero(members) >= cfg.min_voxels and part.points[members, 2].min() <= floor + 0.15:
            pieces.append(part.select(members))
        else:
            table |= members
    if not pieces:
        return [part]
    return [part.select(table), *pieces] if np.count_nonzero(table) >= cfg.min_voxels else pieces


def _graph(nodes: np.ndarray, symmetric: bool = True):
    """The 26-neighbour adjacency (CSR) of sorted unique packed voxel keys; each link once
    (from the smaller key) unless ``symmetric``."""
    from scipy.sparse import coo_matrix

    n = len(nodes)
    rows, cols = [], []
    for off in _PACKED_OFFSETS:
        j = np.minimum(np.searchsorted(nodes, nodes + off), n - 1)
        hit = nodes[j] == nodes + off
        rows.append(np.flatnonzero(hit))
        cols.append(j[hit])
    r, c = np.concatenate(rows), np.concatenate(cols)
    if symmetric:
        r, c = np.concatenate([r, c]), np.concatenate([c, r])
    return coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(n, n)).tocsr()


def _largest_region(xy: np.ndarray, cell: float, min_area_m2: float, close: int = 0,
                    min_width: int = 0) -> set[tuple[int, int]] | None:
    """Cells (dilated by one) of the largest 8-connected region of points on a grid, after
    a morphological closing by ``close`` cells, or None if it is smaller than ``min_area_m2``
    or nowhere ``min_width`` cells wide (odd)."""
    from scipy import ndimage

    if len(xy) == 0:
        return None
    ij = np.floor(xy / cell).astype(np.int64)
    lo = ij.min(0) - 1 - close
    grid = np.zeros(tuple(ij.max(0) - lo + 2 + close), bool)
    grid[tuple((ij - lo).T)] = True
    if close:
        grid = ndimage.binary_closing(grid, structure=np.ones((3, 3), bool), iterations=close)
    labels, n = ndimage.label(grid, structure=np.ones((3, 3), bool))
    if n == 0:
        return None
    sizes = np.bincount(labels.ravel())[1:]
    best = int(np.argmax(sizes)) + 1
    if sizes[best - 1] * cell * cell < min_area_m2:
        return None
    if min_width and not ndimage.binary_erosion(labels == best, structure=np.ones((3, 3), bool),
                                                iterations=(min_width - 1) // 2).any():
        return None  # a strip (the top of a sofa's back and arms), not a plate
    region = ndimage.binary_dilation(labels == best, structure=np.ones((3, 3), bool))
    return {(int(i + lo[0]), int(j + lo[1])) for i, j in zip(*np.nonzero(region), strict=True)}


def _grown(cells: set[tuple[int, int]], n: int) -> set[tuple[int, int]]:
    """``cells`` and every cell within ``n`` cells of one (8-connected)."""
    return {(i + di, j + dj) for i, j in cells for di in range(-n, n + 1) for dj in range(-n, n + 1)}


def _in_cells(xy: np.ndarray, cells: set[tuple[int, int]], cell: float) -> np.ndarray:
    ij = np.floor(xy / cell).astype(np.int64)
    return np.fromiter(((int(i), int(j)) in cells for i, j in ij), bool, count=len(ij))


def _shell(object_points: np.ndarray, occupied: np.ndarray, structure: FusedStructure,
           radius_m: float) -> np.ndarray:
    """The occupied voxels that are not structure: above the floor, below the ceiling,
    off the wall planes, and, in the shell behind a wall's surface, only those within
    ``radius_m`` of object surface (a door leaf recessed in the wall)."""
    if len(occupied) == 0:
        return occupied
    cfg = structure.config
    h = structure.height(occupied)
    idx = np.flatnonzero((h > cfg.floor_margin_m) & (h < cfg.max_object_height_m))
    pts = occupied[idx]
    on_wall = np.zeros(len(idx), bool)
    behind = np.zeros(len(idx), bool)
    for w in structure.walls:
        d = w.distance(pts)
        near = np.flatnonzero((d < cfg.wall_band_m) & (d > -structure_depth_m))
        if len(near):
            near = near[w.in_segments(pts[near] @ w.tangent, margin=0.05)]
            wall = np.abs(d[near]) < cfg.wall_band_m
            on_wall[near[wall]] = True
            behind[near[~wall]] = True
    keep = ~on_wall  # a voxel on any wall's surface is the wall's, whatever other walls say
    cand = np.flatnonzero(behind & keep)
    if len(cand):
        # Object surface within the radius of a voxel behind a wall lies near that wall's
        # plane: only that surface is searched.
        near_wall = np.zeros(len(object_points), bool)
        for w in structure.walls:
            d = w.distance(object_points)
            near_wall |= (d > -structure_depth_m - radius_m) & (d < radius_m)
        linked = np.zeros(len(cand), bool)
        if near_wall.any():
            dist, _ = cKDTree(object_points[near_wall]).query(pts[cand], distance_upper_bound=radius_m)
            linked = np.isfinite(dist)
        keep[cand[~linked]] = False
    return pts[keep]


structure_depth_m = 0.25
"""How deep behind a wall's surface its TSDF shell (and the wall itself) reaches."""


def _behind_walls(points: np.ndarray, structure: FusedStructure) -> np.ndarray:
    """(N,) bool: points just behind a wall's plane (beyond its band, within its depth),
    along its seen extent."""
    out = np.zeros(len(points), bool)
    band = structure.config.wall_band_m
    for w in structure.walls:
        d = w.distance(points)
        near = (d <= -band) & (d > -structure_depth_m)
        if near.any():
            out[np.flatnonzero(near)[w.in_segments(points[near] @ w.tangent, margin=0.05)]] = True
    return out


def _components(nodes: np.ndarray) -> np.ndarray:
    """Labels of the 26-connected components of sorted unique packed voxel keys."""
    return connected_components(_graph(nodes, symmetric=False), directed=False)[1]


def _classify(part: SurfaceVoxels, structure: FusedStructure, cfg: VolumeSegmenterConfig) -> str | None:
    """``object``, ``door``, or None for structure (too wide, a column, or a flat part of a wall).

    Near a wall and facing the same way: a door-sized part in or behind the wall's plane
    is a door leaf (recessed, or in a frame); a thin one elsewhere on the wall is part of
    it (a strip, a picture, a window frame). Furniture against a wall stands in front of
    its plane and is deeper than a strip."""
    p = part.points
    lo, hi = p.min(0), p.max(0)
    ext = hi - lo
    if ext.max() < cfg.min_extent_m or max(ext[0], ext[1]) > cfg.max_extent_m:
        return None
    floor = structure.floor_z or 0.0
    if _column(p, floor, cfg):
        return None
    for wall in structure.walls:
        d = wall.distance(p)
        ad = np.abs(d)
        # Most parts stand far from most walls: all their points beyond the depth settle it.
        if ad.min() > cfg.door_depth_m or np.percentile(ad, 95) > cfg.door_depth_m or not _beside(wall, p):
            continue
        if np.mean(np.abs(part.normals @ wall.normal) > 0.8) < 0.5:
            continue  # not facing along the wall: furniture against it
        if np.median(d) <= cfg.door_max_offset_m and _door_sized(p, wall, floor, cfg):
            return "door"
        thickness = np.percentile(d, 95) - np.percentile(d, 5)
        if thickness <= cfg.thin_m and np.percentile(np.abs(d), 95) <= cfg.wall_attached_m:
            return None
    return "object"


def _column(points: np.ndarray, floor: float, cfg: VolumeSegmenterConfig) -> bool:
    """Whether the points stand tall and narrow: above ``column_height_m`` and within
    ``column_width_m`` along both principal axes of their footprint (2nd to 98th
    percentile). Nothing the mapper fits is shaped so: the tallest chairs stop near 1.2 m,
    and storage is deeper and wider."""
    top = points[:, 2].max()  # the 98th percentile is at most the top: most parts stop there
    if top - floor < cfg.column_height_m or np.percentile(points[:, 2], 98) - floor < cfg.column_height_m:
        return False
    xy = points[:, :2] - points[:, :2].mean(axis=0)
    _, axes = np.linalg.eigh(np.cov(xy.T))
    along = xy @ axes
    width = np.percentile(along, 98, axis=0) - np.percentile(along, 2, axis=0)
    return bool(width.max() < cfg.column_width_m)


def _door_sized(points: np.ndarray, wall: Wall, floor: float, cfg: VolumeSegmenterConfig) -> bool:
    u = points @ wall.tangent
    width = np.percentile(u, 98) - np.percentile(u, 2)
    top, bottom = np.percentile(points[:, 2], 98) - floor, np.percentile(points[:, 2], 2) - floor
    return bool(cfg.door_width_m[0] <= width <= cfg.door_width_m[1]
                and cfg.door_height_m[0] <= top <= cfg.door_height_m[1] and bottom <= cfg.door_max_bottom_m)


def _flush_doors(surface: SurfaceVoxels, wall_mask: np.ndarray, structure: FusedStructure,
                 cfg: VolumeSegmenterConfig) -> list[np.ndarray]:
    """Door leaves flush with a wall, told apart by their colour: door-sized regions of a
    wall's surface whose colour differs from the wall's. Returns their voxel keys."""
    from scipy import ndimage

    out: list[np.ndarray] = []
    floor = structure.floor_z or 0.0
    cell = 0.05
    for w in structure.walls:
        d = w.distance(surface.points)
        on = wall_mask & (np.abs(d) < structure.config.wall_band_m)
        if np.count_nonzero(on) < 200:
            continue
        idx = np.flatnonzero(on)
        on[idx[~w.in_segments(surface.points[idx] @ w.tangent, margin=0.05)]] = False
        idx = np.flatnonzero(on)
        if len(idx) < 200:
            continue
        rgb = surface.colors[idx].astype(np.float64)
        uz = np.stack([surface.points[idx] @ w.tangent, surface.points[idx, 2] - floor], 1)
        ij = np.floor(uz / cell).astype(np.int64)
        ij -= ij.min(0)
        shape = tuple(ij.max(0) + 1)
        flat = np.ravel_multi_index(ij.T, shape)
        counts = np.bincount(flat, minlength=int(np.prod(shape)))
        mean = np.stack([np.bincount(flat, rgb[:, c], minlength=counts.size) for c in range(3)], 1)
        occupied = counts > 0
        mean[occupied] /= counts[occupied, None]
        # The wall's colour: the median over its cells, away from the floor (skirting).
        body = occupied & (np.unravel_index(np.arange(counts.size), shape)[1] * cell > 0.3)
        if np.count_nonzero(body) < 50:
            continue
        ref = np.median(mean[body], axis=0)
        odd = occupied & (np.linalg.norm(mean - ref, axis=1) > cfg.door_colour_distance)
        labels, n = ndimage.label(odd.reshape(shape), structure=np.ones((3, 3), bool))
        sizes = np.bincount(labels.ravel(), minlength=n + 1)
        cell_label = labels.ravel()[flat]  # each voxel's region
        for lab in range(1, n + 1):
            if sizes[lab] * cell * cell < 0.3:  # under a third of a door's area
                continue
            members = idx[cell_label == lab]  # surface voxels are unique: their keys select them
            if _door_sized(surface.points[members], w, floor, cfg):
                out.append(surface.keys[members])
    return out


def _beside(wall: Wall, points: np.ndarray) -> bool:
    """Whether points lie along the wall's seen extent (its segments or the openings between)."""
    u = points @ wall.tangent
    a, b = wall.u_range
    return bool(np.median(u) > a - 0.5 and np.median(u) < b + 0.5)


def coarse_keys(points: np.ndarray, voxel_m: float = 0.1) -> np.ndarray:
    """Sorted unique packed keys of the coarse voxels holding ``points``."""
    return np.unique(pack_keys(voxel_keys(points, voxel_m)))
