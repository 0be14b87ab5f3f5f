"""The room's structure: wall segments cut at doorways, floor polygons, door objects, USD colliders."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from assetmap.export.structure import STRUCTURE_SCHEMA, add_structure_to_stage, build_structure
from assetmap.fusion.floor_grid import FloorGrid, FloorGridConfig
from assetmap.geometry.boxes import OrientedBox
from assetmap.types import MapObject

C = 0.05


def wall_plane(p0, p1, flip=False, n_obs=20, z_top=2.5) -> dict:
    """A mapper wall plane (normal . p = offset, u along (-n_y, n_x)) through p0 -> p1."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = (p1 - p0) / np.linalg.norm(p1 - p0)
    n = np.array([-d[1], d[0]]) * (-1 if flip else 1)
    t = np.array([-n[1], n[0]])
    u = sorted([float(p0 @ t), float(p1 @ t)])
    return {"normal": [n[0], n[1], 0.0], "offset": float(n @ p0), "u_range": u, "z_range": [0.04, z_top],
            "n_observations": n_obs}


def room_grid() -> FloorGrid:
    """A 4 x 4 m room seen from inside, its walls seen as obstacles, a 1 m doorway in the
    wall y = 4 (x 1.5..2.5) with observed floor continuing 0.6 m beyond it."""
    origin = np.array([-1.0, -1.0])
    n = 120
    xs = origin[0] + (np.arange(n) + 0.5) * C
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    floor = (X > 0.05) & (X < 3.95) & (Y > 0.05) & (Y < 3.95)
    floor |= (X > 1.5) & (X < 2.5) & (Y > 3.9) & (Y < 4.6)
    wall = ((np.abs(X) < 0.05) | (np.abs(X - 4) < 0.05)) & (Y > -0.05) & (Y < 4.05)
    wall |= ((np.abs(Y) < 0.05) | (np.abs(Y - 4) < 0.05)) & (X > -0.05) & (X < 4.05)
    wall &= ~((X > 1.5) & (X < 2.5) & (np.abs(Y - 4) < 0.1))
    f = np.where(floor, 6, 0).astype(np.uint32)
    occ = np.where(wall, 6, 0).astype(np.uint32)
    return FloorGrid(FloorGridConfig(cell_m=C), origin, f, f.copy(), occ, 0.0, np.array([[2.0, 2.0, 0.4]], np.float32))


