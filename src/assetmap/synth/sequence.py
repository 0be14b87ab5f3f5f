"""Generate a whole synthetic sequence: scene, trajectory, renders, sensor, files.

``synthesize(...)`` is the one entry point used by ``assetmap synth`` and the demo: it
writes a sequence folder (``docs/format-sequence.md``) with RGB, depth, odometry poses,
ground-truth poses, objects and instance masks, the scene as USDA and GLB, and the
preview images.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from assetmap.geometry.camera import CameraIntrinsics
from assetmap.io.atomic import write_json
from assetmap.io.folder import FolderSequenceWriter, write_gt_objects
from assetmap.synth.render import CLASS_IDS, RenderConfig, SceneRenderer
from assetmap.synth.scenes import Scene, SceneConfig, make_scene
from assetmap.synth.sensor import SensorConfig, SensorModel, odometry_poses
from assetmap.synth.splits import split_of
from assetmap.synth.trajectory import Trajectory, TrajectoryConfig, plan_trajectory
from assetmap.synth.unseen import UnseenConfig
from assetmap.types import Frame

log = logging.getLogger(__name__)


@dataclass
class SynthConfig:
    """Everything that defines a synthetic sequence (saved as ``synth_config.json``)."""

    scene: str = "small_office"
    """Scene kind: small_office, hallway, lounge (in-library split) or unseen_office, unseen_lounge, unseen_suite."""
    seed: int = 0
    """Seed of the scene layout, trajectory and sensor noise."""
    trajectory_seed: int | None = None
    """Seed of the trajectory and sensor noise alone (None: ``seed``): another sequence of
    the same room and furniture, driven and sensed differently."""
    scene_config: SceneConfig | UnseenConfig | None = None
    """Layout options (None: the scene kind's defaults; an UnseenConfig for the unseen kinds)."""
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    """Path and camera mount."""
    sensor: SensorConfig = field(default_factory=SensorConfig)
    """Sensor imperfections."""
    render: RenderConfig = field(default_factory=RenderConfig)
    """Lighting."""
    width: int = 640
    """Image width, pixels."""
    height: int = 480
    """Image height, pixels."""
    previews: bool = True
    """Write preview.png and frames.png."""
    scene_files: bool = True
    """Write scene.usda and scene.glb."""


@dataclass
class SynthResult:
    """What ``synthesize`` produced."""

    out_dir: Path
    scene: Scene
    trajectory: Trajectory
    n_frames: int
    timings_ms: dict[str, float]
    visible_pixels: dict[int, int]


def synthesize(
    config: SynthConfig,
    out_dir: str | Path,
    on_frame: Callable[[int, int], None] | None = None,
) -> SynthResult:
    """Generate the sequence described by ``config`` into ``out_dir``.

    Args:
        config: scene, seed, trajectory, sensor and render options.
        out_dir: the sequence folder to write.
        on_frame: called as ``on_frame(done, total)`` after each frame (progress bars).
    """
    out_dir = Path(out_dir)
    scene = make_scene(config.scene, config.seed, config.scene_config)
    run_seed = config.seed if config.trajectory_seed is None else config.trajectory_seed
    traj = plan_trajectory(scene, config.trajectory, seed=run_seed)
    K = CameraIntrinsics.realsense_d435(config.width, config.height)
    renderer = SceneRenderer(scene.render_meshes(), K, config.render)
    sensor = SensorModel(config.sensor, fx=K.fx)
    rng = np.random.default_rng([int(run_seed), 1234])
    T_odom = odometry_poses(traj.T_world_cam, config.sensor, rng)
    meta = {
        "scene": scene.name, "seed": config.seed, "trajectory_seed": run_seed, "split": split_of(scene.name),
        "counts": scene.counts(),
        "class_ids": CLASS_IDS, "fps": traj.fps, "renderer": "open3d RaycastingScene",
        "sensor_clean": config.sensor == SensorConfig.clean(),
    }
    write_json(out_dir / "synth_config.json", _jsonable(asdict(config)))
    write_gt_objects(out_dir / "gt" / "objects.json", scene.gt_objects(), metadata={"scene": scene.name, "seed": config.seed})
    totals = {"raycast": 0.0, "shading": 0.0, "sensor": 0.0, "write": 0.0}
    visible: dict[int, int] = {o.id: 0 for o in scene.objects}
    n = len(traj)
    # frames.png shows, per quarter of the sequence, the frame that sees the most objects.
    n_rows = min(4, n)
    samples: list[tuple[int, tuple]] = [(-1, ())] * n_rows
    with FolderSequenceWriter(out_dir, K, name=f"{scene.name}_seed{config.seed}", source="synthetic", metadata=meta,
                              background=True) as w:
        for i in range(n):
            T_gt = traj.T_world_cam[i]
            r = renderer.render(T_gt)
            t0 = time.perf_counter()
            depth = sensor.depth(r, rng)
            blur = None
            if i > 0:
                blur = sensor.image_motion_px(traj.T_world_cam[i - 1], T_gt, 1.0 / traj.fps, K.fx)
                # The exposure sees the motion of a sixth of the inter-frame interval at most.
                blur = blur * min(1.0, traj.fps / 6.0)
            rgb = sensor.rgb(r, rng, blur)
            t1 = time.perf_counter()
            frame = Frame(index=i, stamp=float(traj.stamps[i]), rgb=rgb, depth_m=depth, intrinsics=K, T_world_cam=T_odom[i])
            w.write(frame, T_world_cam_gt=T_gt, instances=r.instance)
            t2 = time.perf_counter()
            ids, counts = np.unique(r.instance[r.instance > 0], return_counts=True)
            q = i * n_rows // n
            score = int(np.count_nonzero(counts >= 300))
            if score > samples[q][0]:
                samples[q] = (score, (rgb, depth, r.instance))
            for k, c in zip(ids.tolist(), counts.tolist(), strict=True):
                visible[k] = max(visible.get(k, 0), c)
            totals["raycast"] += r.timings_ms["raycast"]
            totals["shading"] += r.timings_ms["shading"]
            totals["sensor"] += (t1 - t0) * 1e3
            totals["write"] += (t2 - t1) * 1e3
            if on_frame is not None:
                on_frame(i + 1, n)
    if config.scene_files:
        from assetmap.synth.export import write_scene_glb, write_scene_usda

        write_scene_usda(scene, out_dir / "scene.usda")
        write_scene_glb(scene, out_dir / "scene.glb")
    if config.previews:
        from assetmap.synth.preview import frames_strip, topdown_png

        topdown_png(scene, traj.positions[:, :2]).save(out_dir / "preview.png")
        frames_strip([row for _, row in samples]).save(out_dir / "frames.png")
    unseen = [o.id for o in scene.objects if visible.get(o.id, 0) == 0 and o.category != "clutter"]
    if unseen:
        log.warning("%s: objects never seen by the trajectory: %s", scene.name, unseen)
    per_frame = {k: v / max(n, 1) for k, v in totals.items()}
    return SynthResult(out_dir, scene, traj, n, per_frame, visible)


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value
