"""Asset views and the contact sheet."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from PIL import Image

from assetmap.assets.library import AssetLibrary
from assetmap.assets.procedural import generate, library_specs
from assetmap.assets.render import render_view
from assetmap.assets.sheet import contact_sheet


def _spec(asset_id):
    return next((f, p) for a, f, p in library_specs(0) if a == asset_id)


def test_render_view_orientation_and_depth():
    # A red box at z in [0, 1] with a small green box on top: green must be in the upper rows.
    base = trimesh.creation.box([0.5, 0.5, 1.0], trimesh.transformations.translation_matrix([0, 0, 0.5]))
    top = trimesh.creation.box([0.2, 0.2, 0.2], trimesh.transformations.translation_matrix([0, 0, 1.1]))
    m = trimesh.util.concatenate([base, top])
    fc = np.tile([200, 0, 0, 255], (len(m.faces), 1))
    fc[len(base.faces):] = [0, 200, 0, 255]
    m.visual.face_colors = fc
    v = render_view(m, 64, 64, azimuth_deg=0, elevation_deg=0)
    green = (v.rgb[..., 1] > 100) & (v.rgb[..., 0] < 80)
    red = (v.rgb[..., 0] > 100) & (v.rgb[..., 1] < 80)
    assert green.any() and red.any()
    assert np.nonzero(green)[0].mean() < np.nonzero(red)[0].mean()
    # Front face (x = 0.25) seen from +x: depth = eye distance - 0.25.
    centre = v.depth_m[32, 32]
    assert centre == pytest.approx(v.eye[0] - 0.25, abs=0.01)
    assert (v.face_id[v.depth_m == 0] == -1).all()


def test_glass_is_see_through_in_views():
    fam, p = _spec("phone_booth_00")
    booth = generate(fam, p).mesh
    v = render_view(booth, 96, 96, azimuth_deg=0, elevation_deg=10)
    glass = booth.metadata["glass"]
    hit_glass = (v.face_id >= 0) & glass[np.maximum(v.face_id, 0)]
    assert hit_glass.mean() > 0.2
    # Pixels on glass are a blend (bluish tint over the interior), not the flat glass colour.
    assert len(np.unique(v.rgb[hit_glass].reshape(-1, 3), axis=0)) > 3


def test_contact_sheet(tmp_path):
    lib = AssetLibrary.create(tmp_path / "lib")
    for aid in ("office_chair_00", "round_table_00", "door_00"):
        fam, p = _spec(aid)
        a = generate(fam, p)
        lib.add_mesh(aid, a.mesh, a.category, a.label, a.params, source="procedural")
    out = contact_sheet(AssetLibrary.load(lib.root), tmp_path / "sheet.png", columns=2, cell_px=96)
    im = np.asarray(Image.open(out))
    assert im.shape == (2 * (96 + 34), 2 * 96, 3)
    cells = [im[:96, :96], im[:96, 96:], im[130:226, :96]]
    for cell in cells:
        assert (cell.reshape(-1, 3) != 255).any(axis=1).mean() > 0.05  # something drawn
    assert (im[130:226, 96:] == 255).all()  # the fourth cell is empty
    with pytest.raises(ValueError, match="empty"):
        contact_sheet(AssetLibrary.create(tmp_path / "empty"), tmp_path / "x.png")
