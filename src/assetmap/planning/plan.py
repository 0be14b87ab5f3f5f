"""A plan from a run: waypoints (an LLM's, checked, or the LLM-free baseline's), ordered, with a path.

``load_run`` reads what a run wrote (``map.json``, ``floor_grid.npz`` or a sequence to
build one from, the structure). ``make_plan`` then

1. builds the occupancy grid (free floor, walls, objects, dilated by the robot radius);
2. gets waypoints: from the LLM (prompt with the map, structured output, tolerant
   parser), or, with no LLM, a coverage tour or an object-goal tour from the task;
3. validates and repairs them (:mod:`assetmap.planning.validate`);
4. orders them on A* distances (exact up to ``exact_max`` waypoints, 2-opt beyond),
   unless the order matters (``order: keep``, or ``auto`` and the task says so);
5. joins them with A* paths, string-pulled, every segment checked against the grid.

``write_plan`` writes ``waypoints.json``, ``path.json``, ``waypoints_nav2.yaml``,
``plan.png``, ``plan_report.json`` and, when an LLM answered, ``llm_exchange.json``
(prompt and reply, no key) into the output folder and nowhere else.
"""

from __future__ import annotations

import json
import logging
import math
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from assetmap.planning.coverage import (
    CameraModel,
    CoverageConfig,
    object_viewpoint,
    plan_coverage,
    task_targets,
)
from assetmap.planning.grid import OccupancyConfig, OccupancyGrid, build_occupancy
from assetmap.planning.llm import LLMClient, RecordedExchange
from assetmap.planning.paths import (
    astar,
    cells_path_xy,
    invalid_segments,
    polyline_length,
    smooth_path,
)
from assetmap.planning.tour import order_tour, tour_length
from assetmap.planning.validate import (
    Rejected,
    Waypoint,
    reachable_mask,
    validate_waypoints,
    why_invalid,
)

log = logging.getLogger(__name__)

ORDER_POLICIES = ("auto", "keep", "optimise")
_ORDER_WORDS = re.compile(
    r"\b(in (this|that|the given|the following|the listed|the same) order|in order|in sequence|sequentially|"
    r"order matters|one after (the )?other|then|after that|afterwards|followed by|finally|first\b.+\bsecond)\b",
    re.IGNORECASE | re.DOTALL)


def task_fixes_order(task: str) -> bool:
    """Whether a task's text says the visiting order matters ("first the door, then the desk")."""
    return bool(_ORDER_WORDS.search(task))


@dataclass
class PlanConfig:
    """Everything that shapes a plan (saved in plan_report.json)."""

    occupancy: OccupancyConfig = field(default_factory=OccupancyConfig)
    """Robot radius and how the grid is made."""
    camera: CameraModel = field(default_factory=CameraModel)
    """The robot's camera (coverage tours)."""
    coverage: CoverageConfig = field(default_factory=CoverageConfig)
    """Coverage viewpoint selection."""
    snap_radius_m: float = 1.0
    """A failing waypoint moves to the nearest valid cell within this distance, or is dropped, metres."""
    order: str = "auto"
    """auto (keep the given order when the task says the order matters), keep, or optimise."""
    exact_max: int = 10
    """Tours of up to this many waypoints are ordered exactly (Held-Karp); longer ones by 2-opt."""
    context: str = "json"
    """Map text given to the LLM: json (compact) or usda (the run's map.usda)."""
    smooth: bool = True
    """String-pull the A* paths."""

    def __post_init__(self) -> None:
        if self.order not in ORDER_POLICIES:
            raise ValueError(f"PlanConfig: order must be one of {ORDER_POLICIES}, got {self.order!r}")
        if not self.snap_radius_m >= 0:
            raise ValueError(f"PlanConfig: snap_radius_m must be >= 0, got {self.snap_radius_m}")


@dataclass
class RunInputs:
    """What the planner reads from a run directory.

    Attributes:
        run_dir: the run's folder.
        objects: the map's objects.
        floor_z: world floor height, metres.
        structure: the room's structure (``map.json["structure"]`` or computed).
        structure_source: ``map.json`` or how it was computed.
        floor_grid: the run's floor grid, or None.
        floor_grid_source: where the floor grid came from.
        usda_path: the run's map.usda (may not exist).
        sequence: the run's source sequence as map.json records it, or None.
    """

    run_dir: Path
    objects: list[Any]
    floor_z: float
    structure: dict[str, Any]
    structure_source: str
    floor_grid: Any | None
    floor_grid_source: str
    usda_path: Path
    sequence: str | None = None


