"""FAISS index of an asset library's rendered views, cached next to the library.

One row per (asset, view): the embedding of a rendered partial view. Rows are unit
vectors searched by inner product (``IndexFlatIP``; HNSW or IVF for large libraries).
A query embeds the slot, finds the nearest rows and scores each asset by its best view.

The index is written to ``<library>/index/<embedder>.faiss`` with a sidecar
``<embedder>.json`` (schema ``assetmap.index/1``) holding the row -> asset map, the
asset categories, the embedder name and config hash, the view config and a hash of the
catalog (asset metadata and mesh file contents). :meth:`AssetIndex.load_or_build`
rebuilds it when any of those changed.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from assetmap.io.atomic import atomic_write_bytes, read_json, write_json
from assetmap.retrieval.embedder import Embedder, config_hash, make_embedder
from assetmap.retrieval.views import ViewConfig, render_asset_views
from assetmap.types import Asset, AssetMatch, Slot

log = logging.getLogger(__name__)

INDEX_SCHEMA = "assetmap.index/1"

_UNSET = object()  # "use the retriever's own floor height"

__all__ = ["INDEX_SCHEMA", "AssetIndex", "IndexConfig", "LibraryLike", "Retriever", "catalog_hash"]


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


@dataclass
class AssetIndex:
    """Embeddings of all views of a library, with the row -> asset map.

    Attributes:
        vectors: (R, dim) float32 unit rows.
        row_asset: (R,) int64 index into ``asset_ids`` of each row.
        asset_ids: ids of the indexed assets.
        categories: category of each asset (aligned with ``asset_ids``).
        meta: embedder name, config hash, catalog hash, view config.
    """

    vectors: np.ndarray
    row_asset: np.ndarray
    asset_ids: list[str]
    categories: list[str]
    meta: dict = field(default_factory=dict)
    config: IndexConfig = field(default_factory=IndexConfig)
    _faiss: object = field(default=None, repr=False)
    _by_category: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.vectors = np.ascontiguousarray(self.vectors, dtype=np.float32)
        self.row_asset = np.asarray(self.row_asset, dtype=np.int64)
        if self.vectors.ndim != 2 or len(self.vectors) != len(self.row_asset):
            raise ValueError(f"AssetIndex: {self.vectors.shape} vectors for {len(self.row_asset)} rows")
        if len(self.asset_ids) != len(self.categories):
            raise ValueError("AssetIndex: asset_ids and categories differ in length")
        if len(self.asset_ids) == 0:
            raise ValueError("AssetIndex: the library is empty")
        self._views_per_asset = int(np.bincount(self.row_asset).max())
        if self.config.threads > 0:
            import faiss

            faiss.omp_set_num_threads(self.config.threads)
        cats = np.asarray(self.categories)
        for cat in sorted(set(self.categories)):
            rows = np.flatnonzero(cats[self.row_asset] == cat)
            # Each category gets its own FAISS index (flat, or approximate when large): a
            # filtered query costs what an unfiltered one over that category would.
            self._by_category[cat] = (rows, _make_faiss(np.ascontiguousarray(self.vectors[rows]), self.config))
        if self._faiss is None:
            self._faiss = _make_faiss(self.vectors, self.config)

    # -- building, saving, loading ------------------------------------------------------

    @classmethod
    def build(cls, library: LibraryLike, embedder: Embedder, config: IndexConfig | None = None,
              on_asset: Callable[[str], None] | None = None) -> AssetIndex:
        """Render and embed every asset of ``library``; ``on_asset(id)`` after each (progress)."""
        config = config or IndexConfig()
        assets = sorted(library, key=lambda a: a.asset_id)
        if not assets:
            raise ValueError(f"{getattr(library, 'root', 'library')}: the asset library is empty")
        vectors, rows = [], []
        for i, asset in enumerate(assets):
            views = render_asset_views(library.mesh(asset.asset_id), config.views)
            emb = embedder.embed_views(views)
            keep = np.linalg.norm(emb, axis=1) > 0.5  # views that saw nothing have zero rows
            if not keep.any():
                raise ValueError(f"asset {asset.asset_id!r}: no view of its mesh hit anything")
            vectors.append(emb[keep])
            rows.append(np.full(int(keep.sum()), i))
            if on_asset is not None:
                on_asset(asset.asset_id)
        meta = {
            "embedder": embedder.name,
            "embedder_config": embedder.config_dict(),
            "config_hash": config_hash(embedder),
            "catalog_hash": catalog_hash(library),
            "index": config.to_dict(),
        }
        return cls(np.concatenate(vectors), np.concatenate(rows), [a.asset_id for a in assets],
                   [a.category for a in assets], meta, config)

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
        for k in ("schema", "dim"):
            meta.pop(k, None)
        return cls(vectors, row_asset, asset_ids, categories, meta, config or IndexConfig())

    @classmethod
    def load_or_build(cls, library: LibraryLike, embedder: Embedder | None = None,
                      config: IndexConfig | None = None, rebuild: bool = False,
                      on_asset: Callable[[str], None] | None = None) -> AssetIndex:
        """The cached index of ``library`` if it is fresh, else build and save a new one.

        Fresh means: same embedder name and config hash, same view config and same
        catalog hash (asset metadata and mesh file contents).
        """
        embedder = embedder or make_embedder()
        config = config or IndexConfig()
        if len(library) == 0:
            raise ValueError(f"{library.root}: the asset library is empty")
        faiss_path, json_path = cls.paths(library.root, embedder.name)
        if not rebuild and faiss_path.is_file() and json_path.is_file():
            reason = _stale_reason(json_path, embedder, config, library)
            if reason is None:
                try:
                    index = cls.load(library.root, embedder.name, config)
                    log.info("loaded index %s (%d rows)", faiss_path, len(index.vectors))
                    return index
                except ValueError as e:
                    reason = str(e)
            log.info("rebuilding index %s: %s", faiss_path, reason)
        index = cls.build(library, embedder, config, on_asset)
        index.save(library.root)
        log.info("built index %s: %d assets, %d rows", faiss_path, len(index.asset_ids), len(index.vectors))
        return index

    # -- search ---------------------------------------------------------------------------

    @property
    def categories_set(self) -> set[str]:
        """The categories present in the index."""
        return set(self._by_category)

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
            sims, rows = self._faiss.search(q, n_rows)
            sims, rows = sims[0], rows[0]
            ok = rows >= 0
            sims, rows = sims[ok], rows[ok]
        else:
            entry = self._by_category.get(category)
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
    if meta.get("index", {}).get("views") != json.loads(json.dumps(config.views.to_dict())):
        return "view config changed"
    if meta.get("catalog_hash") != catalog_hash(library):
        return "catalog changed"
    return None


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
