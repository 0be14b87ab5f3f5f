"""Procedural furniture generators: determinism, dimensions, conventions, variants."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from assetmap.assets.procedural import (
    CLUTTER_KINDS,
    FAMILIES,
    generate,
    generate_clutter,
    glass_mask,
    library_specs,
    sample_variant,
)


@pytest.fixture(scope="module")
def assets():
    return {aid: generate(fam, p) for aid, fam, p in library_specs(0)}


def test_library_counts_match_paper_database():
    counts = Counter(FAMILIES[f].category for _, f, _ in library_specs(0))
    assert counts["chair"] >= 27
    assert counts["table"] >= 24
    assert counts["door"] + counts["monitor"] + counts["other"] >= 7
    assert counts["storage"] >= 5
    labels = {FAMILIES[f].label for _, f, _ in library_specs(0)}
    for needed in ("office chair", "barstool", "stool", "couch", "bench", "round table", "high-top table",
                   "desk", "door", "phone booth", "monitor", "power outlet", "drawer unit", "bookshelf"):
        assert needed in labels


def test_specs_deterministic_and_seed_dependent():
    a, b, c = library_specs(0), library_specs(0), library_specs(1)
    assert a == b
    assert [s[0] for s in a] == [s[0] for s in c]
    assert a != c


def test_generate_is_pure(assets):
    aid, fam, p = library_specs(0)[0]
    again = generate(fam, p)
    np.testing.assert_array_equal(again.mesh.vertices, assets[aid].mesh.vertices)
    np.testing.assert_array_equal(again.mesh.visual.face_colors, assets[aid].mesh.visual.face_colors)


def test_conventions_origin_and_colours(assets):
    for aid, a in assets.items():
        lo, hi = a.mesh.bounds
        assert abs(lo[2]) < 1e-9, aid
        np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-9, err_msg=aid)
        fc = a.mesh.visual.face_colors
        assert fc.shape == (len(a.mesh.faces), 4) and fc.dtype == np.uint8
        assert len(np.unique(fc[:, :3], axis=0)) >= 2, aid  # several parts, several colours
        assert a.params["symmetry"] in ("none", "2", "4", "inf")
        assert a.params["family"] == a.family


def _top_height(mesh, z_max=None, z_min=0.1):
    """Height of the biggest horizontal upward-facing area (seat or table top)."""
    n = mesh.face_normals
    up = n[:, 2] > 0.99
    z = mesh.triangles_center[up, 2]
    area = mesh.area_faces[up]
    keep = (z > z_min) & (z < (z_max if z_max is not None else np.inf))
    area, z = area[keep], z[keep]
    bins = np.round(z, 2)
    vals, inv = np.unique(bins, return_inverse=True)
    return float(vals[np.argmax(np.bincount(inv, weights=area))])


def test_plausible_dimensions(assets):
    for aid, a in assets.items():
        ext = a.mesh.extents
        if a.category == "chair":
            assert 0.35 <= max(ext[0], ext[1]) <= 2.4, (aid, ext)
            assert 0.4 <= ext[2] <= 1.3, (aid, ext)
        if a.category == "table":
            h = _top_height(a.mesh)
            expect = (1.0, 1.1) if a.family == "high_top" else (0.35, 0.62) if a.family in (
                "coffee_table", "side_table") else (0.72, 0.76)
            assert expect[0] <= h <= expect[1], (aid, h)
        if a.family == "door":
            assert 2.0 <= ext[2] <= 2.25 and 0.85 <= ext[1] <= 1.2 and ext[0] < 0.25, (aid, ext)
    for aid in ("office_chair_00", "stacking_chair_00", "stool_00"):
        assert 0.42 <= _top_height(assets[aid].mesh, z_max=0.6) <= 0.52, aid
    assert 0.7 <= _top_height(assets["barstool_00"].mesh) <= 0.82


def test_chair_front_faces_plus_x(assets):
    # The backrest is behind the seat: the surface above arm height lies at -x.
    for aid in ("office_chair_00", "stacking_chair_01", "lounge_chair_00", "sofa_00"):
        m = assets[aid].mesh
        c = m.triangles_center
        high = c[:, 2] > 0.68
        x_mean = np.average(c[high, 0], weights=m.area_faces[high])
        assert x_mean < -0.1, (aid, x_mean)


def test_glass_marked_on_glass_doors(assets):
    door = assets["door_00"]
    assert door.params["glass"] and door.glass.sum() > 0
    assert not assets["door_01"].params["glass"] and assets["door_01"].glass.sum() == 0
    np.testing.assert_array_equal(door.glass, door.mesh.metadata["glass"])
    # The glass faces are the pane: a thin vertical part in the leaf plane.
    gv = door.mesh.vertices[np.unique(door.mesh.faces[door.glass])]
    assert np.ptp(gv[:, 0]) < 0.02 and np.ptp(gv[:, 2]) > 0.4
    assert assets["phone_booth_00"].glass.sum() > 0
    with pytest.raises(ValueError, match="outside"):
        glass_mask({"glass_faces": [[0, 10]]}, 5)


def test_variant_is_close_but_different():
    aid, fam, p = library_specs(0)[0]
    rng = np.random.default_rng(3)
    v = sample_variant(fam, p, rng, strength=0.15)
    base, var = generate(fam, p), generate(fam, v)
    assert v != p and v["has_arms"] == p["has_arms"]
    rel = np.abs(var.mesh.extents / base.mesh.extents - 1)
    assert rel.max() < 0.35 and rel.max() > 0.001
    assert sample_variant(fam, p, np.random.default_rng(3)) == v


def test_clutter_and_errors():
    for kind in CLUTTER_KINDS:
        a = generate_clutter(kind, np.random.default_rng(0))
        assert a.category == "clutter" and a.mesh.bounds[0, 2] == pytest.approx(0.0)
    with pytest.raises(ValueError, match="unknown asset family"):
        generate("spaceship", {})
    with pytest.raises(ValueError, match="seat_height"):
        generate("office_chair", {"seat_height": float("nan")})
    with pytest.raises(ValueError, match="clutter kind"):
        generate_clutter("piano", np.random.default_rng(0))


def test_parts_are_closed_and_outward(assets):
    # "Watertight enough": every part is a closed surface with outward normals.
    for aid in ("office_chair_00", "sofa_01", "door_00", "bookshelf_00", "high_top_00", "phone_booth_00"):
        parts = assets[aid].mesh.split(only_watertight=False)
        assert len(parts) >= 3, aid
        for part in parts:
            assert part.is_watertight and part.volume > 0, aid


def test_door_frame_protrudes_from_wall(assets):
    p = assets["door_01"].params
    ext = assets["door_01"].mesh.extents
    # x extent: the wall (frame depth) plus a casing on each face, or the lever handles if longer.
    wall_and_casings = p["frame_depth"] + 2 * p["casing_thickness"]
    handles = p["leaf_thickness"] + 2 * (0.05 + 0.01)
    assert ext[0] == pytest.approx(max(wall_and_casings, handles), abs=1e-4)
    assert p["leaf_thickness"] < p["frame_depth"]
    assert 2.0 <= p["leaf_height"] <= 2.1 and 0.85 <= p["leaf_width"] <= 0.95


def test_every_family_defaults_and_variants_valid():
    rng = np.random.default_rng(7)
    for name, fam in FAMILIES.items():
        base = generate(name, {})  # all defaults
        assert base.category == fam.category and len(base.mesh.faces) > 0
        for _ in range(3):
            v = sample_variant(name, fam.sample_params(rng), rng, strength=0.5)
            a = generate(name, v)
            assert np.all(a.mesh.extents > 0) and abs(a.mesh.bounds[0, 2]) < 1e-9, name
            assert np.isfinite(a.mesh.vertices).all()
    with pytest.raises(ValueError, match="strength"):
        sample_variant("desk", {}, rng, strength=0.9)
