"""``assetmap settle MAP_JSON --assets LIB --out DIR``: physics settling of a map."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro


@dataclass
class Settle:
    """Settle a map with physics (PyBullet): writes the settled map.json, map.usda and physics.json."""

    map_json: Annotated[tyro.conf.Positional[Path], tyro.conf.arg(metavar="MAP_JSON")]
    """The map to settle (map.json, schema assetmap.map/1)."""
    assets: Path = Path("library")
    """Asset library folder (its catalog.json); colliders are cached in <assets>/.collision."""
    out: Path = Path("settled")
    """Output folder for map.json, map.usda (+ assets/) and physics.json."""
    max_time_s: float = 3.0
    """Simulated time limit, seconds."""
    upright: bool = True
    """Keep yaw-only objects upright (roll and pitch locked)."""
    usd: bool = True
    """Also write map.usda with the referenced asset USDs copied under <out>/assets/."""

    def run(self) -> int:
        from rich.table import Table

        from assetmap.assets.library import AssetLibrary
        from assetmap.console import console
        from assetmap.io.atomic import write_json
        from assetmap.physics import SettleConfig, settle, settle_report
        from assetmap.types import SceneMap

        if not (self.assets / "catalog.json").is_file():
            raise ValueError(f"{self.assets}: not an asset library (no catalog.json)")
        library = AssetLibrary.load(self.assets)
        scene = SceneMap.load(self.map_json)
        cfg = SettleConfig(cache_dir=self.assets / ".collision", max_time_s=self.max_time_s, upright=self.upright)
        result = settle(scene, library.mesh, cfg)
        report = settle_report(scene, result, library.mesh, cfg)
        settled = result.scene_map
        settled.metadata["physics"] = report  # what `assetmap eval` reports by default
        self.out.mkdir(parents=True, exist_ok=True)
        settled.save(self.out / "map.json")
        write_json(self.out / "physics.json", report | {"motions": [m.__dict__ for m in result.motions]})
        if self.usd:
            from assetmap.export.usd import write_map_usd

            write_map_usd(settled, self.out / "map.usda", library, mesh_for=library.mesh)

        table = Table(title=f"settling {self.map_json} ({len(settled.objects)} objects)")
        for col in ("", "pairs > 5 mm", "max penetration mm", "floating > 2 cm", "max gap cm"):
            table.add_column(col, justify="right")
        for name in ("before", "after"):
            p = report[name]
            table.add_row(name, str(p["n_interpenetrating_pairs"]), f"{p['max_penetration_m'] * 1e3:.1f}",
                          str(p["n_floating"]), f"{p['max_support_gap_m'] * 100:.1f}")
        console.print(table)
        s = report["settle"]
        console.print(
            f"at rest: {s['at_rest']} after {s['simulated_time_s']:.2f} s simulated, {s['settle_s']:.2f} s wall "
            f"(+{s['decomposition_s']:.2f} s decomposing colliders); mean displacement "
            f"{s['mean_displacement_m'] * 100:.1f} cm; moved into free space: {s['moved_to_free_space'] or 'none'}")
        console.print(f"wrote [bold]{self.out}[/]/map.json, physics.json" + (", map.usda" if self.usd else ""))
        return 0


COMMANDS = {"settle": Settle}