def load_run(run_dir: str | Path, floor_grid: str | Path | None = None, sequence: str | Path | None = None,
             poses: str = "recorded", stride: int = 1, need_grid: bool = True,
             save_grid_to: str | Path | None = None) -> RunInputs:
    """Read a run directory for planning.

    Args:
        run_dir: the folder ``assetmap run`` wrote (``map.json`` at least).
        floor_grid: a ``floor_grid.npz`` to use instead of ``RUN/floor_grid.npz``.
        sequence: build the floor grid from this sequence folder when the run has none.
        poses: the poses to build it with (``recorded`` / ``ground_truth``, as the run used).
        stride: every ``stride``-th frame for building it.
        need_grid: raise a ValueError saying how to make one when there is no floor grid.
        save_grid_to: write a floor grid built from ``sequence`` here.
    """
    from assetmap.export.structure import STRUCTURE_SCHEMA, build_structure
    from assetmap.fusion.floor_grid import FloorGrid, build_floor_grid
    from assetmap.io.atomic import read_json
    from assetmap.types import SceneMap

    run_dir = Path(run_dir)
    map_path = run_dir / "map.json" if run_dir.is_dir() else run_dir
    if map_path.is_file() and map_path.name != "map.json" and map_path.suffix == ".json":
        run_dir = map_path.parent
    data = read_json(map_path, "map file (map.json of a run)")
    scene = SceneMap.from_dict(data, source=str(map_path))
    meta = scene.metadata
    seq_recorded = meta.get("source")
    grid = None
    grid_source = "none"
    if floor_grid is not None:
        grid = FloorGrid.load(floor_grid)
        grid_source = str(floor_grid)
    elif (run_dir / "floor_grid.npz").is_file():
        grid = FloorGrid.load(run_dir / "floor_grid.npz")
        grid_source = str(run_dir / "floor_grid.npz")
    elif sequence is not None:
        fz = meta.get("floor_z")
        log.info("building the floor grid from %s (%s poses, every %d frames)", sequence, poses, stride)
        grid = build_floor_grid(sequence, None if fz is None else float(fz), stride=stride, poses=poses)
        grid_source = f"built from {sequence} ({poses} poses, stride {stride})"
        if save_grid_to is not None:
            grid.save(save_grid_to)
    elif need_grid:
        hint = f" (this run's source: {seq_recorded})" if seq_recorded else ""
        raise ValueError(f"{run_dir}: no floor_grid.npz (runs made before the floor grid existed have none); "
                         f"pass --sequence SEQ{hint} to build it from the sequence, with --poses as the run used, "
                         "or --floor-grid FILE")
    floor_z = meta.get("floor_z")
    if floor_z is None:
        floor_z = grid.floor_z if grid is not None and grid.floor_z is not None else 0.0
    structure = data.get("structure")
    if isinstance(structure, dict) and structure.get("schema") == STRUCTURE_SCHEMA:
        source = "map.json"
    else:
        structure = build_structure(float(floor_z), meta.get("walls", []), grid, scene.objects)
        source = "computed from metadata.walls" + (" and the floor grid" if grid is not None else "")
    return RunInputs(run_dir=run_dir, objects=scene.objects, floor_z=float(floor_z), structure=structure,
                     structure_source=source, floor_grid=grid, floor_grid_source=grid_source,
                     usda_path=run_dir / "map.usda", sequence=seq_recorded)


@dataclass
class PlanResult:
    """A finished plan (what ``write_plan`` writes).

    Attributes:
        task: the task text.
        mode: ``llm``, ``coverage`` or ``object_goal``.
        waypoints: kept waypoints, in visiting order.
        rejected: dropped waypoints with reasons.
        path_xy: (M, 2) the path from the start through every waypoint, metres.
        length_m: the path's length.
        start_xy: (2,) where the robot starts.
        waypoint_path_index: index in ``path_xy`` of each waypoint.
        order_kept: the given order was kept.
        given_order_length_m: tour length (A* distances) in the given order.
        planned_length_m: tour length in the visiting order.
        invalid_waypoints: kept waypoints that fail the checks (0 by construction; counted).
        invalid_segments: path segments that leave the traversable cells (0 by construction; counted).
        grid: the occupancy grid.
        structure: the room's structure.
        objects: the map's objects.
        timings_s: seconds per step.
        exchange: the LLM prompt and reply, when an LLM answered.
        details: mode-specific figures (coverage areas, matched words ...).
    """

    task: str
    mode: str
    waypoints: list[Waypoint]
    rejected: list[Rejected]
    path_xy: np.ndarray
    length_m: float
    start_xy: np.ndarray
    waypoint_path_index: list[int]
    order_kept: bool
    given_order_length_m: float
    planned_length_m: float
    invalid_waypoints: int
    invalid_segments: int
    grid: OccupancyGrid
    structure: dict[str, Any]
    objects: list[Any]
    timings_s: dict[str, float] = field(default_factory=dict)
    exchange: RecordedExchange | None = None
    details: dict[str, Any] = field(default_factory=dict)


