"""Top-down PNG of an evaluation, like the seed paper's qualitative figure (PIL only).

Drawn in the world's x-y plane (x right, y up), metres grid: GT boxes as outlines
(black when matched, gold when not), matched predictions filled in their class colour,
unmatched predictions of the evaluation classes as red dashed outlines, predictions of
other labels as thin grey dotted outlines, and a blue line from each matched
prediction's centroid to its GT's. A legend and the headline metrics sit on the right.
Boxes are drawn unpadded (their real footprint).
"""

from __future__ import annotations

import io
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from assetmap.evaluation.metrics import EvalObject, EvalResult
from assetmap.io.atomic import atomic_write_bytes

log = logging.getLogger(__name__)

CLASS_COLOURS: dict[str, tuple[int, int, int]] = {
    "chair": (31, 119, 180),
    "table": (44, 160, 44),
    "door": (148, 103, 189),
    "storage": (140, 86, 75),
    "monitor": (23, 190, 207),
}
_FALLBACK = [(227, 119, 194), (188, 189, 34), (255, 127, 14), (127, 127, 127)]
GT_MATCHED = (0, 0, 0)
GT_UNMATCHED = (214, 160, 0)
UNMATCHED_PRED = (214, 39, 40)
IGNORED_PRED = (150, 150, 150)
MATCH_LINE = (30, 90, 255)


@dataclass
class PlotConfig:
    """Look of the top-down plot."""

    px_per_m: float = 80.0
    """Scale, pixels per metre (reduced when the scene would exceed max_px)."""
    max_px: int = 2400
    """Largest side of the map area, pixels."""
    margin_m: float = 0.6
    """Empty border around the objects, metres."""
    grid_m: float = 1.0
    """Grid spacing, metres (doubled until lines are at least 40 px apart)."""
    legend_px: int = 270
    """Width of the legend panel, pixels."""


def class_colour(label: str, classes: Sequence[str] = ()) -> tuple[int, int, int]:
    if label in CLASS_COLOURS:
        return CLASS_COLOURS[label]
    i = list(classes).index(label) if label in classes else len(label)
    return _FALLBACK[i % len(_FALLBACK)]


def _font(size: int) -> ImageFont.ImageFont:
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError):  # Pillow without FreeType
        return ImageFont.load_default()


def _footprint(obj: EvalObject) -> np.ndarray:
    """(4, 2) world x-y corners of the box's footprint, in order around it."""
    return obj.box.corners()[:4, :2]


def _dashed(draw: ImageDraw.ImageDraw, pts: list[tuple[float, float]], colour, width: int, dash: float, gap: float) -> None:
    for a, b in zip(pts, pts[1:] + pts[:1], strict=True):
        a_, b_ = np.asarray(a), np.asarray(b)
        length = float(np.linalg.norm(b_ - a_))
        if length == 0:
            continue
        u = (b_ - a_) / length
        t = 0.0
        while t < length:
            e = min(t + dash, length)
            draw.line([tuple(a_ + u * t), tuple(a_ + u * e)], fill=colour, width=width)
            t = e + gap


