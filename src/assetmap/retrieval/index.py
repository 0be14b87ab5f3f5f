"""FAISS index of an asset library's rendered views, cached next to the library.

One row per (asset, view): the embedding of a rendered partial view. Rows are unit
vectors searched by inner product (``IndexFlatIP``; HNSW or IVF for large libraries).
A query embeds the slot, finds the nearest rows and scores each asset by its best view.

The index is written to ``<library>/index/<embedder>.faiss`` with a sidecar
``<embedder>.json`` (schema ``assetmap.index/2``) holding the row -> asset map, the
asset categories, each asset's mesh hash, the embedder name and config hash, the view
config and a hash of the catalog (asset metadata and mesh file contents).

Every asset's rows come from one function, :func:`embed_asset` (render the views, embed
them, drop views that saw nothing), whether the assets are embedded here one after the
other (:func:`embed_assets`) or in Ray tasks over shards of the library
(:func:`assetmap.batch.index.ray_embed_assets`); :meth:`AssetIndex.from_embeddings`
assembles the rows in asset-id order, so both give the same index, bit for bit.

The saved index doubles as a per-asset embedding cache keyed by the mesh hash (given the
embedder config hash and the view config): :meth:`AssetIndex.refresh` embeds only the
assets whose mesh is new or changed, and :meth:`AssetIndex.update_cache` (behind
:meth:`AssetIndex.load_or_build`) loads, refreshes or rebuilds the cache and says why.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from assetmap.io.atomic import atomic_write_bytes, read_json, write_json
from assetmap.retrieval.embedder import Embedder, config_hash, make_embedder
from assetmap.retrieval.views import ViewConfig, render_asset_views
from assetmap.types import Asset, AssetMatch, Slot

log = logging.getLogger(__name__)

INDEX_SCHEMA = "assetmap.index/2"
"""/2 added ``mesh_hashes`` (the per-asset key of the incremental refresh); /1 caches are rebuilt."""

_UNSET = object()  # "use the retriever's own floor height"

__all__ = ["INDEX_SCHEMA", "AssetIndex", "EmbedMany", "IndexConfig", "IndexUpdate", "LibraryLike", "Retriever",
           "catalog_hash", "embed_asset", "embed_assets", "mesh_hash"]


class LibraryLike(Protocol):
    """What retrieval and registration need from an asset library."""

    root: Path

    def __iter__(self) -> Iterator[Asset]: ...

    def __len__(self) -> int: ...

    def mesh(self, asset_id: str): ...


@dataclass
class IndexConfig:
    """How the index is built and searched."""

    views: ViewConfig = field(default_factory=ViewConfig)
    """Rendering of the views that are embedded (one row each)."""
    kind: str = "auto"
    """``flat`` (exact), ``hnsw``, ``ivf``, or ``auto``: flat below ``approx_min_rows`` rows, else HNSW."""
    approx_min_rows: int = 5000
    """Row count from which ``auto`` picks HNSW."""
    hnsw_m: int = 32
    """HNSW graph degree."""
    hnsw_ef_search: int = 128
    """HNSW search breadth (higher: more exact, slower)."""
    ivf_nlist: int = 0
    """IVF cells; 0 = 4 * sqrt(rows)."""
    ivf_nprobe: int = 16
    """IVF cells visited per query."""
    threads: int = 1
    """FAISS OpenMP threads (process-wide); single queries are fastest on one. 0 = FAISS's default."""

    def to_dict(self) -> dict:
        return {"views": self.views.to_dict(), "kind": self.kind}


def catalog_hash(library: Iterable[Asset]) -> str:
    """The library's own ``catalog_hash()`` when it has one, else a hash of the assets'
    ids, categories, labels, extents and mesh file contents."""
    own = getattr(library, "catalog_hash", None)
    if callable(own):
        return str(own())[:16]
    h = hashlib.sha256()
    for a in sorted(library, key=lambda a: a.asset_id):
        h.update(json.dumps([a.asset_id, a.category, a.label, np.round(a.extents, 5).tolist()]).encode())
        if a.mesh_path is not None and Path(a.mesh_path).is_file():
            h.update(hashlib.sha256(Path(a.mesh_path).read_bytes()).digest())
    return h.hexdigest()[:16]


