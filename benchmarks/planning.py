"""Planning benchmark: the targets of issue 15 on the three built-in synthetic scenes.

For each scene (seed 0): synthesise the sequence, map it (``assetmap run --poses
ground_truth --stride 2``), build the floor grid from the sequence with the same poses
(the mapper does not write one yet), then

- **baseline** (``--llm none``): the coverage tour, driven through the synthetic world
  with the renderer (``assetmap.planning.simulate``): free floor observed, path length,
  backtracking, collisions; and the object-goal tour "visit every chair";
- **canned LLM tours** served by a local fake OpenAI server: per scene 5 tours of each
  of 8, 12, 16 and 20 object viewpoints, listed in map-id order (how an LLM reading the
  map lists them) and in a random order, each with three bad waypoints added (inside a
  table, inside a wall, NaN); planned in the given order and reordered, path lengths
  compared;
- **an LLM coverage tour**: a 2 m lattice over the map's floor bounds, row by row (what
  a model asked to "cover the floor" tends to write), many points inside furniture or
  walls (repaired or rejected); simulated in its order and reordered;
- **invalid output**: waypoints and path segments of every plan above that fail the
  checks (in an object or wall, off the observed free floor);
- **planning time** (without the LLM's latency) on a 10 x 10 m room at 0.05 m cells
  (100 m^2 of floor, random furniture) for 20 LLM waypoints and for the coverage tour,
  and on each scene.

    .venv/bin/python benchmarks/planning.py [--scenes small_office hallway lounge] [--quick]

Writes benchmarks/results/planning.json and planning.md. Sequences, runs and grids
are cached in benchmarks/.cache/planning/ (delete it to start afresh).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
OUT = HERE / "results"
CACHE = HERE / ".cache" / "planning"
TOUR_SIZES = (8, 12, 16, 20)


def _cli(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "assetmap.cli", *args], check=True,
                   env={**os.environ, "ASSETMAP_LOG": "WARNING"})


def prepare(scene: str) -> tuple[Path, Path, Path]:
    """(sequence, run, floor grid) of a scene, made once."""
    from assetmap.fusion.floor_grid import build_floor_grid
    from assetmap.io.atomic import read_json

    lib, seq, run = CACHE / "lib", CACHE / "seq" / f"{scene}_0", CACHE / "run" / f"{scene}_0"
    if not (lib / "catalog.json").is_file():
        _cli("assets", "build", "--out", str(lib))
    if not (seq / "sequence.json").is_file():
        _cli("synth", "--scene", scene, "--seed", "0", "--out", str(seq))
    if not (run / "map.json").is_file():
        _cli("run", str(seq), "--assets", str(lib), "--out", str(run), "--poses", "ground_truth", "--stride", "2")
    grid_path = CACHE / "grids" / f"{scene}_0.npz"
    if not grid_path.is_file():
        floor_z = read_json(run / "map.json")["metadata"].get("floor_z")
        build_floor_grid(seq, floor_z, poses="ground_truth", stride=2).save(grid_path)
    return seq, run, grid_path


def _client(url: str):
    from assetmap.planning.llm import LLMConfig, make_llm_client

    return make_llm_client(LLMConfig(backend="openai", model="canned", base_url=url, retry_backoff_s=0.0))


def _llm_plan(run, waypoints: list[dict], order: str, task: str = "visit these places"):
    from assetmap.planning.fake_llm import FakeLLMServer
    from assetmap.planning.plan import PlanConfig, make_plan

    reply = json.dumps({"waypoints": waypoints, "order_matters": False})
    with FakeLLMServer("openai", [reply]) as srv:
        return make_plan(run, task, _client(srv.url), PlanConfig(order=order))


def _simulate(scene_obj, result) -> dict:
    from assetmap.planning.simulate import simulate_coverage

    rep = simulate_coverage(scene_obj, result.path_xy, result.waypoint_path_index, [w.yaw for w in result.waypoints])
    return rep.to_dict()


def _plan_row(result) -> dict:
    return {"waypoints": len(result.waypoints), "rejected": len(result.rejected),
            "path_length_m": round(result.length_m, 2), "invalid_waypoints": result.invalid_waypoints,
            "invalid_segments": result.invalid_segments,
            "planning_s": round(result.timings_s["total_without_llm"], 3)}


def _bad_waypoints(run) -> list[dict]:
    """Inside the first table, inside the first wall, and NaN."""
    out = []
    tables = [o for o in run.objects if o.category == "table"]
    if tables:
        c = tables[0].box.center
        out.append({"x": float(c[0]), "y": float(c[1]), "yaw": 0.0, "note": "inside a table"})
    walls = run.structure.get("walls", [])
    if walls:
        a, b = np.asarray(walls[0]["start"]), np.asarray(walls[0]["end"])
        m = (a + b) / 2
        out.append({"x": float(m[0]), "y": float(m[1]), "yaw": 0.0, "note": "inside a wall"})
    out.append({"x": float("nan"), "y": 1.0, "yaw": 0.0, "note": "not a number"})
    return out


def _reason_counts(rejected) -> dict[str, int]:
    """Rejection reasons with numbers blanked out, counted."""
    out: dict[str, int] = {}
    for r in rejected:
        key = re.sub(r"-?\d+(\.\d+)?", "#", r.reason.split(": ", 1)[-1].split(";")[0].split(" (")[0])
        out[key] = out.get(key, 0) + 1
    return dict(sorted(out.items()))


def canned_tours(run, grid, reachable, rng) -> list[dict]:
    """Object-viewpoint tours of 8..20 waypoints: (size, kind, waypoints) in map-id and random order."""
    from assetmap.planning.coverage import object_viewpoint

    views = []
    for o in sorted(run.objects, key=lambda o: o.object_id):
        vp = object_viewpoint(grid, reachable, o)
        if vp is not None:
            views.append({"x": round(vp.x, 2), "y": round(vp.y, 2), "yaw": round(vp.yaw, 3),
                          "note": f"look at object {o.object_id} ({o.label})", "id": o.object_id})
    tours = []
    for n in TOUR_SIZES:
        if len(views) < n:
            continue
        for rep in range(5):
            pick = sorted(rng.choice(len(views), size=n, replace=False).tolist())
            by_id = [views[k] for k in pick]
            shuffled = [by_id[k] for k in rng.permutation(n)]
            for kind, wps in (("map-id order", by_id), ("random order", shuffled)):
                tours.append({"size": n, "rep": rep, "kind": kind,
                              "waypoints": [{k: v for k, v in w.items() if k != "id"} for w in wps]})
    return tours


def lattice_tour(run, grid, spacing: float = 2.0) -> list[dict]:
    """A 2 m lattice over the observed floor's bounds, row by row."""
    ii, jj = np.nonzero(grid.free)
    lo = grid.xy_of(np.array([[ii.min(), jj.min()]]))[0]
    hi = grid.xy_of(np.array([[ii.max(), jj.max()]]))[0]
    xs = np.arange(lo[0] + spacing / 2, hi[0], spacing)
    ys = np.arange(lo[1] + spacing / 2, hi[1], spacing)
    return [{"x": round(float(x), 2), "y": round(float(y), 2), "yaw": 0.0, "note": "lattice"} for y in ys for x in xs]