def default_start(run: RunInputs, grid: OccupancyGrid) -> np.ndarray:
    """The robot's last mapped position (the floor grid's last camera), else the middle of the free floor."""
    if run.floor_grid is not None and len(run.floor_grid.camera_positions):
        return np.asarray(run.floor_grid.camera_positions[-1, :2], dtype=np.float64)
    ii, jj = np.nonzero(grid.traversable)
    if not len(ii):
        raise ValueError("no traversable floor to start from")
    c = np.array([ii.mean(), jj.mean()])
    k = int(np.argmin((ii - c[0]) ** 2 + (jj - c[1]) ** 2))
    return grid.xy_of(np.array([[ii[k], jj[k]]]))[0]


def _llm_waypoints(client: LLMClient, task: str, run: RunInputs, grid: OccupancyGrid, start: np.ndarray,
                   cfg: PlanConfig) -> tuple[list, bool | None, RecordedExchange, bool]:
    from assetmap.planning.context import context_text, plan_prompt
    from assetmap.planning.replies import WAYPOINTS_SCHEMA, parse_waypoints

    text = context_text(cfg.context, run.objects, run.structure, grid, start, cfg.occupancy.robot_radius_m,
                        run.usda_path)
    system, user = plan_prompt(task, text)
    ex = RecordedExchange(backend=client.name, model=client.model, system=system, user=user)
    who = f"{client.name} model {client.model!r}"
    try:
        reply = client.complete(system, user, WAYPOINTS_SCHEMA)
        ex.reply, ex.structured, ex.attempts, ex.model = reply.text, reply.structured, reply.attempts, reply.model
        parsed = parse_waypoints(reply.text, who)
    except ValueError as e:
        ex.error = str(e)
        raise
    return parsed.waypoints, parsed.order_matters, ex, parsed.schema_valid


def _paths(grid: OccupancyGrid, points: list[np.ndarray], smooth: bool) -> tuple[np.ndarray, list[int]]:
    """A* between consecutive points (world xy), string-pulled; the polyline and each point's index in it."""
    trav = grid.traversable
    out: list[np.ndarray] = [np.asarray(points[0], float)]
    idx = [0]
    for a, b in zip(points[:-1], points[1:], strict=True):
        ia, _ = grid.cell_of(np.asarray(a)[None])
        ib, _ = grid.cell_of(np.asarray(b)[None])
        cells = astar(trav, tuple(ia[0]), tuple(ib[0]), grid.cell_m)
        if cells is None:
            raise ValueError(f"no path from ({a[0]:.2f}, {a[1]:.2f}) to ({b[0]:.2f}, {b[1]:.2f}) on the grid")
        seg = np.vstack([np.asarray(a, float)[None], cells_path_xy(grid, cells), np.asarray(b, float)[None]])
        keep = np.r_[True, np.linalg.norm(np.diff(seg, axis=0), axis=1) > 1e-9]
        seg = seg[keep]
        if smooth:
            seg = smooth_path(grid, seg)
        out.extend(seg[1:])
        idx.append(len(out) - 1)
    return np.asarray(out), idx