def box_object(oid, center, size, yaw=0.0, category="storage", label="cabinet") -> MapObject:
    T = np.eye(4)
    T[:3, :3] = [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
    T[:3, 3] = [center[0], center[1], 0.0]
    box = OrientedBox.from_yaw([center[0], center[1], size[2] / 2], size, yaw)
    return MapObject(oid, f"asset_{oid}", category, label, T, np.ones(3), box)


def walls_of_room() -> list[dict]:
    return [
        wall_plane([0, 0], [0, 4]),
        wall_plane([4, 0], [4, 4], flip=True),
        wall_plane([0, 0], [4, 0], flip=True),
        wall_plane([4, 4], [0, 4]),
    ]


def test_walls_are_cut_at_the_doorway_and_bad_planes_dropped():
    cabinet = box_object(7, [1.0, 0.8], [1.8, 0.5, 1.9])
    walls = walls_of_room() + [
        wall_plane([0.03, 0.5], [0.03, 3.5], n_obs=2),  # the x = 0 wall seen again, slightly off
        wall_plane([0.1, 1.05], [1.9, 1.05], n_obs=1, z_top=1.9),  # the cabinet's front
        wall_plane([0.5, 0.5], [3.0, 2.8], n_obs=1),  # a diagonal plane over open floor
    ]
    s = build_structure(0.0, walls, room_grid(), [cabinet])
    assert s["schema"] == STRUCTURE_SCHEMA
    json.dumps(s, allow_nan=False)  # JSON-able as it is
    reasons = {d["source_wall"]: d["reason"] for d in s["dropped_walls"]}
    assert "duplicate of wall plane 0" in reasons[4]
    assert "object 7" in reasons[5]
    assert "off the room's axes" in reasons[6]
    segs = s["walls"]
    assert len(segs) == 5 and {w["source_wall"] for w in segs} == {0, 1, 2, 3}
    top = sorted((w for w in segs if w["source_wall"] == 3), key=lambda w: min(w["start"][0], w["end"][0]))
    assert len(top) == 2
    xs0 = sorted([top[0]["start"][0], top[0]["end"][0]])
    xs1 = sorted([top[1]["start"][0], top[1]["end"][0]])
    assert xs0[0] == pytest.approx(0.0, abs=0.01) and xs0[1] == pytest.approx(1.5, abs=0.08)
    assert xs1[0] == pytest.approx(2.5, abs=0.08) and xs1[1] == pytest.approx(4.0, abs=0.01)
    for w in segs:
        assert w["height_m"] == pytest.approx(2.5, abs=1e-3) and w["thickness_m"] > 0
    (door,) = s["doorways"]
    assert door["kind"] == "opening" and door["object_id"] is None
    assert door["center"] == pytest.approx([2.0, 4.0], abs=0.05)
    assert door["width_m"] == pytest.approx(1.0, abs=0.1)
    assert door["wall_id"] in {w["id"] for w in top}


def test_floor_polygon_follows_the_observed_floor():
    from shapely.geometry import Point, Polygon

    s = build_structure(0.0, walls_of_room(), room_grid(), [])
    (floor,) = s["floor"]
    poly = Polygon(floor["exterior"], floor["holes"])
    assert poly.contains(Point(2, 2)) and poly.contains(Point(2, 4.4)) and not poly.contains(Point(-0.5, 2))
    assert floor["area_m2"] == pytest.approx(3.9 * 3.9 + 1.0 * 0.6, rel=0.05)
    assert s["floor_area_m2"] == floor["area_m2"]


def test_door_objects_become_doorways_in_their_wall():
    door = box_object(3, [2.0, 4.0], [0.12, 0.95, 2.1], yaw=math.pi / 2, category="door", label="door")
    s = build_structure(0.0, walls_of_room(), None, [door])
    assert s["floor"] == [] and len(s["walls"]) == 4  # no grid: whole planes
    (d,) = s["doorways"]
    assert d["kind"] == "door" and d["object_id"] == 3 and d["width_m"] == pytest.approx(0.95, abs=0.01)
    assert s["walls"][d["wall_id"]]["source_wall"] == 3


def test_bad_floor_height_is_an_error():
    with pytest.raises(ValueError, match="floor_z"):
        build_structure(float("nan"), walls_of_room())


def test_structure_in_usd_with_colliders(tmp_path):
    from pxr import Usd, UsdGeom, UsdPhysics, UsdSemantics

    door = box_object(3, [2.0, 4.0], [0.12, 0.95, 2.1], yaw=math.pi / 2, category="door", label="door")
    s = build_structure(0.0, walls_of_room(), room_grid(), [door])
    path = tmp_path / "map.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    written = add_structure_to_stage(stage, s)
    stage.GetRootLayer().Save()
    assert len(written) == len(s["floor"]) + len(s["walls"]) + len(s["doorways"])

    back = Usd.Stage.Open(str(path))
    floor = back.GetPrimAtPath("/World/Structure/floor_0")
    assert floor.IsA(UsdGeom.Mesh) and floor.HasAPI(UsdPhysics.CollisionAPI) and floor.HasAPI(UsdPhysics.MeshCollisionAPI)
    assert UsdPhysics.MeshCollisionAPI(floor).GetApproximationAttr().Get() == "none"
    assert list(UsdSemantics.LabelsAPI(floor, "class").GetLabelsAttr().Get()) == ["floor"]
    pts = np.asarray(UsdGeom.Mesh(floor).GetPointsAttr().Get())
    assert np.allclose(pts[:, 2], 0.0)
    # Triangles face up, and they tile the floor polygon's area.
    idx = np.asarray(UsdGeom.Mesh(floor).GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    e1, e2 = pts[idx[:, 1]] - pts[idx[:, 0]], pts[idx[:, 2]] - pts[idx[:, 0]]
    cross = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    assert (cross > 0).all() and 0.5 * cross.sum() == pytest.approx(s["floor"][0]["area_m2"], rel=0.01)
    for w in s["walls"]:
        prim = back.GetPrimAtPath(f"/World/Structure/wall_{w['id']}")
        assert prim.HasAPI(UsdPhysics.CollisionAPI) and not prim.HasAPI(UsdPhysics.RigidBodyAPI)  # static
        ext = np.asarray(UsdGeom.Mesh(prim).GetExtentAttr().Get())
        assert ext[1, 2] == pytest.approx(w["height_m"], abs=1e-4) and ext[0, 2] == pytest.approx(0.0, abs=1e-6)
        mid = (np.asarray(w["start"]) + np.asarray(w["end"])) / 2
        assert np.all(ext[0, :2] <= mid + 1e-4) and np.all(ext[1, :2] >= mid - 1e-4)
    d = back.GetPrimAtPath("/World/Structure/doorway_0")
    assert d.GetAttribute("assetmap:objectId").Get() == 3
    assert d.GetAttribute("assetmap:widthM").Get() == pytest.approx(0.95, abs=0.01)
    with pytest.raises(ValueError, match="schema"):
        add_structure_to_stage(stage, {"schema": "other"})
