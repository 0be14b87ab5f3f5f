"""Scenes of the "unseen" split: randomised rooms furnished only with models outside the library.

Kinds, each deterministic in its seed (and in whether the shared CAD folder is found):

* ``unseen_office``: one office, rectangular or L-shaped (about 20-35 m2): desks against
  the walls with office chairs, monitors and laptops on some desks, often a small table
  with chairs, storage against the walls; 1-2 doors. 7-13 objects of the evaluation
  classes (chair, table, door).
* ``unseen_lounge``: one open room of about 8-11 m a side, often L-shaped: seating
  groups (couches, armchairs, coffee tables), dining tables with chairs, bookcases,
  shelves, a TV on a media cabinet, a fridge; 2-3 doors, windows. 15-30 objects.
* ``unseen_suite``: two or three rooms (office, meeting room, lounge, kitchen) joined by
  open doorways; 2-3 doors to the outside. 12-28 objects.

Every piece of furniture is either a held-out procedural family or size
(:mod:`assetmap.assets.heldout`) or a third-party CAD model at true scale
(:mod:`assetmap.assets.shared_furniture`), never a library asset or a variant of one:
ground-truth objects have ``asset_id`` and ``variant_of`` null and a ``source``
(``"heldout:<family>"``, ``"cad:<source>/<name>"``, ``"clutter:<kind>"``).

Rooms: wall height 2.4-3.2 m and thickness 0.12-0.2 m per scene; a wall colour per room,
sometimes an accent wall, a dado or a tiled band; floors of square tiles, a
checkerboard, planks or carpet tiles; doors are leaves in wall openings, recessed a few
centimetres (the reveal shows) or flush with a casing, in another colour than the wall;
doorways between rooms are open. The whole plan is turned by a random yaw.

Placement reuses the built-in scenes' layout (:class:`assetmap.synth.scenes._Layout`):
object footprints never overlap, except a chair tucked under a table or desk top (its
mesh checked against the table's on a 2 cm voxel grid) and things standing on a desk or
a stand (``metadata["tucked"]``, ``metadata["on_top"]``). A scene is accepted when its
counts are in range and the robot can reach every room and come within 2.5 m of every
object of the evaluation classes; otherwise the seed's next attempt is drawn.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import shapely
import trimesh
from shapely import affinity
from shapely.geometry import Polygon
from shapely.geometry import box as shapely_box
from shapely.ops import unary_union

from assetmap.assets import heldout, procedural
from assetmap.assets.shared_furniture import FurnitureModel, FurnitureSet, load_shared_furniture
from assetmap.geometry.boxes import OrientedBox
from assetmap.geometry.se3 import rot_z, transform_points, yaw_transform
from assetmap.synth.scenes import (
    PlacedObject,
    Scene,
    SceneConfig,
    StructurePart,
    WallOpening,
    _colored,
    _Edge,
    _Layout,
    _outdoor_backdrop,
    _Pick,
    _place_clutter,
    _room_behind,
    _room_behind_footprint,
    _slab,
)
from assetmap.synth.splits import UNSEEN

log = logging.getLogger(__name__)

UNSEEN_KINDS = UNSEEN
EVAL_CATEGORIES = ("chair", "table", "door")


@dataclass
class UnseenConfig:
    """How a scene of the unseen split is generated."""

    cad: Literal["auto", "require", "off"] = "auto"
    """Third-party CAD furniture: "auto" (when the shared folder is found), "require" (error without it) or "off"."""
    shared_data: str | None = None
    """Shared data folder (None: $ASSETMAP_SHARED_DATA, else the repository's ../shared)."""
    cad_fraction: float = 0.55
    """Probability that a piece of furniture is a CAD model, where both kinds exist for its role."""
    wall_height_m: tuple[float, float] = (2.4, 3.2)
    """Range the scene's wall (and ceiling) height is drawn from, metres."""
    wall_thickness_m: tuple[float, float] = (0.12, 0.2)
    """Range the wall thickness is drawn from, metres."""
    tuck_probability: float = 0.6
    """Probability that a chair at a table or desk is tucked under its top (when it fits)."""
    clutter: bool = True
    """Add clutter (plants, bins, boxes, laptops) that belongs to no evaluation class."""
    random_yaw: bool = True
    """Turn the whole plan by a random yaw (walls not aligned with the world axes)."""
    min_gap_m: float = 0.06
    """Smallest gap between two object footprints, metres."""
    max_attempts: int = 16
    """Layouts drawn per seed until one passes the checks (counts, reachability)."""

    def __post_init__(self) -> None:
        if self.cad not in ("auto", "require", "off"):
            raise ValueError(f"UnseenConfig.cad must be 'auto', 'require' or 'off', got {self.cad!r}")
        if not 0.0 <= self.cad_fraction <= 1.0:
            raise ValueError(f"UnseenConfig.cad_fraction must be in [0, 1], got {self.cad_fraction}")
        for name in ("wall_height_m", "wall_thickness_m"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"UnseenConfig.{name} must be a range 0 < lo <= hi, got {(lo, hi)}")


# --------------------------------------------------------------------------- assets

# Scene role -> (held-out families, with "name:variant" fixing some parameters; CAD roles).
ROLES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "office_chair": (("low_back_office_chair", "cantilever_chair", "wide_stacking_chair"), ("office_chair", "chair")),
    "chair": (("slat_back_chair", "cantilever_chair", "wide_stacking_chair"), ("chair",)),
    "stool": ((), ("stool",)),
    "armchair": (("tub_armchair",), ("armchair",)),
    "sofa": (("sectional_sofa", "four_seat_sofa"), ("sofa",)),
    "desk": (("sled_desk", "long_desk"), ("desk",)),
    "dining": (("trestle_table", "large_square_table", "cross_base_table:square"), ("dining",)),
    "round": (("cross_base_table:round", "large_round_table"), ("round",)),
    "coffee": (("long_coffee_table",), ("coffee",)),
    "side": ((), ("side",)),
    "storage_tall": (("wardrobe", "locker_bank", "cube_shelf:tall", "wide_bookshelf"), ("storage_tall",)),
    "storage_low": (("low_sideboard", "cube_shelf:low"), ("storage_low",)),
    "tv_stand": (("low_sideboard",), ("tv_stand",)),
    "monitor": (("ultrawide_monitor",), ("monitor",)),
    "television": ((), ("television",)),
    "door": (("panel_door", "panel_door", "double_door", "wide_door"), ("door",)),
    "laptop": ((), ("laptop",)),
    "fridge": ((), ("fridge",)),
}
_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "cross_base_table:square": ("cross_base_table", {"shape": "square"}),
    "cross_base_table:round": ("cross_base_table", {"shape": "round"}),
    "cube_shelf:tall": ("cube_shelf", {"n_rows": 4}),
    "cube_shelf:low": ("cube_shelf", {"n_rows": 2}),
}
# Where a role has no model at all (no CAD folder), what stands in for it.
_FALLBACK = {"stool": "chair", "television": "monitor"}