def make_plan(run: RunInputs, task: str, llm: LLMClient | None = None, config: PlanConfig | None = None,
              start_xy: np.ndarray | None = None) -> PlanResult:
    """Plan ``task`` on a run (see the module docstring).

    Args:
        run: from :func:`load_run` (with a floor grid).
        task: the task text ("visit every chair", "cover the floor", anything for an LLM).
        llm: the LLM client, or None for the LLM-free baseline.
        config: plan options.
        start_xy: (2,) where the robot starts; None: the run's last camera position.
    """
    cfg = config or PlanConfig()
    if run.floor_grid is None:
        raise ValueError(f"{run.run_dir}: planning needs a floor grid (see load_run)")
    if not task or not task.strip():
        raise ValueError("the task is empty")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    grid = build_occupancy(run.floor_grid, run.objects, run.structure, cfg.occupancy)
    timings["occupancy"] = time.perf_counter() - t0
    start = default_start(run, grid) if start_xy is None else np.asarray(start_xy, dtype=np.float64).reshape(2)
    t = time.perf_counter()
    reachable, start_cell = reachable_mask(grid, start)
    ij0, inside0 = grid.cell_of(start[None])
    if not inside0[0] or tuple(ij0[0]) != tuple(start_cell):
        start = grid.xy_of(start_cell[None])[0]  # moved onto the nearest traversable cell
    labels = {int(o.object_id): o.label for o in run.objects}
    exchange = None
    details: dict[str, Any] = {}
    rejected: list[Rejected] = []
    order_hint: bool | None = None
    if llm is not None:
        mode = "llm"
        t_llm = time.perf_counter()
        raw, order_hint, exchange, schema_valid = _llm_waypoints(llm, task, run, grid, start, cfg)
        timings["llm"] = time.perf_counter() - t_llm
        t = time.perf_counter()
        waypoints, rejected = validate_waypoints(raw, grid, reachable, cfg.snap_radius_m, labels, source="llm")
        details.update({"schema_valid": schema_valid, "llm_order_matters": order_hint, "asked": len(raw)})
    else:
        targets, words = task_targets(task, run.objects)
        if words:
            mode = "object_goal"
            if not targets:
                raise ValueError(f"the task names {', '.join(words)} but the map has none of them")
            waypoints = []
            for obj in targets:
                vp = object_viewpoint(grid, reachable, obj, cfg.camera)
                if vp is None:
                    rejected.append(Rejected(float(obj.box.center[0]), float(obj.box.center[1]),
                                             f"object {obj.object_id} ({obj.label}): no reachable viewpoint with a "
                                             "clear line of sight within 2.5 m"))
                    continue
                waypoints.append(Waypoint(vp.x, vp.y, vp.yaw, "object_goal", vp.note))
            details.update({"matched": words, "targets": [int(o.object_id) for o in targets]})
        else:
            mode = "coverage"
            cov = plan_coverage(grid, reachable, cfg.camera, cfg.coverage)
            waypoints = [Waypoint(v.x, v.y, v.yaw, "coverage", v.note) for v in cov.viewpoints]
            details.update({"floor_m2": round(cov.floor_m2, 2), "coverable_m2": round(cov.coverable_m2, 2),
                            "covered_m2": round(cov.covered_m2, 2), "candidates": cov.n_candidates})
    if not waypoints:
        raise ValueError("no valid waypoint is left: " + "; ".join(r.reason for r in rejected[:5]))
    timings["waypoints"] = time.perf_counter() - t

    # Order on A* distances (the graph's Dijkstra gives the same lengths, all pairs at once).
    t = time.perf_counter()
    g = grid.graph()
    pts = [start] + [np.array([w.x, w.y]) for w in waypoints]
    ij, _ = grid.cell_of(np.asarray(pts))
    nodes = g.node(ij)
    D_nodes = g.distances(nodes)
    D = D_nodes[:, nodes]
    D = 0.5 * (D + D.T)
    given = list(range(len(waypoints)))
    keep = cfg.order == "keep" or (cfg.order == "auto" and task_fixes_order(task))
    order = given if keep else order_tour(D, cfg.exact_max)
    waypoints = [waypoints[k] for k in order]
    given_len, planned_len = tour_length(D, given), tour_length(D, order)
    timings["ordering"] = time.perf_counter() - t

    t = time.perf_counter()
    path, wp_index = _paths(grid, [start] + [np.array([w.x, w.y]) for w in waypoints], cfg.smooth)
    wp_index = wp_index[1:]
    timings["paths"] = time.perf_counter() - t
    # A waypoint without a heading faces the way the robot arrives.
    for w, k in zip(waypoints, wp_index, strict=True):
        if w.yaw is None:
            back = path[:k][::-1]
            prev = next((p for p in back if np.linalg.norm(p - path[k]) > 1e-6), None)
            w.yaw = 0.0 if prev is None else float(math.atan2(path[k][1] - prev[1], path[k][0] - prev[0]))
    bad_wp = sum(why_invalid(grid, reachable, (w.x, w.y)) is not None for w in waypoints)
    bad_seg = len(invalid_segments(grid, path))
    timings["total_without_llm"] = sum(v for k, v in timings.items() if k != "llm")
    log.info("plan (%s): %d waypoints (%d rejected), path %.1f m; tour %.1f m in the given order, %.1f m planned",
             mode, len(waypoints), len(rejected), polyline_length(path), given_len, planned_len)
    return PlanResult(task=task, mode=mode, waypoints=waypoints, rejected=rejected, path_xy=path,
                      length_m=polyline_length(path), start_xy=start, waypoint_path_index=wp_index, order_kept=keep,
                      given_order_length_m=given_len, planned_length_m=planned_len, invalid_waypoints=bad_wp,
                      invalid_segments=bad_seg, grid=grid, structure=run.structure, objects=run.objects,
                      timings_s=timings, exchange=exchange, details=details)


