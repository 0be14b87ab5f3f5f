"""Retrieval: candidate assets for a slot, or for the part of it still to explain.

The whole slot is embedded with ``Embedder.embed_slot`` (points, colours, crops: each
embedder uses what it understands); a part of a slot (what one fitted asset left
unexplained) with ``embed_points``, or, for an embedder that needs images, the whole
slot's candidates are reused. Besides the top-k, the best few of every category are
returned, so a mixed slot (a table with its chairs) gets every kind tried. The time
spent here is the run's ``retrieval`` timing.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from assetmap.registration.rerank import CandidateSource, ExplainConfig
from assetmap.types import AssetMatch, Slot

NOT_IN_LIBRARY = "<not in library>"
"""Category of a labelled slot whose kind the library has no asset for (a plant)."""


@dataclass
class RetrievalStage:
    """Queries the retriever for slots; accumulates its own time in ``elapsed_s``.

    Attributes:
        retriever: a :class:`~assetmap.retrieval.index.Retriever` over the library.
        explain: how many candidates per query (``k``, ``per_category_k``).
        label_filter: restrict to the slot's canonical label when it has one.
    """

    retriever: object
    explain: ExplainConfig
    label_filter: bool = True
    elapsed_s: float = 0.0

    @classmethod
    def build(cls, config, library, context, retriever=None) -> RetrievalStage:
        """The stage over ``retriever``, or over the library's index with the configured
        embedder (loaded from its cache, built when missing or stale)."""
        if retriever is None:
            from assetmap import backends
            from assetmap.retrieval.index import Retriever

            embedder = backends.build("embedder", config.retrieval.embedder, config, context)
            retriever = Retriever.for_library(library, embedder, config=config.retrieval.index)
        return cls(retriever, config.explain, config.retrieval.label_filter)

    def __post_init__(self) -> None:
        from assetmap.evaluation.labels import LabelCanonicalizer

        self._canonical = LabelCanonicalizer()
        self._categories = set(self.retriever.index.categories_set)

    @property
    def embedder_name(self) -> str:
        return self.retriever.embedder.name

    def category_for(self, slot: Slot) -> str | None:
        """The category a labelled slot is restricted to (None: any; ``NOT_IN_LIBRARY``:
        a labelled kind the library has no asset for)."""
        if not self.label_filter or slot.label is None:
            return None
        category = self._canonical(slot.label)
        return category if category in self._categories else NOT_IN_LIBRARY

    def candidates_for(self, slot: Slot, category: str | None, floor_z: float | None,
                       exclude: frozenset[str] = frozenset()) -> tuple[CandidateSource, dict[str, float]]:
        """The candidate source registration's ``explain`` asks, round by round (the
        whole slot first, then the parts it left unexplained), and the dict it fills with
        every returned asset's best retrieval score. ``exclude``: categories an
        unrestricted search never returns (those the segmenter labels itself, like doors
        found in walls)."""
        whole: list[AssetMatch] | None = None
        n = slot.n_points
        best: dict[str, float] = {}

        def source(indices: np.ndarray) -> list[AssetMatch]:
            nonlocal whole
            if len(indices) == n and whole is not None:
                return list(whole)  # asked again (the fitting stage asks before its workers fork)
            t = time.perf_counter()
            try:
                embedder = self.retriever.embedder
                if len(indices) == n:
                    embedding = embedder.embed_slot(slot, floor_z)
                else:
                    colors = slot.colors[indices] if len(slot.colors) == n else None
                    embedding = embedder.embed_points(slot.points_world[indices], colors, floor_z)
                    if embedding is None:  # an image embedder: the whole slot's candidates
                        return list(whole or [])
                matches = self._with_categories(embedding, category, exclude)
                if len(indices) == n:
                    whole = matches
                for m in matches:
                    best[m.asset_id] = max(best.get(m.asset_id, -np.inf), m.score)
                return matches
            finally:
                self.elapsed_s += time.perf_counter() - t

        return source, best

    def _with_categories(self, embedding: np.ndarray, category: str | None,
                         exclude: frozenset[str] = frozenset()) -> list[AssetMatch]:
        """Top-k for ``embedding`` (in ``category``), plus the best few of every category."""
        ec, index = self.explain, self.retriever.index
        if category is None and exclude:
            matches = [m for cat in sorted(self._categories - exclude) for m in index.search(embedding, ec.k, cat)]
            matches = [AssetMatch(m.asset_id, m.score, r) for r, m in
                       enumerate(sorted(matches, key=lambda m: (-m.score, m.asset_id))[: ec.k])]
        else:
            matches = index.search(embedding, ec.k, category)
        seen = {m.asset_id for m in matches}
        if category is None and ec.per_category_k > 0:
            for cat in sorted(self._categories - exclude):
                for m in index.search(embedding, ec.per_category_k, cat):
                    if m.asset_id not in seen:
                        seen.add(m.asset_id)
                        matches.append(AssetMatch(m.asset_id, m.score, len(matches)))
        return matches