def bench_scene(scene: str, quick: bool) -> dict:
    from assetmap.planning.plan import load_run, make_plan
    from assetmap.planning.validate import reachable_mask
    from assetmap.synth.scenes import make_scene

    seq, run_dir, grid_path = prepare(scene)
    run = load_run(run_dir, floor_grid=grid_path)
    scene_obj = make_scene(scene, 0)
    out: dict = {"objects": len(run.objects), "walls": len(run.structure["walls"]),
                 "doorways": len(run.structure["doorways"])}
    invalid = {"waypoints": 0, "segments": 0, "plans": 0}

    def count(r):
        invalid["waypoints"] += r.invalid_waypoints
        invalid["segments"] += r.invalid_segments
        invalid["plans"] += 1

    print(f"[{scene}] coverage baseline ...", flush=True)
    cov = make_plan(run, "cover the whole floor")
    count(cov)
    out["coverage"] = _plan_row(cov) | {"grid_free_m2": round(float(cov.grid.free.sum()) * cov.grid.cell_m ** 2, 1),
                                        "grid_shape": list(cov.grid.shape), "simulation": _simulate(scene_obj, cov)}
    print(f"  {json.dumps(out['coverage'])}", flush=True)
    goal = make_plan(run, "visit every chair")
    count(goal)
    out["object_goal"] = _plan_row(goal) | {"simulation": _simulate(scene_obj, goal) if not quick else None}

    rng = np.random.default_rng(0)
    reach, _ = reachable_mask(cov.grid, cov.start_xy)
    rows = []
    tours = canned_tours(run, cov.grid, reach, rng)
    if quick:
        tours = tours[:4]
    bad = _bad_waypoints(run)
    print(f"[{scene}] {len(tours)} canned LLM tours ...", flush=True)
    for t in tours:
        given = _llm_plan(run, t["waypoints"] + bad, "keep")
        planned = _llm_plan(run, t["waypoints"] + bad, "optimise")
        count(given)
        count(planned)
        rows.append({"size": t["size"], "kind": t["kind"], "given_m": round(given.length_m, 2),
                     "reordered_m": round(planned.length_m, 2),
                     "shorter": round(1 - planned.length_m / given.length_m, 4),
                     "kept": len(planned.waypoints), "rejected": len(planned.rejected),
                     "planning_s": round(planned.timings_s["total_without_llm"], 3)})
    out["canned_tours"] = rows

    print(f"[{scene}] LLM lattice coverage tour ...", flush=True)
    lat = lattice_tour(run, cov.grid)
    lat_given = _llm_plan(run, lat, "keep", "cover the floor")
    lat_planned = _llm_plan(run, lat, "optimise", "cover the floor")
    count(lat_given)
    count(lat_planned)
    out["llm_lattice"] = {
        "asked": len(lat),
        "given_order": _plan_row(lat_given) | {"simulation": _simulate(scene_obj, lat_given)},
        "reordered": _plan_row(lat_planned) | {"simulation": _simulate(scene_obj, lat_planned)},
        "rejected_reasons": _reason_counts(lat_planned.rejected),
        "snapped": sum(w.source.endswith("_snapped") for w in lat_planned.waypoints),
    }
    out["invalid"] = invalid
    return out


