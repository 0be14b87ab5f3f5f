"""``assetmap settle MAP_JSON --assets LIB --out DIR``: physics settling of a map."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro


@dataclass
class Settle:
    """Settle a map (PyBullet): writes the settled map.json, map.usda, physics.json and timings.json."""

    map_json: Annotated[tyro.conf.Positional[Path], tyro.conf.arg(metavar="MAP_JSON")]
    """The map to settle (map.json, schema assetmap.map/1)."""
    assets: Path = Path("library")
    """Asset library folder (its catalog.json); colliders are cached in <assets>/.collision."""
    out: Path = Path("settled")
    """Output folder for map.json, map.usda (+ assets/), physics.json and timings.json."""
    max_translation_m: float = 0.15
    """Largest translation settling may give an object, metres."""
    max_rotation_deg: float = 10.0
    """Largest yaw change settling may give an object, degrees."""
    slots: Path | None = None
    """slots.npz of the run (each slot's observed points: the soft constraint of settling
    and the evidence that decides which object of a conflict stays); default: the one
    next to MAP_JSON, if any."""
    walls: bool = True
    """Use the walls in the map's metadata as static colliders (the room is taken to be on
    the side of each wall where most of the map's objects are)."""
    wall_height_m: float = 2.5
    """Height of those walls above the floor, metres."""
    wall_min_observations: int = 2
    """Use only walls seen in at least this many frames (one-off planes are often furniture)."""
    drop_unresolved: bool = True
    """Drop objects that cannot be settled within the caps (else keep them unmoved)."""
    rest_check_s: float = 1.0
    """Simulated seconds of the rest check of the settled scene (0 = none)."""
    upright: bool = True
    """Keep yaw-only objects upright in the rest check (roll and pitch locked)."""
    usd: bool = True
    """Also write map.usda with the referenced asset USDs copied under <out>/assets/."""

    def run(self) -> int:
        from rich.table import Table

        from assetmap.assets.library import AssetLibrary
        from assetmap.console import console
        from assetmap.io.atomic import write_json
        from assetmap.physics import SettleConfig, settle
        from assetmap.types import SceneMap

        if not (self.assets / "catalog.json").is_file():
            raise ValueError(f"{self.assets}: not an asset library (no catalog.json)")
        library = AssetLibrary.load(self.assets)
        scene = SceneMap.load(self.map_json)
        floor_z = float(scene.metadata.get("floor_z") or 0.0)
        cfg = SettleConfig(cache_dir=self.assets / ".collision", max_translation_m=self.max_translation_m,
                           max_rotation_deg=self.max_rotation_deg, drop_unresolved=self.drop_unresolved,
                           rest_check_s=self.rest_check_s, upright=self.upright, floor_z=floor_z)
        structure = map_walls(scene, self.wall_height_m, self.wall_min_observations) if self.walls else []
        slots = self.slots or self.map_json.parent / "slots.npz"
        object_points = slot_points(scene, slots) if slots.is_file() else None
        result = settle(scene, library.mesh, cfg, structure, object_points=object_points)
        report = result.report()
        settled = result.scene_map
        settled.metadata["physics"] = report  # what `assetmap eval` reports by default
        self.out.mkdir(parents=True, exist_ok=True)
        settled.save(self.out / "map.json")
        write_json(self.out / "physics.json", report | {"objects": [r.to_dict() for r in result.records]})
        write_json(self.out / "timings.json", {"settle": result.timings.to_dict()})
        if self.usd:
            from assetmap.export.usd import write_map_usd

            write_map_usd(settled, self.out / "map.usda", library, mesh_for=library.mesh)

        table = Table(title=f"settling {self.map_json} ({len(result.records)} objects, {len(structure)} walls)")
        for col in ("", "pairs > 5 mm", "max penetration mm", "into walls mm", "floating > 2 cm", "max gap cm"):
            table.add_column(col, justify="right")
        for name, p in (("before", result.before), ("after", result.after)):
            table.add_row(name, str(p.n_interpenetrating_pairs), f"{p.max_penetration_m * 1e3:.1f}",
                          f"{p.max_structure_penetration_m * 1e3:.1f}", str(p.n_floating),
                          f"{p.max_support_gap_m * 100:.1f}")
        console.print(table)
        console.print(
            f"largest motion {result.max_translation_m * 100:.1f} cm, {result.max_rotation_deg:.1f} deg "
            f"(mean {result.mean_displacement_m * 100:.1f} cm); at rest: {result.at_rest}; "
            f"{result.timings.settle_s:.2f} s (+{result.timings.decomposition_s:.2f} s decomposing colliders)")
        for r in result.records:
            if r.reason and not r.static:
                console.print(f"  object {r.object_id} ({r.asset_id}) {r.status.value}: {r.reason}")
        console.print(f"wrote [bold]{self.out}[/]/map.json, physics.json, timings.json"
                      + (", map.usda" if self.usd else ""))
        return 0


def map_walls(scene, height_m: float = 2.5, min_observations: int = 2) -> list:
    """The walls in a map's metadata as static colliders; each wall's room side is where
    most of the map's objects are (a map.json alone has no camera positions)."""
    import numpy as np

    from assetmap.physics import walls_to_structure

    if not scene.metadata.get("walls") or not scene.objects:
        return []
    inside = np.array([o.box.center[:2] for o in scene.objects])
    return walls_to_structure(scene.metadata["walls"], float(scene.metadata.get("floor_z") or 0.0), height_m,
                              inside_xy=inside, min_observations=min_observations)


def slot_points(scene, slots_npz: Path) -> dict:
    """Object id -> (N, 3) points of its slot (``provenance["slot_id"]``) from a run's slots.npz."""
    import numpy as np

    with np.load(slots_npz) as d:
        if "points" not in d.files or "slot_ids" not in d.files:
            raise ValueError(f"{slots_npz}: expected arrays 'points' and 'slot_ids'")
        points, slot_ids = d["points"].astype(np.float64), d["slot_ids"]
    out = {}
    for o in scene.objects:
        sid = o.provenance.get("slot_id")
        if sid is not None:
            out[o.object_id] = points[slot_ids == int(sid)]
    return out


COMMANDS = {"settle": Settle}
