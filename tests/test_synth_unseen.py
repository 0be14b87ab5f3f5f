"""The unseen split: rooms furnished only with models that are not in the mapping library."""

from __future__ import annotations

import functools
import hashlib
import json
import math

import numpy as np
import pytest
from shapely import distance as shp_distance
from shapely import points
from shapely.geometry import Point, Polygon

from assetmap.assets import heldout, procedural
from assetmap.assets.shared_furniture import (
    ENV_VAR,
    FRONT_AXIS,
    SIZE_LIMITS,
    find_furniture_dir,
    load_shared_furniture,
)
from assetmap.geometry.camera import CameraIntrinsics
from assetmap.synth.render import SceneRenderer
from assetmap.synth.scenes import SCENE_KINDS, make_scene
from assetmap.synth.splits import IN_LIBRARY, UNSEEN, kinds_of, split_of
from assetmap.synth.trajectory import plan_trajectory
from assetmap.synth.unseen import COUNT_TARGETS, UnseenConfig
from conftest import SHARED

FURNITURE = SHARED / "data" / "furniture"
needs_cad = pytest.mark.skipif(not (FURNITURE / "catalog.json").is_file(),
                               reason=f"shared furniture not found at {FURNITURE}")
SEEDS = (0, 1, 2)
EVAL = ("chair", "table", "door")


@functools.cache
def scene_of(kind: str, seed: int):
    return make_scene(kind, seed)


def _all_scenes():
    return [(k, s) for k in UNSEEN for s in SEEDS]


def _exempt_pairs(scene) -> set[frozenset[int]]:
    return {frozenset(p) for p in scene.metadata["tucked"] + scene.metadata["on_top"]}


def _meshes_cross(a, b) -> bool:
    """Exact test: does an edge of either mesh pass through the other's surface?"""
    import open3d as o3d

    for src, dst in ((a, b), (b, a)):
        rs = o3d.t.geometry.RaycastingScene()
        rs.add_triangles(o3d.core.Tensor(np.asarray(dst.vertices, np.float32)),
                         o3d.core.Tensor(np.asarray(dst.faces, np.uint32)))
        e = np.asarray(src.edges_unique)
        v = np.asarray(src.vertices)
        rays = np.c_[v[e[:, 0]], v[e[:, 1]] - v[e[:, 0]]].astype(np.float32)
        t = rs.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        if np.any(t <= 1.0):
            return True
    return False


# --------------------------------------------------------------------------- splits


def test_splits_name_the_scene_kinds():
    assert IN_LIBRARY == SCENE_KINDS and set(UNSEEN).isdisjoint(IN_LIBRARY)
    assert split_of("lounge") == "in_library" and split_of("unseen_suite") == "unseen"
    assert kinds_of("both") == IN_LIBRARY + UNSEEN
    with pytest.raises(ValueError, match="unknown split"):
        kinds_of("kitchen")
    with pytest.raises(ValueError, match="unseen_office"):
        make_scene("garage", 0)
    with pytest.raises(ValueError, match="UnseenConfig"):
        from assetmap.synth.scenes import SceneConfig

        make_scene("unseen_office", 0, SceneConfig())


# --------------------------------------------------------------------------- held-out families


@pytest.mark.parametrize("family", sorted(heldout.HELDOUT_FAMILIES))
def test_heldout_family_is_outside_the_library(family):
    assert family not in procedural.FAMILIES
    rng = np.random.default_rng(5)
    for _ in range(3):
        a = heldout.sample_heldout(family, rng)
        lo, hi = a.mesh.bounds
        assert lo[2] == pytest.approx(0.0, abs=1e-9)
        assert np.allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-9)
        assert a.category in ("chair", "table", "door", "storage", "monitor")
        assert heldout.is_held_out(family, a.params)
        assert len(a.glass) == len(a.mesh.faces)
    if family in heldout.RANGE_FAMILIES:
        lib = procedural.FAMILIES[heldout.BASED_ON[family]]
        fam = heldout.RANGE_FAMILIES[family]
        env = heldout.VARIANT_ENVELOPE
        outside = [k for k, (lo, hi) in fam.ranges.items()
                   if hi < lib.ranges[k][0] * (1 - env) or lo > lib.ranges[k][1] * (1 + env)]
        new_choice = [k for k, opts in fam.choices.items() if not set(opts) & set(lib.choices.get(k, ()))]
        assert outside or new_choice, family


