"""A quick top-down PNG of a map: each object's footprint coloured by category, with
its id and label, the walls the mapper found, and a metre grid."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from assetmap.io.atomic import atomic_write_bytes
from assetmap.types import SceneMap

CATEGORY_COLOURS = {
    "chair": (52, 120, 246), "table": (242, 142, 43), "door": (89, 161, 79), "storage": (176, 122, 161),
    "monitor": (118, 183, 178), "other": (150, 150, 150),
}


def write_map_topdown(scene: SceneMap, path: str | Path, px_per_m: float = 60.0, max_px: int = 2400) -> Path:
    """Draw ``scene`` from above and write it as a PNG."""
    footprints = [o.box.corners()[:4, :2] for o in scene.objects]
    walls = scene.metadata.get("walls", [])
    wall_segments = []
    for w in walls:
        n = np.asarray(w["normal"], float)[:2]
        t = np.array([-n[1], n[0]])
        a, b = w["u_range"]
        wall_segments.append(np.array([n * w["offset"] + t * a, n * w["offset"] + t * b]))
    pts = np.vstack(footprints + wall_segments) if footprints or wall_segments else np.array([[-1.0, -1], [1, 1]])
    lo, hi = pts.min(0) - 0.5, pts.max(0) + 0.5
    scale = min(px_per_m, max_px / float(np.max(hi - lo)))
    W, H = int((hi[0] - lo[0]) * scale) + 1, int((hi[1] - lo[1]) * scale) + 1
    img = Image.new("RGB", (W, H + 24), "white")
    draw = ImageDraw.Draw(img)
    font = ImageFont.load_default()

    def px(p) -> tuple[float, float]:
        return ((p[0] - lo[0]) * scale, (hi[1] - p[1]) * scale)

    for x in np.arange(np.ceil(lo[0]), hi[0], 1.0):
        draw.line([px((x, lo[1])), px((x, hi[1]))], fill=(235, 235, 235))
    for y in np.arange(np.ceil(lo[1]), hi[1], 1.0):
        draw.line([px((lo[0], y)), px((hi[0], y))], fill=(235, 235, 235))
    for seg in wall_segments:
        draw.line([px(seg[0]), px(seg[1])], fill=(60, 60, 60), width=4)
    for obj, fp in zip(scene.objects, footprints, strict=True):
        colour = CATEGORY_COLOURS.get(obj.category, CATEGORY_COLOURS["other"])
        poly = [px(p) for p in fp]
        draw.polygon(poly, fill=tuple(int(c * 0.35 + 255 * 0.65) for c in colour), outline=colour, width=2)
        # Front (+x of the object) as a short tick from the centre.
        c = obj.box.center[:2]
        front = c + obj.T_world_object[:2, 0] * min(obj.box.size[:2]) * 0.5
        draw.line([px(c), px(front)], fill=colour, width=2)
        draw.text(px(c), f"{obj.object_id} {obj.label}", fill=(20, 20, 20), font=font)
    counts = {}
    for o in scene.objects:
        counts[o.category] = counts.get(o.category, 0) + 1
    legend = "  ".join(f"{k}: {v}" for k, v in sorted(counts.items())) or "no objects"
    draw.text((6, H + 6), f"{len(scene.objects)} objects ({legend}); grid 1 m", fill=(0, 0, 0), font=font)
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return atomic_write_bytes(path, buf.getvalue())
