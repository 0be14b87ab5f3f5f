"""Quick-look images of a synthetic sequence: a top-down plan and a strip of frames."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from assetmap.synth.scenes import Scene

CATEGORY_COLORS: dict[str, tuple[int, int, int]] = {
    "chair": (231, 76, 60),
    "table": (52, 152, 219),
    "door": (46, 204, 113),
    "storage": (155, 89, 182),
    "monitor": (241, 196, 15),
    "other": (149, 165, 166),
    "clutter": (160, 160, 160),
}


def _font(size: int) -> ImageFont.ImageFont:
    try:
        return ImageFont.truetype("DejaVuSans.ttf", size)
    except OSError:
        return ImageFont.load_default()


def topdown_png(
    scene: Scene,
    positions_xy: np.ndarray | None = None,
    max_px: int = 1600,
    labels: bool = True,
) -> Image.Image:
    """Plan view: walls, openings, GT boxes coloured by category with labels, the trajectory.

    Args:
        scene: the scene.
        positions_xy: (N, 2) camera positions of the trajectory, world metres.
        max_px: size of the longer image side.
        labels: write each object's id and fine label.
    """
    minx, miny, maxx, maxy = scene.floorplan.buffer(0.8).bounds
    scale = max_px / max(maxx - minx, maxy - miny)
    W, H = int((maxx - minx) * scale) + 1, int((maxy - miny) * scale) + 1
    img = Image.new("RGB", (W, H), (250, 250, 248))
    draw = ImageDraw.Draw(img, "RGBA")

    def px(xy: np.ndarray) -> list[tuple[float, float]]:
        xy = np.atleast_2d(xy)
        return [((x - minx) * scale, (maxy - y) * scale) for x, y in xy]

    walls = scene.floorplan.buffer(0.14, join_style="mitre").difference(scene.floorplan)
    for g in getattr(walls, "geoms", [walls]):
        draw.polygon(px(np.asarray(g.exterior.coords)), fill=(60, 60, 66))
        for hole in g.interiors:
            draw.polygon(px(np.asarray(hole.coords)), fill=(236, 236, 232))
    # Grid every metre.
    for x in np.arange(np.ceil(minx), maxx):
        draw.line(px(np.array([[x, miny], [x, maxy]])), fill=(0, 0, 0, 18))
    for y in np.arange(np.ceil(miny), maxy):
        draw.line(px(np.array([[minx, y], [maxx, y]])), fill=(0, 0, 0, 18))
    for op in scene.openings:
        along = np.array([op.normal[1], -op.normal[0]])
        a, b = op.center - along * op.width / 2, op.center + along * op.width / 2
        col = (120, 190, 230) if op.kind == "window" else (236, 236, 232)
        draw.line(px(np.array([a, b]) - op.normal * 0.07), fill=col, width=max(3, int(0.12 * scale)))
    font = _font(max(10, int(0.16 * scale)))
    for o in scene.objects:
        col = CATEGORY_COLORS.get(o.category, (120, 120, 120))
        poly = px(o.box.corners()[:4, :2])
        draw.polygon(poly, fill=(*col, 90), outline=(*col, 255))
        # Front (+x) marker.
        c = o.box.center[:2]
        f = c + o.box.R_world_box[:2, 0] * o.box.size[0] / 2
        draw.line(px(np.array([c, f])), fill=(*col, 255), width=2)
    if positions_xy is not None and len(positions_xy) > 1:
        draw.line(px(np.asarray(positions_xy)), fill=(30, 30, 30, 200), width=2)
        start = px(np.asarray(positions_xy)[0])[0]
        draw.ellipse([start[0] - 6, start[1] - 6, start[0] + 6, start[1] + 6], fill=(20, 160, 20))
    if labels:
        for o in scene.objects:
            if o.category == "clutter":
                continue
            x, y = px(o.box.center[:2])[0]
            text = f"{o.id} {o.label}" + ("*" if o.is_variant_of else "")
            draw.text((x, y), text, fill=(20, 20, 20), font=font, anchor="mm", stroke_width=2, stroke_fill=(255, 255, 255))
    # Legend.
    y = 8
    for cat, col in CATEGORY_COLORS.items():
        draw.rectangle([8, y, 26, y + 14], fill=col)
        draw.text((32, y), cat, fill=(20, 20, 20), font=_font(14))
        y += 20
    draw.text((8, y + 4), f"{scene.name} seed {scene.seed}  (* = unseen variant)", fill=(20, 20, 20), font=_font(14))
    return img


def colorize_depth(depth_m: np.ndarray, max_m: float = 6.0) -> np.ndarray:
    """(H, W, 3) uint8 turbo-like colouring of depth; invalid pixels black."""
    t = np.clip(depth_m / max_m, 0.0, 1.0)
    # Piecewise-linear approximation of a perceptual colour ramp (near = warm, far = blue).
    stops = np.array([[0.0, 180, 20, 40], [0.2, 240, 120, 30], [0.4, 240, 220, 60],
                      [0.6, 80, 200, 120], [0.8, 40, 120, 220], [1.0, 30, 30, 120]])
    rgb = np.stack([np.interp(t, stops[:, 0], stops[:, k]) for k in (1, 2, 3)], axis=-1)
    rgb[depth_m <= 0] = 0
    return rgb.astype(np.uint8)


def colorize_instances(instances: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 with a stable pseudo-random colour per instance id; 0 dark grey."""
    ids = instances.astype(np.int64)
    r = (ids * 97 + 31) % 200 + 55
    g = (ids * 57 + 101) % 200 + 55
    b = (ids * 151 + 7) % 200 + 55
    out = np.stack([r, g, b], axis=-1).astype(np.uint8)
    out[ids == 0] = 40
    return out


def frames_strip(samples: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], width_px: int = 320) -> Image.Image:
    """A grid: one row per sample frame, columns RGB | depth | instances.

    Args:
        samples: (rgb (H, W, 3) uint8, depth_m (H, W), instances (H, W)) per row.
        width_px: width of each tile.
    """
    tiles = []
    for rgb, depth, inst in samples:
        row = [rgb, colorize_depth(depth), colorize_instances(inst)]
        row = [np.asarray(Image.fromarray(t).resize((width_px, int(width_px * t.shape[0] / t.shape[1])))) for t in row]
        tiles.append(np.concatenate(row, axis=1))
    grid = np.concatenate(tiles, axis=0) if tiles else np.zeros((10, 10, 3), np.uint8)
    return Image.fromarray(grid)
