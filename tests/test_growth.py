"""Open-set growth, unit level: the observation mesher on a synthetic cloud, the atomic
library write, the incremental index, the SAM 3D adapter through a fake model, and the
assets CLI (build --categories, list sources)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from assetmap.assets.library import AssetLibrary, build_library
from assetmap.assets.procedural import generate
from assetmap.geometry.camera import CameraIntrinsics, pixel_rays
from assetmap.growth.canonical import rot_z
from assetmap.growth.observed import ObservedMesher, ObservedMesherConfig
from assetmap.growth.protocol import (
    AssetGenerator,
    GeneratedMesh,
    GenerationError,
    Observation,
    View,
)
from assetmap.growth.quality import chamfer
from assetmap.growth.writer import FOLDER, library_frame, write_asset
from assetmap.retrieval.views import MeshScene, look_at, render_view

K_KEYFRAME = CameraIntrinsics(160, 120, 153.75, 153.75, 79.75, 59.75)  # a D435 at stride 4


def _place(mesh: trimesh.Trimesh, yaw: float, xy: tuple[float, float]) -> tuple[trimesh.Trimesh, np.ndarray]:
    T = np.eye(4)
    T[:3, :3] = rot_z(yaw)
    T[:2, 3] = xy
    m = mesh.copy()
    m.apply_transform(T)
    return m, T


def _observe(mesh_world: trimesh.Trimesh, centre: np.ndarray, front_yaw: float, spread_deg: float = 70.0,
             n_views: int = 9, distance_m: float = 1.8, voxel_m: float = 0.03) -> Observation:
    """The observation a low camera on an arc in front of ``mesh_world`` makes of it: depth
    views (with the floor) and the object's hits fused to ``voxel_m`` voxels."""
    room = trimesh.creation.box(extents=[7.0, 7.0, 3.0])  # floor and walls, seen from inside
    room.apply_translation([centre[0], centre[1], 1.5])
    room.invert()
    scene_mesh = trimesh.util.concatenate([mesh_world, room])
    n_obj = len(mesh_world.faces)
    scene = MeshScene.from_trimesh(scene_mesh)
    views, pts, nrm, cols = [], [], [], []
    target = np.array([centre[0], centre[1], 0.5])
    rays = pixel_rays(K_KEYFRAME).reshape(-1, 3)
    for a in np.radians(np.linspace(-spread_deg, spread_deg, n_views)) + front_yaw:
        eye = target + np.array([distance_m * np.cos(a), distance_m * np.sin(a), -0.1])
        T = look_at(eye, target)
        dirs = rays @ T[:3, :3].T
        norms = np.linalg.norm(dirs, axis=1, keepdims=True)
        t, prim, normals = scene.cast(np.broadcast_to(eye, dirs.shape).astype(np.float32), dirs / norms)
        hit = np.isfinite(t)
        depth = np.where(hit, t / norms[:, 0], 0.0).astype(np.float32).reshape(K_KEYFRAME.shape)
        on_obj = hit & (prim < n_obj)
        views.append(View(T, K_KEYFRAME.K, depth, on_obj.reshape(K_KEYFRAME.shape), frame=len(views)))
        p = eye + dirs[on_obj] / norms[on_obj] * t[on_obj, None]
        n = normals[on_obj]
        n = np.where((np.sum(n * (eye - p), axis=1) < 0)[:, None], -n, n)  # toward the camera
        pts.append(p)
        nrm.append(n)
        cols.append(scene.face_colors[prim[on_obj]])
    P, N, C = np.vstack(pts), np.vstack(nrm), np.vstack(cols)
    keys, inverse, counts = np.unique(np.floor(P / voxel_m).astype(np.int64), axis=0, return_inverse=True,
                                      return_counts=True)
    inverse = inverse.reshape(-1)
    mean = np.zeros((len(keys), 3))
    np.add.at(mean, inverse, P)
    n_mean = np.zeros((len(keys), 3))
    np.add.at(n_mean, inverse, N)
    c_mean = np.zeros((len(keys), 3))
    np.add.at(c_mean, inverse, C.astype(np.float64))
    mean /= counts[:, None]
    n_mean /= np.maximum(np.linalg.norm(n_mean, axis=1, keepdims=True), 1e-9)
    return Observation(0, mean, n_mean, (c_mean / counts[:, None]).astype(np.uint8), 0.0, views,
                       weights=counts.astype(np.float32))


