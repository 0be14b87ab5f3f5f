"""Scene layouts: the seed paper's three scene types, deterministic from a seed.

A scene is a rectilinear floor plan (a union of rectangles) with walls of some
thickness around it, door openings holding door assets flush with the wall, windows
with glass panes, a floor and a ceiling, and furniture from the procedural library
(some of it unseen variants) plus clutter, placed without overlap (2D footprint test),
against walls or in clusters (chairs tucked at desks and around tables, facing them).

Generators: ``small_office`` (about 4 x 5 m), ``hallway`` (a 3 m wide corridor of
30-40 m with seating bays and 14 doors) and ``lounge`` (an open room of about
10 x 12 m with clusters of seats, 2 doors and windows).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import trimesh
from shapely.geometry import Polygon
from shapely.geometry import box as shapely_box
from shapely.geometry.polygon import orient
from shapely.ops import unary_union

from assetmap.geometry.boxes import OrientedBox
from assetmap.geometry.se3 import rot_z, transform_points, yaw_transform
from assetmap.synth.render import CLASS_IDS, RenderMesh
from assetmap.synth.splits import IN_LIBRARY, UNSEEN

log = logging.getLogger(__name__)

SCENE_KINDS = IN_LIBRARY
EVAL_CATEGORIES = ("chair", "table", "door")


@dataclass
class SceneConfig:
    """How a synthetic scene is generated."""

    variant_fraction: float = 0.3
    """Fraction of furniture that are unseen variants of library assets (not in the library)."""
    variant_strength: float = 0.15
    """How far variants depart from their library asset (relative size change)."""
    library_seed: int = 0
    """Seed of the asset library the scene draws from (match the mapper's library)."""
    clutter: bool = True
    """Add clutter (plants, bins, boxes) that belongs to no class."""
    wall_height_m: float = 2.7
    """Height of walls and ceiling, metres."""
    wall_thickness_m: float = 0.14
    """Wall thickness, metres."""
    ceiling: bool = True
    """Add a ceiling (with light panels)."""
    min_gap_m: float = 0.06
    """Smallest gap between two object footprints, metres."""


@dataclass
class PlacedObject:
    """An object of the scene.

    Attributes:
        id: instance id (>= 1), as in the instance masks.
        category: canonical category (chair, table, door, storage, monitor, other, clutter).
        label: fine label ("office chair").
        family: procedural family.
        asset_id: library asset, or None for an unseen variant or clutter.
        params: generator parameters (reproduce the mesh with ``generate(family, params)``).
        T_world_object: (4, 4) object-to-world pose (yaw only).
        box: oriented box of the placed mesh, world frame.
        is_variant_of: library asset this object is a variant of, or None.
        mesh: the mesh in the object frame (per-face colours).
        glass: (F,) bool glass faces of the mesh.
        source: where the model comes from, for scenes that say (``"heldout:<family>"``,
            ``"cad:<source>/<name>"``, ``"clutter:<kind>"``); None in the built-in scenes.
    """

    id: int
    category: str
    label: str
    family: str
    asset_id: str | None
    params: dict[str, Any]
    T_world_object: np.ndarray
    box: OrientedBox
    is_variant_of: str | None
    mesh: trimesh.Trimesh = field(repr=False)
    glass: np.ndarray = field(repr=False)
    source: str | None = None

    @property
    def footprint(self) -> Polygon:
        return _box_footprint(self.box)

    def mesh_world(self) -> trimesh.Trimesh:
        m = self.mesh.copy()
        m.apply_transform(self.T_world_object)
        return m

    def render_mesh(self) -> RenderMesh:
        return RenderMesh(
            vertices=transform_points(self.T_world_object, np.asarray(self.mesh.vertices)),
            faces=np.asarray(self.mesh.faces),
            face_colors=np.asarray(self.mesh.visual.face_colors)[:, :3],
            glass=self.glass,
            instance_id=self.id,
            class_id=CLASS_IDS.get(self.category, CLASS_IDS["other"]),
            name=f"object_{self.id}",
        )

    def to_gt_dict(self) -> dict[str, Any]:
        """The object's entry of ``gt/objects.json``."""
        params = {k: v for k, v in self.params.items() if k != "glass_faces"}
        extra = {} if self.source is None else {"source": self.source}
        return {
            "id": self.id,
            "category": self.category,
            "label": self.label,
            "family": self.family,
            "asset_id": self.asset_id,
            "variant_of": self.is_variant_of,
            "params": params,
            "T_world_object": np.asarray(self.T_world_object).tolist(),
            "box": self.box.to_dict(),
            **extra,
        }


@dataclass
class StructurePart:
    """A piece of the building (walls, floor, ceiling, glass, rooms behind doors).

    Attributes:
        name: ``walls``, ``floor``, ``ceiling``, ``window_glass`` ...
        mesh: world-frame mesh with per-face colours.
        glass: (F,) bool glass faces.
    """

    name: str
    mesh: trimesh.Trimesh = field(repr=False)
    glass: np.ndarray = field(repr=False)

    def render_mesh(self) -> RenderMesh:
        return RenderMesh(
            vertices=np.asarray(self.mesh.vertices),
            faces=np.asarray(self.mesh.faces),
            face_colors=np.asarray(self.mesh.visual.face_colors)[:, :3],
            glass=self.glass,
            instance_id=0,
            class_id=CLASS_IDS["structure"],
            name=self.name,
        )


@dataclass
class WallOpening:
    """A door or window hole in a wall (for the preview and the trajectory).

    Attributes:
        kind: ``"door"`` or ``"window"``.
        center: (2,) world xy of the opening's centre on the wall's inner face.
        normal: (2,) unit vector into the room.
        width: metres along the wall.
    """

    kind: str
    center: np.ndarray
    normal: np.ndarray
    width: float


@dataclass
class Scene:
    """A generated scene: placed objects and the building around them.

    Attributes:
        name: scene kind.
        seed: the generator seed.
        floorplan: walkable interior polygon (world xy, metres).
        objects: the placed objects (ids 1..N).
        structure: the building parts.
        openings: doors and windows in the walls.
        wall_height_m: height of walls and ceiling.
        metadata: counts and configuration.
    """

    name: str
    seed: int
    floorplan: Polygon
    objects: list[PlacedObject]
    structure: list[StructurePart]
    openings: list[WallOpening]
    wall_height_m: float
    metadata: dict[str, Any] = field(default_factory=dict)

    def render_meshes(self) -> list[RenderMesh]:
        return [s.render_mesh() for s in self.structure] + [o.render_mesh() for o in self.objects]

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for o in self.objects:
            out[o.category] = out.get(o.category, 0) + 1
        return dict(sorted(out.items()))

    def obstacle_footprints(self) -> list[Polygon]:
        """Footprints of every object (the robot must keep clear of them)."""
        return [o.footprint for o in self.objects]

    def gt_objects(self) -> list[dict[str, Any]]:
        return [o.to_gt_dict() for o in self.objects]

    def to_trimesh(self) -> trimesh.Trimesh:
        """The whole scene as one world-frame mesh (per-face colours)."""
        parts = [s.mesh for s in self.structure] + [o.mesh_world() for o in self.objects]
        return trimesh.util.concatenate(parts)


# --------------------------------------------------------------------------- assets


@dataclass
class _Pick:
    family: str
    category: str
    label: str
    asset_id: str | None
    variant_of: str | None
    params: dict[str, Any]
    mesh: trimesh.Trimesh
    glass: np.ndarray
    source: str | None = None

    @property
    def extents(self) -> np.ndarray:
        return self.mesh.bounds[1] - self.mesh.bounds[0]

    @property
    def local_center(self) -> np.ndarray:
        return self.mesh.bounds.mean(axis=0)


class _AssetSource:
    """Library assets and unseen variants of them, picked by family."""

    def __init__(self, config: SceneConfig, rng: np.random.Generator) -> None:
        from assetmap.assets import procedural

        self._proc = procedural
        self.config = config
        self.rng = rng
        self._by_family: dict[str, list[tuple[str, dict]]] = {}
        for asset_id, family, params in procedural.library_specs(config.library_seed):
            self._by_family.setdefault(family, []).append((asset_id, params))
        self._cache: dict[str, Any] = {}

    def families(self) -> set[str]:
        return set(self._by_family)

    def pick(self, family: str, asset_id: str | None = None, variant: bool | None = None) -> _Pick:
        """An asset of ``family``: a library one, or (with ``variant_fraction``) a variant."""
        entries = self._by_family[family]
        if asset_id is None:
            asset_id, params = entries[int(self.rng.integers(len(entries)))]
        else:
            params = dict(entries)[asset_id]
        if variant is None:
            variant = bool(self.rng.random() < self.config.variant_fraction)
        if variant:
            vparams = self._proc.sample_variant(family, params, self.rng, self.config.variant_strength)
            asset = self._proc.generate(family, vparams)
            return self._wrap(asset, None, asset_id)
        if asset_id not in self._cache:
            self._cache[asset_id] = self._proc.generate(family, params)
        return self._wrap(self._cache[asset_id], asset_id, None)

    def clutter(self, kind: str) -> _Pick:
        return self._wrap(self._proc.generate_clutter(kind, self.rng), None, None)

    @staticmethod
    def _wrap(asset: Any, asset_id: str | None, variant_of: str | None) -> _Pick:
        return _Pick(
            family=asset.family, category=asset.category, label=asset.label, asset_id=asset_id,
            variant_of=variant_of, params=dict(asset.params), mesh=asset.mesh, glass=asset.glass,
        )


# --------------------------------------------------------------------------- layout


def _box_footprint(box: OrientedBox) -> Polygon:
    return Polygon(box.corners()[:4, :2])


@dataclass(eq=False)
class _Edge:
    """A straight wall piece of the floor plan's boundary (interior on the left)."""

    p0: np.ndarray
    p1: np.ndarray

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.p1 - self.p0))

    @property
    def direction(self) -> np.ndarray:
        return (self.p1 - self.p0) / self.length

    @property
    def normal(self) -> np.ndarray:
        """Unit normal into the room."""
        d = self.direction
        return np.array([-d[1], d[0]])

    @property
    def yaw_in(self) -> float:
        """Yaw of an object whose front faces into the room."""
        n = self.normal
        return float(math.atan2(n[1], n[0]))

    def point(self, s: float) -> np.ndarray:
        return self.p0 + self.direction * s


