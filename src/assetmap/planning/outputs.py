"""What ``assetmap plan`` writes: waypoints.json, path.json, the Nav2 waypoint YAML, plan.png.

Formats (``docs/planning.md``):

- ``waypoints.json``: ``{"frame": "world", "waypoints": [{"x", "y", "yaw", "source",
  "note"}], "rejected": [{"x", "y", "reason"}]}`` (metres, radians; a non-finite
  coordinate of a rejected waypoint is ``null``);
- ``path.json``: ``{"points": [[x, y], ...], "length_m": L}``;
- ``waypoints_nav2.yaml``: a YAML list of ``geometry_msgs/PoseStamped`` in the ``map``
  frame (the map's world frame), for Nav2's waypoint follower;
- ``plan.png``: the grid (free, traversable, blocked), objects, walls, the path, the
  waypoints in visiting order with their headings, and the rejected ones.
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from assetmap.io.atomic import atomic_write_bytes, atomic_write_text, write_json

__all__ = ["draw_plan", "nav2_yaml", "write_nav2_yaml", "write_path_json", "write_waypoints_json"]


def _num(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return round(f, 4) if math.isfinite(f) else None


def write_waypoints_json(path: str | Path, waypoints: list[Any], rejected: list[Any], frame: str = "world") -> Path:
    """``waypoints.json``: the kept waypoints (visiting order) and the rejected ones with reasons."""
    return write_json(path, {
        "frame": frame,
        "waypoints": [{"x": _num(w.x), "y": _num(w.y), "yaw": _num(w.yaw), "source": w.source, "note": w.note}
                      for w in waypoints],
        "rejected": [{"x": _num(r.x), "y": _num(r.y), "reason": r.reason} for r in rejected],
    })


def write_path_json(path: str | Path, points: np.ndarray, length_m: float) -> Path:
    """``path.json``: the polyline the robot drives, world xy metres."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return write_json(path, {"points": [[round(float(x), 4), round(float(y), 4)] for x, y in pts],
                             "length_m": round(float(length_m), 3)}, indent=None)


def nav2_yaml(waypoints: list[Any], frame_id: str = "map") -> str:
    """A YAML list of ``geometry_msgs/PoseStamped`` (z = 0, yaw as a quaternion about z)."""
    import yaml

    poses = []
    for w in waypoints:
        yaw = float(w.yaw) if w.yaw is not None and math.isfinite(float(w.yaw)) else 0.0
        poses.append({
            "header": {"frame_id": frame_id, "stamp": {"sec": 0, "nanosec": 0}},
            "pose": {
                "position": {"x": round(float(w.x), 4), "y": round(float(w.y), 4), "z": 0.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": round(math.sin(yaw / 2), 6), "w": round(math.cos(yaw / 2), 6)},
            },
        })
    head = "# Nav2 waypoints: geometry_msgs/PoseStamped list, map frame (assetmap world: metres, z up)\n"
    return head + yaml.safe_dump(poses, sort_keys=False, default_flow_style=None)


def write_nav2_yaml(path: str | Path, waypoints: list[Any], frame_id: str = "map") -> Path:
    return atomic_write_text(path, nav2_yaml(waypoints, frame_id))


def draw_plan(grid: Any, objects: list[Any], structure: dict | None, waypoints: list[Any], rejected: list[Any],
              path_xy: np.ndarray, start_xy: np.ndarray | None, title: str = "", px_per_cell: int = 3,
              max_px: int = 2400) -> Image.Image:
    """The plan from above: grid, objects, walls, path, numbered waypoints, rejected points."""
    from assetmap.export.topdown import CATEGORY_COLOURS

    nx, ny = grid.shape
    scale = max(1, min(px_per_cell, max_px // max(nx, ny, 1)))
    img = np.full((ny, nx, 3), 200, dtype=np.uint8)  # unknown: grey
    free, trav = grid.free.T, grid.traversable.T
    img[free] = (236, 244, 236)
    img[trav] = (214, 238, 214)
    img[grid.observed_obstacle.T] = (120, 120, 120)
    img[(grid.wall_id >= 0).T] = (40, 40, 40)
    img = np.flipud(img)
    im = Image.fromarray(img).resize((nx * scale, ny * scale), Image.NEAREST)
    W, H = im.size
    canvas = Image.new("RGB", (W, H + 28), "white")
    canvas.paste(im, (0, 0))
    draw = ImageDraw.Draw(canvas)
    font = ImageFont.load_default()
    x0, y0 = grid.origin_xy
    k = scale / grid.cell_m

    def px(p: Any) -> tuple[float, float]:
        return ((float(p[0]) - x0) * k, H - (float(p[1]) - y0) * k)

    for obj in objects:
        colour = CATEGORY_COLOURS.get(obj.category, CATEGORY_COLOURS["other"])
        fp = [px(p) for p in np.asarray(obj.box.corners())[:4, :2]]
        draw.polygon(fp, outline=colour, width=2)
        draw.text(px(obj.box.center[:2]), f"{obj.object_id}", fill=colour, font=font)
    for w in (structure or {}).get("walls", []):
        draw.line([px(w["start"]), px(w["end"])], fill=(0, 0, 0), width=3)
    for d in (structure or {}).get("doorways", []):
        cx, cy = px(d["center"])
        draw.rectangle([cx - 4, cy - 4, cx + 4, cy + 4], outline=(89, 161, 79), width=2)
    pts = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    if len(pts) > 1:
        draw.line([px(p) for p in pts], fill=(30, 90, 230), width=2)
    if start_xy is not None:
        sx, sy = px(start_xy)
        draw.ellipse([sx - 6, sy - 6, sx + 6, sy + 6], outline=(0, 0, 0), width=2)
        draw.text((sx + 7, sy - 7), "start", fill=(0, 0, 0), font=font)
    for i, w in enumerate(waypoints):
        cx, cy = px((w.x, w.y))
        draw.ellipse([cx - 5, cy - 5, cx + 5, cy + 5], fill=(230, 120, 20), outline=(120, 50, 0))
        if w.yaw is not None and math.isfinite(float(w.yaw)):
            draw.line([(cx, cy), (cx + 14 * math.cos(w.yaw), cy - 14 * math.sin(w.yaw))], fill=(120, 50, 0), width=2)
        draw.text((cx + 6, cy + 2), str(i + 1), fill=(0, 0, 0), font=font)
    for r in rejected:
        if r.x is None or r.y is None or not (math.isfinite(float(r.x)) and math.isfinite(float(r.y))):
            continue
        cx, cy = px((r.x, r.y))
        draw.line([(cx - 5, cy - 5), (cx + 5, cy + 5)], fill=(220, 0, 0), width=2)
        draw.line([(cx - 5, cy + 5), (cx + 5, cy - 5)], fill=(220, 0, 0), width=2)
    legend = (f"{title}  {len(waypoints)} waypoints, {len(rejected)} rejected (x); grid {grid.cell_m:.2f} m: "
              "green traversable, pale free, grey unknown, dark obstacle/wall")
    draw.text((6, H + 8), legend, fill=(0, 0, 0), font=font)
    return canvas


def write_plan_png(path: str | Path, image: Image.Image) -> Path:
    buf = io.BytesIO()
    image.save(buf, format="PNG")
    return atomic_write_bytes(path, buf.getvalue())