@pytest.fixture(scope="module")
def cabinet_observation():
    asset = generate("cabinet", {"width": 0.8, "depth": 0.45, "height": 1.1, "n_doors": 2})
    yaw = np.radians(30.0)
    world, T = _place(asset.mesh, yaw, (1.0, 2.0))
    return asset.mesh, world, T, _observe(world, T[:3, 3], yaw)


def test_observed_mesh_is_closed_within_budget_true_scale_and_near_the_true_mesh(cabinet_observation):
    true_local, true_world, T_true, obs = cabinet_observation
    generated = ObservedMesher().generate(obs)
    mesh = generated.mesh_world
    assert isinstance(ObservedMesher(), AssetGenerator)
    assert mesh.is_watertight
    assert len(mesh.faces) <= 5000
    assert generated.info["collider_parts"] >= 1
    cd, _, _ = chamfer(mesh, true_world, rng=np.random.default_rng(0))
    assert cd <= 0.03, f"Chamfer {cd * 100:.1f} cm"
    # The library frame: z up, origin at the footprint centre on the floor, front toward
    # the cameras (the cabinet's own front), true scale.
    local, T = library_frame(generated, obs)
    lo, hi = local.bounds
    assert abs(lo[2]) < 1e-6
    assert np.allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-6)
    yaw = np.degrees(np.arctan2(T[1, 0], T[0, 0]))
    assert abs(yaw - 30.0) < 4.0, yaw
    assert np.allclose(local.extents, true_local.extents, atol=0.05), (local.extents, true_local.extents)
    assert np.allclose(T[:2, 3], T_true[:2, 3], atol=0.04)


def test_face_budget_and_too_few_points(cabinet_observation):
    _, _, _, obs = cabinet_observation
    small = ObservedMesher(ObservedMesherConfig(max_faces=800)).generate(obs)
    assert len(small.mesh_world.faces) <= 800
    few = Observation(1, obs.points_world[:20], obs.normals_world[:20], obs.colors[:20], 0.0, obs.views)
    with pytest.raises(GenerationError, match="slot 1: 20 points"):
        ObservedMesher().generate(few)


def test_mirror_completes_an_unseen_part_and_refuses_what_the_views_contradict():
    """A symmetric table whose back-right leg has no points (split off, say): the
    reflection about its symmetry plane gives the leg's points back. An L-shaped desk is
    not symmetric: every reflection of its return lands in space the views saw through,
    and none is taken."""
    table = generate("square_table", {"width": 0.9, "depth": 0.9, "height": 0.74}).mesh
    world, _ = _place(table, 0.0, (0.0, 0.0))
    full = _observe(world, np.zeros(3), 0.0, spread_deg=25.0, n_views=5)
    p = full.points_world
    leg = (p[:, 0] < -0.25) & (p[:, 1] > 0.25) & (p[:, 2] < 0.65)
    assert leg.sum() >= 20
    obs = Observation(0, p[~leg], full.normals_world[~leg], full.colors[~leg], 0.0, full.views,
                      weights=full.weights[~leg])
    planes = ObservedMesher().generate(obs).info["mirrored"]
    assert planes and all(pl["conflict"] <= 0.05 for pl in planes), planes
    across = [pl for pl in planes if pl["axis"] == "y"]
    assert across and abs(across[0]["offset_m"]) < 0.03 and across[0]["added"] >= 0.5 * leg.sum(), planes

    desk = generate("l_desk", {"width": 1.6, "depth": 0.8, "return_length": 1.0, "return_width": 0.55,
                               "return_side": "left"}).mesh
    world, _ = _place(desk, 0.0, (0.0, 0.0))
    seen = _observe(world, np.zeros(3), 0.0, spread_deg=60.0, n_views=9, distance_m=2.4)
    assert ObservedMesher().generate(seen).info["mirrored"] == []