def room_100m2(rng: np.random.Generator):
    """A 10 x 10 m room at 0.05 m cells: observed floor, walls, 12 random boxes (RunInputs)."""
    from assetmap.export.structure import build_structure
    from assetmap.fusion.floor_grid import FloorGrid, FloorGridConfig
    from assetmap.geometry.boxes import OrientedBox
    from assetmap.planning.plan import RunInputs
    from assetmap.types import MapObject

    c, n = 0.05, 220
    origin = np.array([-0.5, -0.5])
    X, Y = np.meshgrid(origin[0] + (np.arange(n) + 0.5) * c, origin[1] + (np.arange(n) + 0.5) * c, indexing="ij")
    inside = (X > 0) & (X < 10) & (Y > 0) & (Y < 10)
    occ = ~inside & (X > -0.1) & (X < 10.1) & (Y > -0.1) & (Y < 10.1)
    objects = []
    for k in range(12):
        ctr = rng.uniform(1.5, 8.5, 2)
        size = np.r_[rng.uniform(0.4, 1.6, 2), 0.75]
        yaw = float(rng.uniform(0, math.pi))
        box = OrientedBox.from_yaw([ctr[0], ctr[1], 0.375], size, yaw)
        T = np.eye(4)
        T[:3, :3] = box.R_world_box
        T[:3, 3] = [ctr[0], ctr[1], 0.0]
        objects.append(MapObject(k, f"box{k}", "table", "table", T, np.ones(3), box))
        local = np.stack([X - ctr[0], Y - ctr[1]], -1) @ box.R_world_box[:2, :2]
        occ |= (np.abs(local[..., 0]) <= size[0] / 2) & (np.abs(local[..., 1]) <= size[1] / 2)
    floor = np.where(inside & ~occ, 6, 0).astype(np.uint32)
    fg = FloorGrid(FloorGridConfig(cell_m=c), origin, floor, floor.copy(), np.where(occ, 6, 0).astype(np.uint32), 0.0,
                   np.array([[0.6, 0.6, 0.4]], np.float32))

    def plane(p0, p1):
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        d = (p1 - p0) / np.linalg.norm(p1 - p0)
        nn = np.array([-d[1], d[0]])
        t = np.array([-nn[1], nn[0]])
        return {"normal": [nn[0], nn[1], 0.0], "offset": float(nn @ p0),
                "u_range": sorted([float(p0 @ t), float(p1 @ t)]), "z_range": [0.0, 2.5], "n_observations": 20}

    walls = [plane([0, 0], [0, 10]), plane([10, 0], [10, 10]), plane([0, 0], [10, 0]), plane([0, 10], [10, 10])]
    structure = build_structure(0.0, walls, fg, objects)
    return RunInputs(Path("room100"), objects, 0.0, structure, "synthetic", fg, "synthetic", Path("none.usda"))


