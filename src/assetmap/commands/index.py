"""``assetmap index``: build the retrieval index of an asset library."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Union

import tyro

from assetmap.batch.cluster import RayConfig


@dataclass
class Build:
    """Render, embed and index every asset of a library (cached at LIBRARY/index/); a cached
    index is refreshed by embedding only the assets whose mesh is new or changed."""

    library: tyro.conf.Positional[Path]
    """Library folder (holds catalog.json)."""
    embedder: str = "geometric"
    """Embedder to index with (geometric; clip arrives with a later issue)."""
    force: bool = False
    """Rebuild every asset even if the cached index is fresh."""
    elevation_deg: float | None = None
    """Render from the paper's elevated layout (e.g. 25) instead of the robot's low vantage."""
    use_ray: Annotated[bool, tyro.conf.arg(name="ray")] = False
    """Render and embed in Ray tasks over shards of the library (a local Ray, or --address);
    the index is the same, bit for bit."""
    shard_size: int = 32
    """Assets per Ray task (with --ray)."""
    ray_cluster: RayConfig = field(default_factory=RayConfig)
    """With --ray: the Ray cluster and each task's CPUs, memory and retries."""

    def run(self) -> int:
        from contextlib import ExitStack

        from assetmap.assets.library import AssetLibrary
        from assetmap.console import console, progress
        from assetmap.retrieval import AssetIndex, IndexConfig, ViewConfig, make_embedder

        lib = AssetLibrary.load(self.library)
        if len(lib) == 0:
            raise ValueError(f"{self.library}: the asset library is empty")
        config = IndexConfig(views=ViewConfig(elevation_deg=self.elevation_deg))
        embedder = make_embedder(self.embedder)
        with ExitStack() as stack:
            embed_many = None
            if self.use_ray and (self.force or AssetIndex.stale_reason(lib, embedder, config) is not None):
                from assetmap.batch.cluster import ray_session
                from assetmap.batch.index import ray_embed_assets

                with console.status("starting Ray"):
                    ray = stack.enter_context(ray_session(self.ray_cluster))
                console.print(f"Ray: {ray.cluster_resources().get('CPU', 0):g} CPUs, "
                              f"{self.ray_cluster.cpus_per_task:g} per task, {self.shard_size} assets per task")
                embed_many = ray_embed_assets(self.ray_cluster, self.shard_size)
            with progress() as bar:
                task = bar.add_task("embedding assets", total=None)
                update = AssetIndex.update_cache(lib, embedder, config, rebuild=self.force,
                                                 on_asset=lambda _id: bar.advance(task), embed_many=embed_many,
                                                 on_plan=lambda n: bar.update(task, total=n))
        index = update.index
        path, _ = AssetIndex.paths(self.library, embedder.name)
        what = "fresh" if update.reason is None else \
            f"{update.reason}: embedded {len(update.embedded)}, reused {len(update.reused)}, " \
            f"removed {len(update.removed)}"
        console.print(f"[green]index[/] {path}: {len(index.asset_ids)} assets, {len(index.vectors)} views, "
                      f"{index.dim} dims, catalog {index.meta['catalog_hash']} ({what})")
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
        from assetmap.retrieval import AssetIndex, make_embedder

        _, meta_path = AssetIndex.paths(self.library, self.embedder)
        meta = read_json(meta_path, "index metadata")
        reason = AssetIndex.stale_reason(AssetLibrary.load(self.library), make_embedder(self.embedder))
        console.print(f"{meta_path}: embedder {meta.get('embedder')} ({meta.get('config_hash')}), "
                      f"{len(meta.get('asset_ids', []))} assets, {len(meta.get('row_asset', []))} views, "
                      f"catalog {meta.get('catalog_hash')} ({'fresh' if reason is None else f'STALE: {reason}'})")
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
