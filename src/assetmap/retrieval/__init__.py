"""Retrieval: render asset views, embed them, index them, query with slots.

Public API::

    from assetmap.retrieval import Retriever
    retriever = Retriever.for_library(library)       # cached at <library>/index/
    matches = retriever.query(slot, k=5, category=None)
"""

from assetmap.retrieval.embedder import (
    Embedder,
    GeometricEmbedder,
    GeometricEmbedderConfig,
    available_embedders,
    make_embedder,
)
from assetmap.retrieval.index import AssetIndex, IndexConfig, LibraryLike, Retriever, catalog_hash
from assetmap.retrieval.views import (
    AssetView,
    MeshScene,
    ViewConfig,
    render_asset_views,
    render_view,
)

__all__ = [
    "AssetIndex", "AssetView", "Embedder", "GeometricEmbedder", "GeometricEmbedderConfig", "IndexConfig",
    "LibraryLike", "MeshScene", "Retriever", "ViewConfig", "available_embedders", "catalog_hash",
    "make_embedder", "render_asset_views", "render_view",
]
