"""``assetmap assets``: build, list, import and draw asset libraries."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal, Union

import tyro


@dataclass
class Build:
    """Generate the procedural furniture library (GLB + USD per asset, catalog.json)."""

    out: Path
    """Library folder to write (an existing catalog there is replaced)."""
    seed: int = 0
    """Seed of the asset parameters (same seed, same library and catalog hash)."""
    sheet: bool = False
    """Also draw the contact sheet OUT/sheet.png."""
    categories: str | None = None
    """Only these categories, comma-separated (e.g. chair,table,door): a subset library with
    the same ids and shapes as the whole one."""

    def run(self) -> int:
        from assetmap.assets.library import build_library
        from assetmap.console import console, progress

        wanted = None
        if self.categories is not None:
            wanted = [c.strip() for c in self.categories.split(",") if c.strip()]
        with progress() as bar:
            task = bar.add_task("building assets", total=None)
            lib = build_library(self.out, seed=self.seed, categories=wanted,
                                progress=lambda done, total, _id: bar.update(task, completed=done, total=total))
        counts = ", ".join(f"{k} {v}" for k, v in sorted(lib.categories().items()))
        console.print(f"[green]built[/] {len(lib)} assets in {self.out} ({counts}); catalog hash {lib.catalog_hash()[:12]}")
        if self.sheet:
            _draw_sheet(lib, self.out / "sheet.png")
        return 0


@dataclass
class List:
    """Print the assets of a library: id, category, label, extents, faces and source
    (procedural, import, observed: made from a run's observations by `assetmap run --grow`)."""

    library: tyro.conf.Positional[Path]
    """Library folder (holds catalog.json)."""
    category: str | None = None
    """Only this category (chair, table, door, storage, monitor, other, unknown)."""
    source: str | None = None
    """Only this source (procedural, import, observed)."""

    def run(self) -> int:
        from rich.table import Table

        from assetmap.assets.library import AssetLibrary
        from assetmap.console import console

        lib = AssetLibrary.load(self.library)
        assets = lib.by_category(self.category) if self.category else list(lib)
        if self.source is not None:
            assets = [a for a in assets if lib.entry(a.asset_id).get("source") == self.source]
        table = Table(title=f"{self.library}: {len(assets)} assets")
        for col in ("id", "category", "label", "x (m)", "y (m)", "z (m)", "faces", "source"):
            table.add_column(col, justify="right" if "(m)" in col or col == "faces" else "left",
                             no_wrap=col in ("id", "source"))
        for a in assets:
            entry = lib.entry(a.asset_id)
            table.add_row(a.asset_id, a.category, a.label, *(f"{v:.2f}" for v in a.extents),
                          str(entry.get("n_faces", "")), str(entry.get("source", "")))
        console.print(table)
        sources: dict[str, int] = {}
        for a in assets:
            key = str(lib.entry(a.asset_id).get("source", "?"))
            sources[key] = sources.get(key, 0) + 1
        console.print("sources: " + ", ".join(f"{k} {v}" for k, v in sorted(sources.items())))
        if lib.skipped:
            console.print(f"[yellow]skipped {len(lib.skipped)} catalog entries[/] (first: {lib.skipped[0][0]}: "
                          f"{lib.skipped[0][1]})")
        return 0


@dataclass
class Sheet:
    """Draw every asset of a library into one contact-sheet PNG."""

    library: tyro.conf.Positional[Path]
    """Library folder (holds catalog.json)."""
    out: Path | None = None
    """PNG to write (default: LIBRARY/sheet.png)."""
    columns: int = 10
    """Cells per row."""
    cell_px: int = 200
    """Cell size, pixels."""

    def run(self) -> int:
        from assetmap.assets.library import AssetLibrary

        if self.columns < 1 or self.cell_px < 32:
            raise ValueError("--columns must be >= 1 and --cell-px >= 32")
        lib = AssetLibrary.load(self.library)
        _draw_sheet(lib, self.out or self.library / "sheet.png", self.columns, self.cell_px)
        return 0


@dataclass
class Import:
    """Import your own meshes (GLB/GLTF/OBJ/PLY/OFF/STL) into a library, converted to z up,
    metres, origin at the footprint centre on the floor. A folder with a catalog.json in the
    shared-furniture format is imported with its own categories."""

    source: tyro.conf.Positional[Path]
    """A mesh file, a folder of mesh files, or a folder with a furniture catalog.json."""
    library: Path
    """Library folder to add to (created if missing)."""
    category: str | None = None
    """Category of the imported meshes (chair, table, door, storage, monitor, other); required
    unless SOURCE has its own catalog.json."""
    label: str | None = None
    """Fine label (default: the file name)."""
    up_axis: Literal["auto", "y", "z"] = "auto"
    """Up axis of the files: y (glTF, most OBJ), z, or auto (y for .glb/.gltf/.obj, z otherwise)."""
    scale: float | None = None
    """Scale to metres, e.g. 0.01 for centimetres."""
    asset_id: str | None = None
    """Id of the new asset (single file only; default: from the file name)."""
    limit: int | None = None
    """Import at most this many models."""

    def run(self) -> int:
        from assetmap.assets.library import MESH_SUFFIXES, AssetLibrary, import_folder_catalog
        from assetmap.console import console, progress

        src = self.source
        if not src.exists():
            raise ValueError(f"{src}: not found")
        if self.scale is not None and not (math.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"--scale must be a positive number (0.01 for centimetres), got {self.scale}")
        lib = AssetLibrary.create(self.library)
        before = len(lib)
        if src.is_dir() and (src / "catalog.json").is_file() and self.category is None:
            with progress() as bar:
                task = bar.add_task("importing", total=None)
                added = import_folder_catalog(
                    src, lib, limit=self.limit,
                    progress=lambda done, total, _f: bar.update(task, completed=done, total=total))
            console.print(f"[green]imported[/] {len(added)} models from {src} into {self.library} "
                          f"({len(lib)} assets now)")
            return 0 if added else 1
        if self.category is None:
            raise ValueError("--category is required (chair, table, door, storage, monitor, other)")
        files = sorted(p for p in src.rglob("*") if p.suffix.lower() in MESH_SUFFIXES) if src.is_dir() else [src]
        if self.limit is not None:
            files = files[: self.limit]
        if not files:
            raise ValueError(f"{src}: no mesh files ({', '.join(MESH_SUFFIXES)})")
        if self.asset_id and len(files) > 1:
            raise ValueError("--asset-id needs a single file")
        failed = []
        for f in files:
            try:
                lib.import_mesh(f, self.category, label=self.label, up_axis=self.up_axis, scale=self.scale,
                                asset_id=self.asset_id, save=False)
            except ValueError as e:
                if len(files) == 1:
                    raise
                failed.append(str(e))
        lib.save()
        console.print(f"[green]imported[/] {len(lib) - before} of {len(files)} meshes into {self.library}")
        for msg in failed[:10]:
            console.print(f"[yellow]skipped[/] {msg}")
        return 0 if len(lib) > before else 1


def _draw_sheet(lib, out: Path, columns: int = 10, cell_px: int = 200) -> None:
    from assetmap.assets.sheet import contact_sheet
    from assetmap.console import console, progress

    with progress() as bar:
        task = bar.add_task("drawing", total=len(lib))
        path = contact_sheet(lib, out, columns=columns, cell_px=cell_px,
                             progress=lambda done, total, _id: bar.update(task, completed=done))
    console.print(f"[green]wrote[/] {path}")


_Command = Union[  # noqa: UP007 - tyro needs a typing.Union here
    Annotated[Build, tyro.conf.subcommand("build", prefix_name=False)],
    Annotated[List, tyro.conf.subcommand("list", prefix_name=False)],
    Annotated[Sheet, tyro.conf.subcommand("sheet", prefix_name=False)],
    Annotated[Import, tyro.conf.subcommand("import", prefix_name=False)],
]


@dataclass
class Assets:
    """Asset libraries: build the procedural one, list, import your own meshes, draw a contact sheet."""

    cmd: _Command
    """What to do."""

    def run(self) -> int:
        return self.cmd.run()


COMMANDS = {"assets": Assets}