def test_heldout_generation_is_pure_and_validated():
    p = heldout.heldout_family("trestle_table").sample_params(np.random.default_rng(1))
    a, b = heldout.generate_heldout("trestle_table", p), heldout.generate_heldout("trestle_table", p)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert a.mesh.extents[1] == pytest.approx(p["length"], abs=1e-6)
    with pytest.raises(ValueError, match="unknown held-out family"):
        heldout.generate_heldout("office_chair", {})
    with pytest.raises(ValueError, match="length"):
        heldout.generate_heldout("trestle_table", {**p, "length": -1.0})


# --------------------------------------------------------------------------- shared CAD furniture


@needs_cad
def test_shared_furniture_true_scale_and_plausible():
    fs = load_shared_furniture(SHARED)
    catalog = {f"{m['source']}/{m['name']}": m for m in json.loads((FURNITURE / "catalog.json").read_text())["models"]}
    assert len(fs.models) + len(fs.skipped) == len(catalog) == 92
    assert len(fs.models) >= 70
    skipped = dict(fs.skipped)
    assert "height 2.57 m" in skipped["polyhaven/painted_wooden_cabinet_02"]
    assert all(k in skipped for k, m in catalog.items() if m["category"] == "bed")
    for m in fs.models:
        ext = m.extents
        # True scale: the catalog's glTF extents (x, y, z; y up) are the mesh's, turned to z up.
        gx, gy, gz = catalog[m.key]["extents_m"]
        assert ext[2] == pytest.approx(gy, abs=2e-3), m.key
        assert sorted(ext[:2]) == pytest.approx(sorted([gx, gz]), abs=2e-3), m.key
        (h_lo, h_hi), (w_lo, w_hi) = SIZE_LIMITS[m.role]
        assert h_lo <= ext[2] <= h_hi, m.key
        lo, hi = m.mesh.bounds
        assert lo[2] == pytest.approx(0.0, abs=1e-9) and np.allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-9)
        assert m.front_axis == FRONT_AXIS[m.key]
        assert m.category in ("chair", "table", "door", "storage", "monitor", "other", "clutter")
    cats = {m.category for m in fs.models}
    assert {"chair", "table", "door", "storage", "monitor"} <= cats
    for m in fs.models:  # catalog sofas are chairs: couches, or armchairs when one seat wide
        if catalog[m.key]["category"] == "sofa":
            assert m.category == "chair" and m.label == ("couch" if max(m.extents[:2]) >= 1.2 else "armchair")


@needs_cad
def test_shared_furniture_is_found_by_env_var(monkeypatch, tmp_path):
    monkeypatch.setenv(ENV_VAR, str(SHARED / "data"))
    assert find_furniture_dir() == FURNITURE.resolve()
    assert find_furniture_dir(tmp_path) is None
    with pytest.raises(ValueError, match="shared furniture folder was not found"):
        make_scene("unseen_office", 0, UnseenConfig(cad="require", shared_data=str(tmp_path)))


def test_without_cad_models_only_heldout_furniture():
    scene = make_scene("unseen_office", 4, UnseenConfig(cad="off"))
    sources = {o.source.split(":")[0] for o in scene.objects}
    assert sources <= {"heldout", "clutter"} and "heldout" in sources
    assert scene.metadata["cad_models"] is False
    (lo, hi), least = COUNT_TARGETS["unseen_office"]
    c = scene.counts()
    assert lo <= sum(c.get(k, 0) for k in EVAL) <= hi


# --------------------------------------------------------------------------- the guarantee


@pytest.fixture(scope="module")
def library_mesh_hashes():
    out = set()
    for _, family, params in procedural.library_specs(0):
        m = procedural.generate(family, params).mesh
        out.add(hashlib.sha256(np.round(np.asarray(m.vertices), 6).tobytes()).hexdigest())
    return out


@pytest.mark.parametrize("kind,seed", _all_scenes())
def test_nothing_is_a_library_asset_or_variant(kind, seed, library_mesh_hashes):
    scene = scene_of(kind, seed)
    for o in scene.gt_objects():
        assert o["asset_id"] is None and o["variant_of"] is None, o["label"]
        src = o["source"]
        assert src.split(":")[0] in ("heldout", "cad", "clutter"), src
        if src.startswith("heldout:"):
            fam = src.removeprefix("heldout:")
            assert fam not in procedural.FAMILIES and heldout.is_held_out(fam, o["params"])
    for o in scene.objects:
        h = hashlib.sha256(np.round(np.asarray(o.mesh.vertices), 6).tobytes()).hexdigest()
        assert h not in library_mesh_hashes, o.label


