"""The index cache refreshes incrementally: only new or changed meshes are embedded, and the
refreshed index is the one a full build gives, bit for bit."""

from __future__ import annotations

import json

import numpy as np
import pytest

from assetmap.assets.library import AssetLibrary
from assetmap.retrieval import AssetIndex, GeometricEmbedder, GeometricEmbedderConfig, IndexConfig
from assetmap.retrieval.index import INDEX_SCHEMA, embed_assets, mesh_hash
from assetmap.retrieval.toy import toy_mesh

SPECS = [("chair_a", "chair", {}), ("table_a", "table", {}), ("cabinet_a", "cabinet", {}),
         ("door_a", "door", {}), ("shelf_a", "shelf", {})]
CATEGORY = {"chair": "chair", "table": "table", "cabinet": "storage", "door": "door", "shelf": "storage",
            "stool": "chair"}


def _add(lib: AssetLibrary, asset_id: str, family: str, params: dict, category: str | None = None) -> None:
    lib.add_mesh(asset_id, toy_mesh(family, params), category or CATEGORY[family], family, params,
                 source="test", save=True)


@pytest.fixture()
def lib(tmp_path) -> AssetLibrary:
    lib = AssetLibrary.create(tmp_path / "lib")
    for spec in SPECS:
        _add(lib, *spec)
    return AssetLibrary.load(lib.root)


class Counting:
    """An ``embed_many`` that records which assets it was asked to embed."""

    def __init__(self) -> None:
        self.calls: list[list[str]] = []

    def __call__(self, library, asset_ids, embedder, views, on_asset=None):
        self.calls.append(list(asset_ids))
        return embed_assets(library, asset_ids, embedder, views, on_asset)

    @property
    def embedded(self) -> list[str]:
        return [a for call in self.calls for a in call]


def _same(a: AssetIndex, b: AssetIndex) -> None:
    assert a.asset_ids == b.asset_ids and a.categories == b.categories and a.mesh_hashes == b.mesh_hashes
    assert np.array_equal(a.row_asset, b.row_asset)
    assert a.vectors.tobytes() == b.vectors.tobytes()
    assert a.meta == b.meta


def test_adding_one_asset_embeds_only_that_asset(lib):
    emb = GeometricEmbedder()
    first = AssetIndex.update_cache(lib, emb)
    assert first.reason == "no cached index" and sorted(first.embedded) == sorted(a for a, _, _ in SPECS)
    _add(lib, "stool_new", "stool", {"h": 0.7})
    grown = AssetLibrary.load(lib.root)
    counting, planned = Counting(), []
    update = AssetIndex.update_cache(grown, emb, embed_many=counting, on_plan=planned.append)
    assert counting.embedded == ["stool_new"] and update.embedded == ["stool_new"] and planned == [1]
    assert sorted(update.reused) == sorted(a for a, _, _ in SPECS) and update.removed == []
    assert update.reason == "catalog changed"
    _same(update.index, AssetIndex.build(grown, emb))
    # The refreshed index was saved: loading it now is the fresh path, nothing embedded.
    again = Counting()
    fresh = AssetIndex.update_cache(grown, emb, embed_many=again)
    assert fresh.reason is None and again.calls == [] and fresh.embedded == []
    _same(fresh.index, update.index)


def test_changed_removed_renamed_and_recategorised_assets(lib):
    emb = GeometricEmbedder()
    base = AssetIndex.build(lib, emb)
    _add(lib, "table_a", "table", {"w": 1.7})                      # mesh changed
    _add(lib, "door_a", "door", {}, category="other")               # same mesh, new category
    _add(lib, "chair_b", "chair", {})                               # a copy of chair_a's mesh under a new id
    entries = [e for e in lib.catalog()["assets"] if e["id"] != "shelf_a"]  # removed
    catalog = lib.catalog() | {"assets": entries}
    (lib.root / "catalog.json").write_text(json.dumps(catalog))
    changed = AssetLibrary.load(lib.root)
    assert mesh_hash(changed, changed["chair_b"]) == mesh_hash(changed, changed["chair_a"])
    counting = Counting()
    update = base.refresh(changed, emb, embed_many=counting)
    assert counting.embedded == ["table_a"] and update.embedded == ["table_a"]
    assert update.removed == ["shelf_a"] and "chair_b" in update.reused and "door_a" in update.reused
    assert update.index.categories[update.index.asset_ids.index("door_a")] == "other"
    _same(update.index, AssetIndex.build(changed, emb))


def test_a_new_embedder_config_or_view_config_embeds_everything(lib):
    base = AssetIndex.update_cache(lib, GeometricEmbedder()).index
    other = GeometricEmbedder(GeometricEmbedderConfig(voxel_m=0.03))
    counting = Counting()
    update = AssetIndex.update_cache(lib, other, embed_many=counting)
    assert update.reason == "embedder config changed" and sorted(counting.embedded) == sorted(base.asset_ids)
    views = Counting()
    config = IndexConfig()
    config.views.n_azimuths = 4
    update = base.refresh(lib, GeometricEmbedder(), embed_many=views)
    assert update.embedded == [] and update.reason is None  # nothing changed
    base.config = config
    update = base.refresh(lib, GeometricEmbedder(), embed_many=views)
    assert update.reason == "view config changed" and sorted(views.embedded) == sorted(base.asset_ids)
    assert len(update.index.vectors) <= 4 * len(base.asset_ids)


def test_an_old_schema_cache_is_rebuilt_with_its_reason(lib):
    emb = GeometricEmbedder()
    AssetIndex.update_cache(lib, emb)
    faiss_path, json_path = AssetIndex.paths(lib.root, emb.name)
    meta = json.loads(json_path.read_text())
    assert meta["schema"] == INDEX_SCHEMA == "assetmap.index/2"
    assert len(meta["mesh_hashes"]) == len(meta["asset_ids"])
    meta["schema"] = "assetmap.index/1"
    del meta["mesh_hashes"]
    json_path.write_text(json.dumps(meta))
    assert AssetIndex.stale_reason(lib, emb) == "old schema"
    counting = Counting()
    update = AssetIndex.update_cache(lib, emb, embed_many=counting)
    assert update.reason == "old schema" and sorted(counting.embedded) == sorted(a for a, _, _ in SPECS)
    assert AssetIndex.stale_reason(lib, emb) is None
    # A sidecar that lost its mesh hashes under the new schema is refused on load, then rebuilt.
    meta = json.loads(json_path.read_text())
    del meta["mesh_hashes"]
    meta["catalog_hash"] = "changed"
    json_path.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="mesh_hashes"):
        AssetIndex.load(lib.root, emb.name)
    assert len(AssetIndex.update_cache(lib, emb).embedded) == len(SPECS)


def test_index_cli_refresh_reports_what_it_embedded(lib, capsys):
    from assetmap.cli import main

    assert main(["index", "build", str(lib.root)]) == 0
    _add(lib, "stool_new", "stool", {})
    assert main(["index", "build", str(lib.root)]) == 0
    out = capsys.readouterr().err
    assert "catalog changed: embedded 1, reused 5, removed 0" in " ".join(out.split())
    assert main(["index", "info", str(lib.root)]) == 0
    assert "fresh" in capsys.readouterr().err