def bench_time(repeats: int = 3) -> dict:
    from assetmap.planning.plan import make_plan

    rng = np.random.default_rng(7)
    run = room_100m2(rng)
    pts = [{"x": float(x), "y": float(y), "yaw": 0.0, "note": "p"} for x, y in rng.uniform(0.6, 9.4, (20, 2))]
    llm, cov = [], []
    for _ in range(repeats):
        r = _llm_plan(run, pts, "optimise")
        llm.append(r.timings_s)
        c = make_plan(run, "cover the floor")
        cov.append(c.timings_s)
    area = float(r.grid.free.sum()) * r.grid.cell_m ** 2

    def med(rows):
        return {k: round(float(np.median([t[k] for t in rows])), 3) for k in rows[0] if k != "llm"}

    return {"room_free_m2": round(area, 1), "grid_shape": list(r.grid.shape), "cell_m": r.grid.cell_m,
            "llm_20_waypoints_s": med(llm), "llm_kept": len(r.waypoints),
            "coverage_s": med(cov), "coverage_waypoints": len(c.waypoints)}


def markdown(results: dict) -> str:
    lines = ["# Planning benchmark (issue 15 targets)", ""]
    sc = results["scenes"]
    lines += ["## Targets", "", "| measure | target | measured |", "|---|---|---|"]
    inv_w = sum(s["invalid"]["waypoints"] for s in sc.values())
    inv_s = sum(s["invalid"]["segments"] for s in sc.values())
    plans = sum(s["invalid"]["plans"] for s in sc.values())
    lines.append(f"| invalid output waypoints / path segments | 0 | {inv_w} / {inv_s} (over {plans} plans) |")
    cov = ", ".join(f"{k} {v['coverage']['simulation']['observed_fraction'] * 100:.1f} %" for k, v in sc.items())
    lines.append(f"| `--llm none` coverage tour, free floor observed | >= 90 % per scene | {cov} |")
    for kind in ("map-id order", "random order"):
        vals = [r["shorter"] for s in sc.values() for r in s["canned_tours"] if r["kind"] == kind]
        if vals:
            lines.append(f"| reordering vs the LLM's order, 8-20 waypoints ({kind}) | >= 20 % shorter on average | "
                         f"{np.mean(vals) * 100:.1f} % shorter (mean of {len(vals)} tours) |")
    t = results["timing_100m2"]
    lines.append(f"| planning time, 10 x 10 m room ({t['room_free_m2']:.0f} m^2 free) at {t['cell_m']} m | < 2 s | "
                 f"{t['llm_20_waypoints_s']['total_without_llm']:.2f} s (20 LLM waypoints), "
                 f"{t['coverage_s']['total_without_llm']:.2f} s (coverage tour) |")
    lines += ["", "## Baseline tours and the LLM's lattice tour, driven in the synthetic worlds", "",
              "| scene | tour | waypoints (rejected) | path m | free floor observed | backtracking | collisions "
              "(box footprints) | min clearance m | planning s |",
              "|---|---|---|---|---|---|---|---|---|"]
    for name, s in sc.items():
        rows = [("coverage (`--llm none`)", s["coverage"]), ("visit every chair", s["object_goal"]),
                ("LLM lattice, its order", s["llm_lattice"]["given_order"]),
                ("LLM lattice, reordered", s["llm_lattice"]["reordered"])]
        for label, r in rows:
            sim = r.get("simulation")
            simcols = (f"{sim['observed_fraction'] * 100:.1f} % | {sim['backtracking_share'] * 100:.1f} % | "
                       f"{sim['collisions']} ({sim['box_collisions']}) | {sim['min_clearance_m']:.2f}") if sim else "- | - | - | -"
            lines.append(f"| {name} | {label} | {r['waypoints']} ({r['rejected']}) | {r['path_length_m']:.1f} | "
                         f"{simcols} | {r['planning_s']:.2f} |")
    lines += ["", "## Canned LLM tours: path length in the given order vs reordered (mean over 5 tours)", "",
              "| scene | waypoints | order given | given m | reordered m | shorter |", "|---|---|---|---|---|---|"]
    for name, s in sc.items():
        for n in TOUR_SIZES:
            for kind in ("map-id order", "random order"):
                rs = [r for r in s["canned_tours"] if r["size"] == n and r["kind"] == kind]
                if rs:
                    lines.append(f"| {name} | {n} | {kind} | {np.mean([r['given_m'] for r in rs]):.1f} | "
                                 f"{np.mean([r['reordered_m'] for r in rs]):.1f} | "
                                 f"{np.mean([r['shorter'] for r in rs]) * 100:.1f} % |")
    lines += ["", "Collisions: path samples (every 5 cm) closer than the robot radius (0.30 m, 2 cm tolerance) to the "
              "ground-truth geometry below robot height (0.8 m) or outside the floor plan; in brackets, against the "
              "objects' whole box footprints. Min clearance: to the geometry below robot height.", ""]
    lines += ["", "Each canned tour also carries three bad waypoints (inside a table, inside a wall, NaN): "
              "the first two are moved to the nearest valid cell within 1 m, NaN is rejected.", ""]
    meta = results["meta"]
    lines += [f"- {k}: {v}" for k, v in meta.items()]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["small_office", "hallway", "lounge"])
    ap.add_argument("--quick", action="store_true", help="fewer canned tours, no object-goal simulation")
    args = ap.parse_args()
    os.environ.setdefault("OPENAI_API_KEY", "canned-tours-local-server")  # the fake server ignores it
    from assetmap.io.atomic import atomic_write_text, write_json

    t0 = time.perf_counter()
    load0 = open("/proc/loadavg").read().split()[:3] if Path("/proc/loadavg").exists() else []
    scenes = {s: bench_scene(s, args.quick) for s in args.scenes}
    timing = bench_time()
    load1 = open("/proc/loadavg").read().split()[:3] if Path("/proc/loadavg").exists() else []
    results = {"schema": "assetmap.bench.planning/1", "scenes": scenes, "timing_100m2": timing,
               "meta": {"machine": platform.platform(), "python": platform.python_version(),
                        "cpu_cores": os.cpu_count(), "load_average_start": " ".join(load0),
                        "load_average_end": " ".join(load1), "wall_s": round(time.perf_counter() - t0, 1),
                        "data": "synthetic scenes seed 0; assetmap run --poses ground_truth --stride 2; floor grid "
                                "built from the sequence (ground-truth poses, every 2nd frame)"}}
    OUT.mkdir(exist_ok=True)
    write_json(OUT / "planning.json", results)
    md = markdown(results)
    atomic_write_text(OUT / "planning.md", md)
    print(md)


if __name__ == "__main__":
    main()
