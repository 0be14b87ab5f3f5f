"""The shared third-party furniture models as held-out scene furniture (never library assets).

``shared/data/furniture`` holds 92 GLB models by Kenney, Quaternius, Poly Haven and
Khronos/Wayfair (CC0 and CC BY 4.0; credits in that folder's ``ATTRIBUTION.md``): +Y up,
metres, origin at the bottom centre, no common facing direction. This module reads them
**at run time from that folder** (never copied into the repository) into the library's
frame: z up, metres (true scale, as authored), origin at the footprint centre on the
floor, front toward +x.

* **Where**: ``$ASSETMAP_SHARED_DATA`` (the ``shared`` folder, its ``data`` folder or the
  ``furniture`` folder itself), else ``<repository>/../shared/data/furniture``.
  :func:`find_furniture_dir` returns None when neither exists.
* **Categories**: the catalog's chair and sofa become ``chair`` (label "couch" for
  sofas), table and desk ``table``, door ``door``, cabinet and shelf ``storage``, monitor
  ``monitor``; the laptop is clutter, the fridge ``other``; beds, benches, the ottoman,
  wall-hung cabinets and a frame without a leaf are left out (:data:`EXCLUDED`).
* **Facing**: :data:`FRONT_AXIS` gives, per model, the glTF axis its front faces (the
  seat's open side, a cabinet's doors, a screen), checked by eye on rendered views; a
  model missing from it gets a geometric guess (the side away from the backrest for
  seats, the screen side for monitors, the most open side otherwise).
* **Size check**: every model's extents are checked against :data:`SIZE_LIMITS` for its
  role (a chair 0.4-1.25 m tall, a door 1.9-2.4 m ...); implausible ones are skipped with
  the reason logged and kept in :attr:`FurnitureSet.skipped`.
"""

from __future__ import annotations

import functools
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from assetmap.assets.library import T_ZUP_FROM_GLTF, read_mesh_file
from assetmap.io.atomic import read_json

log = logging.getLogger(__name__)

ENV_VAR = "ASSETMAP_SHARED_DATA"
"""Environment variable naming the shared data folder."""