class _Assets:
    """Held-out procedural furniture and CAD models, drawn by role."""

    def __init__(self, config: UnseenConfig, rng: np.random.Generator, furniture: FurnitureSet | None) -> None:
        self.config = config
        self.rng = rng
        self.furniture = furniture

    def _cad(self, role: str) -> list[FurnitureModel]:
        if self.furniture is None:
            return []
        return [m for r in ROLES[role][1] for m in self.furniture.by_role(r)]

    def has(self, role: str) -> bool:
        return bool(ROLES[role][0] or self._cad(role))

    def pick(self, role: str, max_height: float | None = None, **params: Any) -> _Pick | None:
        """A model for ``role`` (None when there is none); held-out ``params`` fix some parameters."""
        if not self.has(role):
            return self.pick(_FALLBACK[role], max_height) if role in _FALLBACK else None
        for _ in range(12):
            cad = self._cad(role)
            fams = ROLES[role][0]
            use_cad = bool(cad) and (not fams or self.rng.random() < self.config.cad_fraction)
            if use_cad:
                pick = self.cad_pick(cad[int(self.rng.integers(len(cad)))])
            else:
                name = fams[int(self.rng.integers(len(fams)))]
                fam, fixed = _VARIANTS.get(name, (name, {}))
                asset = heldout.sample_heldout(fam, self.rng, **{**fixed, **params})
                pick = self.wrap(asset, f"heldout:{fam}")
            if max_height is None or pick.extents[2] <= max_height:
                return pick
        return None

    def door(self, wall_t: float, recess: float, avoid_rgb: np.ndarray) -> tuple[_Pick, float]:
        """A door for a wall ``wall_t`` thick: (pick, front-face offset behind the wall face).

        Held-out doors are recessed by ``recess`` (no casing) or flush with a casing; the
        leaf's colour is kept away from ``avoid_rgb`` (the wall). CAD doors are recessed.
        """
        cad = self._cad("door")
        if cad and self.rng.random() < self.config.cad_fraction:
            model = cad[int(self.rng.integers(len(cad)))]
            colour = np.asarray(model.mesh.visual.face_colors, float)[:, :3].mean(axis=0)
            if np.linalg.norm(colour - avoid_rgb) < 50:
                recess = max(recess, 0.04)
            return self.cad_pick(model), recess
        fams = ROLES["door"][0]
        fam = fams[int(self.rng.integers(len(fams)))]
        p = heldout.heldout_family(fam).sample_params(self.rng)
        recessed = "casing" in p and bool(self.rng.random() < 0.6)
        if "casing" in p:
            p["casing"] = not recessed
        offset = recess if recessed else 0.0
        p["frame_depth"] = round(wall_t - offset, 4)
        palette = heldout.PAINT + procedural.WOOD
        far = [c for c in palette if np.linalg.norm(np.asarray(c, float) - avoid_rgb) > 70]
        if np.linalg.norm(np.asarray(p["color_leaf"], float) - avoid_rgb) < 70 and far:
            p["color_leaf"] = list(far[int(self.rng.integers(len(far)))])
        return self.wrap(heldout.generate_heldout(fam, p), f"heldout:{fam}"), offset

    def clutter(self, kind: str) -> _Pick:
        """Procedural clutter (plants, bins, boxes): not library assets."""
        return self.wrap(procedural.generate_clutter(kind, self.rng), f"clutter:{kind}")

    def cad_pick(self, model: FurnitureModel) -> _Pick:
        params = {"file": model.file.relative_to(self.furniture.root).as_posix(), "licence": model.licence,
                  "front_axis": model.front_axis, "role": model.role}
        return _Pick(family="cad", category=model.category, label=model.label, asset_id=None, variant_of=None,
                     params=params, mesh=model.mesh, glass=np.zeros(len(model.mesh.faces), bool), source=model.source)

    @staticmethod
    def wrap(asset: procedural.ProceduralAsset, source: str) -> _Pick:
        return _Pick(family=asset.family, category=asset.category, label=asset.label, asset_id=None,
                     variant_of=None, params=dict(asset.params), mesh=asset.mesh, glass=asset.glass, source=source)


# --------------------------------------------------------------------------- plans


@dataclass
class _Room:
    """A room of the plan: its walkable polygon and finishes."""

    index: int
    kind: str
    polygon: Polygon
    wall_rgb: np.ndarray
    accent: tuple[np.ndarray, np.ndarray] | None  # (normal direction, colour) of an accent wall
    band: tuple[str, float, np.ndarray] | None  # ("dado" | "tiles", top z, colour)
    floor: str
    floor_rgb: tuple[np.ndarray, np.ndarray]
    base_rgb: np.ndarray


@dataclass
class _Passage:
    """An open doorway through a partition wall."""

    polygon: Polygon
    rooms: tuple[int, int]
    height: float


WALLS: tuple[tuple[int, int, int], ...] = (
    (236, 234, 228), (226, 222, 212), (214, 219, 222), (232, 226, 210), (205, 210, 200), (240, 238, 232),
    (200, 196, 188), (218, 206, 190), (190, 205, 215), (210, 220, 205), (235, 220, 200), (178, 184, 190),
)
ACCENTS: tuple[tuple[int, int, int], ...] = (
    (120, 140, 160), (150, 90, 80), (90, 120, 100), (60, 70, 90), (200, 170, 120), (170, 150, 180), (84, 84, 88),
)
FLOORS: dict[str, tuple[tuple[int, int, int], ...]] = {
    "tiles": ((180, 180, 176), (150, 150, 148), (200, 195, 185), (120, 124, 132), (170, 160, 145), (210, 205, 200)),
    "checker": ((40, 40, 44), (120, 90, 70), (90, 100, 120), (150, 40, 40)),
    "planks": ((150, 110, 75), (175, 135, 95), (120, 85, 55), (195, 160, 120), (100, 75, 55)),
    "carpet": ((90, 95, 105), (110, 100, 95), (70, 80, 95), (130, 125, 115), (85, 95, 85)),
}


def _pick_rgb(rng: np.random.Generator, palette: tuple[tuple[int, int, int], ...]) -> np.ndarray:
    return np.asarray(palette[int(rng.integers(len(palette)))], float)


def _finishes(rng: np.random.Generator, index: int, kind: str, polygon: Polygon) -> _Room:
    wall = _pick_rgb(rng, WALLS) * rng.uniform(0.95, 1.03)
    accent = None
    if rng.random() < 0.35:
        direction = [np.array([1.0, 0.0]), np.array([-1.0, 0.0]), np.array([0.0, 1.0]), np.array([0.0, -1.0])]
        accent = (direction[int(rng.integers(4))], _pick_rgb(rng, ACCENTS))
    band = None
    u = rng.random()
    if kind == "kitchen" or u < 0.15:
        band = ("tiles", float(rng.uniform(1.2, 1.5)), _pick_rgb(rng, FLOORS["tiles"]))
    elif u < 0.4:
        band = ("dado", float(rng.uniform(0.85, 1.1)), _pick_rgb(rng, WALLS + ACCENTS) * 0.9)
    style = ["tiles", "checker", "planks", "carpet"][int(rng.choice(4, p=[0.35, 0.15, 0.3, 0.2]))]
    if kind == "kitchen" and style == "carpet":
        style = "tiles"
    base = _pick_rgb(rng, FLOORS[style])
    alt = np.array([225.0, 225.0, 220.0]) if style == "checker" else base
    return _Room(index=index, kind=kind, polygon=polygon, wall_rgb=wall, accent=accent, band=band, floor=style,
                 floor_rgb=(base, alt), base_rgb=_pick_rgb(rng, ((70, 70, 74), (235, 235, 232), (120, 90, 60))))


def _rect_or_l(rng: np.random.Generator, w: float, d: float, l_prob: float) -> Polygon:
    """A w x d rectangle at the origin, or (with ``l_prob``) an L: one corner cut away."""
    rect = shapely_box(0.0, 0.0, w, d)
    if rng.random() >= l_prob:
        return rect
    a, b = w * rng.uniform(0.3, 0.45), d * rng.uniform(0.3, 0.45)
    corner = int(rng.integers(4))
    x0 = 0.0 if corner in (0, 3) else w - a
    y0 = 0.0 if corner in (0, 1) else d - b
    return rect.difference(shapely_box(x0, y0, x0 + a, y0 + b))