class _Layout:
    """Objects placed on a floor plan, with footprint collision tests."""

    def __init__(self, floorplan: Polygon, config: SceneConfig, assets: _AssetSource, rng: np.random.Generator):
        self.floorplan = orient(floorplan, 1.0)
        self.inner = self.floorplan.buffer(-0.02, join_style="mitre")
        self.config = config
        self.assets = assets
        self.rng = rng
        self.objects: list[PlacedObject] = []
        self.keepouts: list[Polygon] = []
        self.openings: list[tuple[_Edge, float, float, str, PlacedObject | None]] = []  # edge, s0, s1, kind
        self.windows: list[tuple[_Edge, float, float, float, float]] = []  # edge, s0, s1, z0, z1
        self.door_heights: dict[int, float] = {}  # object id -> height of its wall opening
        coords = np.asarray(self.floorplan.exterior.coords)[:-1]
        self.edges = [_Edge(coords[i], coords[(i + 1) % len(coords)]) for i in range(len(coords))]

    # -- tests
    def fits(self, poly: Polygon, gap: float | None = None, ignore_keepouts: bool = False) -> bool:
        gap = self.config.min_gap_m if gap is None else gap
        if not self.inner.contains(poly):
            return False
        grown = poly.buffer(gap, join_style="mitre")
        for o in self.objects:
            if grown.intersects(o.footprint):
                return False
        if not ignore_keepouts:
            for k in self.keepouts:
                if poly.intersects(k):
                    return False
        return True

    def try_place(self, pick: _Pick, xy: np.ndarray, yaw: float, gap: float | None = None,
                  ignore_keepouts: bool = False) -> PlacedObject | None:
        obj = self._make(pick, xy, yaw)
        if not self.fits(obj.footprint, gap, ignore_keepouts):
            return None
        self.objects.append(obj)
        return obj

    def _make(self, pick: _Pick, xy: np.ndarray, yaw: float) -> PlacedObject:
        T = yaw_transform(yaw, np.array([xy[0], xy[1], 0.0]))
        c = transform_points(T, pick.local_center[None])[0]
        box = OrientedBox(c, pick.extents, rot_z(yaw))
        return PlacedObject(
            id=len(self.objects) + 1, category=pick.category, label=pick.label, family=pick.family,
            asset_id=pick.asset_id, params=pick.params, T_world_object=T, box=box,
            is_variant_of=pick.variant_of, mesh=pick.mesh, glass=pick.glass, source=pick.source,
        )

    # -- walls
    def edge_free(self, edge: _Edge, s0: float, s1: float, margin: float = 0.15) -> bool:
        if s0 < margin or s1 > edge.length - margin:
            return False
        for e, a, b, _, _ in self.openings:
            if e is edge and not (s1 + margin < a or s0 - margin > b):
                return False
        return True

    def against_wall(self, pick: _Pick, edge: _Edge, s: float, offset: float = 0.03,
                     yaw_jitter_deg: float = 2.0) -> PlacedObject | None:
        """Back of the object to the wall at arc length ``s``, front into the room."""
        yaw = edge.yaw_in + math.radians(self.rng.normal(0, yaw_jitter_deg))
        trial = self._make(pick, edge.point(s), yaw)
        # Slide along the normal until the footprint's nearest corner is `offset` off the wall.
        corners = trial.box.corners()[:4, :2]
        dist = (corners - edge.p0) @ edge.normal
        xy = edge.point(s) + edge.normal * (offset + 0.025 - dist.min())
        return self.try_place(pick, xy, yaw)

    @staticmethod
    def _rot_offset(pick: _Pick, yaw: float) -> np.ndarray:
        return (rot_z(yaw)[:2, :2] @ pick.local_center[:2])

    def add_door(self, pick: _Pick, edge: _Edge, s: float) -> PlacedObject | None:
        """A door asset in a wall opening at arc length ``s`` (its front faces into the room)."""
        p = pick.params
        width = p["leaf_width"] + 2 * p["frame_width"] + 0.006
        height = p["leaf_height"] + p["frame_width"] + 0.003
        s0, s1 = s - width / 2, s + width / 2
        if not self.edge_free(edge, s0 - 0.1, s1 + 0.1, margin=0.25):
            return None
        # The room behind the door must not cut into the floor plan.
        t = self.config.wall_thickness_m
        behind = _room_behind_footprint(edge, s, width, t)
        if behind.intersects(self.inner):
            return None
        xy = edge.point(s) - edge.normal * (t / 2)
        obj = self._make(pick, xy, edge.yaw_in)
        # Keep the space in front of the door clear (the door is not in the floor plan).
        front = Polygon([edge.point(s0) + 0.0 * edge.normal, edge.point(s1),
                         edge.point(s1) + edge.normal * 0.9, edge.point(s0) + edge.normal * 0.9])
        for o in self.objects:
            if front.intersects(o.footprint):
                return None
        self.objects.append(obj)
        self.keepouts.append(front)
        self.openings.append((edge, s0, s1, "door", obj))
        self.door_heights[obj.id] = height
        return obj

    def add_window(self, edge: _Edge, s0: float, s1: float, z0: float = 0.85, z1: float = 2.2) -> bool:
        if not self.edge_free(edge, s0, s1, margin=0.3):
            return False
        self.openings.append((edge, s0, s1, "window", None))
        self.windows.append((edge, s0, s1, z0, z1))
        return True


