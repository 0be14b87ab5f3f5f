"""Geometric segmentation and 3D slot tracking on a small ray-cast box world."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
import trimesh

from assetmap.geometry import CameraIntrinsics, make_transform
from assetmap.geometry.frame_points import FrameGeometry
from assetmap.geometry.se3 import rot_z
from assetmap.perception import (
    FrameContext,
    GeometricSegmenter,
    GeometricSegmenterConfig,
    StructureConfig,
)
from assetmap.stages.perception import StructureStage
from assetmap.tracking import SlotTracker, TrackerConfig
from assetmap.types import Frame

K = CameraIntrinsics.realsense_d435()


def box_world() -> tuple[o3d.t.geometry.RaycastingScene, dict[int, np.ndarray]]:
    """Floor, a wall at x = 4, and two boxes on the floor (ids 1 and 2: their centres)."""
    scene = o3d.t.geometry.RaycastingScene()
    parts = {
        0: trimesh.creation.box([10, 10, 0.1], make_transform(t=[0, 0, -0.05])),  # floor
        3: trimesh.creation.box([0.1, 10, 3.0], make_transform(t=[4.05, 0, 1.5])),  # wall
        1: trimesh.creation.box([0.5, 0.5, 0.8], make_transform(t=[2.5, -0.8, 0.4])),
        2: trimesh.creation.box([0.6, 0.4, 0.45], make_transform(t=[2.2, 0.9, 0.225])),
    }
    ids = {}
    for key, mesh in parts.items():
        gid = scene.add_triangles(
            o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32))
        )
        ids[gid] = key
    return scene, ids


def camera_pose(x: float, y: float, yaw: float, height: float = 0.35) -> np.ndarray:
    # OpenCV camera looking along world +x (yawed): columns are the camera axes in world.
    R_world_cam0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    return make_transform(rot_z(yaw) @ R_world_cam0, [x, y, height])


def render(scene, ids, T_world_cam) -> tuple[Frame, np.ndarray]:
    rays_cam = np.stack(np.meshgrid((np.arange(K.width) - K.cx) / K.fx, (np.arange(K.height) - K.cy) / K.fy), -1)
    rays_cam = np.concatenate([rays_cam, np.ones(rays_cam.shape[:2] + (1,))], -1)
    dirs = rays_cam @ T_world_cam[:3, :3].T
    origins = np.broadcast_to(T_world_cam[:3, 3], dirs.shape)
    ans = scene.cast_rays(o3d.core.Tensor(np.concatenate([origins, dirs], -1).astype(np.float32)))
    t = ans["t_hit"].numpy()
    depth = np.where(np.isfinite(t), t, 0).astype(np.float32)  # rays have z = 1: t is depth
    gid = ans["geometry_ids"].numpy()
    inst = np.vectorize(lambda g: ids.get(int(g), -1))(gid)
    rgb = np.full((K.height, K.width, 3), 128, np.uint8)
    return Frame(0, 0.0, rgb, depth, K, T_world_cam), inst


def context(frame, structure: StructureStage) -> FrameContext:
    g = FrameGeometry.compute(frame, 2, 5.0)
    return FrameContext(g, structure.update(frame, g))


@pytest.fixture(scope="module")
def world():
    return box_world()


def test_segmenter_finds_the_two_boxes_and_not_the_structure(world):
    scene, ids = world
    frame, inst = render(scene, ids, camera_pose(0.0, 0.0, 0.0))
    structure = StructureStage(StructureConfig())
    seg = GeometricSegmenter(GeometricSegmenterConfig())
    dets = seg.segment(frame, context(frame, structure))
    assert len(dets) == 2
    for det in dets:
        labels, counts = np.unique(inst[det.mask], return_counts=True)
        purity = counts.max() / counts.sum()
        assert labels[np.argmax(counts)] in (1, 2) and purity > 0.97
    # The wall was recognised as structure, and the floor height estimated.
    assert len(structure.model.walls) == 1
    assert abs(structure.model.walls[0].offset) == pytest.approx(4.0, abs=0.03)
    assert structure.model.floor_z == pytest.approx(0.0, abs=0.01)
    # Each object mask covers most of the object's visible pixels.
    for obj in (1, 2):
        covered = max(np.count_nonzero(d.mask & (inst == obj)) for d in dets)
        assert covered / np.count_nonzero(inst == obj) > 0.85


def test_tracker_keeps_one_slot_per_box_over_a_moving_camera(world):
    scene, ids = world
    structure = StructureStage(StructureConfig())
    seg = GeometricSegmenter(GeometricSegmenterConfig())
    tracker = SlotTracker(TrackerConfig())
    for i, (x, y, yaw) in enumerate([(0.0, 0.0, 0.0), (0.3, -0.6, 0.15), (0.5, 0.6, -0.3), (0.8, 0.0, 0.1)]):
        frame, _ = render(scene, ids, camera_pose(x, y, yaw))
        frame.index = i
        ctx = context(frame, structure)
        g = ctx.geometry
        dets = seg.segment(frame, ctx)
        pts = [(g.points_world[d.mask[::2, ::2] & g.valid], np.zeros((0, 3), np.uint8)) for d in dets]
        pts = [(p, np.zeros((len(p), 3), np.uint8)) for p, _ in pts]
        tracker.update(frame, dets, pts)
    slots = [s.to_slot() for s in tracker.slots.values()]
    assert len(slots) == 2
    centres = sorted((s.points_world.mean(0) for s in slots), key=lambda c: c[1])
    np.testing.assert_allclose(centres[0][:2], [2.5 - 0.1, -0.8], atol=0.2)  # the visible faces pull it forward
    np.testing.assert_allclose(centres[1][:2], [2.2 - 0.1, 0.9], atol=0.2)
    for s in slots:
        assert len(s.frames) == 4
        assert s.counts is not None and s.counts.sum() > s.n_points  # repeated observations merged
