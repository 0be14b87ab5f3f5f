"""Contact sheet: every asset of a library rendered in a grid with its id and label."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np

from assetmap.assets.library import AssetLibrary
from assetmap.assets.render import render_view

log = logging.getLogger(__name__)


def contact_sheet(
    library: AssetLibrary,
    out_png: str | Path,
    columns: int = 10,
    cell_px: int = 200,
    azimuth_deg: float = -35.0,
    elevation_deg: float = 25.0,
    progress: Callable[[int, int, str], None] | None = None,
) -> Path:
    """Render each asset from a 3/4 front view and write a grid PNG (atomically).

    Each cell shows the render, the asset id, and ``label  W x D x H`` (metres; extents
    along x, y, z). Returns the PNG path.
    """
    from PIL import Image, ImageDraw, ImageFont

    from assetmap.io.atomic import atomic_write_bytes

    assets = list(library)
    if not assets:
        raise ValueError(f"{library.root}: library is empty, nothing to draw")
    columns = max(1, min(int(columns), len(assets)))
    rows = (len(assets) + columns - 1) // columns
    text_h = 34
    sheet = Image.new("RGB", (columns * cell_px, rows * (cell_px + text_h)), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    try:
        font = ImageFont.load_default(size=12)
    except TypeError:  # Pillow < 10.1
        font = ImageFont.load_default()
    for i, asset in enumerate(assets):
        r, c = divmod(i, columns)
        x0, y0 = c * cell_px, r * (cell_px + text_h)
        try:
            view = render_view(library.mesh(asset.asset_id), cell_px, cell_px, azimuth_deg, elevation_deg)
            sheet.paste(Image.fromarray(view.rgb), (x0, y0))
        except ValueError as e:
            log.warning("%s: cannot render %s: %s", library.root, asset.asset_id, e)
            draw.text((x0 + 8, y0 + cell_px // 2), "unreadable", fill=(200, 0, 0), font=font)
        ext = np.asarray(asset.extents)
        size = f"  {ext[0]:.2f}x{ext[1]:.2f}x{ext[2]:.2f}"
        width = cell_px - 8
        draw.text((x0 + 4, y0 + cell_px + 2), _fit(draw, asset.asset_id, font, width), fill=(0, 0, 0), font=font)
        label = _fit(draw, asset.label, font, width - draw.textlength(size, font=font))
        draw.text((x0 + 4, y0 + cell_px + 17), label + size, fill=(90, 90, 90), font=font)
        draw.rectangle([x0, y0, x0 + cell_px - 1, y0 + cell_px + text_h - 1], outline=(225, 225, 225))
        if progress is not None:
            progress(i + 1, len(assets), asset.asset_id)
    import io

    buf = io.BytesIO()
    sheet.save(buf, format="PNG")
    out = atomic_write_bytes(out_png, buf.getvalue())
    log.info("wrote contact sheet of %d assets to %s", len(assets), out)
    return out


def _fit(draw, text: str, font, width: float) -> str:
    """``text`` cut (with an ellipsis) to at most ``width`` pixels."""
    if draw.textlength(text, font=font) <= width:
        return text
    while text and draw.textlength(text + "...", font=font) > width:
        text = text[:-1]
    return text + "..."