def _room_behind_footprint(edge: _Edge, s: float, width: float, t: float, depth: float = 1.6) -> Polygon:
    w = max(width + 0.6, 1.8)
    a, b = edge.point(s - w / 2), edge.point(s + w / 2)
    n = edge.normal
    return Polygon([a - n * (t + 0.01), b - n * (t + 0.01), b - n * (t + depth), a - n * (t + depth)])


# --------------------------------------------------------------------------- structure


def _colored(mesh: trimesh.Trimesh, rgb: Any) -> trimesh.Trimesh:
    c = np.asarray(rgb, dtype=np.float64).reshape(-1, 3)
    cols = np.broadcast_to(c, (len(mesh.faces), 3)) if len(c) == 1 else c
    rgba = np.concatenate([np.clip(cols, 0, 255), np.full((len(mesh.faces), 1), 255)], axis=1).astype(np.uint8)
    mesh.visual.face_colors = rgba
    return mesh


def _slab(p0: np.ndarray, p1: np.ndarray, n: np.ndarray, t: float, z0: float, z1: float, rgb: Any) -> trimesh.Trimesh:
    """A box from p0 to p1 (xy) extending ``t`` along ``-n`` (behind the wall face), z0..z1."""
    d = p1 - p0
    L = float(np.linalg.norm(d))
    yaw = math.atan2(d[1], d[0])
    c = (p0 + p1) / 2 - n * (t / 2)
    T = yaw_transform(yaw, np.array([c[0], c[1], (z0 + z1) / 2]))
    return _colored(trimesh.creation.box(extents=[L, t, z1 - z0], transform=T), rgb)


