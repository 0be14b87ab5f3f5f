"""The room's structure: floor polygons, wall segments and doorways, for ``map.json`` and ``map.usda``.

``build_structure`` turns what the mapper knows about the building (the floor height,
its wall planes, the floor grid of observed floor and obstacles, the door objects of
the map) into a JSON-able dict, ``map.json["structure"]`` (``docs/formats.md``):

- **floor**: polygons of the observed floor and free space (the floor grid's cells,
  small gaps closed, components under ``min_floor_area_m2`` dropped);
- **walls**: one segment per wall plane, cut where a doorway opens; a plane whose
  extent lies mostly inside a mapped object (a cabinet front) is not a wall;
- **doorways**: gaps in a wall where the grid saw no obstacle on the wall line and
  observed floor on both sides of it (``kind: "opening"``), and the map's door
  objects (``kind: "door"``), each with the wall it sits in.

``add_structure_to_stage`` writes the same structure into a ``Usd.Stage`` as meshes
with UsdPhysics colliders (static: no rigid body), so a simulator sees the room.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

STRUCTURE_SCHEMA = "assetmap.structure/1"

__all__ = [
    "STRUCTURE_SCHEMA",
    "StructureExportConfig",
    "add_structure_to_stage",
    "build_structure",
    "floor_polygons",
    "wall_segments",
]


@dataclass
class StructureExportConfig:
    """How the room's structure is read from walls, the floor grid and the map."""

    wall_thickness_m: float = 0.10
    """Thickness given to wall segments (one side of a wall is all a robot sees), metres."""
    min_wall_length_m: float = 0.3
    """Wall pieces shorter than this (between doorways) are dropped, metres."""
    object_overlap_max: float = 0.5
    """A wall plane with more than this share of its length inside a mapped object's footprint is that object, not a wall."""
    wall_band_m: float = 0.12
    """Obstacle cells within this distance of a wall line are the wall seen there, metres."""
    doorway_min_width_m: float = 0.6
    """Narrowest gap in a wall that is a doorway, metres."""
    doorway_max_width_m: float = 2.5
    """Widest gap in a wall that is a doorway (wider: the wall plane ended), metres."""
    doorway_through_m: float = 0.3
    weak_wall_observations: int = 2
    """Wall planes seen this many times or fewer must run along the room's axes ..."""
    axes_tolerance_deg: float = 10.0
    """... within this angle (the axes: the well-observed walls' dominant direction, modulo 90 deg)."""
    min_wall_evidence: float = 0.5
    """A wall piece needs obstacle evidence on this share of the line the grid observed (the rest: floor through it)."""
    """Observed floor must continue this far on both sides of a doorway, metres."""
    door_wall_distance_m: float = 0.3
    """A door object within this distance of a wall line sits in that wall, metres."""
    min_floor_area_m2: float = 0.5
    """Floor components smaller than this are dropped, square metres."""
    close_cells: int = 2
    """Gaps of up to this many cells in the observed floor are closed before polygons are traced."""
    min_grid_frames: int = 2
    """Obstacle evidence needs this many frames (FloorGrid.occupied)."""


def _wall_frame(w: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, float, tuple[float, float], tuple[float, float]]:
    n = np.asarray(w["normal"], dtype=np.float64)[:2]
    norm = float(np.linalg.norm(n))
    if not norm > 0 or not np.all(np.isfinite(n)):
        raise ValueError(f"wall plane with a degenerate normal {w['normal']}")
    n = n / norm
    t = np.array([-n[1], n[0]])
    u0, u1 = (float(v) for v in w["u_range"])
    z0, z1 = (float(v) for v in w.get("z_range", (0.0, 2.5)))
    return n, t, float(w["offset"]) / norm, (min(u0, u1), max(u0, u1)), (z0, z1)