def mesh_hash(library: LibraryLike, asset: Asset) -> str:
    """The key of an asset's embeddings: the sha256 (hex) of its mesh file, as the library's
    catalog records it (``entry(id)["sha256"]``, written with the file) or else computed
    from the file itself. The views and hence the rows depend on the mesh alone."""
    entry = getattr(library, "entry", None)
    if callable(entry):
        try:
            recorded = entry(asset.asset_id).get("sha256")
        except KeyError:  # an asset without a catalog entry (a library assembled in memory)
            recorded = None
        if recorded:
            return str(recorded)
    if asset.mesh_path is None or not Path(asset.mesh_path).is_file():
        raise ValueError(f"asset {asset.asset_id!r}: mesh file {asset.mesh_path} not found")
    return hashlib.sha256(Path(asset.mesh_path).read_bytes()).hexdigest()


def embed_asset(mesh, embedder: Embedder, views: ViewConfig, asset_id: str = "?") -> np.ndarray:
    """The index rows of one asset: (V, dim) float32 unit embeddings of its rendered
    views, in view order, views that saw nothing dropped.

    The one per-asset function of every build (serial, sharded, incremental).

    Raises:
        ValueError: no view of the mesh hit anything.
    """
    emb = np.asarray(embedder.embed_views(render_asset_views(mesh, views)), dtype=np.float32)
    keep = np.linalg.norm(emb, axis=1) > 0.5  # views that saw nothing have zero rows
    if not keep.any():
        raise ValueError(f"asset {asset_id!r}: no view of its mesh hit anything")
    return np.ascontiguousarray(emb[keep])


EmbedMany = Callable[[LibraryLike, Sequence[str], Embedder, ViewConfig, Callable[[str], None] | None],
                     dict[str, np.ndarray]]
"""``embed_many(library, asset_ids, embedder, views, on_asset) -> {asset_id: (V, dim) rows}``:
how a build embeds the assets it needs (:func:`embed_assets` here, or Ray tasks)."""


def embed_assets(library: LibraryLike, asset_ids: Sequence[str], embedder: Embedder, views: ViewConfig,
                 on_asset: Callable[[str], None] | None = None) -> dict[str, np.ndarray]:
    """:func:`embed_asset` for each of ``asset_ids``, one after the other, in this process;
    ``on_asset(id)`` after each (progress)."""
    out: dict[str, np.ndarray] = {}
    for asset_id in asset_ids:
        out[asset_id] = embed_asset(library.mesh(asset_id), embedder, views, asset_id)
        if on_asset is not None:
            on_asset(asset_id)
    return out


@dataclass
class IndexUpdate:
    """What :meth:`AssetIndex.refresh` or :meth:`AssetIndex.update_cache` did.

    Attributes:
        index: the up-to-date index.
        embedded: ids of the assets rendered and embedded now (new or changed meshes).
        reused: ids of the assets whose rows came from the previous index (same mesh hash).
        removed: ids in the previous index that are no longer in the library.
        reason: why the cache was not used as it was (None: it was fresh).
    """

    index: AssetIndex
    embedded: list[str] = field(default_factory=list)
    reused: list[str] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)
    reason: str | None = None