# --------------------------------------------------------------------------- layouts


@pytest.mark.parametrize("kind,seed", _all_scenes())
def test_layout_counts_sizes_and_no_overlaps(kind, seed):
    scene = scene_of(kind, seed)
    meta = scene.metadata
    assert meta["checks"] == "passed", meta["checks"]
    (lo, hi), least = COUNT_TARGETS[kind]
    c = scene.counts()
    assert lo <= sum(c.get(k, 0) for k in EVAL) <= hi
    assert all(c.get(k, 0) >= n for k, n in least.items()), c
    assert 2.4 <= scene.wall_height_m <= 3.2
    exempt = _exempt_pairs(scene)
    objs = scene.objects
    for i, a in enumerate(objs):
        for b in objs[i + 1:]:
            if frozenset((a.id, b.id)) not in exempt:
                assert a.footprint.intersection(b.footprint).area < 1e-6, (a.label, b.label)
    inner = scene.floorplan.buffer(1e-6)
    for o in objs:
        z0, h = o.box.center[2] - o.box.size[2] / 2, o.box.size[2]
        if o.category == "door":
            assert scene.floorplan.exterior.distance(o.footprint.centroid) < 0.25
            assert 1.9 <= h <= 2.4
            assert scene.floorplan.contains(Point(o.box.center[:2] + 0.35 * o.box.R_world_box[:2, 0]))
            continue
        assert inner.contains(o.footprint), o.label
        assert o.box.center[2] + h / 2 < scene.wall_height_m - 0.1
        if any(o.id == p[0] for p in meta["on_top"]):
            assert z0 > 0.3
        else:
            assert abs(z0) < 1e-6, o.label
        if o.category == "chair":
            assert 0.4 <= h <= 1.3 and max(o.box.size[:2]) <= 3.2, (o.label, o.box.size)
            if o.label not in ("couch",):
                assert max(o.box.size[:2]) <= 1.25, (o.label, o.box.size)
        elif o.category == "table":
            assert 0.3 <= h <= 1.15, (o.label, h)
        elif o.category == "storage":
            assert 0.3 <= h <= 2.3, (o.label, h)
        elif o.category == "monitor":
            assert 0.2 <= h <= 1.1, (o.label, h)


@pytest.mark.parametrize("kind,seed", _all_scenes())
def test_tucked_chairs_do_not_cross_their_tables(kind, seed):
    scene = scene_of(kind, seed)
    by_id = {o.id: o for o in scene.objects}
    for chair_id, table_id in scene.metadata["tucked"]:
        chair, table = by_id[chair_id], by_id[table_id]
        assert chair.category == "chair" and table.category == "table"
        assert chair.footprint.intersects(table.footprint)
        assert not _meshes_cross(chair.mesh_world(), table.mesh_world()), (chair.label, table.label)
    for top_id, support_id in scene.metadata["on_top"]:
        top, support = by_id[top_id], by_id[support_id]
        assert support.footprint.buffer(1e-6).contains(top.footprint)
        support_top = support.box.center[2] + support.box.size[2] / 2
        assert top.box.center[2] - top.box.size[2] / 2 == pytest.approx(support_top, abs=0.03)


def test_rooms_vary_over_seeds():
    scenes = [scene_of(k, s) for k, s in _all_scenes()]
    heights = {round(s.wall_height_m, 2) for s in scenes}
    assert len(heights) >= 5
    # L-shaped rooms (more than four corners) and suites of two or three rooms joined by doorways.
    assert any(len(s.floorplan.exterior.coords) > 5 for s in scenes if s.name != "unseen_suite")
    for s in (scene_of("unseen_suite", seed) for seed in SEEDS):
        assert 2 <= len(s.metadata["rooms"]) <= 3 and s.metadata["doorways"] == len(s.metadata["rooms"]) - 1
        assert sum(op.kind == "doorway" for op in s.openings) == s.metadata["doorways"]
    floors = {r["floor"] for s in scenes for r in s.metadata["rooms"]}
    assert len(floors) >= 3
    tucked = sum(len(s.metadata["tucked"]) for s in scenes)
    assert tucked >= len(scenes)  # about one tucked chair a scene, or more
    monitors = sum(s.counts().get("monitor", 0) for s in scenes)
    assert monitors >= 3
    sources = [o.source for s in scenes for o in s.objects]
    if find_furniture_dir() is not None:
        assert 0.3 < np.mean([x.startswith("cad:") for x in sources]) < 0.9


