"""Renderer: depth, masks and glass agree with the geometry they come from."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
import trimesh

from assetmap.geometry.camera import CameraIntrinsics, unproject_depth
from assetmap.synth.render import CLASS_IDS, RenderMesh, SceneRenderer
from assetmap.synth.scenes import make_scene
from assetmap.synth.trajectory import camera_pose, plan_trajectory

K = CameraIntrinsics.realsense_d435().scaled(0.5)


def _box_mesh(extents, center, color=(200, 100, 50), glass=False, instance=0, cls=1) -> RenderMesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(center)
    n = len(m.faces)
    return RenderMesh(m.vertices, m.faces, np.tile(color, (n, 1)), np.full(n, glass), instance, cls)


@pytest.fixture(scope="module")
def office():
    scene = make_scene("small_office", 0)
    traj = plan_trajectory(scene, seed=0)
    renderer = SceneRenderer(scene.render_meshes(), K)
    return scene, traj, renderer


def test_wall_depth_is_exact():
    # A wall 2.5 m in front of a camera looking along +x: every pixel reads z = 2.5 - 0.05.
    wall = _box_mesh([0.1, 20, 20], [2.5, 0, 0])
    r = SceneRenderer([wall], K).render(camera_pose(0, 0, 0, 0.0, 0.0))
    assert np.allclose(r.depth_m, 2.45, atol=1e-4)
    assert (r.instance == 0).all() and (r.class_ids == CLASS_IDS["structure"]).all()
    # Lambert: a wall seen head-on is lit uniformly.
    assert r.rgb.std(axis=(0, 1)).max() < 6


def test_depth_pixels_lie_on_the_mesh(office):
    scene, traj, renderer = office
    mesh = scene.to_trimesh()
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)), o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    checked = 0
    for i in (5, len(traj) // 2, len(traj) - 5):
        T = traj.T_world_cam[i]
        r = renderer.render(T)
        pts = unproject_depth(r.depth_m, K, T_world_cam=T, stride=3)
        assert len(pts) > 1000
        d = rs.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
        assert np.percentile(d, 99.9) < 2e-3
        checked += len(pts)
    assert checked > 5000


def test_instance_masks_match_boxes(office):
    scene, traj, renderer = office
    by_id = {o.id: o for o in scene.objects}
    seen = 0
    for i in range(0, len(traj), 15):
        T = traj.T_world_cam[i]
        r = renderer.render(T)
        for k in np.unique(r.instance):
            if k == 0 or np.count_nonzero(r.instance == k) < 50:
                continue
            pts = unproject_depth(r.depth_m, K, mask=r.instance == k, T_world_cam=T)
            inside = by_id[int(k)].box.contains(pts, margin=2e-3)
            assert inside.mean() > 0.999, (k, by_id[int(k)].label, inside.mean())
            assert (r.class_ids[r.instance == k] == CLASS_IDS[by_id[int(k)].category]).all()
            seen += 1
    assert seen >= 5


def test_glass_is_transparent_to_colour_and_keeps_its_depth():
    pane = _box_mesh([0.01, 4, 4], [1.0, 0, 0], color=(170, 210, 225), glass=True, instance=3, cls=4)
    wall = _box_mesh([0.1, 20, 20], [3.05, 0, 0], color=(250, 20, 20))
    r = SceneRenderer([pane, wall], K).render(camera_pose(0, 0, 0, 0.0, 0.0))
    c = (K.height // 2, K.width // 2)
    assert r.glass[c] and r.instance[c] == 3
    assert r.depth_m[c] == pytest.approx(0.995, abs=1e-3)
    assert r.depth_through_m[c] == pytest.approx(3.0, abs=1e-3)
    # What is behind shows through: the wall's red dominates the pane's colour.
    assert r.rgb[c][0] > 1.5 * r.rgb[c][2]


def test_render_mesh_validation():
    with pytest.raises(ValueError, match="one row per face"):
        RenderMesh(np.zeros((3, 3)), np.array([[0, 1, 2]]), np.zeros((2, 3)), np.zeros(1, bool))
    with pytest.raises(ValueError, match="faces"):
        RenderMesh(np.zeros((3, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, bool))
    with pytest.raises(ValueError, match="no meshes"):
        SceneRenderer([], K)
    with pytest.raises(ValueError, match="T_world_cam"):
        SceneRenderer([_box_mesh([1, 1, 1], [3, 0, 0])], K).render(np.full((4, 4), np.nan))
