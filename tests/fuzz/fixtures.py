"""Small, valid fixtures of every input format, built from one analytic scene.

A 32 x 24 camera 1 m above a floor (z = 0) looks along +x at a wall (x = 3 m) and a
0.5 m box on the floor, pitched down 25 deg, stepping 0.1 m forward and 0.12 m sideways
per frame: depth is exact (ray casting), the colour is a texture of world position, so
every frame differs and the depth-unit check can verify the scale from the motion and
the camera height. Each builder writes one format
of these frames into a folder and returns the path a reader opens.
"""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import numpy as np
from PIL import Image
from scipy.spatial.transform import Rotation

from assetmap.geometry.camera import CameraIntrinsics
from assetmap.geometry.se3 import make_transform

K = CameraIntrinsics(32, 24, 30.0, 30.0, 15.5, 11.5)
N_FRAMES = 5
FPS = 5.0


def camera_pose(k: float) -> np.ndarray:
    """(4, 4) T_world_cam at frame ``k`` (fractional between frames): OpenCV axes, 1 m up,
    pitched down, a slow yaw."""
    pitch, yaw = np.radians(25.0), np.radians(3.0 * k)
    forward = np.array([np.cos(pitch), 0.0, -np.sin(pitch)])
    right = np.array([0.0, -1.0, 0.0])
    down = np.cross(forward, right)
    R = Rotation.from_euler("z", yaw).as_matrix() @ np.stack([right, down, forward], axis=1)
    return make_transform(R, [0.1 * k, 0.12 * k, 1.0])