def _footprint_hits(points_xy: np.ndarray, objects: Sequence[Any], pad_m: float) -> np.ndarray:
    """(N,) int: id of a mapped object whose (padded) footprint holds each point, -1 for none."""
    hit = np.full(len(points_xy), -1, dtype=np.int64)
    for obj in objects:
        box = obj.box
        R = np.asarray(box.R_world_box)[:2, :2]
        local = (points_xy - np.asarray(box.center)[:2]) @ R
        half = np.asarray(box.size)[:2] / 2 + pad_m
        inside = (np.abs(local[:, 0]) <= half[0]) & (np.abs(local[:, 1]) <= half[1]) & (hit < 0)
        hit[inside] = int(obj.object_id)
    return hit


def _duplicate_of(k: int, walls: Sequence[dict[str, Any]], angle_deg: float = 10.0, distance_m: float = 0.15) -> int | None:
    """Index of a better-observed wall plane that wall ``k`` repeats (parallel, close, overlapping), or None."""
    n, t, off, (u0, u1), _ = _wall_frame(walls[k])
    mid = n * off + t * (u0 + u1) / 2
    obs = int(walls[k].get("n_observations", 1))
    for j, w in enumerate(walls):
        if j == k:
            continue
        nj, tj, offj, (v0, v1), _ = _wall_frame(w)
        if abs(float(n @ nj)) < math.cos(math.radians(angle_deg)):
            continue
        if abs(float(mid @ nj) - offj) > distance_m:
            continue
        # Overlap along the other wall's tangent.
        a0, a1 = sorted(float((n * off + t * u) @ tj) for u in (u0, u1))
        overlap = min(a1, v1) - max(a0, v0)
        if overlap < 0.5 * min(a1 - a0, v1 - v0):
            continue
        obs_j = int(w.get("n_observations", 1))
        if (obs_j, v1 - v0, -j) > (obs, u1 - u0, -k):
            return j
    return None


def _room_axes(walls: Sequence[dict[str, Any]], weak: int) -> float | None:
    """The room's dominant wall direction modulo 90 deg (radians), from the well-observed walls
    weighted by length; None when there are none."""
    acc = 0j
    for w in walls:
        if int(w.get("n_observations", 1)) <= weak:
            continue
        n, _, _, (u0, u1), _ = _wall_frame(w)
        acc += (u1 - u0) * np.exp(4j * math.atan2(n[1], n[0]))
    return None if abs(acc) < 1e-9 else float(np.angle(acc) / 4)


def _off_axes_deg(n: np.ndarray, axes: float | None) -> float:
    """Angle (degrees, 0-45) between a wall normal and the nearest room axis."""
    if axes is None:
        return 0.0
    d = (math.atan2(n[1], n[0]) - axes) % (math.pi / 2)
    return math.degrees(min(d, math.pi / 2 - d))