def _suite_plan(rng: np.random.Generator, n: int, t: float) -> tuple[list[Polygon], list[tuple[Polygon, int, int]]]:
    """``n`` rooms, each attached to an earlier one across a partition ``t`` thick, with a doorway."""
    rooms = [_rect_or_l(rng, rng.uniform(4.5, 6.5), rng.uniform(4.2, 6.0), 0.3)]
    passages: list[tuple[Polygon, int, int]] = []
    while len(rooms) < n:
        for _ in range(60):
            k = int(rng.integers(len(rooms)))
            px0, py0, px1, py1 = rooms[k].bounds
            w, d = rng.uniform(4.0, 6.0), rng.uniform(3.8, 5.8)
            side = int(rng.integers(4))
            pw = rng.uniform(1.1, 1.5)
            if side in (0, 2):  # right / left: the shared wall runs along y
                y0 = rng.uniform(py0 - d + pw + 0.8, py1 - pw - 0.8)
                x0 = px1 + t if side == 0 else px0 - t - w
                new = shapely_box(x0, y0, x0 + w, y0 + d)
                wall_x0 = px1 if side == 0 else px0 - t
                line = shapely_box(wall_x0 - 0.01, -1e3, wall_x0 + t + 0.01, 1e3)
            else:  # top / bottom: the shared wall runs along x
                x0 = rng.uniform(px0 - w + pw + 0.8, px1 - pw - 0.8)
                y0 = py1 + t if side == 1 else py0 - t - d
                new = shapely_box(x0, y0, x0 + w, y0 + d)
                wall_y0 = py1 if side == 1 else py0 - t
                line = shapely_box(-1e3, wall_y0 - 0.01, 1e3, wall_y0 + t + 0.01)
            if any(new.buffer(t * 0.99, join_style="mitre").intersects(r) for r in rooms):
                continue
            # The doorway: where both rooms' walls face each other across the partition.
            shared = rooms[k].buffer(t + 0.01, join_style="mitre").intersection(new.buffer(0.01)).intersection(line)
            if shared.is_empty:
                continue
            sx0, sy0, sx1, sy1 = shared.bounds
            if side in (0, 2):
                lo, hi = sy0 + 0.45, sy1 - 0.45 - pw
                if hi <= lo:
                    continue
                a = rng.uniform(lo, hi)
                passage = shapely_box(wall_x0, a, wall_x0 + t, a + pw)
            else:
                lo, hi = sx0 + 0.45, sx1 - 0.45 - pw
                if hi <= lo:
                    continue
                a = rng.uniform(lo, hi)
                passage = shapely_box(a, wall_y0, a + pw, wall_y0 + t)
            # Both rooms must touch the doorway along its full width.
            if not (passage.intersection(rooms[k]).length >= pw - 1e-6 and
                    passage.intersection(new).length >= pw - 1e-6):
                continue
            rooms.append(new)
            passages.append((passage, k, len(rooms) - 1))
            break
        else:
            break
    return rooms, passages


# --------------------------------------------------------------------------- the builder