def _tiled_polygon(poly: Polygon, z: float, tile: float, color_of: Callable[[int, int], Any]) -> trimesh.Trimesh:
    """A horizontal polygon cut into a grid of tiles, one colour per tile (faces up)."""
    minx, miny, maxx, maxy = poly.bounds
    meshes = []
    for i in range(int(math.ceil((maxx - minx) / tile))):
        for j in range(int(math.ceil((maxy - miny) / tile))):
            cell = shapely_box(minx + i * tile, miny + j * tile, minx + (i + 1) * tile, miny + (j + 1) * tile)
            part = cell.intersection(poly)
            if part.is_empty or part.area < 1e-6:
                continue
            geoms = getattr(part, "geoms", [part])
            for g in geoms:
                if g.geom_type != "Polygon" or g.area < 1e-6:
                    continue
                v2, f = trimesh.creation.triangulate_polygon(g, engine="earcut")
                v3 = np.c_[v2, np.full(len(v2), z)]
                m = trimesh.Trimesh(v3, f, process=False)
                meshes.append(_colored(m, color_of(i, j)))
    return trimesh.util.concatenate(meshes)


def _palette(rng: np.random.Generator) -> dict[str, np.ndarray]:
    walls = [(226, 222, 212), (214, 219, 222), (232, 226, 210), (205, 210, 200), (236, 234, 230)]
    floors = [(120, 124, 132), (150, 120, 90), (96, 106, 120), (170, 160, 145), (110, 98, 92)]
    return {
        "wall": np.asarray(walls[int(rng.integers(len(walls)))], float),
        "accent": np.asarray(walls[int(rng.integers(len(walls)))], float) * rng.uniform(0.75, 0.95),
        "floor": np.asarray(floors[int(rng.integers(len(floors)))], float),
        "base": np.asarray((70, 70, 74), float),
        "ceiling": np.asarray((238, 238, 236), float),
    }


def _build_structure(layout: _Layout, config: SceneConfig, rng: np.random.Generator) -> list[StructurePart]:
    H, t = config.wall_height_m, config.wall_thickness_m
    pal = _palette(rng)
    walls: list[trimesh.Trimesh] = []
    glass_parts: list[trimesh.Trimesh] = []
    backs: list[trimesh.Trimesh] = []
    for k, edge in enumerate(layout.edges):
        n = edge.normal
        tint = pal["wall"] if k % 3 else pal["wall"] * 0.97
        cuts = sorted([(a, b, kind, o) for e, a, b, kind, o in layout.openings if e is edge])
        wins = {(a, b): (z0, z1) for e, a, b, z0, z1 in layout.windows if e is edge}
        # Extend each edge by t at both ends so corners close.
        s = -t
        for a, b, kind, obj in cuts:
            if a > s:
                walls.append(_slab(edge.point(s), edge.point(a), n, t, 0, H, tint))
            pa, pb = edge.point(a), edge.point(b)
            if kind == "door":
                dh = layout.door_heights[obj.id]
                walls.append(_slab(pa, pb, n, t, dh, H, tint))
                backs.append(_room_behind(edge, (a + b) / 2, b - a, t, dh, rng))
            else:
                z0, z1 = wins[(a, b)]
                walls.append(_slab(pa, pb, n, t, 0, z0, tint))
                walls.append(_slab(pa, pb, n, t, z1, H, tint))
                frame = (200, 200, 204)
                walls.append(_slab(pa + n * 0.03, pb + n * 0.03, n, t + 0.03, z0 - 0.04, z0, frame))  # sill
                for sx in np.linspace(a, b, max(2, int(round((b - a) / 1.2)) + 1)):
                    q = edge.point(float(sx))
                    walls.append(_slab(q - edge.direction * 0.03, q + edge.direction * 0.03, n, t, z0, z1, frame))
                pane = _slab(pa - n * (t / 2 - 0.005), pb - n * (t / 2 - 0.005), n, 0.01, z0, z1, (170, 210, 225))
                glass_parts.append(pane)
            s = b
        if edge.length + t > s:
            walls.append(_slab(edge.point(s), edge.point(edge.length + t), n, t, 0, H, tint))
        # Baseboard: a dark strip along the wall's inner face, between openings.
        s = 0.0
        for a, b, _kind, _ in [*cuts, (edge.length, edge.length, "end", None)]:
            if a - s > 0.05:
                walls.append(_slab(edge.point(s) + n * 0.012, edge.point(a) + n * 0.012, n, 0.012, 0, 0.08, pal["base"]))
            s = b
    parts = [StructurePart("walls", trimesh.util.concatenate(walls), np.zeros(sum(len(w.faces) for w in walls), bool))]
    # Floor, under the walls too (no gaps at door openings), and around for windows.
    floor_poly = layout.floorplan.buffer(t + 2.5, join_style="mitre")
    base = pal["floor"]
    jit = rng.uniform(0.93, 1.07, size=(400, 400))
    floor = _tiled_polygon(floor_poly, 0.0, 0.5, lambda i, j: base * jit[i % 400, j % 400])
    parts.append(StructurePart("floor", floor, np.zeros(len(floor.faces), bool)))
    if config.ceiling:
        lights = rng.integers(0, 4)

        def ceil_color(i: int, j: int) -> Any:
            return (250, 250, 246) if (i + lights) % 4 == 0 and j % 3 == 1 else pal["ceiling"] * rng.uniform(0.97, 1.0)

        ceiling = _tiled_polygon(layout.floorplan.buffer(t, join_style="mitre"), H, 0.6, ceil_color)
        ceiling.invert()
        parts.append(StructurePart("ceiling", ceiling, np.zeros(len(ceiling.faces), bool)))
    if backs:
        m = trimesh.util.concatenate(backs)
        parts.append(StructurePart("rooms_behind_doors", m, np.zeros(len(m.faces), bool)))
    if glass_parts:
        m = trimesh.util.concatenate(glass_parts)
        parts.append(StructurePart("window_glass", m, np.ones(len(m.faces), bool)))
        parts.append(_outdoor_backdrop(layout, H))
    return parts


