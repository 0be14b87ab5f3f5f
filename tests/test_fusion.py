"""The world volume and the fused-map segmenter on a small ray-cast room: surfaces,
free space, walls as planes, doors recessed in them, objects as slots that keep their
ids, and the evidence test of placed assets."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
import trimesh

from assetmap.fusion.structure import FusedStructure
from assetmap.fusion.volume import VolumeConfig, WorldVolume
from assetmap.geometry import CameraIntrinsics, make_transform
from assetmap.geometry.se3 import rot_z
from assetmap.perception.volume import VolumeSegmenterConfig, segment_surface
from assetmap.stages.perception import VolumePerception
from assetmap.types import Frame

K = CameraIntrinsics.realsense_d435()
WALL_X = 4.0  # inner face of the wall the camera looks at


def _box(size, centre) -> trimesh.Trimesh:
    return trimesh.creation.box(size, make_transform(t=centre))


def room() -> dict[str, trimesh.Trimesh]:
    """Floor; a 14 cm wall at x = 4 with a door opening whose leaf is recessed 5 cm and a
    picture standing 2 cm out of it; side walls; a box (a 'cabinet') and a table (top on
    four legs) on the floor."""
    t = 0.14
    parts = {
        "floor": _box([12, 12, 0.1], [0, 0, -0.05]),
        # The wall at x = 4 around a door opening y in [-0.45, 0.45], z < 2.05.
        "wall_a": _box([t, 3.55, 2.7], [WALL_X + t / 2, -0.45 - 3.55 / 2, 1.35]),
        "wall_b": _box([t, 3.55, 2.7], [WALL_X + t / 2, 0.45 + 3.55 / 2, 1.35]),
        "wall_c": _box([t, 0.9, 0.65], [WALL_X + t / 2, 0.0, 2.05 + 0.65 / 2]),
        "leaf": _box([0.04, 0.88, 2.03], [WALL_X + 0.05 + 0.02, 0.0, 1.015]),
        "picture": _box([0.02, 0.6, 0.4], [WALL_X - 0.01, -2.0, 1.4]),
        "side_l": _box([6, t, 2.7], [1.0, -4.0 - t / 2, 1.35]),
        "side_r": _box([6, t, 2.7], [1.0, 4.0 + t / 2, 1.35]),
        "cabinet": _box([0.5, 0.5, 0.8], [2.5, -1.2, 0.4]),
        "top": _box([0.8, 0.8, 0.04], [2.3, 1.4, 0.73]),
    }
    for i, (dx, dy) in enumerate([(-1, -1), (-1, 1), (1, -1), (1, 1)]):
        parts[f"leg{i}"] = _box([0.05, 0.05, 0.71], [2.3 + dx * 0.35, 1.4 + dy * 0.35, 0.355])
    return parts


def camera_pose(x: float, y: float, yaw: float, height: float = 0.4) -> np.ndarray:
    R_world_cam0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    pitch = np.radians(8.0)  # tilted up a little, like the quadruped's camera
    R_pitch = np.array([[1, 0, 0], [0, np.cos(pitch), np.sin(pitch)], [0, -np.sin(pitch), np.cos(pitch)]])
    return make_transform(rot_z(yaw) @ R_world_cam0 @ R_pitch.T, [x, y, height])


def render(scene: o3d.t.geometry.RaycastingScene, T_world_cam: np.ndarray, index: int) -> Frame:
    rays = np.stack(np.meshgrid((np.arange(K.width) - K.cx) / K.fx, (np.arange(K.height) - K.cy) / K.fy), -1)
    rays = np.concatenate([rays, np.ones(rays.shape[:2] + (1,))], -1)
    dirs = rays @ T_world_cam[:3, :3].T
    origins = np.broadcast_to(T_world_cam[:3, 3], dirs.shape)
    t = scene.cast_rays(o3d.core.Tensor(np.concatenate([origins, dirs], -1).astype(np.float32)))["t_hit"].numpy()
    depth = np.where(np.isfinite(t), t, 0.0).astype(np.float32)
    rgb = np.full((K.height, K.width, 3), 128, np.uint8)
    return Frame(index, index / 15.0, rgb, depth, K, T_world_cam)


@pytest.fixture(scope="module")
def frames() -> list[Frame]:
    scene = o3d.t.geometry.RaycastingScene()
    for mesh in room().values():
        scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                            o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    path = [(x, y, yaw) for x, y, yaw in zip(np.linspace(0.0, 1.2, 12), np.linspace(-1.0, 1.0, 12),
                                               np.linspace(0.5, -0.5, 12), strict=True)]
    return [render(scene, camera_pose(x, y, yaw), i) for i, (x, y, yaw) in enumerate(path)]


@pytest.fixture(scope="module")
def volume(frames) -> WorldVolume:
    vol = WorldVolume(VolumeConfig())
    for f in frames:
        vol.integrate(f, max_depth_m=5.0)
    vol.update_surface()
    return vol


def test_surface_voxels_lie_on_the_surfaces(volume):
    s = volume.surface
    assert len(s) > 5000
    floor = s.points[s.normals[:, 2] > 0.9]
    assert abs(np.median(floor[:, 2])) < 0.01
    wall = s.points[(np.abs(s.normals[:, 0]) > 0.9) & (np.abs(s.points[:, 1]) > 1.0) & (s.points[:, 0] > 3.5)]
    assert np.median(np.abs(wall[:, 0] - WALL_X)) < 0.01
    # Normals face the observed side (the camera is at x < 4).
    assert np.median(s.normals[np.abs(s.normals[:, 0]) > 0.9][:, 0]) < 0


def test_free_space_knows_where_rays_passed(volume):
    air = np.array([[1.8, 0.0, 0.5], [2.0, -0.3, 0.3]])  # between the camera and the door
    inside_cabinet = np.array([[2.5, -1.2, 0.4]])
    seen = volume.free_space(air)
    assert np.all(seen.seen_through > 0) and np.all(seen.seen_through == seen.in_view)
    assert volume.free_space(inside_cabinet).seen_through[0] == 0
    assert 1 < len(volume.keyframes) <= 12


def test_walls_are_planes_and_recesses_are_not_walls(volume):
    cams = np.array([k.T_world_cam[:3, 3] for k in volume.keyframes])
    st = FusedStructure()
    st.update(volume.surface, cams)
    assert st.floor_z == pytest.approx(0.0, abs=0.01)
    facing = [w for w in st.walls if abs(w.normal[0]) > 0.99]
    assert len(facing) == 1, [w.to_dict() for w in st.walls]
    wall = facing[0]
    assert wall.normal[0] < 0 and -wall.offset == pytest.approx(WALL_X, abs=0.02)
    # One plane across the door (the wall above the opening is seen too), spanning metres.
    u_door = np.array([WALL_X, 0.0, 1.0]) @ wall.tangent
    assert wall.u_range[0] < u_door - 1.5 and wall.u_range[1] > u_door + 1.5


def test_segments_are_objects_doors_and_no_structure(volume):
    cams = np.array([k.T_world_cam[:3, 3] for k in volume.keyframes])
    st = FusedStructure()
    st.update(volume.surface, cams)
    comps = segment_surface(volume.surface, volume.occupied_points(), st, 0.03, VolumeSegmenterConfig())
    doors = [c.surface.points for c in comps if c.kind == "door"]
    assert len(doors) == 1
    np.testing.assert_allclose(np.median(doors[0], axis=0)[:2], [WALL_X + 0.03, 0.0], atol=0.12)
    objects = [c.surface.points for c in comps if c.kind == "object"]
    assert len(objects) == 2  # the cabinet and the table; the picture on the wall is structure
    for centre, size in (([2.5, -1.2], 0.5), ([2.3, 1.4], 0.8)):
        # Only the faces towards the cameras are seen: the object's centre is within half
        # its size of the part's box, and the part is no bigger than the object.
        gap = [np.linalg.norm(np.maximum(0, np.maximum(p.min(0)[:2] - centre, centre - p.max(0)[:2])))
               for p in objects]
        assert sum(g < size / 2 for g in gap) == 1, (centre, gap)
        part = objects[int(np.argmin(gap))]
        assert np.ptp(part[:, :2], axis=0).max() < size + 0.1


def test_slots_keep_their_ids_as_evidence_grows(frames):
    vol = WorldVolume(VolumeConfig())
    perception = VolumePerception(VolumeSegmenterConfig(every_n_frames=4), vol)
    history = []
    for f in frames:
        vol.integrate(f, 5.0)
        update = perception.add(f)
        if update.detections:
            history.append({sid: (s.points().mean(0), s.n_points) for sid, s in perception.slots.items()})
    assert len(history) >= 2
    first, last = history[0], history[-1]
    for sid, (centre, n) in first.items():
        if sid in last and n > 100:  # a well-seen slot keeps its id and grows
            assert np.linalg.norm(last[sid][0] - centre) < 0.3
            assert last[sid][1] >= 0.8 * n
    doors = [s for s in perception.slots.values() if s.label_votes.get("door")]
    assert len(doors) == 1 and len(doors[0].frames) >= 2
    state, arrays = perception.state()
    restored = VolumePerception(VolumeSegmenterConfig(every_n_frames=4), vol)
    restored.load_state(state, arrays)
    assert sorted(restored.slots) == sorted(perception.slots)
    assert restored.doors == perception.doors


def test_evidence_rejects_an_asset_where_the_sensor_saw_through(volume, tmp_path):
    from assetmap.geometry.se3 import yaw_transform
    from assetmap.reconcile.clusters import Candidate, DropKind
    from assetmap.registration import ModelCache, RegistrationConfig
    from assetmap.retrieval.toy import ToyLibrary
    from assetmap.stages.evidence import EvidenceCheck, EvidenceConfig
    from assetmap.stages.fitting import placed_box
    from assetmap.types import Registration

    lib = ToyLibrary(tmp_path, [("cabinet_a", "cabinet", {"w": 0.5, "d": 0.5, "h": 0.8})])
    check = EvidenceCheck(EvidenceConfig(), volume, ModelCache(lib, RegistrationConfig()))
    asset = lib["cabinet_a"]

    def candidate(cid: int, xy, coverage: float = 0.6) -> Candidate:
        reg = Registration("cabinet_a", yaw_transform(0.0, [*xy, 0.0]), 1.0, 0.9, 0.01, coverage)
        return Candidate(cid, cid, asset, reg, placed_box(asset.extents, reg.T_world_asset, reg.scale))

    assert check(candidate(0, (2.5, -1.2))) is None  # where the cabinet is
    assert check(candidate(1, (1.6, 0.0))).kind is DropKind.SEEN_THROUGH  # in the empty room
    strict = EvidenceCheck(EvidenceConfig(min_coverage=0.2), volume, ModelCache(lib, RegistrationConfig()))
    assert strict(candidate(2, (2.5, -1.2), coverage=0.05)).kind is DropKind.UNSUPPORTED
    assert check(candidate(3, (2.5, -1.2), coverage=0.05)) is None  # support is not tested by default


def test_incremental_segmentation_finds_the_same_slots(frames):
    """Re-segmenting only where the volume changed gives the slots a full pass gives."""
    results = []
    for incremental in (False, True):
        vol = WorldVolume(VolumeConfig())
        perception = VolumePerception(VolumeSegmenterConfig(every_n_frames=3, incremental=incremental), vol)
        for f in frames:
            vol.integrate(f, 5.0)
            perception.add(f)
        perception.flush()
        results.append(sorted(tuple(s.keys.tolist()) for s in perception.slots.values()))
    assert results[0] == results[1] and len(results[0]) >= 3


def test_a_tall_narrow_column_is_structure_and_a_tall_bookcase_beside_it_is_not():
    """A pillar 16 x 20 cm (a wall's end at a doorway looks the same: its end face and
    edges, as thick as the wall) is building, never fitted; a 1.9 m bookcase is furniture."""
    parts = [
        _box([12, 12, 0.1], [0, 0, -0.05]),
        _box([0.14, 8.0, 2.7], [WALL_X + 0.07, 0.0, 1.35]),
        _box([0.16, 0.2, 2.7], [2.6, -0.8, 1.35]),  # the pillar
        _box([0.35, 0.8, 1.9], [3.0, 0.9, 0.95]),  # the bookcase
    ]
    scene = o3d.t.geometry.RaycastingScene()
    for mesh in parts:
        scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                            o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    vol = WorldVolume(VolumeConfig())
    for i, (y, yaw) in enumerate(zip(np.linspace(-1.0, 1.0, 10), np.linspace(0.3, -0.3, 10), strict=True)):
        vol.integrate(render(scene, camera_pose(0.5, y, yaw), i), max_depth_m=5.0)
    vol.update_surface()
    st = FusedStructure()
    st.update(vol.surface, np.array([k.T_world_cam[:3, 3] for k in vol.keyframes]))

    def objects(cfg: VolumeSegmenterConfig) -> list[np.ndarray]:
        comps = segment_surface(vol.surface, vol.occupied_points(), st, 0.03, cfg)
        return [np.median(c.surface.points, axis=0)[:2] for c in comps if c.kind == "object"]

    found = objects(VolumeSegmenterConfig())
    assert len(found) == 1 and np.linalg.norm(found[0] - [2.85, 0.9]) < 0.3, found
    # Without the column test the pillar would be an object (and get a cabinet fitted), and
    # so would a strip of the wall, seen beside the bookcase but not part of the wall's plane.
    unfiltered = objects(VolumeSegmenterConfig(column_height_m=10.0))
    assert min(np.linalg.norm(c - [2.55, -0.8]) for c in unfiltered) < 0.2, unfiltered