def _sample(grid: Any, mask: np.ndarray, points_xy: np.ndarray) -> np.ndarray:
    """(N,) values of a (nx, ny) bool grid mask at world points (False outside)."""
    ij, inside = grid.cell_of(points_xy)
    out = np.zeros(len(points_xy), dtype=bool)
    out[inside] = mask[ij[inside, 0], ij[inside, 1]]
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index runs of True in a 1D bool array."""
    if not len(mask):
        return []
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def wall_segments(
    floor_z: float,
    walls: Sequence[dict[str, Any]],
    grid: Any | None = None,
    objects: Sequence[Any] = (),
    config: StructureExportConfig | None = None,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[dict[str, Any]]]:
    """Wall segments and the openings in them.

    Args:
        floor_z: world floor height, metres.
        walls: the mapper's wall planes (``map.json`` ``metadata.walls``).
        grid: a :class:`assetmap.fusion.floor_grid.FloorGrid`, or None (then walls are
            whole planes and no openings are found).
        objects: the map's objects (:class:`assetmap.types.MapObject`).
        config: thresholds.

    Returns:
        (walls, openings, dropped): segment dicts, opening dicts (doorways without a
        door object), and the wall planes that were not kept, with the reason.
    """
    cfg = config or StructureExportConfig()
    out: list[dict[str, Any]] = []
    openings: list[dict[str, Any]] = []
    dropped: list[dict[str, Any]] = []
    if grid is not None and grid.shape[0] > 0:
        occ = grid.occupied(cfg.min_grid_frames)
        seen_free = grid.observed_free(cfg.min_grid_frames)
    axes = _room_axes(walls, cfg.weak_wall_observations)
    for k, w in enumerate(walls):
        n, t, offset, (u0, u1), (z0, z1) = _wall_frame(w)
        height = max(z1 - floor_z, 0.0)
        step = grid.cell_m if grid is not None else 0.05
        us = np.arange(u0, u1 + 1e-9, step)
        if len(us) < 2:
            dropped.append({"source_wall": k, "reason": f"shorter than {step} m"})
            continue
        line = n * offset + us[:, None] * t
        dup = _duplicate_of(k, walls)
        if dup is not None:
            dropped.append({"source_wall": k, "reason": f"duplicate of wall plane {dup}"})
            continue
        off_axes = _off_axes_deg(n, axes)
        if int(w.get("n_observations", 1)) <= cfg.weak_wall_observations and off_axes > cfg.axes_tolerance_deg:
            dropped.append({"source_wall": k, "reason": f"seen {int(w.get('n_observations', 1))} times and "
                            f"{off_axes:.0f} deg off the room's axes"})
            continue
        owner = _footprint_hits(line, objects, 0.02)
        if np.any(owner >= 0):
            ids, counts = np.unique(owner[owner >= 0], return_counts=True)
            share = float(counts.max()) / len(us)
            if share > cfg.object_overlap_max:
                dropped.append({"source_wall": k, "reason": f"{share:.0%} of it lies in object {int(ids[np.argmax(counts)])}"})
                continue
        # Along the wall line: obstacle evidence (E), floor running through (F), or unknown.
        cut = np.zeros(len(us), dtype=bool)
        E = np.zeros(len(us), dtype=bool)
        F = np.zeros(len(us), dtype=bool)
        if grid is not None and grid.shape[0] > 0:
            for b in np.arange(-cfg.wall_band_m, cfg.wall_band_m + 1e-9, grid.cell_m * 0.5):
                ij, inside = grid.cell_of(line + b * n)
                E[inside] |= occ[ij[inside, 0], ij[inside, 1]]
            F = ~E & _sample(grid, seen_free, line)
            through = (F & _sample(grid, seen_free, line - cfg.doorway_through_m * n)
                       & _sample(grid, seen_free, line + cfg.doorway_through_m * n))
            for a, b in _runs(F):
                width = (b - a) * step
                if width < cfg.doorway_min_width_m:
                    continue  # a short gap in the evidence: still wall
                cut[a:b] = True  # floor continues through the plane here: no wall
                bounded = 0 < a and b < len(us) and E[:a].any() and E[b:].any()
                if bounded and width <= cfg.doorway_max_width_m and through[a:b].mean() >= 0.8:
                    c = n * offset + t * float(us[a:b].mean())
                    openings.append({"center": c, "width_m": width, "source_wall": k, "normal": n})
        pieces = []
        for a, b in _runs(~cut):
            if (b - a) * step < cfg.min_wall_length_m:
                continue
            seen = int(E[a:b].sum() + F[a:b].sum())
            if seen and E[a:b].sum() < cfg.min_wall_evidence * seen:
                continue  # the grid saw floor, not wall, along most of this piece
            pieces.append((a, b))
        if not pieces:
            dropped.append({"source_wall": k, "reason": "the floor grid sees free floor along it, not a wall"
                            if grid is not None else "no piece longer than min_wall_length_m"})
            continue
        for a, b in pieces:
            # Sample i stands for [us[i] - step / 2, us[i] + step / 2]; the plane's ends stay.
            ua = u0 if a == 0 else float(us[a]) - step / 2
            ub = u1 if b == len(us) else float(us[b - 1]) + step / 2
            out.append({
                "id": len(out), "start": n * offset + t * ua, "end": n * offset + t * ub,
                "height_m": height, "thickness_m": cfg.wall_thickness_m, "normal": n, "source_wall": k,
            })
    # Openings refer to the segments around them by their plane.
    return out, openings, dropped


def floor_polygons(grid: Any, config: StructureExportConfig | None = None) -> list[Any]:
    """Shapely polygons of the observed floor and free space of a floor grid (world xy)."""
    from scipy import ndimage
    from shapely import box as shapely_box
    from shapely import unary_union

    cfg = config or StructureExportConfig()
    if grid.shape[0] == 0:
        return []
    mask = grid.observed_free(cfg.min_grid_frames)
    occ = grid.occupied(cfg.min_grid_frames)
    if cfg.close_cells > 0:
        closed = ndimage.binary_closing(mask, structure=np.ones((3, 3), bool), iterations=cfg.close_cells)
        mask = (mask | closed) & ~occ
    labels, n = ndimage.label(mask, structure=np.ones((3, 3), bool))
    if n == 0:
        return []
    c = grid.cell_m
    areas = np.bincount(labels.ravel())[1:] * c * c
    keep = np.flatnonzero(areas >= cfg.min_floor_area_m2) + 1
    mask = np.isin(labels, keep)
    x0, y0 = grid.origin_xy
    boxes = []
    for i in range(mask.shape[0]):
        for a, b in _runs(mask[i]):
            boxes.append(shapely_box(x0 + i * c, y0 + a * c, x0 + (i + 1) * c, y0 + b * c))
    if not boxes:
        return []
    merged = unary_union(boxes).simplify(c * 0.5)
    polys = [g for g in getattr(merged, "geoms", [merged]) if g.geom_type == "Polygon" and g.area >= cfg.min_floor_area_m2]
    return sorted(polys, key=lambda p: -p.area)


def _r(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return [round(float(x), 3) for x in v.tolist()]
    if isinstance(v, (float, np.floating)):
        return round(float(v), 3)
    return v


def build_structure(
    floor_z: float,
    walls: Sequence[dict[str, Any]],
    grid: Any | None = None,
    objects: Sequence[Any] = (),
    config: StructureExportConfig | None = None,
) -> dict[str, Any]:
    """The room's structure as a JSON-able dict (``map.json["structure"]``, ``docs/formats.md``).

    Args:
        floor_z: world floor height, metres (``metadata.floor_z``).
        walls: the mapper's wall planes (``metadata.walls``: normal, offset, u_range, z_range).
        grid: the run's :class:`assetmap.fusion.floor_grid.FloorGrid`, or None: no floor
            polygons, whole walls, doorways only from door objects.
        objects: the map's :class:`assetmap.types.MapObject` list (footprints, doors).
        config: thresholds.
    """
    cfg = config or StructureExportConfig()
    if floor_z is None or not math.isfinite(float(floor_z)):
        raise ValueError(f"build_structure: floor_z must be a finite height, got {floor_z}")
    floor_z = float(floor_z)
    segs, openings, dropped = wall_segments(floor_z, walls, grid, objects, cfg)
    floors = floor_polygons(grid, cfg) if grid is not None else []

    def nearest_wall(c: np.ndarray, source: int | None = None) -> int | None:
        best, best_d = None, cfg.door_wall_distance_m
        for s in segs:
            if source is not None and s["source_wall"] != source:
                continue
            a, b = s["start"], s["end"]
            ab = b - a
            f = float(np.clip((c - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0))
            d = float(np.linalg.norm(a + f * ab - c))
            if source is not None:
                # An opening sits between two pieces of its own wall: distance along the line.
                d = abs(float((c - a) @ s["normal"]))
            if d <= best_d:
                best, best_d = s["id"], d
        return best

    doorways: list[dict[str, Any]] = []
    for o in openings:
        doorways.append({"id": len(doorways), "kind": "opening", "center": _r(o["center"]),
                         "width_m": _r(o["width_m"]), "wall_id": nearest_wall(o["center"], o["source_wall"]),
                         "object_id": None})
    for obj in objects:
        if obj.category != "door":
            continue
        c = np.asarray(obj.box.center)[:2]
        width = float(max(obj.box.size[0], obj.box.size[1]))
        # A door standing in an opening the grid found is that doorway.
        same = [d for d in doorways if d["kind"] == "opening"
                and np.linalg.norm(np.asarray(d["center"]) - c) <= max(0.5, width / 2)]
        if same:
            same[0].update(kind="door", object_id=int(obj.object_id), width_m=_r(width))
            continue
        doorways.append({"id": len(doorways), "kind": "door", "center": _r(c), "width_m": _r(width),
                         "wall_id": nearest_wall(c), "object_id": int(obj.object_id)})
    walls_out = [{"id": s["id"], "start": _r(s["start"]), "end": _r(s["end"]), "height_m": _r(s["height_m"]),
                  "thickness_m": _r(s["thickness_m"]), "normal": _r(s["normal"]), "source_wall": s["source_wall"]}
                 for s in segs]
    floor_out = [{"exterior": [_r(np.asarray(p)) for p in np.asarray(poly.exterior.coords)[:-1]],
                  "holes": [[_r(np.asarray(p)) for p in np.asarray(h.coords)[:-1]] for h in poly.interiors],
                  "area_m2": round(float(poly.area), 2)} for poly in floors]
    return {
        "schema": STRUCTURE_SCHEMA,
        "frame": "world",
        "units": "m",
        "floor_z": round(floor_z, 4),
        "floor": floor_out,
        "floor_area_m2": round(float(sum(p.area for p in floors)), 2),
        "walls": walls_out,
        "doorways": doorways,
        "dropped_walls": dropped,
    }


def _polygon_mesh(exterior: Sequence[Sequence[float]], holes: Sequence[Sequence[Sequence[float]]], z: float):
    import trimesh
    from shapely.geometry import Polygon

    poly = Polygon(exterior, holes)
    if not poly.is_valid:
        poly = poly.buffer(0)
    parts = [g for g in getattr(poly, "geoms", [poly]) if g.geom_type == "Polygon" and g.area > 0]
    verts, faces, off = [], [], 0
    for g in parts:
        v2, f = trimesh.creation.triangulate_polygon(g, engine="earcut")
        verts.append(np.c_[v2, np.full(len(v2), z)])
        faces.append(f + off)
        off += len(v2)
    if not verts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    v, f = np.vstack(verts), np.vstack(faces)
    # Faces up (+z): earcut's winding follows the ring; flip any that point down.
    e1, e2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    down = (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]) < 0
    f[down] = f[down][:, ::-1]
    return v, f


def _wall_box(wall: dict[str, Any], floor_z: float) -> tuple[np.ndarray, np.ndarray]:
    """(8, 3) vertices and (12, 3) outward triangles of a wall segment's box."""
    a, b = np.asarray(wall["start"], float), np.asarray(wall["end"], float)
    n = np.asarray(wall["normal"], float)
    h = max(float(wall["height_m"]), 0.01)
    t = max(float(wall["thickness_m"]), 0.005) / 2
    quad = [a - n * t, b - n * t, b + n * t, a + n * t]
    v = np.array([[*p, floor_z] for p in quad] + [[*p, floor_z + h] for p in quad])
    f = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                  [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])
    centre = v.mean(axis=0)
    tri = v[f]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.einsum("ij,ij->i", normal, tri.mean(axis=1) - centre) < 0
    f[inward] = f[inward][:, ::-1]
    return v, f