def _room_behind(edge: _Edge, s: float, width: float, t: float, door_h: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """An open box behind a door (what its glass pane shows): back, sides, top, floor."""
    w, depth, h = max(width + 0.6, 1.8), 1.6, door_h + 0.4
    n, d = edge.normal, edge.direction
    c = edge.point(s) - n * (t + depth / 2)
    colour = np.asarray((196, 190, 178), float) * rng.uniform(0.8, 1.0)
    pieces = []
    yaw = math.atan2(d[1], d[0])
    for size, off in (
        ([w, 0.02, h], (0.0, -depth / 2, h / 2)),  # back
        ([0.02, depth, h], (-w / 2, 0.0, h / 2)),  # sides
        ([0.02, depth, h], (w / 2, 0.0, h / 2)),
        ([w, depth, 0.02], (0.0, 0.0, h)),  # top
    ):
        # Local frame: x along the wall, y into the room.
        local = np.array([off[0], off[1]])
        xy = c + d * local[0] + n * local[1]
        T = yaw_transform(yaw, np.array([xy[0], xy[1], off[2]]))
        pieces.append(_colored(trimesh.creation.box(extents=size, transform=T), colour))
    return trimesh.util.concatenate(pieces)


def _outdoor_backdrop(layout: _Layout, H: float) -> StructurePart:
    """A far backdrop (trees below, sky above) behind windows."""
    ring = layout.floorplan.buffer(8.0, join_style="mitre").exterior
    coords = np.asarray(ring.coords)
    meshes = []
    for p0, p1 in zip(coords[:-1], coords[1:], strict=True):
        d = p1 - p0
        L = float(np.linalg.norm(d))
        if L < 1e-6:
            continue
        yaw = math.atan2(d[1], d[0])
        c = (p0 + p1) / 2
        for z0, z1, col in ((0, 1.8, (70, 98, 64)), (1.8, 6.0, (196, 214, 230))):
            T = yaw_transform(yaw, np.array([c[0], c[1], (z0 + z1) / 2]))
            meshes.append(_colored(trimesh.creation.box(extents=[L, 0.1, z1 - z0], transform=T), col))
    m = trimesh.util.concatenate(meshes)
    return StructurePart("outdoor", m, np.zeros(len(m.faces), bool))


# --------------------------------------------------------------------------- furniture groups


def _choice(rng: np.random.Generator, items: list[Any]) -> Any:
    return items[int(rng.integers(len(items)))]


def _place_desk_with_chair(layout: _Layout, edge: _Edge, s: float) -> int:
    """A desk against the wall with an office chair at it; returns objects placed."""
    rng = layout.rng
    desk = layout.assets.pick(_choice(rng, ["desk", "desk", "pedestal_desk", "pedestal_desk", "l_desk"]))
    d_obj = layout.against_wall(desk, edge, s, offset=0.02, yaw_jitter_deg=1.0)
    if d_obj is None:
        return 0
    placed = 1
    chair = layout.assets.pick(_choice(rng, ["office_chair", "office_chair", "stacking_chair"]))
    yaw = d_obj.box.yaw
    fwd = np.array([math.cos(yaw), math.sin(yaw)])
    side = np.array([-fwd[1], fwd[0]])
    dist = d_obj.box.size[0] / 2 + chair.extents[0] / 2 + rng.uniform(0.08, 0.35)
    xy = d_obj.box.center[:2] + fwd * dist + side * rng.uniform(-0.2, 0.2)
    # The chair faces the desk, turned a little.
    cyaw = yaw + math.pi + math.radians(rng.normal(0, 15))
    if layout.try_place(chair, xy - _Layout._rot_offset(chair, cyaw), cyaw) is not None:
        placed += 1
    return placed


def _place_table_cluster(layout: _Layout, center: np.ndarray, kind: str, n_chairs: int,
                         open_dir: np.ndarray | None = None) -> tuple[int, int]:
    """A table with chairs around it, facing it. Returns (tables, chairs) placed.

    ``open_dir`` (2,) points to where people come from: a couch goes on the far side,
    so that it does not hide the low coffee table from the walkway.
    """
    rng = layout.rng
    table_family = {
        "round": "round_table", "square": "square_table", "meeting": "meeting_table",
        "high": "high_top", "coffee": "coffee_table", "side": "side_table",
    }[kind]
    table = layout.assets.pick(table_family)
    tyaw = float(rng.uniform(-math.pi, math.pi)) if kind in ("round", "high") else _choice(rng, [0.0, math.pi / 2]) + math.radians(rng.normal(0, 5))
    t_obj = layout.try_place(table, center - _Layout._rot_offset(table, tyaw), tyaw)
    if t_obj is None:
        return 0, 0
    chairs = 0
    chair_family = {"high": ["barstool"], "coffee": ["lounge_chair"], "side": ["lounge_chair", "lounge_chair", "sofa"],
                    "meeting": ["office_chair", "stacking_chair"], "round": ["stacking_chair", "office_chair", "stool"],
                    "square": ["stacking_chair", "stool"]}[kind]
    half = t_obj.box.size[:2] / 2
    base = float(rng.uniform(0, 2 * math.pi)) if kind in ("round", "high") else t_obj.box.yaw
    # One chair model per cluster (as in real offices), occasionally mixed.
    pick = layout.assets.pick(_choice(rng, chair_family))
    if kind == "meeting":
        angles = [t_obj.box.yaw + math.pi / 2, t_obj.box.yaw - math.pi / 2]
        slots = []
        per_side = max(1, n_chairs // 2)
        for a in angles:
            along = np.linspace(-half[0] * 0.55, half[0] * 0.55, per_side) if per_side > 1 else [0.0]
            slots += [(a, float(u)) for u in along]
    else:
        if kind == "coffee":
            # The couch faces a long side of the coffee table.
            base = t_obj.box.yaw + (0.0 if half[0] < half[1] else math.pi / 2)
            if open_dir is not None:
                flip = float(np.dot([math.cos(base), math.sin(base)], open_dir)) > 0
            else:
                flip = bool(rng.random() < 0.5)
            base += math.pi if flip else 0.0
        slots = [(base + 2 * math.pi * k / n_chairs + math.radians(rng.normal(0, 6)), 0.0) for k in range(n_chairs)]
    for k, (a, u) in enumerate(slots):
        if kind == "coffee" and k <= 1:
            pick = layout.assets.pick("sofa" if k == 0 else "lounge_chair")
        elif rng.random() < 0.2:
            pick = layout.assets.pick(_choice(rng, chair_family))
        direction = np.array([math.cos(a), math.sin(a)])
        along = np.array([math.cos(t_obj.box.yaw), math.sin(t_obj.box.yaw)]) * u
        # Distance from the table centre to its edge along `direction`, then the chair.
        local = rot_z(-t_obj.box.yaw)[:2, :2] @ direction
        reach = 1.0 / max(np.max(np.abs(local) / np.maximum(half, 1e-3)), 1e-3)
        if kind in ("round", "high"):
            reach = float(half.min())
        for extra in (0.10, 0.22, 0.35):
            dist = reach + pick.extents[0] / 2 + extra
            xy = t_obj.box.center[:2] + along + direction * dist
            cyaw = a + math.pi + math.radians(rng.normal(0, 8))
            if layout.try_place(pick, xy - _Layout._rot_offset(pick, cyaw), cyaw) is not None:
                chairs += 1
                break
    return 1, chairs


def _place_clutter(layout: _Layout, n: int) -> int:
    """Plants in corners, bins by desks, boxes against walls."""
    if not layout.config.clutter:
        return 0
    rng = layout.rng
    placed = 0
    for _ in range(n * 6):
        if placed >= n:
            break
        kind = _choice(rng, ["plant", "plant", "bin", "box"])
        pick = layout.assets.clutter(kind)
        edge = _choice(rng, layout.edges)
        if edge.length < 1.0:
            continue
        near_corner = rng.random() < 0.5
        s = float(rng.uniform(0.3, 0.8) if near_corner else rng.uniform(0.4, edge.length - 0.4))
        if near_corner and rng.random() < 0.5:
            s = edge.length - s
        if layout.against_wall(pick, edge, s, offset=rng.uniform(0.03, 0.2), yaw_jitter_deg=40.0) is not None:
            placed += 1
    return placed


def _place_along_walls(layout: _Layout, family_choices: list[str], n: int, edges: list[_Edge] | None = None) -> int:
    rng = layout.rng
    edges = edges or layout.edges
    placed = 0
    for _ in range(n * 8):
        if placed >= n:
            break
        edge = _choice(rng, edges)
        pick = layout.assets.pick(_choice(rng, family_choices))
        w = pick.extents[1]
        if edge.length < w + 0.6:
            continue
        s = float(rng.uniform(w / 2 + 0.2, edge.length - w / 2 - 0.2))
        if layout.against_wall(pick, edge, s) is not None:
            placed += 1
    return placed


def _add_doors(layout: _Layout, n: int, edges: list[_Edge], booth_prob: float = 0.0) -> int:
    rng = layout.rng
    placed = 0
    for _ in range(n * 20):
        if placed >= n:
            break
        edge = _choice(rng, edges)
        if edge.length < 1.6:
            continue
        if rng.random() < booth_prob:
            booth = layout.assets.pick("phone_booth")
            s = float(rng.uniform(0.8, edge.length - 0.8))
            if layout.against_wall(booth, edge, s, yaw_jitter_deg=0.5) is not None:
                placed += 1
            continue
        door = layout.assets.pick("door")
        s = float(rng.uniform(0.7, edge.length - 0.7))
        if layout.add_door(door, edge, s) is not None:
            placed += 1
    return placed


# --------------------------------------------------------------------------- generators


def _new_layout(floorplan: Polygon, config: SceneConfig, rng: np.random.Generator) -> _Layout:
    return _Layout(floorplan, config, _AssetSource(config, rng), rng)


def small_office(seed: int, config: SceneConfig | None = None) -> Scene:
    """An office of about 4 x 5 m: 1-2 desks with chairs, 3-5 chairs, 1 door, maybe a cabinet."""
    config = config or SceneConfig()
    rng = np.random.default_rng([seed, 1])
    W, L = round(rng.uniform(3.8, 4.4), 2), round(rng.uniform(4.7, 5.4), 2)
    layout = _new_layout(shapely_box(0, 0, W, L), config, rng)
    # Edges of a CCW box from (0,0): bottom (y=0), right (x=W), top (y=L), left (x=0).
    _add_doors(layout, 1, [layout.edges[int(rng.integers(4))]])
    n_desks = int(rng.integers(1, 3))
    desks = 0
    long_edges = sorted(layout.edges, key=lambda e: -e.length)[:2]
    for _ in range(12):
        if desks >= n_desks:
            break
        e = _choice(rng, long_edges)
        if _place_desk_with_chair(layout, e, float(rng.uniform(1.0, e.length - 1.0))):
            desks += 1
    if rng.random() < 0.7:
        _place_along_walls(layout, ["cabinet", "drawer_unit", "bookshelf"], 1)
    n_chairs = int(rng.integers(3, 6))
    have = sum(o.category == "chair" for o in layout.objects)
    if n_chairs - have >= 2 and rng.random() < 0.5:
        c = np.array([W / 2, L / 2]) + rng.uniform(-0.3, 0.3, 2)
        _place_table_cluster(layout, c, _choice(rng, ["round", "square"]), n_chairs - have)
    have = sum(o.category == "chair" for o in layout.objects)
    _place_along_walls(layout, ["stacking_chair", "stacking_chair", "office_chair", "lounge_chair"], max(0, n_chairs - have))
    _place_clutter(layout, int(rng.integers(2, 5)))
    return _finish(layout, "small_office", seed, config, rng)


def hallway(seed: int, config: SceneConfig | None = None) -> Scene:
    """A 3 m corridor of 30-40 m with seating bays: ~30 chairs, ~6 tables, ~14 doors."""
    config = config or SceneConfig(wall_height_m=2.6)
    rng = np.random.default_rng([seed, 2])
    Wc, L = round(rng.uniform(2.8, 3.3), 2), round(rng.uniform(30.0, 40.0), 1)
    rects = [shapely_box(0, 0, L, Wc)]
    n_bays = 3
    centres = np.sort(rng.choice(np.arange(1, 9), size=n_bays, replace=False)) * (L / 9.5) + 1.5
    bays = []
    for k, cx in enumerate(centres):
        bw, bd = rng.uniform(5.0, 6.5), rng.uniform(3.6, 4.6)
        if k % 2 == 0:
            r = shapely_box(cx - bw / 2, Wc - 0.01, cx + bw / 2, Wc + bd)
        else:
            r = shapely_box(cx - bw / 2, -bd, cx + bw / 2, 0.01)
        rects.append(r)
        bays.append(r)
    plan = unary_union(rects).simplify(0.001)
    layout = _new_layout(plan, config, rng)
    # A central lane stays free for walking.
    layout.keepouts.append(shapely_box(0.3, Wc / 2 - 0.65, L - 0.3, Wc / 2 + 0.65))
    long_edges = [e for e in layout.edges if e.length > 2.0 and abs(e.direction[1]) < 0.5]
    # Seating bays: two clusters each.
    tables = chairs = 0
    for bay in bays:
        minx, miny, maxx, maxy = bay.bounds
        inner_y = (miny + maxy) / 2 + (0.3 if miny >= Wc - 0.1 else -0.3)
        for cx in (minx + (maxx - minx) * 0.28, minx + (maxx - minx) * 0.72):
            kind = _choice(rng, ["round", "round", "square", "coffee", "high"])
            n = {"round": 4, "square": 4, "coffee": 3, "high": 3}[kind]
            towards_corridor = np.array([0.0, -1.0 if miny >= Wc - 0.1 else 1.0])
            t, c = _place_table_cluster(layout, np.array([cx, inner_y]) + rng.normal(0, 0.1, 2), kind, n, towards_corridor)
            tables += t
            chairs += c
    _add_doors(layout, 14, long_edges, booth_prob=0.07)
    # Chairs and benches lined along the corridor walls, between doors.
    _place_along_walls(layout, ["stacking_chair", "stacking_chair", "bench", "lounge_chair", "office_chair"],
                       max(0, 30 - chairs), long_edges)
    _place_along_walls(layout, ["cabinet", "bookshelf", "drawer_unit"], 2, long_edges)
    _place_clutter(layout, int(rng.integers(4, 8)))
    return _finish(layout, "hallway", seed, config, rng)


def lounge(seed: int, config: SceneConfig | None = None) -> Scene:
    """An open room of about 10 x 12 m: clusters of chairs and couches around tables, 2 doors, windows."""
    config = config or SceneConfig(wall_height_m=3.0)
    rng = np.random.default_rng([seed, 3])
    W, L = round(rng.uniform(9.5, 10.5), 2), round(rng.uniform(11.5, 12.5), 2)
    layout = _new_layout(shapely_box(0, 0, W, L), config, rng)
    window_edges = [layout.edges[int(rng.integers(4))]]
    if rng.random() < 0.5:
        window_edges.append(layout.edges[(layout.edges.index(window_edges[0]) + 1) % 4])
    for e in window_edges:
        s = 1.0
        while s + 1.2 < e.length - 1.0:
            w = float(rng.uniform(1.6, 2.6))
            if s + w > e.length - 1.0:
                break
            layout.add_window(e, s, s + w)
            s += w + float(rng.uniform(0.6, 1.4))
    door_edges = [e for e in layout.edges if e not in window_edges] or layout.edges
    _add_doors(layout, 2, door_edges)
    # Clusters on a jittered grid with aisles between them (kept free for walking).
    nx, ny = 3, 3
    aisle = 0.9
    for i in range(1, nx):
        layout.keepouts.append(shapely_box(i * W / nx - aisle / 2, 0.0, i * W / nx + aisle / 2, L))
    for j in range(1, ny):
        layout.keepouts.append(shapely_box(0.0, j * L / ny - aisle / 2, W, j * L / ny + aisle / 2))
    cells = [(i, j) for i in range(nx) for j in range(ny)]
    rng.shuffle(cells)
    kinds = ["round", "side", "coffee", "round", "high", "square", "side", "coffee", "round"]
    for (i, j), kind in zip(cells, kinds, strict=True):
        c = np.array([(i + 0.5) * W / nx, (j + 0.5) * L / ny]) + rng.uniform(-0.2, 0.2, 2)
        n = {"round": int(rng.integers(3, 5)), "square": 4, "high": 3, "coffee": 3, "side": 2}[kind]
        to_centre = np.array([W / 2, L / 2]) - c
        open_dir = to_centre / np.linalg.norm(to_centre) if np.linalg.norm(to_centre) > 0.5 else None
        _place_table_cluster(layout, c, kind, n, open_dir)
    _place_along_walls(layout, ["bookshelf", "cabinet", "shelf", "sofa"], 3, door_edges)
    _place_along_walls(layout, ["lounge_chair", "lounge_chair", "stacking_chair"], int(rng.integers(2, 5)), window_edges)
    _place_clutter(layout, int(rng.integers(5, 9)))
    return _finish(layout, "lounge", seed, config, rng)


def _finish(layout: _Layout, name: str, seed: int, config: SceneConfig, rng: np.random.Generator) -> Scene:
    structure = _build_structure(layout, config, rng)
    openings = [
        WallOpening(kind, (e.point(a) + e.point(b)) / 2, e.normal, b - a)
        for e, a, b, kind, _ in layout.openings
    ]
    scene = Scene(
        name=name, seed=seed, floorplan=layout.floorplan, objects=layout.objects, structure=structure,
        openings=openings, wall_height_m=config.wall_height_m,
    )
    n_var = sum(o.is_variant_of is not None for o in scene.objects)
    scene.metadata = {
        "counts": scene.counts(), "variants": n_var, "library_seed": config.library_seed,
        "variant_fraction": config.variant_fraction, "area_m2": round(float(layout.floorplan.area), 2),
    }
    log.info("scene %s seed %d: %s, %d variants", name, seed, scene.counts(), n_var)
    return scene


GENERATORS: dict[str, Callable[..., Scene]] = {"small_office": small_office, "hallway": hallway, "lounge": lounge}


def make_scene(kind: str, seed: int, config: Any = None) -> Scene:
    """Generate a scene of ``kind`` from ``seed``: one of ``SCENE_KINDS`` (``config``: a
    ``SceneConfig``) or of the unseen split (``assetmap.synth.unseen``; ``config``: an ``UnseenConfig``)."""
    if kind in UNSEEN:
        from assetmap.synth.unseen import make_unseen_scene

        return make_unseen_scene(kind, int(seed), config)
    if kind not in GENERATORS:
        raise ValueError(f"unknown scene {kind!r}; choose one of {', '.join(SCENE_KINDS + UNSEEN)}")
    return GENERATORS[kind](int(seed), config)


__all__ = [
    "EVAL_CATEGORIES", "GENERATORS", "SCENE_KINDS", "PlacedObject", "Scene", "SceneConfig",
    "StructurePart", "WallOpening", "make_scene",
]