@dataclass
class AssetIndex:
    """Embeddings of all views of a library, with the row -> asset map.

    Attributes:
        vectors: (R, dim) float32 unit rows.
        row_asset: (R,) int64 index into ``asset_ids`` of each row.
        asset_ids: ids of the indexed assets.
        categories: category of each asset (aligned with ``asset_ids``).
        meta: embedder name, config hash, catalog hash, view config.
        config: how the index is searched (and its views rendered).
        mesh_hashes: :func:`mesh_hash` of each asset (aligned with ``asset_ids``); empty
            for an index assembled from bare vectors, which then cannot be refreshed.
    """

    vectors: np.ndarray
    row_asset: np.ndarray
    asset_ids: list[str]
    categories: list[str]
    meta: dict = field(default_factory=dict)
    config: IndexConfig = field(default_factory=IndexConfig)
    mesh_hashes: list[str] = field(default_factory=list)
    _faiss: object = field(default=None, repr=False)
    _by_category: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.vectors = np.ascontiguousarray(self.vectors, dtype=np.float32)
        self.row_asset = np.asarray(self.row_asset, dtype=np.int64)
        if self.vectors.ndim != 2 or len(self.vectors) != len(self.row_asset):
            raise ValueError(f"AssetIndex: {self.vectors.shape} vectors for {len(self.row_asset)} rows")
        if len(self.asset_ids) != len(self.categories):
            raise ValueError("AssetIndex: asset_ids and categories differ in length")
        if self.mesh_hashes and len(self.mesh_hashes) != len(self.asset_ids):
            raise ValueError("AssetIndex: asset_ids and mesh_hashes differ in length")
        if len(self.asset_ids) == 0:
            raise ValueError("AssetIndex: the library is empty")
        self._views_per_asset = int(np.bincount(self.row_asset).max())
        self._category_names = set(self.categories)
        if self.config.threads > 0:
            import faiss

            faiss.omp_set_num_threads(self.config.threads)
        # The FAISS search structures are built on first use (_whole, _category): building,
        # refreshing and saving an index never pays for an HNSW it does not search.

    def _whole(self):
        """The FAISS index over all rows."""
        if self._faiss is None:
            self._faiss = _make_faiss(self.vectors, self.config)
        return self._faiss

    def _category(self, category: str) -> tuple[np.ndarray, object] | None:
        """(rows, FAISS index over them) of one category, or None when it has no asset.

        Each category gets its own FAISS index (flat, or approximate when large): a
        filtered query costs what an unfiltered one over that category would.
        """
        if category not in self._by_category:
            if category not in self._category_names:
                return None
            cats = np.asarray(self.categories)
            rows = np.flatnonzero(cats[self.row_asset] == category)
            self._by_category[category] = (rows, _make_faiss(np.ascontiguousarray(self.vectors[rows]), self.config))
        return self._by_category[category]

    # -- building, saving, loading ------------------------------------------------------

    @classmethod
    def build(cls, library: LibraryLike, embedder: Embedder, config: IndexConfig | None = None,
              on_asset: Callable[[str], None] | None = None, embed_many: EmbedMany | None = None) -> AssetIndex:
        """Render and embed every asset of ``library``; ``on_asset(id)`` after each (progress).

        ``embed_many`` embeds the assets (default :func:`embed_assets`, in this process;
        :func:`assetmap.batch.index.ray_embed_assets` gives Ray tasks over shards).
        """
        config = config or IndexConfig()
        assets = sorted(library, key=lambda a: a.asset_id)
        if not assets:
            raise ValueError(f"{getattr(library, 'root', 'library')}: the asset library is empty")
        rows = (embed_many or embed_assets)(library, [a.asset_id for a in assets], embedder, config.views, on_asset)
        return cls.from_embeddings(library, rows, embedder, config)

    @classmethod
    def from_embeddings(cls, library: LibraryLike, rows: dict[str, np.ndarray], embedder: Embedder,
                        config: IndexConfig, mesh_hashes: dict[str, str] | None = None) -> AssetIndex:
        """Assemble the index of ``library`` from each asset's rows (``{id: (V, dim)}``,
        :func:`embed_asset`'s output), in asset-id order: the same rows give the same
        index whatever computed them and in whatever order they arrived."""
        assets = sorted(library, key=lambda a: a.asset_id)
        missing = [a.asset_id for a in assets if a.asset_id not in rows]
        if missing:
            raise ValueError(f"AssetIndex.from_embeddings: no rows for {len(missing)} assets (first {missing[0]!r})")
        if mesh_hashes is None:
            mesh_hashes = {a.asset_id: mesh_hash(library, a) for a in assets}
        meta = {
            "embedder": embedder.name,
            "embedder_config": embedder.config_dict(),
            "config_hash": config_hash(embedder),
            "catalog_hash": catalog_hash(library),
            "index": config.to_dict(),
        }
        vectors = np.concatenate([rows[a.asset_id] for a in assets])
        row_asset = np.concatenate([np.full(len(rows[a.asset_id]), i, dtype=np.int64) for i, a in enumerate(assets)])
        return cls(vectors, row_asset, [a.asset_id for a in assets], [a.category for a in assets], meta, config,
                   [mesh_hashes[a.asset_id] for a in assets])

    def asset_rows(self) -> dict[str, np.ndarray]:
        """Each asset's rows, ``{id: (V, dim) float32}`` (views in their build order)."""
        order = np.argsort(self.row_asset, kind="stable")
        bounds = np.searchsorted(self.row_asset[order], np.arange(len(self.asset_ids) + 1))
        return {aid: self.vectors[order[bounds[i]:bounds[i + 1]]] for i, aid in enumerate(self.asset_ids)}

    def refresh(self, library: LibraryLike, embedder: Embedder, on_asset: Callable[[str], None] | None = None,
                embed_many: EmbedMany | None = None, on_plan: Callable[[int], None] | None = None) -> IndexUpdate:
        """This index brought up to date with ``library``, embedding only what changed.

        An asset whose mesh hash has rows in this index reuses them (a renamed or copied
        asset too); new and changed meshes are embedded (``embed_many``, default
        :func:`embed_assets`; ``on_asset(id)`` after each); assets gone from the library
        are dropped. Categories come from the library. When the embedder config or the
        view config differ from the ones this index was built with, or the index has no
        mesh hashes, every asset is embedded again. The result is the index a full
        :meth:`build` would give. ``on_plan(n)`` is told how many assets will be embedded
        before the first one is. Nothing is written (see :meth:`update_cache`).
        """
        assets = sorted(library, key=lambda a: a.asset_id)
        if not assets:
            raise ValueError(f"{getattr(library, 'root', 'library')}: the asset library is empty")
        reason = self._incompatibility(embedder)
        cached: dict[str, np.ndarray] = {}
        if reason is None:
            by_id = self.asset_rows()
            cached = {h: by_id[aid] for aid, h in zip(self.asset_ids, self.mesh_hashes, strict=True)}
        hashes = {a.asset_id: mesh_hash(library, a) for a in assets}
        todo = [a.asset_id for a in assets if hashes[a.asset_id] not in cached]
        if on_plan is not None:
            on_plan(len(todo))
        new_rows = (embed_many or embed_assets)(library, todo, embedder, self.config.views, on_asset) if todo else {}
        rows = {aid: new_rows[aid] if aid in new_rows else cached[hashes[aid]] for aid in hashes}
        index = AssetIndex.from_embeddings(library, rows, embedder, self.config, hashes)
        removed = sorted(set(self.asset_ids) - set(hashes))
        reused = [aid for aid in hashes if aid not in new_rows]
        if reason is None and index.meta["catalog_hash"] != self.meta.get("catalog_hash"):
            reason = "catalog changed"
        return IndexUpdate(index, todo, reused, removed, reason)

    def _incompatibility(self, embedder: Embedder) -> str | None:
        """Why this index's rows cannot be reused for ``embedder`` and ``self.config``, or None."""
        if self.meta.get("config_hash") != config_hash(embedder):
            return "embedder config changed"
        if self.meta.get("index", {}).get("views") != _jsonable(self.config.views.to_dict()):
            return "view config changed"
        if not self.mesh_hashes:
            return "no mesh hashes"
        return None

    @staticmethod
    def paths(library_root: str | Path, embedder_name: str) -> tuple[Path, Path]:
        d = Path(library_root) / "index"
        return d / f"{embedder_name}.faiss", d / f"{embedder_name}.json"

    def save(self, library_root: str | Path) -> Path:
        """Write ``<library_root>/index/<embedder>.faiss`` and ``.json`` atomically."""
        import faiss

        faiss_path, json_path = self.paths(library_root, self.meta["embedder"])
        flat = faiss.IndexFlatIP(self.vectors.shape[1])
        flat.add(self.vectors)
        atomic_write_bytes(faiss_path, faiss.serialize_index(flat).tobytes())
        write_json(json_path, {
            "schema": INDEX_SCHEMA, **self.meta,
            "dim": int(self.vectors.shape[1]),
            "asset_ids": self.asset_ids, "categories": self.categories,
            "mesh_hashes": self.mesh_hashes,
            "row_asset": self.row_asset.tolist(),
        }, indent=None)
        return faiss_path

    @classmethod
    def load(cls, library_root: str | Path, embedder_name: str, config: IndexConfig | None = None) -> AssetIndex:
        """Read a saved index (no staleness check; see :meth:`load_or_build`)."""
        import faiss

        faiss_path, json_path = cls.paths(library_root, embedder_name)
        meta = read_json(json_path, "index metadata")
        if meta.get("schema") != INDEX_SCHEMA:
            raise ValueError(f"{json_path}: expected schema {INDEX_SCHEMA!r}, got {meta.get('schema')!r}")
        try:
            flat = faiss.deserialize_index(np.frombuffer(faiss_path.read_bytes(), dtype=np.uint8))
        except FileNotFoundError:
            raise ValueError(f"{faiss_path}: index file not found") from None
        except RuntimeError as e:
            raise ValueError(f"{faiss_path}: not a FAISS index ({e})") from None
        vectors = flat.reconstruct_n(0, flat.ntotal)
        row_asset = np.asarray(meta.pop("row_asset"), dtype=np.int64)
        if len(row_asset) != len(vectors):
            raise ValueError(f"{json_path}: {len(row_asset)} rows listed, {len(vectors)} in {faiss_path.name}")
        asset_ids, categories = meta.pop("asset_ids"), meta.pop("categories")
        mesh_hashes = meta.pop("mesh_hashes", None)
        if not isinstance(mesh_hashes, list) or len(mesh_hashes) != len(asset_ids):
            raise ValueError(f"{json_path}: mesh_hashes missing or not one per asset")
        for k in ("schema", "dim"):
            meta.pop(k, None)
        return cls(vectors, row_asset, asset_ids, categories, meta, config or IndexConfig(), mesh_hashes)

    @classmethod
    def load_or_build(cls, library: LibraryLike, embedder: Embedder | None = None,
                      config: IndexConfig | None = None, rebuild: bool = False,
                      on_asset: Callable[[str], None] | None = None,
                      embed_many: EmbedMany | None = None) -> AssetIndex:
        """The cached index of ``library`` if it is fresh, else refreshed or rebuilt, and saved
        (:meth:`update_cache`)."""
        return cls.update_cache(library, embedder, config, rebuild, on_asset, embed_many).index

    @classmethod
    def update_cache(cls, library: LibraryLike, embedder: Embedder | None = None,
                     config: IndexConfig | None = None, rebuild: bool = False,
                     on_asset: Callable[[str], None] | None = None,
                     embed_many: EmbedMany | None = None,
                     on_plan: Callable[[int], None] | None = None) -> IndexUpdate:
        """Bring the cache at ``<library>/index/`` up to date and say what that took.

        Fresh (same schema, embedder name and config hash, view config and catalog hash):
        loaded as it is. Only the catalog changed: :meth:`refresh` (only new or changed
        meshes are embedded). Anything else (no cache, an old schema, another embedder or
        view config, an unreadable file, ``rebuild``): every asset is embedded. The
        result is saved atomically. ``on_plan(n)`` is told how many assets will be
        embedded before the first one is; ``on_asset(id)`` after each.
        """
        embedder = embedder or make_embedder()
        config = config or IndexConfig()
        if len(library) == 0:
            raise ValueError(f"{library.root}: the asset library is empty")
        faiss_path, json_path = cls.paths(library.root, embedder.name)
        reason = "rebuild requested" if rebuild else "no cached index"
        previous = None
        if not rebuild and faiss_path.is_file() and json_path.is_file():
            reason = _stale_reason(json_path, embedder, config, library)
            if reason in (None, "catalog changed"):
                try:
                    previous = cls.load(library.root, embedder.name, config)
                except ValueError as e:
                    reason = str(e)
            if reason is None and previous is not None:
                log.info("loaded index %s (%d rows)", faiss_path, len(previous.vectors))
                if on_plan is not None:
                    on_plan(0)
                return IndexUpdate(previous, [], list(previous.asset_ids), [], None)
        if previous is not None:
            update = previous.refresh(library, embedder, on_asset, embed_many, on_plan)
            update.reason = reason
            log.info("refreshed index %s (%s): embedded %d assets, reused %d, removed %d", faiss_path, reason,
                     len(update.embedded), len(update.reused), len(update.removed))
        else:
            log.info("building index %s: %s", faiss_path, reason)
            if on_plan is not None:
                on_plan(len(library))
            index = cls.build(library, embedder, config, on_asset, embed_many)
            update = IndexUpdate(index, list(index.asset_ids), [], [], reason)
        update.index.save(library.root)
        log.info("saved index %s: %d assets, %d rows", faiss_path, len(update.index.asset_ids),
                 len(update.index.vectors))
        return update

    # -- search ---------------------------------------------------------------------------

    @classmethod
    def stale_reason(cls, library: LibraryLike, embedder: Embedder, config: IndexConfig | None = None) -> str | None:
        """Why the cached index of ``library`` would not be used as it is (None: it is fresh)."""
        faiss_path, json_path = cls.paths(library.root, embedder.name)
        if not (faiss_path.is_file() and json_path.is_file()):
            return "no cached index"
        return _stale_reason(json_path, embedder, config or IndexConfig(), library)

    @property
    def categories_set(self) -> set[str]:
        """The categories present in the index."""
        return set(self._category_names)

    @property
    def dim(self) -> int:
        return int(self.vectors.shape[1])

    def search(self, query: np.ndarray, k: int = 5, category: str | None = None) -> list[AssetMatch]:
        """Top-``k`` assets for a (dim,) unit query, each scored by its best view.

        ``category`` restricts the search to assets of that category (the category's own
        FAISS index); an unknown category gives an empty list.
        """
        q = np.asarray(query, dtype=np.float32).reshape(1, -1)
        if q.shape[1] != self.dim:
            raise ValueError(f"AssetIndex.search: query has {q.shape[1]} dims, index has {self.dim}")
        if k <= 0:
            raise ValueError(f"AssetIndex.search: k must be positive, got {k}")
        n_rows = min(len(self.vectors), k * self._views_per_asset)  # enough rows for k distinct assets
        if category is None:
            sims, rows = self._whole().search(q, n_rows)
            sims, rows = sims[0], rows[0]
            ok = rows >= 0
            sims, rows = sims[ok], rows[ok]
        else:
            entry = self._category(category)
            if entry is None:
                return []
            cand, sub = entry
            sims, local = sub.search(q, min(len(cand), n_rows))
            ok = local[0] >= 0
            sims, rows = sims[0][ok], cand[local[0][ok]]
        out: list[AssetMatch] = []
        seen: set[int] = set()
        for s, r in zip(sims, rows, strict=True):  # rows come best first: the first hit is the max
            a = int(self.row_asset[r])
            if a in seen:
                continue
            seen.add(a)
            out.append(AssetMatch(self.asset_ids[a], float(s), len(out)))
            if len(out) == k:
                break
        return out