# Front of each model, as the glTF axis it faces (keys: "<source>/<name>" of catalog.json).
FRONT_AXIS: dict[str, str] = {
    "polyhaven/painted_wooden_cabinet": "+z", "polyhaven/painted_wooden_cabinet_02": "+z",
    "polyhaven/painted_wooden_stool": "+z", "polyhaven/sofa_03": "+z", "polyhaven/wooden_bookshelf_worn": "+z",
    "polyhaven/wooden_table_02": "-z", "khronos/SheenChair": "+z", "khronos/GlamVelvetSofa": "+z",
    "kenney/chair": "-z", "kenney/chairCushion": "-z", "kenney/chairDesk": "-z", "kenney/chairRounded": "-z",
    "kenney/stoolBar": "+x", "kenney/stoolBarSquare": "-x", "kenney/loungeChair": "-z",
    "kenney/loungeChairRelax": "-z", "kenney/loungeSofa": "-z", "kenney/loungeSofaLong": "-z",
    "kenney/loungeSofaCorner": "+x", "kenney/table": "+z", "kenney/tableCloth": "+z", "kenney/tableCoffee": "+z",
    "kenney/tableCoffeeGlass": "+z", "kenney/tableCoffeeSquare": "+x", "kenney/tableCoffeeGlassSquare": "+x",
    "kenney/tableCross": "+z", "kenney/tableCrossCloth": "+z", "kenney/tableGlass": "+z", "kenney/tableRound": "+x",
    "kenney/sideTable": "-z", "kenney/sideTableDrawers": "-z", "kenney/desk": "-z", "kenney/deskCorner": "+x",
    "kenney/doorway": "+z", "kenney/doorwayFront": "+z", "kenney/bookcaseClosed": "-z",
    "kenney/bookcaseClosedDoors": "-z", "kenney/bookcaseClosedWide": "-z", "kenney/bookcaseOpen": "+z",
    "kenney/bookcaseOpenLow": "+z", "kenney/cabinetBed": "-z", "kenney/cabinetBedDrawer": "-z",
    "kenney/cabinetBedDrawerTable": "-z", "kenney/cabinetTelevision": "-z", "kenney/cabinetTelevisionDoors": "-z",
    "kenney/kitchenCabinet": "-z", "kenney/kitchenCabinetDrawer": "-z", "kenney/computerScreen": "-z",
    "kenney/televisionModern": "-z", "kenney/televisionVintage": "-z", "kenney/laptop": "+x",
    "kenney/kitchenFridge": "-z", "quaternius/March2019_Chair": "+z", "quaternius/March2019_OfficeChair": "+z",
    "quaternius/March2019_Stool": "-x", "quaternius/March2019_Sofa": "+z", "quaternius/March2019_Sofa2": "+z",
    "quaternius/March2019_Sofa3": "+z", "quaternius/March2019_Sofa_individual": "+z",
    "quaternius/March2019_Table": "+x", "quaternius/March2019_Table2": "+x", "quaternius/March2019_Desk": "+z",
    "quaternius/March2019_Door1": "+z", "quaternius/March2019_Door2": "+z", "quaternius/March2019_Door3": "+z",
    "quaternius/March2019_Closet": "+z", "quaternius/March2019_ShortCloset": "+z",
    "quaternius/March2019_NightStand": "+z", "quaternius/March2019_Bookcase": "+z",
    "quaternius/March2019_Bookcase_Books": "+z", "quaternius/Oct2017_Chair": "+x",
    "quaternius/Oct2017_ChairCushioned": "+x", "quaternius/Oct2017_Stool": "-z", "quaternius/Oct2017_Sofa": "+x",
    "quaternius/Oct2017_SofaDouble": "+x", "quaternius/Oct2017_SofaLong": "+x", "quaternius/Oct2017_Table": "-z",
    "quaternius/Oct2017_CoffeeTable": "+x", "quaternius/Oct2017_BookCaseBooks": "+x",
    "quaternius/Oct2017_Closet": "-x",
}

# Yaw (about z, after the y-up to z-up turn) that brings a glTF axis to +x.
_YAW_OF_AXIS = {"+z": 0.0, "+x": -np.pi / 2, "-z": np.pi, "-x": np.pi / 2}

#: Models left out, with the reason.
EXCLUDED: dict[str, str] = {
    "kenney/kitchenCabinetUpper": "wall-hung cabinet (does not stand on the floor)",
    "kenney/bathroomCabinet": "wall-hung cabinet (does not stand on the floor)",
    "kenney/doorwayOpen": "a door frame without a leaf",
    "kenney/bench": "a bench (filed under 'other'; not a benchmark class here)",
    "kenney/benchCushion": "a bench (filed under 'other'; not a benchmark class here)",
    "kenney/loungeSofaOttoman": "an ottoman (filed under 'other'; not a benchmark class here)",
}

#: Catalog entries whose category is corrected: (category, label, role).
CORRECTIONS: dict[str, tuple[str, str, str]] = {
    # Filed as a cabinet, but it is a console table with a drawer under its top.
    "kenney/sideTableDrawers": ("table", "side table", "side"),
}

#: (height range, horizontal extent range) in metres per role; outside it a model is skipped.
SIZE_LIMITS: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "chair": ((0.40, 1.25), (0.25, 1.20)), "office_chair": ((0.75, 1.25), (0.45, 0.90)),
    "stool": ((0.40, 0.90), (0.25, 0.70)), "armchair": ((0.55, 1.20), (0.55, 1.20)),
    "sofa": ((0.55, 1.15), (0.60, 3.20)), "dining": ((0.60, 0.85), (0.50, 3.00)),
    "round": ((0.60, 0.85), (0.50, 1.80)), "coffee": ((0.30, 0.55), (0.40, 1.80)),
    "side": ((0.40, 0.85), (0.30, 1.20)), "desk": ((0.65, 0.85), (0.50, 2.20)),
    "door": ((1.90, 2.40), (0.02, 1.40)), "storage_tall": ((1.20, 2.30), (0.20, 2.20)),
    "storage_low": ((0.30, 1.20), (0.25, 2.20)), "tv_stand": ((0.30, 0.80), (0.40, 2.20)),
    "monitor": ((0.25, 0.80), (0.05, 1.00)), "television": ((0.30, 1.10), (0.05, 1.60)),
    "laptop": ((0.01, 0.30), (0.20, 0.42)), "fridge": ((1.20, 2.10), (0.50, 1.00)),
}