def render(T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb (H, W, 3) uint8, depth (H, W) float32 metres, instances (H, W) uint16) of the scene."""
    v, u = np.mgrid[0 : K.height, 0 : K.width].astype(np.float64)
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], axis=-1)
    R, c = T_world_cam[:3, :3], T_world_cam[:3, 3]
    d = rays @ R.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(d[..., 2] < 0, -c[2] / d[..., 2], np.inf)
        t_wall = np.where(d[..., 0] > 0, (3.0 - c[0]) / d[..., 0], np.inf)
        # The box [1.9, 2.4] x [-0.1, 0.4] x [0, 0.5]: slab intersection.
        lo, hi = np.array([1.9, -0.1, 0.0]), np.array([2.4, 0.4, 0.5])
        t1, t2 = (lo - c) / d, (hi - c) / d
        t_near = np.nanmax(np.minimum(t1, t2), axis=-1)
        t_far = np.nanmin(np.maximum(t1, t2), axis=-1)
    t_box = np.where((t_near <= t_far) & (t_near > 0), t_near, np.inf)
    t = np.minimum(np.minimum(t_floor, t_wall), t_box)
    hit = c + d * t[..., None]
    depth = np.where(np.isfinite(t), t, 0.0).astype(np.float32)  # rays have z = 1: t is the depth
    wall = (t_wall < t_floor) & (t_wall <= t_box)
    box = t_box <= np.minimum(t_floor, t_wall)
    rgb = np.zeros((K.height, K.width, 3), np.uint8)
    checker = ((np.floor(hit[..., 0] / 0.25) + np.floor(hit[..., 1] / 0.25)) % 2).astype(np.uint8)
    rgb[..., 0] = np.where(wall, 60 + (hit[..., 2] * 120) % 120, 150 + 80 * checker).astype(np.uint8)
    rgb[..., 1] = ((hit[..., 1] * 97.0) % 256).astype(np.uint8)
    rgb[..., 2] = np.where(wall, 200, np.where(box, 120, 40)).astype(np.uint8)
    instances = box.astype(np.uint16)
    return rgb, depth, instances


def frames() -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """``(stamp, T_world_cam, rgb, depth, instances)`` of every fixture frame."""
    out = []
    for k in range(N_FRAMES):
        T = camera_pose(k)
        out.append((100.0 + k / FPS, T, *render(T)))
    return out


def _png(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(array).save(path, format="PNG")


def _matrix(path: Path, M: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(" ".join(f"{x:.9g}" for x in row) for row in M) + "\n")


def build_folder(root: Path, complete: bool = True) -> Path:
    """A sequence folder (``assetmap.sequence/1``) with gt/poses.json and instance masks;
    ``complete=False`` leaves it as a killed writer does (frames only in the journal)."""
    from assetmap.io.folder import FolderSequenceWriter
    from assetmap.types import Frame

    seq = root / "seq"
    w = FolderSequenceWriter(seq, K, name="fuzz", source="fuzz fixture", metadata={"floor_z": 0.0})
    for k, (stamp, T, rgb, depth, inst) in enumerate(frames()):
        T_odom = T.copy()
        T_odom[0, 3] += 0.002 * k  # recorded odometry drifts a little from the ground truth
        w.write(Frame(k, stamp, rgb, depth, K, T_odom), T_world_cam_gt=T, instances=inst)
    if complete:
        w.close()
    else:
        w._journal.close()  # a killed process: sequence.json says incomplete, frames in the journal
    return seq


def build_tum(root: Path) -> Path:
    """A TUM RGB-D folder (PNG images, depth / 5000, 30 Hz ground truth, intrinsics.json)."""
    seq = root / "rgbd_dataset_freiburg3_fuzz"
    rgb_lines, depth_lines = ["# color images"], ["# depth maps"]
    for stamp, _T, rgb, depth, _inst in frames():
        _png(seq / "rgb" / f"{stamp:.6f}.png", rgb)
        ts = stamp + 0.004
        _png(seq / "depth" / f"{ts:.6f}.png", np.round(depth * 5000).astype(np.uint16))
        rgb_lines.append(f"{stamp:.6f} rgb/{stamp:.6f}.png")
        depth_lines.append(f"{ts:.6f} depth/{ts:.6f}.png")
    (seq / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (seq / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    gt = ["# timestamp tx ty tz qx qy qz qw"]
    for m in range(-3, int(N_FRAMES / FPS * 30) + 3):
        t = 100.0 + m / 30.0
        T = camera_pose((t - 100.0) * FPS)
        q = Rotation.from_matrix(T[:3, :3]).as_quat()
        gt.append(f"{t:.6f} {T[0, 3]:.7f} {T[1, 3]:.7f} {T[2, 3]:.7f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}")
    (seq / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    (seq / "intrinsics.json").write_text(json.dumps({**K.to_dict(), "depth_scale": 5000.0}))
    return seq


def build_scannet(root: Path) -> Path:
    """A ScanNet export: 64 x 48 JPEG colour, depth PNG in mm, poses, both intrinsics."""
    scene = root / "scene0000_00"
    for k, (_stamp, T, rgb, depth, _inst) in enumerate(frames()):
        (scene / "color").mkdir(parents=True, exist_ok=True)
        Image.fromarray(rgb).resize((64, 48), Image.Resampling.NEAREST).save(scene / "color" / f"{k}.jpg", quality=95)
        _png(scene / "depth" / f"{k}.png", np.round(depth * 1000).astype(np.uint16))
        _matrix(scene / "pose" / f"{k}.txt", T)
    Kd = np.array([[K.fx, 0, K.cx, 0], [0, K.fy, K.cy, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    Kc = Kd.copy()
    Kc[:2] *= 2.0
    _matrix(scene / "intrinsic" / "intrinsic_depth.txt", Kd)
    _matrix(scene / "intrinsic" / "intrinsic_color.txt", Kc)
    return scene


def build_sevenscenes(root: Path) -> Path:
    """A 7-Scenes scene with one sequence (PNG colour and depth in mm, pose text)."""
    seq = root / "chess" / "seq-01"
    for k, (_stamp, T, rgb, depth, _inst) in enumerate(frames()):
        stem = seq / f"frame-{k:06d}"
        _png(Path(f"{stem}.color.png"), rgb)
        raw = np.round(depth * 1000).astype(np.uint16)
        raw[0, 0] = 65535  # 7-Scenes' invalid value
        _png(Path(f"{stem}.depth.png"), raw)
        _matrix(Path(f"{stem}.pose.txt"), T)
    return seq.parent


def build_bag(root: Path, kind: str) -> Path:
    """A bag from ``test_io_rosbag.write_bag``: ``ros2_db3`` (folder), ``ros2_mcap``
    (a standalone .mcap file), ``ros1`` (.bag) or ``realsense`` (.bag, static camera)."""
    from test_io_rosbag import write_bag

    if kind == "ros2_db3":
        return write_bag(root / "bag", n=5)
    if kind == "ros2_mcap":
        folder = write_bag(root / "bagdir", n=5, storage="mcap")
        mcap = next(folder.glob("*.mcap"))
        out = root / "recording.mcap"
        shutil.move(mcap, out)
        shutil.rmtree(folder)
        return out
    if kind == "ros1":
        return write_bag(root / "run.bag", ros1=True, n=5)
    if kind == "realsense":
        return write_bag(root / "rs.bag", ros1=True, n=5, realsense=True, poses="none")
    raise ValueError(kind)


def build_eval(root: Path) -> Path:
    """``map.json`` (three objects) and ``gt/objects.json`` (three objects) in ``root``."""
    from assetmap.geometry.boxes import OrientedBox
    from assetmap.geometry.se3 import yaw_transform
    from assetmap.io.folder import write_gt_objects
    from assetmap.types import MapObject, SceneMap

    specs = [("chair", "office chair", [1.0, 2.0], [0.6, 0.6, 0.9], 0.3),
             ("table", "desk", [2.5, 1.0], [1.4, 0.7, 0.75], 1.2),
             ("door", "door", [0.0, 4.0], [0.9, 0.05, 2.0], 0.0)]
    objects, gts = [], []
    for i, (cat, label, xy, size, yaw) in enumerate(specs):
        box = OrientedBox.from_yaw([xy[0], xy[1], size[2] / 2], size, yaw)
        T = yaw_transform(yaw, [xy[0], xy[1], 0.0])
        objects.append(MapObject(i + 1, f"{cat}_01", cat, label, T, [1.0, 1.0, 1.0], box, 0.8, f"meshes/{cat}_01.glb",
                                 {"slot": i}))
        gt_box = OrientedBox.from_yaw([xy[0] + 0.05, xy[1], size[2] / 2], size, yaw + 0.1)
        gts.append({"id": i + 1, "category": cat, "label": label, "box": gt_box.to_dict(),
                    "T_world_object": yaw_transform(yaw + 0.1, [xy[0] + 0.05, xy[1], 0.0]).tolist()})
    SceneMap(objects, {"name": "fuzz"}).save(root / "map.json")
    write_gt_objects(root / "gt" / "objects.json", gts)
    return root


def build_mesh(root: Path, fmt: str) -> Path:
    """A small coloured chair-sized mesh as ``chair.glb`` or ``chair.obj`` (glTF axes, y up)."""
    import trimesh

    seat = trimesh.creation.box([0.45, 0.05, 0.45])
    seat.apply_translation([0, 0.45, 0])
    back = trimesh.creation.box([0.45, 0.45, 0.05])
    back.apply_translation([0, 0.7, -0.2])
    legs = [trimesh.creation.box([0.04, 0.45, 0.04]) for _ in range(4)]
    for leg, (x, z) in zip(legs, [(-0.2, -0.2), (0.2, -0.2), (-0.2, 0.2), (0.2, 0.2)], strict=True):
        leg.apply_translation([x, 0.225, z])
    mesh = trimesh.util.concatenate([seat, back, *legs])
    mesh.visual.face_colors = np.tile([120, 80, 40, 255], (len(mesh.faces), 1))
    root.mkdir(parents=True, exist_ok=True)
    path = root / f"chair.{fmt}"
    if fmt == "glb":
        path.write_bytes(mesh.export(file_type="glb"))
    else:
        buf = io.StringIO()
        buf.write(mesh.export(file_type="obj", include_color=False, include_normals=False))
        path.write_text(buf.getvalue())
    return path