def add_structure_to_stage(stage: Any, structure: dict[str, Any], root: str = "/World") -> list[str]:
    """Add the structure to a USD stage as static collider meshes; the prim paths written.

    Layout under ``<root>/Structure``: ``floor_<k>`` (Mesh of a floor polygon at
    floor_z, faces up), ``wall_<id>`` (Mesh of the wall's box), both with
    ``UsdPhysics.CollisionAPI`` and ``MeshCollisionAPI`` (approximation ``none``:
    the triangle mesh itself, static) and a ``LabelsAPI:class`` label (``floor`` /
    ``wall``); ``doorway_<id>`` (Xform with ``assetmap:*`` attributes, no collider).
    """
    from pxr import Gf, Sdf, UsdGeom, UsdPhysics, UsdSemantics, Vt

    if structure.get("schema") != STRUCTURE_SCHEMA:
        raise ValueError(f"add_structure_to_stage: expected schema {STRUCTURE_SCHEMA!r}, got {structure.get('schema')!r}")
    floor_z = float(structure["floor_z"])
    base = UsdGeom.Xform.Define(stage, f"{root}/Structure")
    base.GetPrim().SetCustomDataByKey("assetmap:schema", STRUCTURE_SCHEMA)
    written: list[str] = []

    def mesh(path: str, v: np.ndarray, f: np.ndarray, label: str) -> Any:
        geom = UsdGeom.Mesh.Define(stage, path)
        geom.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(v, np.float32)))
        geom.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(f), 3, np.int32)))
        geom.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(f, np.int32).reshape(-1)))
        geom.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        geom.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([v.min(0), v.max(0)]).astype(np.float32)))
        prim = geom.GetPrim()
        UsdPhysics.CollisionAPI.Apply(prim).CreateCollisionEnabledAttr(True)
        UsdPhysics.MeshCollisionAPI.Apply(prim).CreateApproximationAttr("none")
        UsdSemantics.LabelsAPI.Apply(prim, "class").CreateLabelsAttr([label])
        prim.CreateAttribute("assetmap:kind", Sdf.ValueTypeNames.String, custom=True).Set(label)
        written.append(path)
        return prim

    for k, fl in enumerate(structure.get("floor", [])):
        v, f = _polygon_mesh(fl["exterior"], fl.get("holes", []), floor_z)
        if len(f):
            prim = mesh(f"{root}/Structure/floor_{k}", v, f, "floor")
            prim.CreateAttribute("assetmap:areaM2", Sdf.ValueTypeNames.Double, custom=True).Set(float(fl["area_m2"]))
    for w in structure.get("walls", []):
        v, f = _wall_box(w, floor_z)
        prim = mesh(f"{root}/Structure/wall_{int(w['id'])}", v, f, "wall")
        prim.CreateAttribute("assetmap:wallId", Sdf.ValueTypeNames.Int, custom=True).Set(int(w["id"]))
        prim.CreateAttribute("assetmap:heightM", Sdf.ValueTypeNames.Double, custom=True).Set(float(w["height_m"]))
        prim.CreateAttribute("assetmap:thicknessM", Sdf.ValueTypeNames.Double, custom=True).Set(float(w["thickness_m"]))
    for d in structure.get("doorways", []):
        path = f"{root}/Structure/doorway_{int(d['id'])}"
        xf = UsdGeom.Xform.Define(stage, path)
        cx, cy = (float(v) for v in d["center"])
        xf.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(cx, cy, floor_z))
        prim = xf.GetPrim()
        prim.CreateAttribute("assetmap:kind", Sdf.ValueTypeNames.String, custom=True).Set(f"doorway:{d['kind']}")
        prim.CreateAttribute("assetmap:widthM", Sdf.ValueTypeNames.Double, custom=True).Set(float(d["width_m"]))
        prim.CreateAttribute("assetmap:wallId", Sdf.ValueTypeNames.Int, custom=True).Set(
            -1 if d.get("wall_id") is None else int(d["wall_id"]))
        prim.CreateAttribute("assetmap:objectId", Sdf.ValueTypeNames.Int, custom=True).Set(
            -1 if d.get("object_id") is None else int(d["object_id"]))
        written.append(path)
    log.info("structure: %d floor polygons, %d walls, %d doorways", len(structure.get("floor", [])),
             len(structure.get("walls", [])), len(structure.get("doorways", [])))
    return written