class _Builder:
    """Layout state of one attempt: rooms, doors, furniture, tucked and stacked pairs."""

    def __init__(self, kind: str, config: UnseenConfig, rng: np.random.Generator, furniture: FurnitureSet | None):
        self.kind, self.config, self.rng = kind, config, rng
        self.H = round(float(rng.uniform(*config.wall_height_m)), 2)
        self.t = round(float(rng.uniform(*config.wall_thickness_m)), 3)
        if kind == "unseen_office":
            polys = [_rect_or_l(rng, rng.uniform(4.6, 6.6), rng.uniform(4.2, 5.6), 0.5)]
            kinds, links = ["office"], []
        elif kind == "unseen_lounge":
            polys = [_rect_or_l(rng, rng.uniform(8.5, 11.0), rng.uniform(8.5, 11.0), 0.55)]
            kinds, links = ["lounge"], []
        else:
            n = 2 if rng.random() < 0.45 else 3
            polys, links = _suite_plan(rng, n, self.t)
            pool = ["office", "meeting", "lounge", "kitchen"]
            rng.shuffle(pool)
            kinds = pool[:len(polys)]
        self.rooms = [_finishes(rng, i, k, p) for i, (k, p) in enumerate(zip(kinds, polys, strict=True))]
        self.passages = [_Passage(p, (a, c), round(float(rng.uniform(2.05, 2.3)), 3)) for p, a, c in links]
        plan = unary_union([r.polygon for r in self.rooms] + [p.polygon for p in self.passages]).simplify(0.0005)
        if plan.geom_type != "Polygon":
            raise RuntimeError("unseen scene: rooms and doorways do not form one floor plan")
        scene_cfg = SceneConfig(variant_fraction=0.0, wall_height_m=self.H, wall_thickness_m=self.t,
                                clutter=config.clutter, min_gap_m=config.min_gap_m)
        self.assets = _Assets(config, rng, furniture)
        self.layout = _Layout(plan, scene_cfg, self.assets, rng)  # type: ignore[arg-type]
        self.tucked: list[tuple[int, int]] = []
        self.on_top: list[tuple[int, int]] = []
        self.door_recess: dict[int, float] = {}
        self._points: dict[int, np.ndarray] = {}
        for p in self.passages:
            self.layout.keepouts.append(p.polygon.buffer(1.0, join_style="mitre"))

    # -- geometry of the plan
    def room_edges(self, room: _Room, min_length: float = 0.5) -> list[_Edge]:
        out = []
        for e in self.layout.edges:
            if e.length < min_length:
                continue
            probe = e.point(e.length / 2) + e.normal * 0.05
            if room.polygon.contains(shapely.Point(probe)):
                out.append(e)
        return out

    def exterior(self, e: _Edge, s: float, width: float) -> bool:
        """Whether the wall at ``s`` has no other room behind it (for doors and windows)."""
        behind = _room_behind_footprint(e, s, width, self.t)
        return not behind.intersects(self.layout.floorplan.buffer(self.t + 0.005, join_style="mitre"))

    def axis_yaw(self, room: _Room) -> float:
        """Yaw of a room's long wall direction, 0 or 90 degrees."""
        minx, miny, maxx, maxy = room.polygon.bounds
        return 0.0 if maxx - minx >= maxy - miny else math.pi / 2

    # -- fitting tests
    def fits_except(self, poly: Polygon, ignore: set[int]) -> bool:
        lay = self.layout
        if not lay.inner.contains(poly):
            return False
        grown = poly.buffer(lay.config.min_gap_m, join_style="mitre")
        if any(o.id not in ignore and grown.intersects(o.footprint) for o in lay.objects):
            return False
        return not any(poly.intersects(k) for k in lay.keepouts)

    def surface_points(self, obj: PlacedObject, pitch: float = 0.02) -> np.ndarray:
        """(N, 3) points covering ``obj``'s surface no more than ``pitch`` apart (world frame;
        cached for placed objects)."""
        placed = 0 < obj.id <= len(self.layout.objects) and self.layout.objects[obj.id - 1] is obj
        if placed and obj.id in self._points:
            return self._points[obj.id]
        m = obj.mesh_world()
        tri = np.asarray(m.vertices)[np.asarray(m.faces)]
        edge = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
        steps = np.clip(np.ceil(edge / pitch), 1, 400).astype(int)
        out = [tri.reshape(-1, 3)]
        for k in np.unique(steps[steps > 1]):
            i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
            keep = i + j <= k
            u, v = i[keep] / k, j[keep] / k
            t = tri[steps == k]
            out.append((t[:, None, 0] + u[None, :, None] * (t[:, None, 1] - t[:, None, 0])
                        + v[None, :, None] * (t[:, None, 2] - t[:, None, 0])).reshape(-1, 3))
        pts = np.concatenate(out)
        if placed:
            self._points[obj.id] = pts
        return pts

    @staticmethod
    def _voxel_keys(pts: np.ndarray, lo: np.ndarray, hi: np.ndarray, pitch: float = 0.02) -> np.ndarray:
        pts = pts[np.all((pts >= lo) & (pts <= hi), axis=1)]
        k = np.floor(pts / pitch).astype(np.int64) + 2 ** 19
        return np.unique((k[:, 0] << 40) | (k[:, 1] << 20) | k[:, 2])

    def collide(self, a: PlacedObject, b: PlacedObject) -> bool:
        """Whether two objects' surfaces come within about 2-4 cm of each other (2 cm voxels)."""
        la, ha = a.box.corners().min(axis=0), a.box.corners().max(axis=0)
        lb, hb = b.box.corners().min(axis=0), b.box.corners().max(axis=0)
        lo, hi = np.maximum(la, lb) - 0.03, np.minimum(ha, hb) + 0.03
        if np.any(lo > hi):
            return False
        vb = self._voxel_keys(self.surface_points(b), lo, hi)
        if vb.size == 0:
            return False
        # Grow one set by a voxel, so that surfaces crossing between sample points still meet.
        steps = np.array([(dx << 40) | (dy << 20) | dz for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)],
                         dtype=np.int64)
        grown = np.unique((vb[:, None] + steps[None, :]).ravel())
        return bool(np.intersect1d(self._voxel_keys(self.surface_points(a), lo, hi), grown).size)

    # -- doors and windows
    def add_door(self, room: _Room, edge: _Edge, s: float) -> PlacedObject | None:
        lay, t = self.layout, self.t
        recess = float(self.rng.uniform(0.02, 0.06))
        pick, offset = self.assets.door(t, recess, room.wall_rgb)
        width, height = float(pick.extents[1]) + 0.006, float(pick.extents[2]) + 0.003
        s0, s1 = s - width / 2, s + width / 2
        if not lay.edge_free(edge, s0 - 0.1, s1 + 0.1, margin=0.3) or not self.exterior(edge, s, width):
            return None
        depth = float(pick.extents[0])
        xy = edge.point(s) - edge.normal * (offset + depth / 2) - _Layout._rot_offset(pick, edge.yaw_in)
        obj = lay._make(pick, xy, edge.yaw_in)
        front = Polygon([edge.point(s0), edge.point(s1), edge.point(s1) + edge.normal * 0.9,
                         edge.point(s0) + edge.normal * 0.9])
        if any(front.intersects(o.footprint) for o in lay.objects):
            return None
        lay.objects.append(obj)
        lay.keepouts.append(front)
        lay.openings.append((edge, s0, s1, "door", obj))
        lay.door_heights[obj.id] = height
        self.door_recess[obj.id] = round(offset, 3)
        return obj

    def add_doors(self, rooms: list[_Room], n: int) -> int:
        placed = 0
        for _ in range(60 * n):
            if placed >= n:
                break
            room = rooms[int(self.rng.integers(len(rooms)))]
            edges = [e for e in self.room_edges(room, 2.0)]
            if not edges:
                continue
            e = edges[int(self.rng.integers(len(edges)))]
            if self.add_door(room, e, float(self.rng.uniform(0.9, e.length - 0.9))) is not None:
                placed += 1
        return placed

    def add_windows(self, room: _Room, max_edges: int) -> None:
        edges = [e for e in self.room_edges(room, 3.0)]
        self.rng.shuffle(edges)
        done = 0
        for e in edges:
            if done >= max_edges:
                break
            s, any_window = 0.9, False
            while s + 1.2 < e.length - 0.9:
                w = float(self.rng.uniform(1.2, 2.4))
                if s + w > e.length - 0.9:
                    break
                if self.exterior(e, s + w / 2, w) and self.layout.add_window(e, s, s + w, z0=float(self.rng.uniform(0.8, 0.95)),
                                                                              z1=min(self.H - 0.3, 2.2)):
                    any_window = True
                s += w + float(self.rng.uniform(0.6, 1.4))
            done += any_window

    # -- furniture
    def seat(self, table: PlacedObject, pick: _Pick, direction: np.ndarray, along: np.ndarray,
             tuck: bool) -> PlacedObject | None:
        """A chair facing ``table`` on the side ``direction`` (2,), tucked under its top when ``tuck`` and it fits."""
        lay, rng = self.layout, self.rng
        half = table.box.size[:2] / 2
        local = table.box.R_world_box[:2, :2].T @ direction
        reach = 1.0 / max(float(np.max(np.abs(local) / np.maximum(half, 1e-3))), 1e-3)
        if str(table.params.get("symmetry")) == "inf":
            reach = float(half.min())
        base = table.box.center[:2] + along
        yaw = math.atan2(-direction[1], -direction[0]) + math.radians(rng.normal(0, 5))
        depth = float(pick.extents[0])
        cands = [("tuck", reach + depth / 2 - d) for d in (0.3, 0.25, 0.2, 0.15, 0.1, 0.06)] if tuck else []
        cands += [("free", reach + depth / 2 + e) for e in (0.05, 0.12, 0.22, 0.34)]
        for mode, dist in cands:
            xy = base + direction * dist - _Layout._rot_offset(pick, yaw)
            if mode == "free":
                obj = lay.try_place(pick, xy, yaw)
                if obj is not None:
                    return obj
                continue
            obj = lay._make(pick, xy, yaw)
            if not self.fits_except(obj.footprint, {table.id}) or self.collide(obj, table):
                continue
            lay.objects.append(obj)
            if obj.footprint.intersects(table.footprint):
                self.tucked.append((obj.id, table.id))
            return obj
        return None

    def place_on(self, support: PlacedObject, pick: _Pick, xy: np.ndarray, yaw: float) -> PlacedObject | None:
        """``pick`` standing on ``support``'s top at world ``xy`` (footprint centre), facing ``yaw``."""
        import open3d as o3d

        lay = self.layout
        trial = lay._make(pick, xy - _Layout._rot_offset(pick, yaw), yaw)
        fp = trial.footprint
        if not support.footprint.buffer(-0.01).contains(fp):
            return None
        rs = o3d.t.geometry.RaycastingScene()
        m = support.mesh_world()
        rs.add_triangles(o3d.core.Tensor(np.asarray(m.vertices, np.float32)), o3d.core.Tensor(np.asarray(m.faces, np.uint32)))
        pts = np.asarray(fp.exterior.coords)[:4]
        probes = np.vstack([pts * 0.85 + 0.15 * pts.mean(axis=0), pts.mean(axis=0, keepdims=True)])
        rays = np.c_[probes, np.full(len(probes), 5.0), np.zeros((len(probes), 2)), -np.ones(len(probes))]
        t_hit = rs.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy()
        if not np.all(np.isfinite(t_hit)):
            return None
        z = 5.0 - t_hit
        if z.max() - z.min() > 0.015:
            return None
        T = yaw_transform(yaw, np.array([*(xy - _Layout._rot_offset(pick, yaw)), float(z.max())]))
        c = transform_points(T, pick.local_center[None])[0]
        obj = PlacedObject(id=len(lay.objects) + 1, category=pick.category, label=pick.label, family=pick.family,
                           asset_id=None, params=pick.params, T_world_object=T,
                           box=OrientedBox(c, pick.extents, rot_z(yaw)), is_variant_of=None, mesh=pick.mesh,
                           glass=pick.glass, source=pick.source)
        for o in lay.objects:
            if o.id != support.id and o.footprint.intersects(fp) and self.collide(obj, o):
                return None
        lay.objects.append(obj)
        self.on_top.append((obj.id, support.id))
        return obj

    def desk_station(self, room: _Room, edge: _Edge, s: float, chair: _Pick | None) -> int:
        """A desk against the wall, a chair at it (often tucked), maybe a monitor and a laptop on it."""
        lay, rng = self.layout, self.rng
        desk_pick = self.assets.pick("desk")
        if desk_pick is None:
            return 0
        desk = lay.against_wall(desk_pick, edge, s, offset=0.02, yaw_jitter_deg=1.0)
        if desk is None:
            return 0
        fwd = desk.box.R_world_box[:2, 0]
        side = np.array([-fwd[1], fwd[0]])
        chair = chair or self.assets.pick("office_chair")
        n = 1
        if chair is not None:
            along = side * rng.uniform(-0.15, 0.15) * desk.box.size[1] / 2
            n += self.seat(desk, chair, fwd, along, rng.random() < self.config.tuck_probability) is not None
        d, w = desk.box.size[0], desk.box.size[1]
        if rng.random() < 0.65:
            mon = self.assets.pick("monitor")
            if mon is not None:
                xy = desk.box.center[:2] - fwd * (d / 2 - mon.extents[0] / 2 - 0.06) + side * rng.uniform(-0.15, 0.15) * w
                self.place_on(desk, mon, xy, desk.box.yaw + math.radians(rng.normal(0, 4)))
        if self.config.clutter and rng.random() < 0.35:
            lap = self.assets.pick("laptop")
            if lap is not None:
                xy = desk.box.center[:2] + side * (rng.choice([-1, 1]) * w * 0.3)
                self.place_on(desk, lap, xy, desk.box.yaw + math.radians(rng.normal(0, 10)))
        return n

    def table_group(self, room: _Room, center: np.ndarray, table_role: str, chair_role: str, n_chairs: int,
                    yaw: float | None = None) -> int:
        """A table with chairs around it (one model, sometimes mixed), some tucked; returns objects placed."""
        lay, rng = self.layout, self.rng
        table_pick = self.assets.pick(table_role)
        if table_pick is None:
            return 0
        round_top = str(table_pick.params.get("symmetry")) == "inf"
        if yaw is None:
            yaw = float(rng.uniform(-math.pi, math.pi)) if round_top else self.axis_yaw(room) + rng.choice(
                [0.0, math.pi / 2]) + math.radians(rng.normal(0, 3))
        table = lay.try_place(table_pick, center - _Layout._rot_offset(table_pick, yaw), yaw)
        if table is None:
            return 0
        R = table.box.R_world_box[:2, :2]
        half = table.box.size[:2] / 2
        slots: list[tuple[np.ndarray, np.ndarray]] = []
        if round_top:
            phase = rng.uniform(0, 2 * math.pi)
            for k in range(n_chairs):
                a = phase + 2 * math.pi * k / n_chairs
                slots.append((np.array([math.cos(a), math.sin(a)]), np.zeros(2)))
        else:
            long_ax = int(np.argmax(half))
            u_long, u_side = R[:, long_ax], R[:, 1 - long_ax]
            per_side = max(1, int(2 * half[long_ax] // 0.62))
            us = np.linspace(-half[long_ax] + 2 * half[long_ax] / (2 * per_side),
                             half[long_ax] - 2 * half[long_ax] / (2 * per_side), per_side)
            order = []
            for i, u in enumerate(us):
                order += [(u_side, u_long * u), (-u_side, u_long * us[len(us) - 1 - i])]
            if half[long_ax] > 0.6:
                order += [(u_long, np.zeros(2)), (-u_long, np.zeros(2))]
            slots = order[:n_chairs]
        chair = self.assets.pick(chair_role)
        placed = 1
        for direction, along in slots:
            pick = chair if rng.random() > 0.15 else self.assets.pick(chair_role)
            if pick is None:
                continue
            placed += self.seat(table, pick, direction, along, rng.random() < self.config.tuck_probability) is not None
        self._zone([o for o in lay.objects[table.id - 1:]])
        return placed

    def seating_group(self, room: _Room, center: np.ndarray, facing: np.ndarray) -> int:
        """A coffee table, a couch on its far side facing ``facing``, armchairs at its ends."""
        lay, rng = self.layout, self.rng
        coffee = self.assets.pick("coffee")
        sofa = self.assets.pick("sofa")
        if coffee is None or sofa is None:
            return 0
        f = facing / np.linalg.norm(facing)
        base_yaw = math.atan2(f[1], f[0])
        # The coffee table's long side runs along the couch.
        t_yaw = base_yaw + (math.pi / 2 if coffee.extents[0] >= coffee.extents[1] else 0.0)
        table = lay.try_place(coffee, center - _Layout._rot_offset(coffee, t_yaw), t_yaw)
        if table is None:
            return 0
        placed = 1
        local = table.box.R_world_box[:2, :2].T @ f
        reach_f = 1.0 / max(float(np.max(np.abs(local) / np.maximum(table.box.size[:2] / 2, 1e-3))), 1e-3)
        couch = None
        for gap in (0.35, 0.45, 0.6):
            xy = center - f * (reach_f + sofa.extents[0] / 2 + gap) - _Layout._rot_offset(sofa, base_yaw)
            couch = lay.try_place(sofa, xy, base_yaw + math.radians(rng.normal(0, 2)))
            if couch is not None:
                placed += 1
                break
        side = np.array([-f[1], f[0]])
        arm = self.assets.pick("armchair")
        for sgn in rng.permutation([-1.0, 1.0])[: int(rng.integers(1, 3))]:
            if arm is None:
                break
            direction = side * sgn + f * rng.uniform(0.0, 0.3)
            direction /= np.linalg.norm(direction)
            placed += self.seat(table, arm, direction, np.zeros(2), tuck=False) is not None
        if rng.random() < 0.4:
            st = self.assets.pick("side")
            if st is not None and couch is not None:
                end = couch.box.center[:2] + side * (couch.box.size[1] / 2 + st.extents[1] / 2 + 0.08)
                placed += lay.try_place(st, end - _Layout._rot_offset(st, base_yaw), base_yaw) is not None
        self._zone([o for o in lay.objects[table.id - 1:]])
        return placed

    def along_walls(self, room: _Room, roles: list[str], n: int, edges: list[_Edge] | None = None) -> int:
        """``n`` pieces (roles drawn from ``roles``) with their backs to the room's walls."""
        lay, rng = self.layout, self.rng
        edges = edges if edges is not None else self.room_edges(room, 1.2)
        placed = 0
        for _ in range(n * 10):
            if placed >= n or not edges:
                break
            e = edges[int(rng.integers(len(edges)))]
            role = roles[int(rng.integers(len(roles)))]
            pick = self.assets.pick(role, max_height=self.H - 0.15)
            if pick is None:
                continue
            w = float(pick.extents[1])
            if e.length < w + 0.5:
                continue
            s = float(rng.uniform(w / 2 + 0.2, e.length - w / 2 - 0.2))
            obj = lay.against_wall(pick, e, s, offset=float(rng.uniform(0.02, 0.06)), yaw_jitter_deg=1.0)
            if obj is not None:
                placed += 1
                if role == "tv_stand":
                    tv = self.assets.pick("television")
                    if tv is not None:
                        self.place_on(obj, tv, obj.box.center[:2] - obj.box.R_world_box[:2, 0] * 0.02, obj.box.yaw)
        return placed

    def _zone(self, members: list[PlacedObject]) -> None:
        """Keep a walkway around a finished group (later groups and wall pieces stay clear of it)."""
        if members:
            hull = unary_union([o.footprint for o in members]).convex_hull
            self.layout.keepouts.append(hull.buffer(0.6, join_style="mitre"))

    def centres(self, room: _Room, margin: float, n: int) -> list[np.ndarray]:
        """Up to ``n`` random points at least ``margin`` inside the room, far from each other."""
        inner = room.polygon.buffer(-margin, join_style="mitre")
        if inner.is_empty:
            inner = room.polygon.buffer(-0.9, join_style="mitre")
        if inner.is_empty:
            return []
        minx, miny, maxx, maxy = inner.bounds
        pts: list[np.ndarray] = []
        for _ in range(200):
            if len(pts) >= n:
                break
            p = np.array([self.rng.uniform(minx, maxx), self.rng.uniform(miny, maxy)])
            if inner.contains(shapely.Point(p)) and all(np.linalg.norm(p - q) > 2.6 for q in pts):
                pts.append(p)
        return pts


# --------------------------------------------------------------------------- rooms


def _long_edges(b: _Builder, room: _Room, k: int) -> list[_Edge]:
    return sorted(b.room_edges(room, 1.5), key=lambda e: -e.length)[:k]


def _axis_dir(v: np.ndarray) -> np.ndarray:
    """The world axis direction (+-x, +-y) nearest to ``v``: groups line up with the walls."""
    k = int(np.argmax(np.abs(v)))
    out = np.zeros(2)
    out[k] = 1.0 if v[k] >= 0 else -1.0
    return out


def _cells(b: _Builder, room: _Room, size: tuple[float, float]) -> list[np.ndarray]:
    """Centres of a grid of cells over the room (each about ``size`` metres), with walkways
    0.9 m wide between them kept free; cells that fall outside an L-shaped room are dropped."""
    rng = b.rng
    minx, miny, maxx, maxy = room.polygon.bounds
    nx = max(1, int(round((maxx - minx) / rng.uniform(*size))))
    ny = max(1, int(round((maxy - miny) / rng.uniform(*size))))
    cw, ch = (maxx - minx) / nx, (maxy - miny) / ny
    inner = room.polygon.buffer(-0.2, join_style="mitre")
    out = []
    for i in range(nx):
        for j in range(ny):
            core = shapely_box(minx + i * cw + 0.45, miny + j * ch + 0.45, minx + (i + 1) * cw - 0.45,
                               miny + (j + 1) * ch - 0.45)
            if core.area > 0 and inner.intersection(core).area > 0.8 * core.area:
                out.append(np.array([minx + (i + 0.5) * cw, miny + (j + 0.5) * ch]))
    for i in range(1, nx):
        x = minx + i * cw
        b.layout.keepouts.append(shapely_box(x - 0.45, miny, x + 0.45, maxy).intersection(room.polygon))
    for j in range(1, ny):
        y = miny + j * ch
        b.layout.keepouts.append(shapely_box(minx, y - 0.45, maxx, y + 0.45).intersection(room.polygon))
    order = rng.permutation(len(out))
    return [out[k] for k in order]


def _group(b: _Builder, room: _Room, centre: np.ndarray, kind: str) -> int:
    rng = b.rng
    to_centre = np.asarray(room.polygon.centroid.coords[0]) - centre
    facing = _axis_dir(to_centre if np.linalg.norm(to_centre) > 0.4 else rng.normal(0, 1, 2))
    c = centre + rng.uniform(-0.2, 0.2, 2)
    if kind == "seating":
        return b.seating_group(room, c, facing)
    if kind == "dining":
        return b.table_group(room, c, "dining", "chair", int(rng.integers(4, 7)))
    if kind == "round":
        return b.table_group(room, c, "round", "chair" if rng.random() < 0.7 else "office_chair",
                             int(rng.integers(3, 5)))
    if kind == "meeting":
        return b.table_group(room, c, "dining" if rng.random() < 0.7 else "round",
                             "chair" if rng.random() < 0.5 else "office_chair", int(rng.integers(5, 9)))
    raise ValueError(kind)


def _office(b: _Builder, room: _Room, small: bool) -> None:
    rng = b.rng
    area = room.polygon.area
    n_desks = int(min(rng.integers(2, 4), max(1, area // 7)))
    chair = b.assets.pick("office_chair")
    desks = 0
    for _ in range(24):
        if desks >= n_desks:
            break
        edges = _long_edges(b, room, 4)
        if not edges:
            break
        e = edges[int(rng.integers(len(edges)))]
        if e.length < 2.0:
            continue
        if b.desk_station(room, e, float(rng.uniform(0.9, e.length - 0.9)), chair if rng.random() < 0.7 else None):
            desks += 1
    if area > 15 and rng.random() < (0.6 if small else 0.85):
        for c in b.centres(room, 1.4, 4):
            if _group(b, room, c, "round" if rng.random() < 0.5 else "dining"):
                break
    b.along_walls(room, ["storage_tall", "storage_low", "storage_tall"], int(rng.integers(1, 3)))
    b.along_walls(room, ["chair", "chair", "armchair"], int(rng.integers(1, 3)))


def _meeting(b: _Builder, room: _Room) -> None:
    rng = b.rng
    cands = [np.asarray(room.polygon.centroid.coords[0])] + b.centres(room, 1.6, 3)
    for c in cands:
        if _group(b, room, c, "meeting"):
            break
    if rng.random() < 0.6:
        b.along_walls(room, ["tv_stand"], 1)
    b.along_walls(room, ["storage_low", "storage_tall", "chair"], int(rng.integers(1, 3)))


def _lounge(b: _Builder, room: _Room, big: bool) -> None:
    rng = b.rng
    if rng.random() < 0.4:
        b.along_walls(room, ["sofa"], 1)
    cells = _cells(b, room, (3.3, 4.0) if big else (2.8, 3.6))
    kinds = ["seating", "dining", "seating", "round", "dining", "seating", "round", "dining", "seating"]
    if not big:
        kinds = ["seating", "round" if rng.random() < 0.5 else "dining", "seating"]
    for c, kind in zip(cells, kinds, strict=False):
        _group(b, room, c, kind)
    b.along_walls(room, ["storage_tall", "storage_tall", "storage_low"], int(rng.integers(2, 5)) if big else 1)
    if rng.random() < 0.5:
        b.along_walls(room, ["tv_stand"], 1)
    if rng.random() < 0.35:
        b.along_walls(room, ["fridge"], 1)
    b.along_walls(room, ["armchair", "side", "chair"], int(rng.integers(1, 4)))


def _kitchen(b: _Builder, room: _Room) -> None:
    rng = b.rng
    edges = _long_edges(b, room, 2)
    if edges:
        b.along_walls(room, ["storage_low"], int(rng.integers(2, 4)), edges[:1])
    b.along_walls(room, ["fridge"], 1)
    for c in [np.asarray(room.polygon.centroid.coords[0])] + b.centres(room, 1.5, 3):
        if _group(b, room, c, "dining" if rng.random() < 0.7 else "round"):
            break
    b.along_walls(room, ["stool", "chair", "storage_tall"], int(rng.integers(1, 3)))


# --------------------------------------------------------------------------- structure


def _tiles(poly: Polygon, z: float, tx: float, ty: float, colour_of, stagger: np.ndarray | None = None,
           along_y: bool = False) -> trimesh.Trimesh | None:
    """A horizontal polygon cut into ``tx`` x ``ty`` tiles (rows shifted by ``stagger``), one colour each."""
    if along_y:
        poly = affinity.affine_transform(poly, [0, 1, 1, 0, 0, 0])  # swap x and y
    minx, miny, maxx, maxy = poly.bounds
    meshes = []
    nj = int(math.ceil((maxy - miny) / ty))
    for j in range(nj):
        off = 0.0 if stagger is None else float(stagger[j % len(stagger)]) * tx
        for i in range(-1, int(math.ceil((maxx - minx) / tx)) + 1):
            x0 = minx + i * tx + off
            cell = shapely_box(x0, miny + j * ty, x0 + tx, miny + (j + 1) * ty).intersection(poly)
            for g in getattr(cell, "geoms", [cell]):
                if g.is_empty or g.geom_type != "Polygon" or g.area < 1e-6:
                    continue
                v2, f = trimesh.creation.triangulate_polygon(g, engine="earcut")
                if along_y:
                    v2 = v2[:, ::-1]
                    f = f[:, ::-1]
                meshes.append(_colored(trimesh.Trimesh(np.c_[v2, np.full(len(v2), z)], f, process=False),
                                       colour_of(i, j)))
    return trimesh.util.concatenate(meshes) if meshes else None


def _floor(room: _Room, poly: Polygon, rng: np.random.Generator) -> trimesh.Trimesh | None:
    base, alt = room.floor_rgb
    if room.floor == "tiles":
        s = float(rng.uniform(0.3, 0.6))
        jit = rng.uniform(0.93, 1.07, (97, 89))
        return _tiles(poly, 0.0, s, s, lambda i, j: base * jit[i % 97, j % 89])
    if room.floor == "checker":
        s = float(rng.uniform(0.3, 0.5))
        return _tiles(poly, 0.0, s, s, lambda i, j: base if (i + j) % 2 else alt)
    if room.floor == "planks":
        w, length = float(rng.uniform(0.12, 0.22)), float(rng.uniform(0.9, 1.6))
        jit = rng.uniform(0.86, 1.12, (97, 89))
        return _tiles(poly, 0.0, length, w, lambda i, j: base * jit[i % 97, j % 89], stagger=rng.uniform(0, 1, 13),
                      along_y=bool(rng.random() < 0.5))
    jit = rng.uniform(0.97, 1.03, (97, 89))
    return _tiles(poly, 0.0, 0.5, 0.5, lambda i, j: base * jit[i % 97, j % 89])


def _opening_rect(e: _Edge, s0: float, s1: float, t: float) -> Polygon:
    n = e.normal
    return Polygon([e.point(s0) + n * 0.01, e.point(s1) + n * 0.01, e.point(s1) - n * (t + 0.02),
                    e.point(s0) - n * (t + 0.02)])


def _prism(poly: Polygon, z0: float, z1: float) -> trimesh.Trimesh:
    m = trimesh.creation.extrude_polygon(poly, z1 - z0, engine="earcut")
    m.apply_translation([0.0, 0.0, z0])
    return m


def _colour_walls(mesh: trimesh.Trimesh, b: _Builder) -> trimesh.Trimesh:
    """Each wall face takes the colour of the room it faces (accent walls, exterior grey)."""
    normals = np.asarray(mesh.face_normals)
    cent = np.asarray(mesh.triangles_center)
    probe = cent[:, :2] + normals[:, :2] * 0.04
    cols = np.tile(np.array([198.0, 198.0, 196.0]), (len(cent), 1))
    vertical = np.abs(normals[:, 2]) < 0.3
    for p in b.passages:
        inside = shapely.contains_xy(p.polygon.buffer(1e-4), probe[:, 0], probe[:, 1])
        cols[inside] = b.rooms[p.rooms[0]].wall_rgb
    for r in b.rooms:
        inside = vertical & shapely.contains_xy(r.polygon.buffer(1e-4), probe[:, 0], probe[:, 1])
        cols[inside] = r.wall_rgb
        if r.accent is not None:
            d, rgb = r.accent
            cols[inside & (normals[:, :2] @ d > 0.95)] = rgb
    return _colored(mesh, cols)


def _wall_strips(b: _Builder, room: _Room, z0: float, z1: float, offset: float, tile: float | None,
                 colour: np.ndarray, skip_windows: bool) -> list[trimesh.Trimesh]:
    """Thin strips (or tiles) on the room's wall faces between openings, ``offset`` off the wall."""
    out: list[trimesh.Trimesh] = []
    passages = [p.polygon.buffer(0.01) for p in b.passages]
    jit = b.rng.uniform(0.94, 1.06, 503)
    for e in b.room_edges(room, 0.2):
        mid = e.point(e.length / 2)
        if any(p.contains(shapely.Point(mid)) for p in passages):
            continue
        cuts = sorted((a, c) for ee, a, c, kind, _ in b.layout.openings if ee is e and (kind == "door" or skip_windows))
        s = 0.0
        for a, c in [*cuts, (e.length, e.length)]:
            if a - s > 0.05:
                p0, p1 = e.point(s) + e.normal * offset, e.point(a) + e.normal * offset
                if tile is None:
                    out.append(_slab(p0, p1, e.normal, offset, z0, z1, colour))
                else:
                    length = a - s
                    n_u, n_v = max(1, int(round(length / tile))), max(1, int(round((z1 - z0) / tile)))
                    for i in range(n_u):
                        q0 = e.point(s + length * i / n_u) + e.normal * offset
                        q1 = e.point(s + length * (i + 1) / n_u - 0.003) + e.normal * offset
                        for j in range(n_v):
                            za = z0 + (z1 - z0) * j / n_v
                            zb = z0 + (z1 - z0) * (j + 1) / n_v - 0.003
                            out.append(_slab(q0, q1, e.normal, 0.004, za, zb, colour * jit[(i * 31 + j) % 503]))
            s = c
    return out


def _structure(b: _Builder) -> list[StructurePart]:
    lay, H, t, rng = b.layout, b.H, b.t, b.rng
    fp = lay.floorplan
    cuts = [_opening_rect(e, a, c, t) for e, a, c, _, _ in lay.openings]
    ring = fp.buffer(t, join_style="mitre").difference(fp)
    if cuts:
        ring = ring.difference(unary_union(cuts))
    pieces = [_prism(g, 0.0, H) for g in getattr(ring, "geoms", [ring]) if g.area > 1e-6]
    glass: list[trimesh.Trimesh] = []
    frames: list[trimesh.Trimesh] = []
    backs: list[trimesh.Trimesh] = []
    for (e, a, c, kind, obj), rect in zip(lay.openings, cuts, strict=True):
        rect = rect.intersection(fp.buffer(t, join_style="mitre")).difference(fp)
        if kind == "door":
            dh = lay.door_heights[obj.id]
            pieces.append(_prism(rect, dh, H))
            backs.append(_room_behind(e, (a + c) / 2, c - a, t, dh, rng))
        else:
            z0, z1 = next((w0, w1) for ee, s0, s1, w0, w1 in lay.windows if ee is e and s0 == a)
            pieces += [_prism(rect, 0.0, z0), _prism(rect, z1, H)]
            n = e.normal
            pa, pb = e.point(a), e.point(c)
            frames.append(_slab(pa + n * 0.03, pb + n * 0.03, n, t + 0.03, z0 - 0.04, z0, (200, 200, 204)))
            for sx in np.linspace(a, c, max(2, int(round((c - a) / 1.2)) + 1)):
                q = e.point(float(sx))
                frames.append(_slab(q - e.direction * 0.03, q + e.direction * 0.03, n, t, z0, z1, (200, 200, 204)))
            glass.append(_slab(pa - n * (t / 2 - 0.005), pb - n * (t / 2 - 0.005), n, 0.01, z0, z1, (170, 210, 225)))
    for p in b.passages:
        pieces.append(_prism(p.polygon, p.height, H))
    walls = _colour_walls(trimesh.util.concatenate(pieces), b)
    extra: list[trimesh.Trimesh] = [walls, *frames]
    for r in b.rooms:
        extra += _wall_strips(b, r, 0.0, 0.08, 0.012, None, r.base_rgb, skip_windows=False)
        if r.band is not None:
            kind, top, rgb = r.band
            tile = float(rng.uniform(0.15, 0.3)) if kind == "tiles" else None
            extra += _wall_strips(b, r, 0.08, top, 0.006 if kind == "dado" else 0.004, tile, rgb,
                                  skip_windows=kind == "tiles")
    wall_mesh = trimesh.util.concatenate(extra)
    parts = [StructurePart("walls", wall_mesh, np.zeros(len(wall_mesh.faces), bool))]
    # Floors: each room's pattern, doorways, and plain concrete under the walls and outside.
    floors = [m for m in (_floor(r, r.polygon, rng) for r in b.rooms) if m is not None]
    for p in b.passages:
        m = _tiles(p.polygon, 0.0, 0.5, 0.5, lambda i, j: (140, 136, 130))
        if m is not None:
            floors.append(m)
    rest = fp.buffer(t + 2.5, join_style="mitre").difference(unary_union([r.polygon for r in b.rooms]
                                                                          + [p.polygon for p in b.passages]))
    concrete = rng.uniform(0.95, 1.05, (97, 89))
    m = _tiles(rest, 0.0, 1.0, 1.0, lambda i, j: np.array([150.0, 148.0, 144.0]) * concrete[i % 97, j % 89])
    if m is not None:
        floors.append(m)
    floor = trimesh.util.concatenate(floors)
    parts.append(StructurePart("floor", floor, np.zeros(len(floor.faces), bool)))
    lights = int(rng.integers(0, 4))
    ceil_rgb = np.array([238.0, 238.0, 236.0]) * rng.uniform(0.95, 1.0)
    ceiling = _tiles(fp.buffer(t, join_style="mitre"), H, 0.6, 0.6,
                     lambda i, j: (250, 250, 246) if (i + lights) % 4 == 0 and j % 3 == 1 else ceil_rgb)
    ceiling.invert()
    parts.append(StructurePart("ceiling", ceiling, np.zeros(len(ceiling.faces), bool)))
    if backs:
        m = trimesh.util.concatenate(backs)
        parts.append(StructurePart("rooms_behind_doors", m, np.zeros(len(m.faces), bool)))
    if glass:
        m = trimesh.util.concatenate(glass)
        parts.append(StructurePart("window_glass", m, np.ones(len(m.faces), bool)))
        parts.append(_outdoor_backdrop(lay, H))
    return parts


# --------------------------------------------------------------------------- checks and assembly

#: Per kind: (min, max) objects of the evaluation classes, and the least chairs, tables, doors.
COUNT_TARGETS: dict[str, tuple[tuple[int, int], dict[str, int]]] = {
    "unseen_office": ((7, 13), {"chair": 3, "table": 2, "door": 1}),
    "unseen_lounge": ((15, 30), {"chair": 7, "table": 4, "door": 2}),
    "unseen_suite": ((12, 28), {"chair": 5, "table": 3, "door": 2}),
}


def _problems(scene: Scene, b: _Builder) -> list[str]:
    """What keeps a drawn layout from being accepted (empty: accepted)."""
    from scipy import ndimage

    from assetmap.synth.trajectory import TrajectoryConfig, _Grid

    out = []
    counts = scene.counts()
    (lo, hi), least = COUNT_TARGETS[scene.name]
    n_eval = sum(counts.get(c, 0) for c in EVAL_CATEGORIES)
    if not lo <= n_eval <= hi:
        out.append(f"{n_eval} objects of the evaluation classes, want {lo}-{hi}")
    out += [f"{counts.get(c, 0)} {c}s, want >= {k}" for c, k in least.items() if counts.get(c, 0) < k]
    grid = _Grid(scene, TrajectoryConfig())
    labels, _ = ndimage.label(grid.free)
    if not grid.free.any():
        return [*out, "no free space"]
    main = np.bincount(labels[grid.free]).argmax()
    gx, gy = np.meshgrid(grid.xs, grid.ys, indexing="ij")
    reach = labels == main
    for r in b.rooms:
        if not (reach & shapely.contains_xy(r.polygon, gx, gy)).any():
            out.append(f"room {r.index} ({r.kind}) cannot be reached")
    pts = np.c_[gx[reach], gy[reach]]
    for o in scene.objects:
        if o.category in EVAL_CATEGORIES:
            d = np.linalg.norm(pts - o.box.center[:2], axis=1).min() - float(o.box.size[:2].max()) / 2
            if d > 2.5:
                out.append(f"object {o.id} ({o.label}) is {d:.1f} m from where the robot can go")
    return out


def _rotate(scene: Scene, yaw: float) -> None:
    """Turn the scene about the world origin by ``yaw`` (in place)."""
    T, R = yaw_transform(yaw), rot_z(yaw)
    scene.floorplan = affinity.rotate(scene.floorplan, yaw, origin=(0.0, 0.0), use_radians=True)
    for o in scene.objects:
        o.T_world_object = T @ o.T_world_object
        o.box = OrientedBox(R @ o.box.center, o.box.size, R @ o.box.R_world_box)
    for s in scene.structure:
        s.mesh.apply_transform(T)
    for op in scene.openings:
        op.center, op.normal = R[:2, :2] @ op.center, R[:2, :2] @ op.normal


def _assemble(b: _Builder, seed: int, structure: bool) -> Scene:
    """The scene of a drawn layout; its building is made only when ``structure`` (the checks do not need it)."""
    lay = b.layout
    openings = [WallOpening(kind, (e.point(a) + e.point(c)) / 2, e.normal, c - a) for e, a, c, kind, _ in lay.openings]
    for p in b.passages:
        (x0, y0, x1, y1) = p.polygon.bounds
        along_x = (x1 - x0) > (y1 - y0)
        centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        room = b.rooms[p.rooms[0]].polygon
        normal = np.array([0.0, 1.0]) if along_x else np.array([1.0, 0.0])
        if not room.contains(shapely.Point(centre + normal * 0.5)):
            normal = -normal
        openings.append(WallOpening("doorway", centre, normal, max(x1 - x0, y1 - y0)))
    return Scene(name=b.kind, seed=seed, floorplan=lay.floorplan, objects=lay.objects,
                 structure=_structure(b) if structure else [], openings=openings, wall_height_m=b.H)


def make_unseen_scene(kind: str, seed: int, config: UnseenConfig | None = None) -> Scene:
    """A scene of the unseen split (``kind`` in ``UNSEEN_KINDS``), deterministic in ``seed``.

    Raises:
        ValueError: unknown kind; a config that is not an ``UnseenConfig``; ``cad="require"``
            and the shared furniture folder is not found.
    """
    if kind not in UNSEEN_KINDS:
        raise ValueError(f"unknown unseen scene {kind!r}; choose one of {', '.join(UNSEEN_KINDS)}")
    if config is not None and not isinstance(config, UnseenConfig):
        raise ValueError(f"{kind}: scenes of the unseen split take an UnseenConfig, got {type(config).__name__}")
    config = config or UnseenConfig()
    furniture = None
    if config.cad != "off":
        furniture = load_shared_furniture(config.shared_data)
        if furniture is None:
            msg = (f"{kind}: the shared furniture folder was not found (set ASSETMAP_SHARED_DATA or put shared/ "
                   "beside the repository)")
            if config.cad == "require":
                raise ValueError(msg)
            log.warning("%s; furnishing with held-out procedural models only", msg)
    kind_id = UNSEEN_KINDS.index(kind) + 11
    best: tuple[int, _Builder, list[str]] | None = None
    for attempt in range(config.max_attempts):
        rng = np.random.default_rng([int(seed), kind_id, attempt])
        try:
            b = _Builder(kind, config, rng, furniture)
        except RuntimeError as e:
            log.debug("%s seed %d attempt %d: %s", kind, seed, attempt, e)
            continue
        _furnish(b)
        problems = _problems(_assemble(b, seed, structure=False), b)
        if best is None or len(problems) < len(best[2]):
            best = (attempt, b, problems)
        if not problems:
            break
        log.debug("%s seed %d attempt %d rejected: %s", kind, seed, attempt, "; ".join(problems))
    if best is None:
        raise RuntimeError(f"{kind} seed {seed}: no floor plan could be drawn")
    attempt, b, problems = best
    scene = _assemble(b, seed, structure=True)
    if problems:
        log.warning("%s seed %d: no layout passed every check in %d attempts; using attempt %d (%s)", kind, seed,
                    config.max_attempts, attempt, "; ".join(problems))
    yaw = float(np.random.default_rng([int(seed), kind_id, 999]).uniform(-math.pi, math.pi)) if config.random_yaw else 0.0
    rooms_meta = [{"index": r.index, "kind": r.kind, "area_m2": round(float(r.polygon.area), 2), "floor": r.floor,
                   "band": None if r.band is None else r.band[0], "accent_wall": r.accent is not None,
                   "polygon": np.round(np.asarray(affinity.rotate(r.polygon, yaw, origin=(0.0, 0.0), use_radians=True)
                                                  .exterior.coords)[:-1], 4).tolist()}
                  for r in b.rooms]
    _rotate(scene, yaw)
    sources: dict[str, int] = {}
    for o in scene.objects:
        key = (o.source or "").split(":", 1)[0]
        sources[key] = sources.get(key, 0) + 1
    scene.metadata = {
        "counts": scene.counts(), "variants": 0, "split": "unseen", "area_m2": round(float(scene.floorplan.area), 2),
        "rooms": rooms_meta, "doorways": len(b.passages), "wall_height_m": b.H, "wall_thickness_m": b.t,
        "yaw_rad": round(yaw, 6), "sources": dict(sorted(sources.items())),
        "cad_models": furniture is not None, "tucked": [list(p) for p in b.tucked],
        "on_top": [list(p) for p in b.on_top], "door_recess_m": {str(k): v for k, v in b.door_recess.items()},
        "attempt": attempt, "checks": problems or "passed",
    }
    log.info("scene %s seed %d: %s, rooms %s, %d tucked, sources %s", kind, seed, scene.counts(),
             [r.kind for r in b.rooms], len(b.tucked), sources)
    return scene


def _furnish(b: _Builder) -> None:
    rng = b.rng
    if b.kind == "unseen_office":
        b.add_doors(b.rooms, int(rng.integers(1, 3)))
        if rng.random() < 0.4:
            b.add_windows(b.rooms[0], 1)
        _office(b, b.rooms[0], small=False)
    elif b.kind == "unseen_lounge":
        b.add_doors(b.rooms, int(rng.integers(2, 4)))
        b.add_windows(b.rooms[0], int(rng.integers(1, 3)))
        _lounge(b, b.rooms[0], big=True)
    else:
        b.add_doors(b.rooms, max(2, len(b.rooms) - int(rng.integers(0, 2))))
        for r in b.rooms:
            if rng.random() < 0.4:
                b.add_windows(r, 1)
        for r in b.rooms:
            {"office": lambda r: _office(b, r, small=True), "meeting": lambda r: _meeting(b, r),
             "lounge": lambda r: _lounge(b, r, big=False), "kitchen": lambda r: _kitchen(b, r)}[r.kind](r)
    _place_clutter(b.layout, int(rng.integers(2, 5)) * len(b.rooms) + (3 if b.kind == "unseen_lounge" else 0))


__all__ = ["COUNT_TARGETS", "ROLES", "UNSEEN_KINDS", "UnseenConfig", "make_unseen_scene"]