def test_doors_are_leaves_in_the_wall_recessed_or_contrasting():
    for kind, seed in _all_scenes():
        scene = scene_of(kind, seed)
        for d in (o for o in scene.objects if o.category == "door"):
            recess = scene.metadata["door_recess_m"][str(d.id)]
            front = d.box.R_world_box[:2, 0]
            face = d.box.center[:2] + front * d.box.size[0] / 2
            # The door's front face is at most a casing's thickness proud of the wall, or recessed.
            assert shp_distance(scene.floorplan.exterior, Point(face)) < 0.06 + recess
            if recess < 0.02:
                assert d.family != "cad"


def test_deterministic_by_seed():
    a, b, c = make_scene("unseen_suite", 7), make_scene("unseen_suite", 7), make_scene("unseen_suite", 8)

    def digest(s):
        return hashlib.sha256(json.dumps(s.gt_objects(), sort_keys=True).encode()).hexdigest()

    assert digest(a) == digest(b) != digest(c)
    assert np.array_equal(a.to_trimesh().vertices, b.to_trimesh().vertices)


# --------------------------------------------------------------------------- trajectory and visibility


def _visibility(scene, traj, stride: int = 1) -> dict[int, np.ndarray]:
    """Full-resolution-equivalent pixel counts of each object per rendered frame (quarter-res renders)."""
    K = CameraIntrinsics.realsense_d435(640, 480).scaled(0.25)
    renderer = SceneRenderer(scene.render_meshes(), K)
    frames = range(0, len(traj), stride)
    counts = {o.id: np.zeros(len(frames)) for o in scene.objects}
    for k, i in enumerate(frames):
        inst = renderer.render(traj.T_world_cam[i]).instance
        ids, n = np.unique(inst[inst > 0], return_counts=True)
        for j, c in zip(ids.tolist(), n.tolist(), strict=True):
            counts[j][k] = c * 16
    return counts


@pytest.mark.parametrize("kind", [pytest.param("unseen_office"),
                                  pytest.param("unseen_lounge", marks=pytest.mark.slow),
                                  pytest.param("unseen_suite", marks=pytest.mark.slow)])
def test_trajectory_is_clear_and_sees_every_object(kind):
    scene = scene_of(kind, 1)
    traj = plan_trajectory(scene, seed=1)
    p = points(traj.positions[:, :2])
    assert all(scene.floorplan.contains(q) for q in p)
    assert shp_distance(scene.floorplan.exterior, p).min() > 0.3
    for fp in scene.obstacle_footprints():
        assert shp_distance(fp, p).min() > 0.3
    for room in scene.metadata["rooms"]:  # the robot walks through every room
        assert any(Polygon(room["polygon"]).contains(q) for q in p), room["kind"]
    counts = _visibility(scene, traj)
    far = []
    for o in scene.objects:
        if o.category not in EVAL:
            continue
        seen = counts[o.id] >= 300
        assert seen.sum() >= 3, (o.id, o.label, int(seen.sum()))
        far.append(float(np.median(shp_distance(o.footprint, p[np.flatnonzero(seen)]))))
    # Objects are seen from 1 to 5 m, not only close by.
    assert np.median(far) > 1.2 and max(far) > 2.5


def test_synthesized_sequence_has_ground_truth_like_the_builtin_scenes(tmp_path):
    from assetmap.cli import main
    from assetmap.io.folder import FolderSource, load_gt_objects

    out = tmp_path / "seq"
    assert main(["synth", "--scene", "unseen_office", "--seed", "2", "--out", str(out), "--frames", "5"]) == 0
    objects = load_gt_objects(out)
    scene = scene_of("unseen_office", 2)
    assert [o["id"] for o in objects] == [o.id for o in scene.objects]
    for o in objects:
        assert set(o) >= {"id", "category", "label", "family", "asset_id", "variant_of", "params", "T_world_object",
                          "box", "source"}
    meta = json.loads((out / "sequence.json").read_text())["metadata"]
    assert meta["split"] == "unseen" and meta["scene"] == "unseen_office"
    src = FolderSource(out)
    assert len(src) == 5
    assert (out / "gt" / "instances" / "000004.png").is_file() and (out / "preview.png").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("kind", UNSEEN)
def test_many_seeds_build(kind):
    for seed in range(3, 11):
        scene = make_scene(kind, seed)
        assert scene.metadata["checks"] == "passed", (seed, scene.metadata["checks"])
        assert all(o.asset_id is None and o.is_variant_of is None for o in scene.objects)
        yaw = scene.metadata["yaw_rad"]
        assert -math.pi <= yaw <= math.pi