def test_a_mirror_fills_in_and_never_stretches_the_object():
    """A box (60 cm deep) seen as its top, its front and an inner face half-way back (a
    recess): reflecting about x = 0.15 lays the front and the inner face on each other, the
    best overlap, but pushes half the top 30 cm beyond the front. That plane is refused; the
    plane through the middle, which only puts the front's mirror image at the back, is taken."""
    from assetmap.growth.observed import _Carver, _mirror

    g = np.arange(-0.3, 0.3001, 0.02)
    y = np.arange(-0.2, 0.2001, 0.02)
    z = np.arange(0.0, 0.6001, 0.02)
    top = np.array([(a, b, 0.6) for a in g for b in y])
    front = np.array([(0.3, b, c) for b in y for c in z])
    inner = np.array([(0.0, b, c) for b in y for c in z])
    pts = np.vstack([top, front, inner])
    cfg = ObservedMesherConfig()
    carver = _Carver([], np.eye(4), cfg)  # no views: nothing seen through
    axis, offset, added, _, _ = _mirror(pts, carver, cfg, exclude=[])
    assert axis == 0 and abs(offset) < 0.02, offset
    assert np.all(2 * offset - pts[added, 0] >= -0.3 - 0.02)  # the new points lie within the box
    axis, offset, _, _, _ = _mirror(pts, carver, ObservedMesherConfig(mirror_max_stretch=10.0), exclude=[])
    assert axis == 0 and abs(offset - 0.15) < 0.02, offset


def test_wall_points_are_not_the_object_and_a_wall_behind_closes_its_back():
    cabinet = generate("cabinet", {"width": 0.8, "depth": 0.45, "height": 1.1, "n_doors": 1}).mesh
    world, _ = _place(cabinet, 0.0, (0.0, 0.0))
    obs = _observe(world, np.zeros(3), 0.0, spread_deg=10.0, n_views=3)
    # Only the front seen: a wall 12 cm behind the back, and a strip of it in the points.
    back = float(world.bounds[0, 0]) - 0.12
    strip = np.column_stack([np.full(40, back), np.linspace(-0.3, 0.3, 40), np.full(40, 1.2)])
    obs = Observation(0, np.vstack([obs.points_world, strip]), np.vstack([obs.normals_world, np.tile([1.0, 0, 0], (40, 1))]),
                      np.vstack([obs.colors, np.full((40, 3), 200)]), 0.0, obs.views,
                      walls=np.array([[1.0, 0.0, 0.0, -back]]), weights=np.concatenate([obs.weights, np.full(40, 5.0)]))
    front_only = ObservedMesher().generate(obs)
    assert front_only.info["dropped_points"] >= 40
    assert front_only.info["extended_to_wall"]
    assert front_only.mesh_world.bounds[0, 0] == pytest.approx(back + 0.01, abs=0.03)


# --- the library write ----------------------------------------------------------------------


def _box_generated(size=(0.5, 0.4, 0.6), at=(1.0, 1.0)) -> tuple[GeneratedMesh, Observation]:
    box = trimesh.creation.box(extents=size)
    box.apply_translation([at[0], at[1], size[2] / 2])
    pts = box.sample(500, seed=0)
    obs = Observation(3, pts, np.zeros_like(pts), np.full((len(pts), 3), 128, np.uint8), 0.0, slot_ids=(3, 4))
    return GeneratedMesh(box, "test", {}), obs


def test_write_asset_adds_an_observed_folder_asset(tmp_path):
    lib = AssetLibrary.create(tmp_path / "lib")
    generated, obs = _box_generated()
    written = write_asset(lib, generated, obs, "unknown", "observed object", {"sequence": "seq", "out": "run"})
    again = AssetLibrary.load(lib.root)
    entry = again.entry(written.asset_id)
    assert entry["source"] == "observed"
    assert entry["category"] == "unknown"
    assert entry["observed"]["slots"] == [3, 4] and entry["observed"]["sequence"] == "seq"
    assert entry["mesh"].startswith(f"{FOLDER}/{written.asset_id}/")
    thumb = lib.root / entry["files"]["thumbnail.png"]
    assert thumb.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    mesh = again.mesh(written.asset_id)
    assert np.allclose(sorted(mesh.extents[:2]), [0.4, 0.5], atol=1e-4) and mesh.extents[2] == pytest.approx(0.6)
    assert abs(mesh.bounds[0, 2]) < 1e-6
    assert np.allclose(written.T_world_asset[:3, 3], [1.0, 1.0, 0.0], atol=1e-6)