@dataclass(frozen=True)
class FurnitureModel:
    """One third-party model, ready to place.

    Attributes:
        key: ``"<source>/<name>"`` of the catalog (``"kenney/chairDesk"``).
        category: canonical category (chair, table, door, storage, monitor, other, clutter).
        label: fine label ("office chair", "couch", "bookcase" ...).
        role: what the scene generator uses it as (see :data:`SIZE_LIMITS`).
        file: the GLB path.
        licence: SPDX id from the catalog.
        front_axis: the glTF axis its front faces; ``"guess:..."`` when not in :data:`FRONT_AXIS`.
        mesh: z up, metres, origin at the footprint centre on the floor, front +x,
            per-face colours. Shared between placements: do not modify.
    """

    key: str
    category: str
    label: str
    role: str
    file: Path
    licence: str
    front_axis: str
    mesh: trimesh.Trimesh = field(repr=False, compare=False)

    @property
    def source(self) -> str:
        """The provenance written to the ground truth: ``"cad:<source>/<name>"``."""
        return f"cad:{self.key}"

    @property
    def extents(self) -> np.ndarray:
        return np.asarray(self.mesh.extents, dtype=np.float64)


@dataclass
class FurnitureSet:
    """The usable models of a furniture folder and the ones left out.

    Attributes:
        root: the folder.
        models: the usable models, in catalog order.
        skipped: ``(key, reason)`` for every model left out.
    """

    root: Path
    models: list[FurnitureModel]
    skipped: list[tuple[str, str]]

    def by_role(self, role: str) -> list[FurnitureModel]:
        return [m for m in self.models if m.role == role]

    def roles(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for m in self.models:
            out[m.role] = out.get(m.role, 0) + 1
        return dict(sorted(out.items()))


def _repo_shared() -> Path:
    # src/assetmap/assets/<this file>: parents[3] is the repository, its parent holds shared/.
    return Path(__file__).resolve().parents[4] / "shared"


def find_furniture_dir(path: str | Path | None = None) -> Path | None:
    """The furniture folder (holding ``catalog.json``), or None when it cannot be found.

    Args:
        path: a folder to use instead of the environment: the ``shared`` folder, its
            ``data`` folder or the ``furniture`` folder itself.
    """
    candidates: list[Path] = []
    if path is not None:
        candidates.append(Path(path))
    else:
        env = os.environ.get(ENV_VAR)
        if env:
            candidates.append(Path(env))
        candidates.append(_repo_shared())
    for base in candidates:
        for sub in (Path("."), Path("furniture"), Path("data") / "furniture"):
            if (base / sub / "catalog.json").is_file():
                return (base / sub).resolve()
    return None


def _role(category: str, sub: str, name: str, extents: np.ndarray) -> tuple[str, str, str] | None:
    """(our category, label, role) of a catalog entry, or None when the category is not used."""
    height, long_side = float(extents[2]), float(max(extents[0], extents[1]))
    lname = name.lower()
    if category == "chair":
        if sub in ("stool", "bar_stool"):
            return "chair", "barstool" if height > 0.7 else "stool", "stool"
        if sub in ("armchair", "lounge_chair", "recliner"):
            return "chair", "armchair", "armchair"
        if sub == "office_chair":
            return "chair", "office chair", "office_chair"
        return "chair", "chair", "chair"
    if category == "sofa":
        if long_side < 1.2:
            return "chair", "armchair", "armchair"
        return "chair", "couch", "sofa"
    if category == "table":
        if height < 0.55:
            return "table", "coffee table", "coffee"
        if sub == "console_table" or "side" in lname:
            return "table", "side table", "side"
        if sub == "round_table" or "round" in lname:
            return "table", "round table", "round"
        return "table", "table", "dining"
    if category == "desk":
        return "table", "desk", "desk"
    if category == "door":
        return "door", "door", "door"
    if category in ("cabinet", "shelf"):
        label = "bookcase" if "bookcase" in lname else ("shelf" if category == "shelf" else "cabinet")
        if sub == "tv_stand":
            return "storage", "media cabinet", "tv_stand"
        if sub == "nightstand":
            label = "bedside cabinet"
        return "storage", label, "storage_tall" if height >= 1.2 else "storage_low"
    if category == "monitor":
        if "television" in lname:
            return "monitor", "television", "television"
        return "monitor", "monitor", "monitor"
    if category == "other":
        if "laptop" in lname:
            return "clutter", "laptop", "laptop"
        if "fridge" in lname:
            return "other", "fridge", "fridge"
    return None


def _guess_front(mesh: trimesh.Trimesh, role: str) -> str:
    """The glTF axis a model's front most likely faces (for models missing from FRONT_AXIS)."""
    import open3d as o3d

    lo, hi = mesh.bounds
    if role in ("chair", "office_chair", "armchair", "sofa", "stool"):
        pts, _ = trimesh.sample.sample_surface(mesh, 4000, seed=0)
        top = pts[pts[:, 2] > lo[2] + 0.7 * (hi[2] - lo[2])]
        off = (top[:, :2].mean(axis=0) - (lo[:2] + hi[:2]) / 2) / np.maximum((hi[:2] - lo[:2]) / 2, 1e-6)
        k = int(np.argmax(np.abs(off)))
        back = ("+x", "+y")[k] if off[k] > 0 else ("-x", "-y")[k]
        front_zup = {"+x": "-x", "-x": "+x", "+y": "-y", "-y": "+y"}[back]
    else:
        rs = o3d.t.geometry.RaycastingScene()
        rs.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                         o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
        openness = {}
        for name, ax, sgn in (("+x", 0, 1), ("+y", 1, 1), ("-x", 0, -1), ("-y", 1, -1)):
            other = 1 - ax
            u, z = np.meshgrid(np.linspace(lo[other], hi[other], 26)[1:-1],
                               np.linspace(lo[2] + 0.05 * (hi[2] - lo[2]), hi[2] - 0.05 * (hi[2] - lo[2]), 24))
            o = np.zeros((u.size, 3))
            o[:, other], o[:, 2] = u.ravel(), z.ravel()
            o[:, ax] = hi[ax] + 0.01 if sgn > 0 else lo[ax] - 0.01
            d = np.zeros_like(o)
            d[:, ax] = -sgn
            t = rs.cast_rays(o3d.core.Tensor(np.c_[o, d].astype(np.float32)))["t_hit"].numpy() - 0.01
            depth = hi[ax] - lo[ax]
            openness[name] = float(np.minimum(np.where(np.isfinite(t), t, depth), depth).mean() / depth)
        ext = hi - lo
        if role == "door":
            cands = ["+x"] if ext[0] <= ext[1] else ["+y"]
        elif max(ext[0], ext[1]) / max(min(ext[0], ext[1]), 1e-6) < 1.15:
            cands = ["+x", "+y", "-x", "-y"]
        else:
            cands = ["+x", "-x"] if ext[0] < ext[1] else ["+y", "-y"]
        sign = -1.0 if role in ("monitor", "television") else 1.0
        front_zup = max(cands, key=lambda c: sign * openness[c])
    # z-up axes (after T_ZUP_FROM_GLTF) back to the glTF axes they came from.
    return {"+x": "+z", "+y": "+x", "-x": "-z", "-y": "-x"}[front_zup]


def _load_model(root: Path, entry: dict) -> tuple[FurnitureModel | None, str | None]:
    key = f"{entry.get('source', 'ext')}/{entry.get('name', Path(str(entry.get('file', '?'))).stem)}"
    if key in EXCLUDED:
        return None, EXCLUDED[key]
    if entry.get("category") == "bed":
        return None, "a bed (not furniture of the benchmark's rooms)"
    file = root / str(entry["file"])
    mesh = read_mesh_file(file)
    if not np.all(np.isfinite(mesh.vertices)):
        return None, "non-finite vertices"
    mesh.apply_transform(T_ZUP_FROM_GLTF)
    ext = np.asarray(mesh.extents, dtype=np.float64)
    if key in CORRECTIONS:
        category, label, role = CORRECTIONS[key]
    else:
        got = _role(str(entry.get("category", "other")), str(entry.get("subcategory") or ""), str(entry.get("name", "")), ext)
        if got is None:
            return None, f"category {entry.get('category')!r} is not used in scenes"
        category, label, role = got
    (h_lo, h_hi), (w_lo, w_hi) = SIZE_LIMITS[role]
    if not h_lo <= ext[2] <= h_hi:
        return None, f"height {ext[2]:.2f} m outside {h_lo:g}-{h_hi:g} m for a {role}"
    if role == "door":
        width, thick = max(ext[0], ext[1]), min(ext[0], ext[1])
        if not (0.6 <= width <= 1.4 and thick <= 0.3):
            return None, f"door {width:.2f} m wide, {thick:.2f} m thick: not a door's size"
    elif not (w_lo <= min(ext[0], ext[1]) and max(ext[0], ext[1]) <= w_hi):
        return None, f"footprint {ext[0]:.2f} x {ext[1]:.2f} m outside {w_lo:g}-{w_hi:g} m for a {role}"
    axis = FRONT_AXIS.get(key)
    if axis is None:
        axis = _guess_front(mesh, role)
        front = f"guess:{axis}"
        log.info("%s: no recorded facing, guessed its front faces glTF %s", key, axis)
    else:
        front = axis
    mesh.apply_transform(trimesh.transformations.rotation_matrix(_YAW_OF_AXIS[axis], [0.0, 0.0, 1.0]))
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2.0, -(lo[1] + hi[1]) / 2.0, -lo[2]])
    model = FurnitureModel(key=key, category=category, label=label, role=role, file=file,
                           licence=str(entry.get("licence", "unknown")), front_axis=front, mesh=mesh)
    return model, None


