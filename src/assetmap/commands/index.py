"""``assetmap index``: build the retrieval index of an asset library."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Union

import tyro


@dataclass
class Build:
    """Render, embed and index every asset of a library (cached at LIBRARY/index/)."""

    library: tyro.conf.Positional[Path]
    """Library folder (holds catalog.json)."""
    embedder: str = "geometric"
    """Embedder to index with (geometric; clip arrives with a later issue)."""
    force: bool = False
    """Rebuild even if the cached index is fresh."""
    elevation_deg: float | None = None
    """Render from the paper's elevated layout (e.g. 25) instead of the robot's low vantage."""

    def run(self) -> int:
        from assetmap.assets.library import AssetLibrary
        from assetmap.console import console, progress
        from assetmap.retrieval import AssetIndex, IndexConfig, ViewConfig, make_embedder

        lib = AssetLibrary.load(self.library)
        if len(lib) == 0:
            raise ValueError(f"{self.library}: the asset library is empty")
        config = IndexConfig(views=ViewConfig(elevation_deg=self.elevation_deg))
        embedder = make_embedder(self.embedder)
        with progress() as bar:
            task = bar.add_task("indexing assets", total=len(lib))
            index = AssetIndex.load_or_build(lib, embedder, config, rebuild=self.force,
                                             on_asset=lambda _id: bar.advance(task))
        path, _ = AssetIndex.paths(self.library, embedder.name)
        console.print(f"[green]index[/] {path}: {len(index.asset_ids)} assets, {len(index.vectors)} views, "
                      f"{index.dim} dims, catalog {index.meta['catalog_hash']}")
        return 0


@dataclass
class Info:
    """Print a cached index's metadata and whether it is fresh for its library."""

    library: tyro.conf.Positional[Path]
    """Library folder (holds catalog.json and index/)."""
    embedder: str = "geometric"
    """Embedder whose index to inspect."""

    def run(self) -> int:
        from assetmap.assets.library import AssetLibrary
        from assetmap.console import console
        from assetmap.io.atomic import read_json
        from assetmap.retrieval import AssetIndex, catalog_hash

        _, meta_path = AssetIndex.paths(self.library, self.embedder)
        meta = read_json(meta_path, "index metadata")
        fresh = meta.get("catalog_hash") == catalog_hash(AssetLibrary.load(self.library))
        console.print(f"{meta_path}: embedder {meta.get('embedder')} ({meta.get('config_hash')}), "
                      f"{len(meta.get('asset_ids', []))} assets, {len(meta.get('row_asset', []))} views, "
                      f"catalog {meta.get('catalog_hash')} ({'fresh' if fresh else 'STALE'})")
        return 0


IndexCommand = Union[  # noqa: UP007 - tyro needs a typing.Union here
    Annotated[Build, tyro.conf.subcommand("build", prefix_name=False)],
    Annotated[Info, tyro.conf.subcommand("info", prefix_name=False)],
]


@dataclass
class Index:
    """Build the retrieval index of an asset library."""

    cmd: IndexCommand
    """What to do."""

    def run(self) -> int:
        return self.cmd.run()


COMMANDS = {"index": Index}