_KILL = textwrap.dedent("""
    import os, sys
    import numpy as np, trimesh
    from assetmap.assets.library import AssetLibrary
    lib = AssetLibrary.load(sys.argv[1])
    calls = {"n": 0}
    real_fsync = os.fsync
    def fsync(fd):
        real_fsync(fd)
        calls["n"] += 1
        if calls["n"] == int(sys.argv[2]):
            os._exit(137)  # killed: no handler, no finally runs
    os.fsync = fsync
    box = trimesh.creation.box(extents=[0.5, 0.4, 0.6])
    box.apply_translation([0, 0, 0.3])
    lib.add_asset_folder("observed_unknown_2", box, "unknown", "observed object", {"symmetry": "none"},
                         "observed", "observed", files={"thumbnail.png": b"png"})
""")


@pytest.mark.parametrize("kill_at", [1, 3, 4])
def test_a_killed_write_never_leaves_a_half_written_asset(tmp_path, kill_at):
    """Kill the writing process (os._exit) after the 1st file, the last file, or the
    catalog's own write: the library loads with no half-written asset, and what is left
    on disk is cleared by ``remove_orphans``."""
    root = tmp_path / "lib"
    lib = AssetLibrary.create(root)
    generated, obs = _box_generated()
    write_asset(lib, generated, obs, "unknown", "observed object", {})
    before = (root / "catalog.json").read_bytes()
    proc = subprocess.run([sys.executable, "-c", _KILL, str(root), str(kill_at)], capture_output=True, text=True)
    assert proc.returncode == 137, proc.stderr
    assert (root / "catalog.json").read_bytes() == before  # the catalog is written last, atomically
    reloaded = AssetLibrary.load(root)
    assert reloaded.ids == ["observed_unknown"] and not reloaded.skipped  # the killed one is not there
    leftovers = sorted(p.name for p in (root / FOLDER).iterdir())
    assert len(leftovers) == 2  # the asset written before, and the killed write's folder
    removed = reloaded.remove_orphans(FOLDER)
    assert len(removed) == 1
    assert sorted(p.name for p in (root / FOLDER).iterdir()) == ["observed_unknown"]
    # The next write succeeds with a fresh id.
    nxt = write_asset(reloaded, generated, obs, "unknown", "observed object", {})
    assert nxt.asset_id == "observed_unknown_2" and nxt.asset_id in AssetLibrary.load(root)


