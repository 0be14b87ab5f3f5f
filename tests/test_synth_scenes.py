"""Scene layouts: counts like the paper's scenes, no overlaps, determinism, variants."""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest
from shapely.geometry import Point

from assetmap.synth.scenes import SCENE_KINDS, SceneConfig, make_scene


def _hash(scene) -> str:
    return hashlib.sha256(json.dumps(scene.gt_objects(), sort_keys=True).encode()).hexdigest()


@pytest.fixture(scope="module", params=SCENE_KINDS)
def scene(request):
    return make_scene(request.param, 4)


def test_counts_like_the_papers_scenes(scene):
    c = scene.counts()
    if scene.name == "small_office":
        assert 3 <= c.get("chair", 0) <= 5 and 1 <= c.get("table", 0) <= 3 and c["door"] == 1
    elif scene.name == "hallway":
        assert 26 <= c["chair"] <= 34 and 5 <= c["table"] <= 7 and 12 <= c["door"] <= 14
        minx, miny, maxx, maxy = scene.floorplan.bounds
        assert 30 <= maxx - minx <= 40
    else:
        assert c["door"] == 2 and c["chair"] >= 15 and c["table"] >= 6
        assert any(p.name == "window_glass" for p in scene.structure)
        assert sum(op.kind == "window" for op in scene.openings) >= 2
    assert c.get("clutter", 0) >= 1


def test_objects_do_not_overlap_and_stand_on_the_floor(scene):
    objs = scene.objects
    for i, a in enumerate(objs):
        assert abs(a.box.center[2] - a.box.size[2] / 2) < 1e-6  # min z = 0
        assert abs(a.T_world_object[2, 3]) < 1e-12
        for b in objs[i + 1:]:
            assert a.footprint.intersection(b.footprint).area < 1e-6, (a.label, b.label)
    # Furniture inside the room; doors sit in the wall (within its thickness of the boundary).
    inner = scene.floorplan.buffer(1e-6)
    for o in objs:
        if o.family == "door":
            assert scene.floorplan.exterior.distance(o.footprint.centroid) < 0.1
        else:
            assert inner.contains(o.footprint), o.label


def test_doors_face_into_the_room_and_glass_is_marked(scene):
    doors = [o for o in scene.objects if o.family == "door"]
    assert doors
    for d in doors:
        front = d.box.R_world_box[:2, 0]
        probe = d.box.center[:2] + 0.3 * front
        assert scene.floorplan.contains(Point(probe))
        assert d.glass.any() == bool(d.params["glass"])


def test_chairs_at_tables_face_them(scene):
    tables = [o for o in scene.objects if o.category == "table"]
    faced = total = 0
    for c in (o for o in scene.objects if o.category == "chair"):
        near = [t for t in tables if c.footprint.distance(t.footprint) < 0.4]
        if not near:
            continue
        t = min(near, key=lambda t: c.footprint.distance(t.footprint))
        to_table = t.box.center[:2] - c.box.center[:2]
        front = c.box.R_world_box[:2, 0]
        total += 1
        faced += float(front @ to_table / np.linalg.norm(to_table)) > math.cos(math.radians(45))
    if total:
        assert faced / total >= 0.75


def test_deterministic_by_seed():
    a, b, c = make_scene("small_office", 7), make_scene("small_office", 7), make_scene("small_office", 8)
    assert _hash(a) == _hash(b) and _hash(a) != _hash(c)
    ma, mb = a.to_trimesh(), b.to_trimesh()
    assert np.array_equal(ma.vertices, mb.vertices)


def test_variant_fraction():
    none = make_scene("lounge", 1, SceneConfig(variant_fraction=0.0))
    furniture = [o for o in none.objects if o.category != "clutter"]
    assert all(o.asset_id is not None and o.is_variant_of is None for o in furniture)
    allv = make_scene("lounge", 1, SceneConfig(variant_fraction=1.0))
    furniture = [o for o in allv.objects if o.category != "clutter"]
    assert all(o.asset_id is None and o.is_variant_of is not None for o in furniture)
    default = make_scene("lounge", 2)
    furniture = [o for o in default.objects if o.category != "clutter"]
    frac = np.mean([o.is_variant_of is not None for o in furniture])
    assert 0.1 < frac < 0.5
    assert all(o.asset_id is None and o.is_variant_of is None for o in default.objects if o.category == "clutter")


def test_gt_dict_is_json_and_complete(scene):
    d = scene.gt_objects()
    json.dumps(d)
    assert [o["id"] for o in d] == list(range(1, len(d) + 1))
    for o in d:
        assert set(o) >= {"id", "category", "label", "family", "asset_id", "variant_of", "params", "T_world_object", "box"}
        assert set(o["box"]) >= {"center", "size", "yaw"}


def test_unknown_scene():
    with pytest.raises(ValueError, match="unknown scene"):
        make_scene("garage", 0)