@functools.lru_cache(maxsize=4)
def _load_cached(root: str) -> FurnitureSet:
    path = Path(root)
    data = read_json(path / "catalog.json", "furniture catalog")
    entries = data.get("models") if isinstance(data, dict) else None
    if not isinstance(entries, list):
        raise ValueError(f"{path / 'catalog.json'}: expected an object with a 'models' list")
    models: list[FurnitureModel] = []
    skipped: list[tuple[str, str]] = []
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict) or "file" not in entry:
            skipped.append((f"#{i}", "entry without a 'file'"))
            continue
        try:
            model, reason = _load_model(path, entry)
        except ValueError as e:
            model, reason = None, str(e)
        if model is None:
            skipped.append((f"{entry.get('source', 'ext')}/{entry.get('name', i)}", str(reason)))
            log.info("furniture %s/%s left out: %s", entry.get("source"), entry.get("name"), reason)
        else:
            models.append(model)
    log.info("shared furniture %s: %d models used, %d left out", path, len(models), len(skipped))
    return FurnitureSet(root=path, models=models, skipped=skipped)


def load_shared_furniture(path: str | Path | None = None) -> FurnitureSet | None:
    """The usable third-party models, or None when the folder is not found (see :func:`find_furniture_dir`).

    Loaded once per folder and process (the meshes are shared: do not modify them).

    Raises:
        ValueError: the folder's ``catalog.json`` is unreadable.
    """
    root = find_furniture_dir(path)
    if root is None:
        return None
    return _load_cached(str(root))


__all__ = [
    "CORRECTIONS", "ENV_VAR", "EXCLUDED", "FRONT_AXIS", "SIZE_LIMITS", "FurnitureModel", "FurnitureSet",
    "find_furniture_dir", "load_shared_furniture",
]
