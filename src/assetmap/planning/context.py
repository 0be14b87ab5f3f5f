"""The map as an LLM reads it, and the prompts of ``assetmap ask`` and ``assetmap plan``.

Two map texts (``--context``):

- ``json`` (default): a compact JSON of the frame conventions, the robot, the floor's
  free space (bounds, area, simplified floor polygons), the walls, the doorways and
  every object (id, category, label, box centre / size / yaw), numbers rounded to
  centimetres;
- ``usda``: the run's ``map.usda`` text as written (what the seed paper gave Gemini),
  followed by the free-space part of the JSON (the USD alone has no free space when
  the run wrote no structure).

The prompts say what a coordinate means: world frame, metres, z up, a waypoint is a
floor position (x, y) and a heading yaw in radians counter-clockwise from +x.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from assetmap.planning.replies import MAX_WAYPOINTS

FRAME_NOTE = ("World frame of the map, metres, z up, x and y span the floor. A position is (x, y) on the floor; "
              "yaw is a heading in radians, counter-clockwise from +x (0 faces +x, pi/2 faces +y). An object's box "
              "has its centre [x, y, z], its size [length along its own x axis, width, height] and its yaw.")
MAX_CONTEXT_CHARS = 400_000


def _r2(v: Any) -> Any:
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_r2(x) for x in v]
    f = float(v)
    return round(f, 2) if math.isfinite(f) else None


def map_context(objects: list[Any], structure: dict[str, Any] | None, grid: Any | None,
                start_xy: np.ndarray | None, robot_radius_m: float, floor_tolerance_m: float = 0.10) -> dict[str, Any]:
    """The compact JSON the LLM reads (see the module docstring)."""
    ctx: dict[str, Any] = {"frame": FRAME_NOTE}
    if structure is not None:
        ctx["floor_z"] = _r2(structure.get("floor_z", 0.0))
    robot: dict[str, Any] = {"radius_m": round(float(robot_radius_m), 2)}
    if start_xy is not None:
        robot["start"] = _r2(start_xy)
    ctx["robot"] = robot
    free: dict[str, Any] = {}
    if grid is not None:
        trav = grid.traversable
        if trav.any():
            ii, jj = np.nonzero(trav)
            lo = grid.xy_of(np.array([[ii.min(), jj.min()]]))[0] - grid.cell_m / 2
            hi = grid.xy_of(np.array([[ii.max(), jj.max()]]))[0] + grid.cell_m / 2
            free["reachable_bounds"] = _r2([lo[0], lo[1], hi[0], hi[1]])
        free["observed_free_area_m2"] = round(float(grid.free.sum() * grid.cell_m ** 2), 1)
        free["reachable_area_m2"] = round(float(trav.sum() * grid.cell_m ** 2), 1)
    if structure is not None and structure.get("floor"):
        from shapely.geometry import Polygon

        polys = []
        for f in structure["floor"]:
            p = Polygon(f["exterior"], f.get("holes", [])).simplify(floor_tolerance_m)
            if p.is_empty or p.geom_type != "Polygon":
                continue
            polys.append({"exterior": _r2(np.asarray(p.exterior.coords)[:-1]),
                          "holes": [_r2(np.asarray(h.coords)[:-1]) for h in p.interiors if h.length > 4 * floor_tolerance_m]})
        free["floor_polygons"] = polys
    if free:
        free["note"] = ("Waypoints must lie on the observed floor, at least robot.radius_m from walls and objects; "
                        "holes in floor polygons are furniture or unobserved areas.")
        ctx["free_space"] = free
    if structure is not None:
        ctx["walls"] = [{"id": w["id"], "start": _r2(w["start"]), "end": _r2(w["end"]), "height_m": _r2(w["height_m"])}
                        for w in structure.get("walls", [])]
        ctx["doorways"] = [{k: (_r2(v) if k in ("center", "width_m") else v) for k, v in d.items()}
                           for d in structure.get("doorways", [])]
    ctx["objects"] = [{"id": int(o.object_id), "category": o.category, "label": o.label,
                       "center": _r2(o.box.center), "size": _r2(o.box.size), "yaw": _r2(o.box.yaw)}
                      for o in objects]
    return ctx


def context_text(kind: str, objects: list[Any], structure: dict[str, Any] | None, grid: Any | None,
                 start_xy: np.ndarray | None, robot_radius_m: float, usda_path: Path | None = None) -> str:
    """The map text of ``--context json|usda``."""
    ctx = map_context(objects, structure, grid, start_xy, robot_radius_m)
    if kind == "json":
        text = json.dumps(ctx, separators=(",", ":"))
    elif kind == "usda":
        if usda_path is None or not Path(usda_path).is_file():
            raise ValueError(f"{usda_path}: --context usda needs the run's map.usda")
        extra = {k: ctx[k] for k in ("frame", "robot", "free_space", "doorways") if k in ctx}
        text = Path(usda_path).read_text(encoding="utf-8") + "\n# free space and robot (JSON):\n" + json.dumps(
            extra, separators=(",", ":"))
    else:
        raise ValueError(f"context must be 'json' or 'usda', got {kind!r}")
    if len(text) > MAX_CONTEXT_CHARS:
        raise ValueError(f"the map text has {len(text)} characters (more than {MAX_CONTEXT_CHARS}); use --context json")
    return text


ASK_SYSTEM = ("You answer questions about an indoor space from its metric-semantic map, given below. "
              + FRAME_NOTE + " Answer from the map only; say so when the map cannot answer. Be brief; give "
              "coordinates in metres when they help.")

PLAN_SYSTEM = ("You plan waypoints for a ground robot from a metric-semantic map of an indoor space, given below. "
               + FRAME_NOTE + " The robot can only stand on the observed floor, at least its radius away from walls "
               "and objects; to look at something, stand 1 to 2 m from it on the free floor and face it (yaw). "
               "Reply with JSON only, matching this form: {\"waypoints\": [{\"x\": number, \"y\": number, "
               "\"yaw\": number, \"note\": string}], \"order_matters\": boolean}. Set order_matters to true only "
               f"when the task fixes the order of the visits. At most {MAX_WAYPOINTS} waypoints.")


def ask_prompt(question: str, map_text: str) -> tuple[str, str]:
    """(system, user) prompts of a scene question."""
    return ASK_SYSTEM, f"Question: {question.strip()}\n\nMap:\n{map_text}"


def plan_prompt(task: str, map_text: str) -> tuple[str, str]:
    """(system, user) prompts of a waypoint task."""
    return PLAN_SYSTEM, f"Task: {task.strip()}\n\nMap:\n{map_text}"