def test_an_exception_mid_write_removes_its_temporary_folder(tmp_path, monkeypatch):
    lib = AssetLibrary.create(tmp_path / "lib")
    generated, obs = _box_generated()
    import assetmap.assets.library as library_module

    monkeypatch.setattr(library_module, "usd_text", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        write_asset(lib, generated, obs, "unknown", "observed object", {})
    assert not (lib.root / FOLDER).exists() or not any((lib.root / FOLDER).iterdir())
    assert len(AssetLibrary.load(lib.root)) == 0


# --- the incremental index --------------------------------------------------------------------


def test_the_index_grows_by_exactly_the_new_asset(tmp_path):
    from assetmap.registration.rerank import ExplainConfig
    from assetmap.retrieval.embedder import make_embedder
    from assetmap.retrieval.index import AssetIndex, Retriever
    from assetmap.stages.growth import GrowthConfig, GrowthStage
    from assetmap.stages.retrieval import RetrievalStage
    from assetmap.types import Slot

    lib = build_library(tmp_path / "lib", categories=["door"])
    embedder = make_embedder()
    index = AssetIndex.load_or_build(lib, embedder)
    before = index.asset_rows()
    retrieval = RetrievalStage(Retriever(index, embedder), ExplainConfig(k=3, per_category_k=1))
    fitting = SimpleNamespace(retrieval=retrieval)
    generated, obs = _box_generated()
    written = write_asset(lib, generated, obs, "unknown", "observed object", {})
    stage = GrowthStage(GrowthConfig(), lib, None, fitting, volume=None)
    stage._index(written.asset_id)
    grown = fitting.retrieval.retriever.index
    assert grown.asset_ids == sorted([*index.asset_ids, written.asset_id])
    rows = grown.asset_rows()
    assert all(np.array_equal(rows[a], before[a]) for a in index.asset_ids)  # nothing else re-embedded
    assert len(grown.vectors) == len(index.vectors) + len(rows[written.asset_id])
    assert "unknown" in grown.categories_set
    # Retrieval for the box's own points now offers the new asset.
    pts = obs.points_world
    slot = Slot(slot_id=0, points_world=pts, colors=obs.colors, frames=[0, 1, 2], views=[])
    source, _ = fitting.retrieval.candidates_for(slot, None, 0.0)
    assert written.asset_id in [m.asset_id for m in source(np.arange(len(pts)))]
    # The saved cache is fresh for the grown library.
    grown.save(lib.root)
    assert AssetIndex.stale_reason(AssetLibrary.load(lib.root), embedder) is None


# --- the SAM 3D Objects adapter, through a fake model -----------------------------------------


class FakeSam3d:
    """Stands in for SAM 3D Objects' pipeline: from the RGBA image and pointmap it is given,
    returns the convex hull of the masked points (their box with ``hull=False``) in the
    model's output convention (a glTF-axes mesh and a layout quaternion / translation /
    scale)."""

    def __init__(self, quaternion=(1.0, 0.0, 0.0, 0.0), scale=0.5, hull=False):
        self.q = np.asarray(quaternion, float) / np.linalg.norm(quaternion)
        self.scale = scale
        self.hull = hull
        self.calls = []

    def run(self, rgba, mask, seed, pointmap=None, **kwargs):
        from assetmap.growth.sam3d import _FLIP_Z, _YUP_TO_ZUP, quaternion_matrix

        self.calls.append({"rgba": rgba, "seed": seed, "pointmap": pointmap, **kwargs})
        alpha = rgba[..., 3] > 0
        pm = np.asarray(pointmap)[alpha]
        pm = pm[np.all(np.isfinite(pm), axis=1)]
        if self.hull:
            lo, hi = np.percentile(pm, 2, axis=0), np.percentile(pm, 98, axis=0)
            box = trimesh.convex.convex_hull(pm[np.all((pm >= lo) & (pm <= hi), axis=1)])
        else:
            box = trimesh.creation.box(bounds=[pm.min(0), pm.max(0)])  # in the pointmap frame
        self.box_p3d = np.asarray(box.vertices)
        t = pm.mean(0)
        R = quaternion_matrix(self.q)
        v_zup = ((np.asarray(box.vertices) - t) @ R.T) / self.scale
        v_gltf = v_zup @ np.linalg.inv(_FLIP_Z @ _YUP_TO_ZUP)
        return {"glb": trimesh.Trimesh(v_gltf, box.faces, process=False), "rotation": self.q[None],
                "translation": t[None], "scale": np.full((1, 3), self.scale)}


def _image_observation():
    cube = trimesh.creation.box(extents=[0.6, 0.6, 0.6])
    cube.apply_translation([2.0, 0.5, 0.3])
    floor = trimesh.creation.box(extents=[10, 10, 0.02])
    floor.apply_translation([0, 0, -0.01])
    scene = MeshScene.from_trimesh(trimesh.util.concatenate([cube, floor]))
    K = CameraIntrinsics.realsense_d435(320, 240)
    T = look_at(np.array([0.0, 0.0, 0.4]), np.array([2.0, 0.5, 0.3]))
    v = render_view(scene, T, K)
    cam = (v.points - T[:3, 3]) @ T[:3, :3]
    front = np.all(np.abs(v.points - [2.0, 0.5, 0.3]) <= 0.3001, axis=1)
    mask = np.zeros(v.depth_m.shape, bool)
    mask.reshape(-1)[np.flatnonzero(v.depth_m.reshape(-1) > 0)[front]] = True
    view = View(T, K.K, v.depth_m, mask, v.rgb, frame=7)
    pts = v.points[front]
    assert len(cam)
    return Observation(5, pts, v.normals[front], v.colors[front], 0.0, [view]), cube


@pytest.mark.parametrize("quaternion", [(1.0, 0.0, 0.0, 0.0), (0.9, 0.1, -0.3, 0.2)])
def test_sam3d_adapter_places_the_model_mesh_in_the_world(quaternion):
    from assetmap.growth.sam3d import Sam3dConfig, Sam3dGenerator

    obs, cube = _image_observation()
    fake = FakeSam3d(quaternion)
    gen = Sam3dGenerator(Sam3dConfig(seed=3), fake)
    assert isinstance(gen, AssetGenerator) and gen.needs_images
    out = gen.generate(obs)
    call = fake.calls[0]
    view = obs.views[0]
    assert call["seed"] == 3 and call["rgba"].shape == (*view.depth_m.shape, 4)
    assert np.array_equal(call["rgba"][..., 3] > 0, view.mask)
    # The pointmap is PyTorch3D's camera axes: x left, y up, z forward.
    v, u = np.argwhere(view.depth_m > 0)[0]
    z = view.depth_m[v, u]
    expected = [-(u - view.K[0, 2]) * z / view.K[0, 0], -(v - view.K[1, 2]) * z / view.K[1, 1], z]
    assert np.allclose(np.asarray(call["pointmap"])[v, u], expected, atol=1e-5)
    # The fake's box (around the cube's visible faces, in the pointmap's axes) comes back
    # in the world where it was: PyTorch3D axes -> OpenCV camera -> world.
    T = view.T_world_cam
    expected = (fake.box_p3d * [-1.0, -1.0, 1.0]) @ T[:3, :3].T + T[:3, 3]
    assert np.allclose(out.mesh_world.vertices, expected, atol=1e-5)
    assert out.generator == "sam3d" and out.info["frame"] == 7


def test_sam3d_without_an_image_view_is_a_generation_error():
    from assetmap.growth.sam3d import Sam3dConfig, Sam3dGenerator

    obs, _ = _image_observation()
    bare = Observation(5, obs.points_world, obs.normals_world, obs.colors, 0.0,
                       [View(v.T_world_cam, v.K, v.depth_m, v.mask, None, v.frame) for v in obs.views])
    with pytest.raises(GenerationError, match="no view with an image"):
        Sam3dGenerator(Sam3dConfig(), FakeSam3d()).generate(bare)


def test_sam3d_unavailable_says_what_is_missing(tmp_path, monkeypatch):
    from assetmap import backends
    from assetmap.config import MapperConfig

    cfg = MapperConfig()
    cfg.growth.sam3d.weights = tmp_path / "ckpt"
    with pytest.raises(backends.BackendUnavailable, match="sam3d_objects"):
        backends.build("generator", "sam3d", cfg)
    monkeypatch.setattr(backends, "package_missing", lambda *p: None)
    with pytest.raises(backends.BackendUnavailable, match=r"ckpt/pipeline\.yaml"):
        backends.build("generator", "sam3d", cfg)
    assert backends.resolve("generator", "auto", cfg) == "observed"


def test_sam3d_needs_a_gpu_and_refuses_foreign_config_targets(tmp_path, monkeypatch):
    from assetmap import backends
    from assetmap.growth.sam3d import check_targets, load_pipeline

    monkeypatch.setitem(sys.modules, "torch", SimpleNamespace(cuda=SimpleNamespace(is_available=lambda: False)))
    with pytest.raises(backends.BackendUnavailable, match="no CUDA GPU"):
        load_pipeline(tmp_path / "pipeline.yaml")
    check_targets({"a": {"_target_": "sam3d_objects.pipeline.X", "b": [{"_target_": "torch.nn.Identity"}]}}, "cfg")
    with pytest.raises(ValueError, match="os.system"):
        check_targets({"a": [{"_target_": "os.system"}]}, "cfg")


# --- the assets CLI ------------------------------------------------------------------------------


def test_assets_build_categories_and_list_sources(tmp_path, capsys):
    from assetmap.cli import main

    out = tmp_path / "lib"
    assert main(["assets", "build", "--out", str(out), "--categories", "chair,table,door"]) == 0
    lib = AssetLibrary.load(out)
    assert set(lib.categories()) == {"chair", "table", "door"}
    full = build_library(tmp_path / "full")
    assert lib.ids == [a for a in full.ids if full[a].category in ("chair", "table", "door")]
    assert all(lib.entry(a)["sha256"] == full.entry(a)["sha256"] for a in lib.ids)  # same shapes
    assert json.loads((out / "catalog.json").read_text())["generator"]["categories"] == ["chair", "door", "table"]
    generated, obs = _box_generated()
    written = write_asset(lib, generated, obs, "unknown", "observed object", {})
    capsys.readouterr()
    assert main(["assets", "list", str(out)]) == 0
    text = capsys.readouterr().err
    assert f"sources: observed 1, procedural {len(lib) - 1}" in text
    assert main(["assets", "list", str(out), "--source", "observed"]) == 0
    text = capsys.readouterr().err
    assert written.asset_id in text and "stool" not in text and "sources: observed 1" in text
    with pytest.raises(ValueError, match="plant"):
        build_library(tmp_path / "bad", categories=["chair", "plant"])


def test_unknown_category_goes_through_usd_eval_and_physics():
    from assetmap.evaluation.inputs import canonical_of
    from assetmap.evaluation.labels import LabelCanonicalizer
    from assetmap.physics.config import SettleConfig

    assert canonical_of("unknown", "observed object", LabelCanonicalizer()) == ("other", "observed object")
    cfg = SettleConfig()
    assert cfg.density("unknown") == cfg.density("other")


def test_grown_asset_paths_are_relative_to_the_library(tmp_path):
    lib = AssetLibrary.create(tmp_path / "lib")
    generated, obs = _box_generated()
    written = write_asset(lib, generated, obs, "unknown", "observed object", {})
    moved = tmp_path / "moved"
    Path(lib.root).rename(moved)
    assert AssetLibrary.load(moved).mesh(written.asset_id).is_watertight


def test_a_grown_asset_can_be_taken_out_again(tmp_path):
    lib = AssetLibrary.create(tmp_path / "lib")
    generated, obs = _box_generated()
    keep = write_asset(lib, generated, obs, "unknown", "observed object", {})
    drop = write_asset(lib, generated, obs, "unknown", "observed object", {})
    lib.remove_asset_folder(drop.asset_id, FOLDER)
    again = AssetLibrary.load(lib.root)
    assert again.ids == [keep.asset_id]
    assert not (lib.root / FOLDER / drop.asset_id).exists() and (lib.root / FOLDER / keep.asset_id).is_dir()
    with pytest.raises(ValueError, match="not a folder asset"):
        build_library(tmp_path / "p", categories=["door"]).remove_asset_folder("door_00", FOLDER)


def test_an_id_freed_in_a_run_names_the_next_asset_in_every_cache(tmp_path):
    """A grown asset taken out again frees its id, and the next one grown gets it: the
    run's registration models and hulls must then be the new mesh's, not the old one's
    (the lounge's later slots were fitted with a removed asset's mesh)."""
    from assetmap.reconcile.hulls import HullCache
    from assetmap.registration import ModelCache, RegistrationConfig
    from assetmap.stages.growth import GrowthStage

    lib = AssetLibrary.create(tmp_path / "lib")
    models, hulls = ModelCache(lib, RegistrationConfig()), HullCache(lib)
    stage = GrowthStage.__new__(GrowthStage)
    stage.library, stage.fitting = lib, SimpleNamespace(models=models, hulls=hulls)
    first = write_asset(lib, *_box_generated(size=(0.5, 0.4, 0.6)), "unknown", "observed object", {})
    assert np.ptp(models.get(first.asset_id).points[:, 2]) == pytest.approx(0.6, abs=0.02)
    assert hulls.box_offset(first.asset_id)[2] == pytest.approx(0.3, abs=1e-6)
    stage._remove(first.asset_id)
    second = write_asset(lib, *_box_generated(size=(1.2, 0.8, 0.3)), "unknown", "observed object", {})
    assert second.asset_id == first.asset_id
    assert np.ptp(models.get(second.asset_id).points[:, 2]) == pytest.approx(0.3, abs=0.02)
    assert hulls.box_offset(second.asset_id)[2] == pytest.approx(0.15, abs=1e-6)


def test_info_lists_the_generators(capsys):
    from assetmap.cli import main

    assert main(["info"]) == 0
    err = capsys.readouterr().err
    assert "observed (default)" in err and "sam3d" in err
