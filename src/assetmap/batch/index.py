"""Embedding a library's assets in Ray tasks over shards of the library.

:func:`ray_embed_assets` gives an ``embed_many`` for :meth:`AssetIndex.build`,
:meth:`AssetIndex.refresh` and :meth:`AssetIndex.update_cache`: each task opens its
shard's meshes from the library folder (shared storage on a cluster) and runs the same
:func:`assetmap.retrieval.index.embed_assets` a serial build runs; the rows come back as
numpy arrays through the object store and the index assembles them in asset-id order,
so the sharded index equals the serial one, bit for bit.

    with ray_session(RayConfig()):
        index = AssetIndex.load_or_build(library, embedder, embed_many=ray_embed_assets(RayConfig()))
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from assetmap.batch.cluster import RayConfig, import_ray
from assetmap.retrieval.embedder import Embedder
from assetmap.retrieval.index import EmbedMany, LibraryLike, embed_assets
from assetmap.retrieval.views import ViewConfig
from assetmap.types import Asset

log = logging.getLogger(__name__)

__all__ = ["embed_shard", "ray_embed_assets", "shards"]


def shards(asset_ids: Sequence[str], shard_size: int) -> list[list[str]]:
    """``asset_ids`` cut into consecutive shards of at most ``shard_size``."""
    if shard_size <= 0:
        raise ValueError(f"shard_size must be positive, got {shard_size}")
    ids = list(asset_ids)
    return [ids[i:i + shard_size] for i in range(0, len(ids), shard_size)]


def embed_shard(library_root: str, assets: list[Asset], embedder: Embedder,
                views: ViewConfig) -> dict[str, np.ndarray]:
    """The body of one Ray task: the rows of ``assets`` (catalog entries of the library at
    ``library_root``, read from their mesh files), ``{id: (V, dim) float32}``."""
    from assetmap.assets.library import AssetLibrary

    library = AssetLibrary(library_root, assets)
    return embed_assets(library, [a.asset_id for a in assets], embedder, views)


def ray_embed_assets(config: RayConfig | None = None, shard_size: int = 32) -> EmbedMany:
    """An ``embed_many`` that embeds the assets in Ray tasks of ``shard_size`` assets each.

    Needs a running Ray (:func:`~assetmap.batch.cluster.ray_session`) and a library whose
    assets have mesh files every worker can read (an on-disk ``AssetLibrary``; on a
    cluster, on shared storage at the same path). Tasks reserve ``config``'s CPUs and
    memory; a failed shard is retried ``config.max_retries`` times, then the build fails
    with the shard's error.
    """
    config = config or RayConfig()
    if shard_size <= 0:
        raise ValueError(f"shard_size must be positive, got {shard_size}")

    def embed_many(library: LibraryLike, asset_ids: Sequence[str], embedder: Embedder, views: ViewConfig,
                   on_asset: Callable[[str], None] | None = None) -> dict[str, np.ndarray]:
        ray = import_ray()
        if not ray.is_initialized():
            raise ValueError("ray_embed_assets: Ray is not running (use assetmap.batch.cluster.ray_session)")
        from assetmap.assets.library import AssetLibrary

        if not isinstance(library, AssetLibrary):
            # Workers read meshes from the files; only an AssetLibrary's mesh() does the same.
            raise ValueError(f"ray_embed_assets: needs an on-disk AssetLibrary, got {type(library).__name__}")
        by_id = {a.asset_id: a for a in library}
        for aid in asset_ids:
            path = by_id[aid].mesh_path
            if path is None or not Path(path).is_file():
                raise ValueError(f"asset {aid!r}: mesh file {path} not found; Ray tasks read the meshes from files")
        task = ray.remote(embed_shard).options(**config.task_options())
        embedder_ref = ray.put(embedder)
        root = str(Path(library.root).resolve())
        pending = {task.remote(root, [by_id[aid] for aid in shard], embedder_ref, views): shard
                   for shard in shards(asset_ids, shard_size)}
        log.info("embedding %d assets in %d Ray tasks", len(asset_ids), len(pending))
        out: dict[str, np.ndarray] = {}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            shard = pending.pop(done[0])
            try:
                rows = ray.get(done[0])
            except ray.exceptions.RayTaskError as e:
                raise _cause(e) from None
            for aid in shard:
                out[aid] = rows[aid]
                if on_asset is not None:
                    on_asset(aid)
        return out

    return embed_many


def _cause(error) -> Exception:
    """The task's own exception (a ValueError naming the asset) rather than Ray's wrapper."""
    cause = getattr(error, "cause", None)
    return cause if isinstance(cause, Exception) else error