def write_plan(result: PlanResult, out_dir: str | Path, config: PlanConfig | None = None,
               inputs: RunInputs | None = None) -> dict[str, Path]:
    """Write the plan's files into ``out_dir`` (created); their paths by name."""
    from assetmap.io.atomic import write_json
    from assetmap.planning.outputs import (
        draw_plan,
        write_nav2_yaml,
        write_path_json,
        write_plan_png,
        write_waypoints_json,
    )

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {
        "waypoints": write_waypoints_json(out / "waypoints.json", result.waypoints, result.rejected),
        "path": write_path_json(out / "path.json", result.path_xy, result.length_m),
        "nav2": write_nav2_yaml(out / "waypoints_nav2.yaml", result.waypoints),
    }
    img = draw_plan(result.grid, result.objects, result.structure, result.waypoints, result.rejected,
                    result.path_xy, result.start_xy, title=f"{result.mode}: {result.task[:60]}")
    files["png"] = write_plan_png(out / "plan.png", img)
    report = {
        "schema": "assetmap.plan_report/1",
        "task": result.task, "mode": result.mode,
        "start": [round(float(v), 3) for v in result.start_xy],
        "n_waypoints": len(result.waypoints), "n_rejected": len(result.rejected),
        "path_length_m": round(result.length_m, 3),
        "order_kept": result.order_kept,
        "tour_length_given_order_m": round(result.given_order_length_m, 3),
        "tour_length_planned_m": round(result.planned_length_m, 3),
        "invalid_waypoints": result.invalid_waypoints, "invalid_segments": result.invalid_segments,
        "grid": {"cell_m": result.grid.cell_m, "shape": list(result.grid.shape),
                 "free_m2": round(float(result.grid.free.sum()) * result.grid.cell_m ** 2, 2),
                 "traversable_m2": round(float(result.grid.traversable.sum()) * result.grid.cell_m ** 2, 2),
                 "robot_radius_m": result.grid.robot_radius_m},
        "timings_s": {k: round(v, 4) for k, v in result.timings_s.items()},
        "details": result.details,
    }
    if inputs is not None:
        report["inputs"] = {"run": str(inputs.run_dir), "floor_grid": inputs.floor_grid_source,
                            "structure": inputs.structure_source}
    if config is not None:
        report["config"] = json.loads(json.dumps(asdict(config)))
    files["report"] = write_json(out / "plan_report.json", report)
    if result.exchange is not None:
        files["exchange"] = write_json(out / "llm_exchange.json", asdict(result.exchange))
    return files


def answer_question(run: RunInputs, question: str, llm: LLMClient, context: str = "json",
                    robot_radius_m: float = 0.3) -> tuple[str, RecordedExchange]:
    """An LLM's answer to a scene question about a run, and the exchange (prompt, reply)."""
    from assetmap.planning.context import ask_prompt, context_text

    if not question or not question.strip():
        raise ValueError("the question is empty")
    grid = None
    start = None
    if run.floor_grid is not None:
        grid = build_occupancy(run.floor_grid, run.objects, run.structure, OccupancyConfig(robot_radius_m=robot_radius_m))
        start = default_start(run, grid)
    text = context_text(context, run.objects, run.structure, grid, start, robot_radius_m, run.usda_path)
    system, user = ask_prompt(question, text)
    ex = RecordedExchange(backend=llm.name, model=llm.model, system=system, user=user)
    reply = llm.complete(system, user, None)
    ex.reply, ex.attempts, ex.model = reply.text, reply.attempts, reply.model
    return reply.text.strip(), ex