def plot_topdown(
    predictions: Sequence[EvalObject],
    ground_truth: Sequence[EvalObject],
    result: EvalResult,
    path: str | Path | None = None,
    title: str = "",
    config: PlotConfig | None = None,
) -> Image.Image:
    """Draw the evaluation top-down; write a PNG to ``path`` when given.

    Args:
        predictions / ground_truth: the lists given to :func:`evaluate` (same order).
        result: its result (matches refer to positions in those lists).
        path: PNG file to write (atomically), or None.
        title: text above the legend (scene, method).
    """
    config = config or PlotConfig()
    classes = list(result.config.classes)
    gts = [(j, g) for j, g in enumerate(ground_truth) if g.label in classes]
    matched_pred = {m.pred_index: m for m in result.matches}
    matched_gt = {m.gt_index for m in result.matches}

    drawn = [g for _, g in gts] + list(predictions)
    if drawn:
        xy = np.vstack([_footprint(o) for o in drawn])
        lo, hi = xy.min(0) - config.margin_m, xy.max(0) + config.margin_m
    else:
        lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    span = np.maximum(hi - lo, 1e-6)
    scale = min(config.px_per_m, config.max_px / float(span.max()))
    pad_l, pad_b, pad_t = 56, 44, 16
    map_w, map_h = int(math.ceil(span[0] * scale)), int(math.ceil(span[1] * scale))
    legend_h = (26 if title else 0) + 22 * (len(classes) + 5) + 10 + 17 * (len(classes) + 6)
    W, H = pad_l + map_w + 16 + config.legend_px, max(pad_t + map_h + pad_b, pad_t + legend_h + 10)

    def px(p: np.ndarray) -> tuple[float, float]:
        return (pad_l + (p[0] - lo[0]) * scale, pad_t + (hi[1] - p[1]) * scale)

    img = Image.new("RGBA", (W, H), (255, 255, 255, 255))
    draw = ImageDraw.Draw(img)
    small, body, head = _font(12), _font(14), _font(16)

    # Metres grid with labels.
    step = config.grid_m
    while step * scale < 40:
        step *= 2
    for k in range(int(math.floor(lo[0] / step)), int(math.ceil(hi[0] / step)) + 1):
        x = pad_l + (k * step - lo[0]) * scale
        if pad_l <= x <= pad_l + map_w:
            draw.line([(x, pad_t), (x, pad_t + map_h)], fill=(228, 228, 228), width=1)
            draw.text((x, pad_t + map_h + 4), f"{k * step:g}", fill=(90, 90, 90), font=small, anchor="mt")
    for k in range(int(math.floor(lo[1] / step)), int(math.ceil(hi[1] / step)) + 1):
        y = pad_t + (hi[1] - k * step) * scale
        if pad_t <= y <= pad_t + map_h:
            draw.line([(pad_l, y), (pad_l + map_w, y)], fill=(228, 228, 228), width=1)
            draw.text((pad_l - 6, y), f"{k * step:g}", fill=(90, 90, 90), font=small, anchor="rm")
    draw.rectangle([pad_l, pad_t, pad_l + map_w, pad_t + map_h], outline=(170, 170, 170), width=1)
    draw.text((pad_l + map_w / 2, pad_t + map_h + 22), "x (m)", fill=(60, 60, 60), font=body, anchor="mt")
    draw.text((8, pad_t + map_h / 2), "y (m)", fill=(60, 60, 60), font=body, anchor="lm")

    # Matched predictions: translucent fill in the class colour.
    overlay = Image.new("RGBA", img.size, (0, 0, 0, 0))
    odraw = ImageDraw.Draw(overlay)
    for i, p in enumerate(predictions):
        if i in matched_pred:
            c = class_colour(p.label, classes)
            odraw.polygon([px(q) for q in _footprint(p)], fill=(*c, 110), outline=(*c, 255))
    img = Image.alpha_composite(img, overlay)
    draw = ImageDraw.Draw(img)

    # Unmatched predictions: red dashed (evaluation classes) or grey dotted (other labels).
    for i, p in enumerate(predictions):
        if i in matched_pred:
            continue
        pts = [px(q) for q in _footprint(p)]
        if p.label in classes:
            _dashed(draw, pts, UNMATCHED_PRED, 2, 7, 5)
            draw.text(px(p.box.center), p.label, fill=UNMATCHED_PRED, font=small, anchor="mm")
        else:
            _dashed(draw, pts, IGNORED_PRED, 1, 2, 4)

    # GT outlines on top, then match lines and centroids.
    for j, g in gts:
        colour = GT_MATCHED if j in matched_gt else GT_UNMATCHED
        draw.polygon([px(q) for q in _footprint(g)], outline=colour, width=2)
    for m in result.matches:
        a, b = px(predictions[m.pred_index].box.center), px(ground_truth[m.gt_index].box.center)
        draw.line([a, b], fill=MATCH_LINE, width=2)
        draw.ellipse([a[0] - 3, a[1] - 3, a[0] + 3, a[1] + 3], fill=MATCH_LINE)
    for _, g in gts:
        cx, cy = px(g.box.center)
        draw.line([(cx - 4, cy - 4), (cx + 4, cy + 4)], fill=(0, 0, 0), width=1)
        draw.line([(cx - 4, cy + 4), (cx + 4, cy - 4)], fill=(0, 0, 0), width=1)

    _legend(draw, pad_l + map_w + 16, pad_t, classes, result, title, small, body, head)
    rgb = img.convert("RGB")
    if path is not None:
        buf = io.BytesIO()
        rgb.save(buf, format="PNG")
        atomic_write_bytes(path, buf.getvalue())
        log.info("wrote %s", path)
    return rgb


def _legend(draw, x0: float, y0: float, classes: list[str], result: EvalResult, title: str, small, body, head) -> None:
    y = y0
    if title:
        draw.text((x0, y), title, fill=(0, 0, 0), font=head)
        y += 26
    sw = 26

    def entry(kind: str, colour, text: str) -> None:
        nonlocal y
        box = [x0, y + 2, x0 + sw, y + 16]
        if kind == "fill":
            draw.rectangle(box, fill=tuple(int(255 - (255 - v) * 0.45) for v in colour), outline=colour)
        elif kind == "outline":
            draw.rectangle(box, outline=colour, width=2)
        elif kind == "dashed":
            _dashed(draw, [(box[0], box[1]), (box[2], box[1]), (box[2], box[3]), (box[0], box[3])], colour, 2, 5, 3)
        elif kind == "dotted":
            _dashed(draw, [(box[0], box[1]), (box[2], box[1]), (box[2], box[3]), (box[0], box[3])], colour, 1, 2, 3)
        elif kind == "line":
            draw.line([(x0, y + 9), (x0 + sw, y + 9)], fill=colour, width=2)
        draw.text((x0 + sw + 8, y + 9), text, fill=(20, 20, 20), font=body, anchor="lm")
        y += 22

    for c in classes:
        entry("fill", class_colour(c, classes), f"matched prediction: {c}")
    entry("outline", GT_MATCHED, "ground truth, matched")
    entry("outline", GT_UNMATCHED, "ground truth, not matched")
    entry("dashed", UNMATCHED_PRED, "prediction, not matched")
    entry("dotted", IGNORED_PRED, "prediction, other label")
    entry("line", MATCH_LINE, "match (centroid to centroid)")
    y += 10
    lines = [
        f"strict  osR {result.osr_strict:.3f}  osP {result.osp_strict:.3f}",
        f"        F1 {result.f1_strict:.3f}",
        f"relaxed osR {result.osr_relaxed:.3f}  osP {result.osp_relaxed:.3f}",
        f"        F1 {result.f1_relaxed:.3f}",
        f"mIOU {result.miou:.3f}   Objs {result.objs_str}",
    ]
    for c in classes:
        m = result.per_class[c]
        star = "*" if m.padded else ""
        lines.append(f"{c}{star}: sAcc {m.sacc:.2f} rAcc {m.racc:.2f} #obj {m.obj}")
    if any(m.padded for m in result.per_class.values()):
        lines.append(f"* boxes padded {result.config.door_padding_m:g} m for the tests")
    for text in lines:
        draw.text((x0, y), text, fill=(20, 20, 20), font=small)
        y += 17