def _stale_reason(json_path: Path, embedder: Embedder, config: IndexConfig, library: LibraryLike) -> str | None:
    try:
        meta = json.loads(json_path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        return f"unreadable metadata ({e})"
    if meta.get("schema") != INDEX_SCHEMA:
        return "old schema"
    if meta.get("config_hash") != config_hash(embedder):
        return "embedder config changed"
    if meta.get("index", {}).get("views") != _jsonable(config.views.to_dict()):
        return "view config changed"
    if meta.get("catalog_hash") != catalog_hash(library):
        return "catalog changed"
    return None


def _jsonable(d: dict) -> dict:
    """``d`` as it reads back from JSON (tuples become lists), for comparing with a sidecar."""
    return json.loads(json.dumps(d))


def _make_faiss(vectors: np.ndarray, config: IndexConfig):
    import faiss

    n, d = vectors.shape
    kind = config.kind
    if kind == "auto":
        kind = "hnsw" if n >= config.approx_min_rows else "flat"
    if kind == "flat":
        index = faiss.IndexFlatIP(d)
    elif kind == "hnsw":
        index = faiss.IndexHNSWFlat(d, config.hnsw_m, faiss.METRIC_INNER_PRODUCT)
        index.hnsw.efSearch = config.hnsw_ef_search
    elif kind == "ivf":
        nlist = config.ivf_nlist or max(1, int(4 * np.sqrt(n)))
        index = faiss.IndexIVFFlat(faiss.IndexFlatIP(d), d, nlist, faiss.METRIC_INNER_PRODUCT)
        index.train(vectors)
        index.nprobe = config.ivf_nprobe
    else:
        raise ValueError(f"IndexConfig.kind must be flat, hnsw, ivf or auto, got {config.kind!r}")
    index.add(vectors)
    return index


class Retriever:
    """Query an :class:`AssetIndex` with slots.

    ``floor_z`` is the world floor height that slot heights are measured from (None:
    each slot's lowest point, fragile when a low camera misses the bottom).

    Example::

        retriever = Retriever.for_library(library)          # loads or builds the cache
        matches = retriever.query(slot, k=5, category="chair")
    """

    def __init__(self, index: AssetIndex, embedder: Embedder | None = None, floor_z: float | None = 0.0):
        self.index = index
        self.floor_z = floor_z
        self.embedder = embedder or make_embedder(index.meta.get("embedder", "geometric"))
        if self.embedder.dim != index.dim:
            raise ValueError(f"Retriever: embedder {self.embedder.name!r} has {self.embedder.dim} dims, "
                             f"the index {index.dim}")

    @classmethod
    def for_library(cls, library: LibraryLike, embedder: Embedder | None = None,
                    config: IndexConfig | None = None, rebuild: bool = False,
                    floor_z: float | None = 0.0) -> Retriever:
        """Load the library's cached index (building it when missing or stale)."""
        embedder = embedder or make_embedder()
        return cls(AssetIndex.load_or_build(library, embedder, config, rebuild), embedder, floor_z)

    def query(self, slot: Slot, k: int = 5, category: str | None = None,
              floor_z: float | None | object = _UNSET) -> list[AssetMatch]:
        """Top-``k`` assets for a slot, best first; ``category`` filters by asset category.

        ``floor_z`` overrides the retriever's floor height for this query.
        """
        if slot.n_points < 3:
            raise ValueError(f"slot {slot.slot_id}: needs at least 3 points to retrieve, has {slot.n_points}")
        z = self.floor_z if floor_z is _UNSET else floor_z
        return self.index.search(self.embedder.embed_slot(slot, z), k, category)

    def query_points(self, points: np.ndarray, colors: np.ndarray | None = None, k: int = 5,
                     category: str | None = None, floor_z: float | None | object = _UNSET) -> list[AssetMatch]:
        """Like :meth:`query` for bare (N, 3) world points (and (N, 3) uint8 colours)."""
        z = self.floor_z if floor_z is _UNSET else floor_z
        return self.index.search(self.embedder.embed_points(points, colors, z), k, category)
