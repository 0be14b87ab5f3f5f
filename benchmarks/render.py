"""Synthetic rendering speed: ms per 640x480 frame (raycast, shading, sensor) and scene sizes.

Run: ``.venv/bin/python benchmarks/render.py [--frames 40] [--seed 0]``
Writes ``benchmarks/results/render.json`` and ``render.md``.
Target (ARCHITECTURE.md / issue 3): RGB-D + masks under 50 ms per frame on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from assetmap.geometry.camera import CameraIntrinsics
from assetmap.synth.render import SceneRenderer
from assetmap.synth.scenes import SCENE_KINDS, make_scene
from assetmap.synth.sensor import SensorConfig, SensorModel
from assetmap.synth.trajectory import plan_trajectory

OUT = Path(__file__).parent / "results"


def bench_scene(kind: str, seed: int, n_frames: int) -> dict:
    t0 = time.perf_counter()
    scene = make_scene(kind, seed)
    t_scene = time.perf_counter() - t0
    traj = plan_trajectory(scene, seed=seed)
    t_traj = time.perf_counter() - t0 - t_scene
    K = CameraIntrinsics.realsense_d435()
    t1 = time.perf_counter()
    renderer = SceneRenderer(scene.render_meshes(), K)
    renderer.render(traj.T_world_cam[0])  # builds the BVH
    t_build = time.perf_counter() - t1
    sensor = SensorModel(SensorConfig())
    rng = np.random.default_rng(0)
    idx = np.linspace(0, len(traj) - 1, n_frames).round().astype(int)
    ray, shade, sens, total, cpu = [], [], [], [], []
    glass_px = []
    for i in idx:
        ts, cs = time.perf_counter(), time.process_time()
        r = renderer.render(traj.T_world_cam[i])
        t_s = time.perf_counter()
        sensor.depth(r, rng)
        sensor.rgb(r, rng, np.array([3.0, 0.5]))
        te = time.perf_counter()
        cpu.append((time.process_time() - cs) * 1e3)
        ray.append(r.timings_ms["raycast"])
        shade.append(r.timings_ms["shading"])
        sens.append((te - t_s) * 1e3)
        total.append((te - ts) * 1e3)
        glass_px.append(int(r.glass.sum()))
    stat = lambda v: {"mean": float(np.mean(v)), "p50": float(np.median(v)), "p95": float(np.percentile(v, 95))}  # noqa: E731
    return {
        "scene": kind, "seed": seed, "frames_timed": int(n_frames), "trajectory_frames": len(traj),
        "objects": len(scene.objects), "counts": scene.counts(), "geometries": renderer.n_geometries,
        "triangles": renderer.n_triangles, "floor_area_m2": round(float(scene.floorplan.area), 1),
        "generate_scene_s": round(t_scene, 3), "plan_trajectory_s": round(t_traj, 3), "bvh_build_s": round(t_build, 3),
        "ms": {"raycast": stat(ray), "shading": stat(shade), "render": stat(np.add(ray, shade)),
               "sensor": stat(sens), "total": stat(total), "total_cpu": stat(cpu)},
        "glass_pixels_mean": float(np.mean(glass_px)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rows = [bench_scene(k, args.seed, args.frames) for k in SCENE_KINDS]
    meta = {"cpu_count": os.cpu_count(), "machine": platform.machine(), "python": platform.python_version(),
            "resolution": "640x480", "load_average": list(os.getloadavg())}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "render.json").write_text(json.dumps({"meta": meta, "scenes": rows}, indent=1) + "\n")
    lines = [
        "# Synthetic RGB-D rendering speed",
        "",
        f"640x480, ms per frame (mean / p95) over {args.frames} frames spread along each default trajectory;",
        f"{meta['cpu_count']} CPUs, load average at start {meta['load_average'][0]:.1f} (other jobs share the cores: wall",
        "times grow with the load; `cpu` is the process CPU time, all threads). Target: render + sensor < 50 ms.",
        "",
        "| scene | objects | triangles | raycast | shading | sensor | total | cpu | BVH build s | scene gen s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        def f(k: str, m: dict = r["ms"]) -> str:
            return f"{m[k]['mean']:.1f} / {m[k]['p95']:.1f}"

        lines.append(
            f"| {r['scene']} | {r['objects']} | {r['triangles']:,} | {f('raycast')} | {f('shading')} | "
            f"{f('sensor')} | {f('total')} | {f('total_cpu')} | {r['bvh_build_s']:.2f} | {r['generate_scene_s']:.2f} |"
        )
    lines += ["", "Command: `.venv/bin/python benchmarks/render.py`", ""]
    (OUT / "render.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
