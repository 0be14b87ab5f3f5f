"""A run as a rerun recording (``.rrd``), written headless, for a person to scrub through.

Logged: the camera trajectory and, per frame, the posed pinhole camera with its RGB
and depth images (from the run's source sequence, when it is a sequence folder); the
slots' accumulated points (``slots.npz``); every placed asset mesh at its pose; the
objects' boxes with their labels. Open the file with ``rerun FILE.rrd``.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from assetmap.export.topdown import CATEGORY_COLOURS
from assetmap.types import SceneMap

log = logging.getLogger(__name__)



def is_available() -> bool:
    try:
        import rerun  # noqa: F401
    except ImportError:
        return False
    return True


def write_run_rrd(run_dir: str | Path, out_path: str | Path, library=None, sequence: str | Path | None = None,
                  max_frames: int | None = None, frame_stride: int = 1) -> Path:
    """Write ``out_path`` (.rrd) for the run in ``run_dir``.

    Args:
        run_dir: an ``assetmap run`` output folder (map.json, slots.npz).
        out_path: the recording to write.
        library: the asset library (for the meshes); None skips them.
        sequence: the sequence folder of the run (default: the map's recorded source).
        max_frames / frame_stride: limit the frames logged.
    """
    if not is_available():
        raise ValueError("assetmap view needs rerun-sdk: pip install 'assetmap[viz]' (or rerun-sdk)")
    import rerun as rr

    run_dir = Path(run_dir)
    scene = SceneMap.load(run_dir / "map.json")
    rec = rr.RecordingStream("assetmap")
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    rec.save(str(out_path))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    slots = run_dir / "slots.npz"
    if slots.is_file():
        with np.load(slots) as z:
            rec.log("world/slots", rr.Points3D(z["points"], colors=z["colors"], radii=0.008,
                                                class_ids=z["slot_ids"]), static=True)
    _log_objects(rec, rr, scene, library)

    seq = Path(sequence) if sequence else Path(str(scene.metadata.get("source", "")))
    if seq and (seq / "sequence.json").is_file():
        _log_frames(rec, rr, seq, max_frames, frame_stride)
    else:
        log.info("no sequence folder to log frames from (%s)", seq)
    rec.flush()
    rec.disconnect()
    return out_path


def _log_objects(rec, rr, scene: SceneMap, library) -> None:
    from assetmap.geometry.se3 import quat_wxyz

    if not scene.objects:
        return
    centers = np.array([o.box.center for o in scene.objects])
    half = np.array([o.box.size / 2 for o in scene.objects])
    quats = [rr.Quaternion(xyzw=np.roll(quat_wxyz(o.box.R_world_box), -1)) for o in scene.objects]
    colours = [CATEGORY_COLOURS.get(o.category, CATEGORY_COLOURS["other"]) for o in scene.objects]
    labels = [f"{o.object_id} {o.label}" for o in scene.objects]
    rec.log("world/boxes", rr.Boxes3D(centers=centers, half_sizes=half, quaternions=quats, colors=colours,
                                      labels=labels), static=True)
    if library is None:
        return
    for o in scene.objects:
        try:
            mesh = library.mesh(o.asset_id)
        except (KeyError, ValueError):
            continue
        verts = (np.asarray(mesh.vertices) * o.scale) @ o.T_world_object[:3, :3].T + o.T_world_object[:3, 3]
        colors = np.asarray(mesh.visual.face_colors)[:, :3]
        # One colour per face: un-share the vertices so faces keep their part colours.
        faces = np.asarray(mesh.faces)
        rec.log(f"world/objects/{o.object_id}", rr.Mesh3D(
            vertex_positions=verts[faces.reshape(-1)],
            triangle_indices=np.arange(faces.size).reshape(-1, 3),
            vertex_colors=np.repeat(colors, 3, axis=0)), static=True)


def _log_frames(rec, rr, seq: Path, max_frames: int | None, stride: int) -> None:
    from assetmap.io.folder import FolderSource

    src = FolderSource(seq, stride=stride, max_frames=max_frames)
    K = src.intrinsics
    positions = []
    for k, frame in enumerate(src):
        rec.set_time("frame", sequence=frame.index)
        T = frame.T_world_cam
        positions.append(T[:3, 3])
        rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        rec.log("world/camera/image", rr.Pinhole(image_from_camera=K.K, resolution=[K.width, K.height]))
        rec.log("world/camera/image/rgb", rr.Image(frame.rgb).compress(jpeg_quality=85))
        rec.log("world/camera/image/depth",
                rr.DepthImage(np.round(frame.depth_m * 1000).astype(np.uint16), meter=1000.0))
        if k % 10 == 0:
            rec.log("world/trajectory", rr.LineStrips3D([np.array(positions)], colors=[(220, 50, 50)]))
    if positions:
        rec.log("world/trajectory", rr.LineStrips3D([np.array(positions)], colors=[(220, 50, 50)]), static=True)
