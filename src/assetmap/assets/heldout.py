"""Procedural furniture held out of the mapping library, for the "unseen" benchmark split.

Two kinds of family, none of them used by :func:`assetmap.assets.library.build_library`:

* **New shapes** the library has no family for: a cantilever chair, a wooden dining
  chair with a slatted back, a tub armchair, an L-shaped sectional couch, a trestle
  table, a pedestal table on a cross base, a desk on sled legs, an open cube shelf, a
  wardrobe, a locker bank, a panelled door and a double door.
* **Out-of-range sizes** of library families (:data:`RANGE_FAMILIES`): the library's
  generator with at least one parameter outside the library's range widened by the
  largest default variant change (:data:`VARIANT_ENVELOPE`, 15 %), or a discrete choice
  the library never makes (a four-seat couch). No such asset can be a library asset or
  an unseen variant of one (``sample_variant`` stays inside that envelope).

Conventions are the library's (:mod:`assetmap.assets.procedural`): z up, metres, origin
at the footprint centre on the floor, the front facing +x, per-face colours, glass
marked in ``params["glass_faces"]``. ``generate_heldout(family, params)`` is a pure
function of its inputs; ``sample_heldout(family, rng)`` draws the parameters.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Any

import numpy as np
import trimesh

from assetmap.assets import procedural
from assetmap.assets.procedural import (
    DARK,
    FABRIC,
    GLASS,
    LAMINATE,
    METAL,
    PLASTIC,
    WOOD,
    Family,
    ProceduralAsset,
    _Parts,
    _translate,
)

log = logging.getLogger(__name__)

RGB = tuple[int, int, int]

#: Relative parameter change a library variant can reach (``SceneConfig.variant_strength``).
VARIANT_ENVELOPE = 0.15

# Palettes of the held-out families (the library has no painted or rattan finishes).
PAINT: tuple[RGB, ...] = ((245, 245, 240), (200, 205, 210), (60, 80, 110), (70, 100, 85), (150, 60, 55),
                          (40, 42, 48), (225, 215, 190))
RATTAN: tuple[RGB, ...] = ((196, 160, 110), (170, 130, 85), (120, 90, 60))
CHROME: tuple[RGB, ...] = ((205, 208, 214), (170, 172, 178), (35, 35, 38))
LOCKER: tuple[RGB, ...] = ((150, 156, 160), (70, 95, 120), (95, 120, 100), (190, 150, 60), (200, 200, 198))


def _rot_z(a: float) -> np.ndarray:
    return trimesh.transformations.rotation_matrix(a, [0.0, 0.0, 1.0])


def _beam(b: _Parts, p0: Any, p1: Any, width: float, depth: float, color: Any) -> None:
    """A square-section beam from ``p0`` to ``p1`` (its section ``width`` x ``depth``)."""
    p0, p1 = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    d = p1 - p0
    length = float(np.linalg.norm(d))
    T = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], d / length)
    T[:3, 3] = (p0 + p1) / 2.0
    b.add(trimesh.creation.box(extents=[width, depth, length], transform=T), color)


def _polyline(b: _Parts, points: list[Any], radius: float, color: Any) -> None:
    """A bent tube through ``points`` (rods, with balls at the bends)."""
    for p0, p1 in zip(points[:-1], points[1:], strict=True):
        b.rod(radius, p0, p1, color, sections=12)
    for p in points[1:-1]:
        b.sphere(radius, p, color, subdivisions=1)


# --- chairs -------------------------------------------------------------------------


def _cantilever_chair(p: dict[str, Any], b: _Parts) -> None:
    """A tubular steel chair with no rear legs: the frame runs along the floor, up at the front."""
    hs, w, d, r = p["seat_height"], p["seat_width"], p["seat_depth"], p["tube_radius"]
    frame, seat = p["color_frame"], p["color_seat"]
    bh = p["back_height"]
    xf, xb = d / 2 + 0.02, -d / 2 + 0.04
    for y in (-(w / 2 - 0.02), w / 2 - 0.02):
        _polyline(b, [
            [xb + 0.02, y, r], [xf, y, r], [xf + 0.015, y, 0.14], [xf - 0.01, y, hs - 0.1],
            [xf - 0.07, y, hs - 0.045], [xb, y, hs - 0.05], [xb - 0.05, y, hs + bh],
        ], r, frame)
    b.rod(r, [xb + 0.02, -(w / 2 - 0.02), r], [xb + 0.02, w / 2 - 0.02, r], frame)
    b.rbox([d, w, 0.05], [0, 0, hs - 0.02], seat, radius=0.015)
    panel = bh * (0.95 if p["back_style"] == "full" else 0.5)
    zc = hs + bh - panel / 2 - 0.02
    xc = xb - 0.05 * (zc - hs + 0.05) / (bh + 0.05)
    tilt = np.arctan2(0.05, bh + 0.05)
    b.rbox([0.03, w - 0.01, panel], [0, 0, 0], seat, radius=0.012, T=_translate([xc, 0, zc]) @ procedural._rot_y(-tilt))


def _slat_back_chair(p: dict[str, Any], b: _Parts) -> None:
    """A wooden dining chair: four square legs, the rear ones rising into a slatted back."""
    hs, w, d, lt = p["seat_height"], p["seat_width"], p["seat_depth"], p["leg_size"]
    wood, seat = p["color_wood"], p["color_seat"]
    bh, t = p["back_height"], 0.03
    xs, ys = d / 2 - lt / 2, w / 2 - lt / 2
    for y in (-ys, ys):
        b.box([lt, lt, hs - t], [xs, y, (hs - t) / 2], wood)
        b.box([lt, lt, hs + bh], [-xs, y, (hs + bh) / 2], wood)
        b.box([d - 2 * lt, 0.02, 0.03], [0, y, 0.16], wood)  # side stretchers
    b.box([0.02, w - 2 * lt, 0.03], [0, 0, 0.2], wood)  # middle stretcher
    # Apron under the seat, then the seat.
    for y in (-ys, ys):
        b.box([d - 2 * lt, 0.02, 0.07], [0, y, hs - t - 0.035], wood)
    for x in (-xs, xs):
        b.box([0.02, w - 2 * lt, 0.07], [x, 0, hs - t - 0.035], wood)
    b.box([d + 0.01, w + 0.01, t], [0.005, 0, hs - t / 2], seat)
    # Back: a top rail, a low rail and slats between them.
    top, low = hs + bh - 0.04, hs + 0.12
    b.box([0.025, w - 2 * lt, 0.07], [-xs, 0, top], wood)
    b.box([0.025, w - 2 * lt, 0.04], [-xs, 0, low], wood)
    n = int(p["n_slats"])
    inner = w - 2 * lt
    if p["slat_style"] == "vertical":
        sw = min(0.05, inner / (2 * n))
        for y in np.linspace(-inner / 2 + inner / (2 * n), inner / 2 - inner / (2 * n), n):
            b.box([0.015, sw, top - low - 0.05], [-xs, y, (top + low) / 2 - 0.005], wood)
    else:
        for z in np.linspace(low + 0.08, top - 0.08, n):
            b.box([0.015, inner, 0.035], [-xs, 0, z], wood)


def _tub_armchair(p: dict[str, Any], b: _Parts) -> None:
    """A round tub chair: a shell wrapping the seat, high at the back, lower at the arms."""
    R, hs, lh, th = p["radius"], p["seat_height"], p["leg_height"], p["shell_thickness"]
    body, cush, legs = p["color_body"], p["color_cushion"], p["color_legs"]
    if p["base"] == "legs":
        for k in range(4):
            a = np.pi / 4 + k * np.pi / 2
            b.cyl(0.018, 0.0, lh + 0.02, legs, xy=(0.72 * R * np.cos(a), 0.72 * R * np.sin(a)), sections=10)
    else:
        b.cyl(0.24, 0.0, 0.02, legs, sections=32)
        b.cyl(0.03, 0.02, lh + 0.02, legs)
    z0 = lh
    b.cyl(R * 0.97, z0, hs - 0.12, body, sections=32)
    b.cyl(R - th - 0.005, hs - 0.12, hs, cush, sections=32)
    open_half = np.deg2rad(p["opening_deg"]) / 2
    n = 18
    angles = np.linspace(open_half, 2 * np.pi - open_half, n)
    seg = 2 * np.pi * (R - th / 2) * (angles[1] - angles[0]) / (2 * np.pi) * 1.15
    for a in angles:
        blend = (1 - np.cos(a)) / 2  # 0 at the front opening, 1 at the back
        top = p["arm_height"] + (p["back_top"] - p["arm_height"]) * blend
        T = _rot_z(a) @ _translate([R - th / 2, 0.0, 0.0])
        b.rbox([th, seg, top - z0], [0, 0, 0], body, radius=0.02, T=_translate([0, 0, (top + z0) / 2]) @ T)


def _sectional_sofa(p: dict[str, Any], b: _Parts) -> None:
    """An L-shaped corner couch: a run of seats and a chaise reaching forward at one end."""
    n = int(p["n_seats"])
    sw, dd, hs, lh = p["seat_width"], p["depth"], p["seat_height"], p["leg_height"]
    cw, cl, back_t, aw = p["chaise_width"], p["chaise_length"], 0.2, p["arm_width"]
    body, cush, legs = p["color_body"], p["color_cushion"], p["color_legs"]
    s = 1.0 if p["chaise_side"] == "left" else -1.0
    L = n * sw + cw + aw
    y_lo, y_hi = -L / 2, L / 2
    # Seat modules along y from the armed end; the chaise module at the other end (side s).
    y_arm = -s * L / 2
    mods = [y_arm + s * (aw + sw * (i + 0.5)) for i in range(n)]
    y_ch = s * (L / 2 - cw / 2)
    base_top = hs - 0.14
    b.box([dd, L, base_top - lh], [0, 0, (lh + base_top) / 2], body)
    x_ch1 = -dd / 2 + cl
    b.box([cl - dd, cw, base_top - lh], [(dd / 2 + x_ch1) / 2, y_ch, (lh + base_top) / 2], body)
    b.rbox([back_t, L, p["back_top"] - lh], [-dd / 2 + back_t / 2, 0, (lh + p["back_top"]) / 2], body, radius=0.03)
    b.rbox([dd, aw, p["arm_height"] - lh], [0, y_arm + s * aw / 2, (lh + p["arm_height"]) / 2], body, radius=0.03)
    for y in mods:
        b.rbox([dd - back_t - 0.02, sw - 0.01, 0.14], [back_t / 2, y, hs - 0.07], cush, radius=0.035)
    b.rbox([cl - back_t - 0.02, cw - 0.01, 0.14], [-dd / 2 + back_t + (cl - back_t) / 2, y_ch, hs - 0.07], cush,
           radius=0.035)
    for y in [*mods, y_ch]:
        width = cw if y == y_ch else sw
        b.rbox([0.15, width - 0.03, p["back_top"] - hs - 0.04], [-dd / 2 + back_t + 0.075, y, (hs + p["back_top"] - 0.04) / 2],
               cush, radius=0.04)
    for x, y in ((-dd / 2 + 0.05, y_lo + 0.05), (-dd / 2 + 0.05, y_hi - 0.05), (dd / 2 - 0.05, y_arm + s * 0.05),
                 (x_ch1 - 0.05, y_ch - cw / 2 + 0.05), (x_ch1 - 0.05, y_ch + cw / 2 - 0.05)):
        b.cyl(0.015, 0.0, lh + 0.01, legs, xy=(x, y), sections=10)


# --- tables -------------------------------------------------------------------------


def _trestle_table(p: dict[str, Any], b: _Parts) -> None:
    """A long table on two trestles (A- or X-frames across its width) tied by a stretcher."""
    L, W, h, t, lw = p["length"], p["width"], p["height"], p["top_thickness"], p["leg_size"]
    top, wood = p["color_top"], p["color_frame"]
    b.box([W, L, t], [0, 0, h - t / 2], top)
    ye = L / 2 - p["end_inset"]
    under = h - t - 0.06
    for y in (-ye, ye):
        b.box([W * 0.85, lw, 0.06], [0, y, h - t - 0.03], wood)  # cleat under the top
        if p["style"] == "A":
            b.box([W * 0.8, lw * 1.4, 0.05], [0, y, 0.025], wood)  # foot
            for sx in (-1, 1):
                _beam(b, [sx * (W * 0.38), y, 0.05], [sx * 0.08, y, under], lw, lw, wood)
        else:
            for sx in (-1, 1):
                _beam(b, [sx * (W / 2 - 0.07), y, lw / 2], [-sx * (W / 2 - 0.07), y, under], lw, lw, wood)
    b.box([lw, 2 * ye, 0.05], [0, 0, 0.38 if p["style"] == "A" else under - 0.02], wood)


def _cross_base_table(p: dict[str, Any], b: _Parts) -> None:
    """A pedestal table (round or square top) on a column standing on a cross of four feet."""
    s, h, t = p["top_size"], p["height"], p["top_thickness"]
    top, frame = p["color_top"], p["color_frame"]
    if p["shape"] == "round":
        b.cyl(s / 2, h - t, h, top, sections=48)
    else:
        b.box([s, s, t], [0, 0, h - t / 2], top)
    b.box([0.28, 0.28, 0.02], [0, 0, h - t - 0.01], frame)
    b.cyl(p["column_radius"], 0.04, h - t - 0.02, frame)
    span = p["foot_span"] / 2
    for k in range(4):
        a = np.pi / 4 + k * np.pi / 2
        b.box([span, 0.06, 0.045], [0, 0, 0], frame, T=_rot_z(a) @ _translate([span / 2, 0.0, 0.0225 + 0.008]))
        b.cyl(0.02, 0.0, 0.008, DARK, xy=(0.95 * span * np.cos(a), 0.95 * span * np.sin(a)), sections=10)


def _sled_desk(p: dict[str, Any], b: _Parts) -> None:
    """A desk whose top rests on two closed sled frames (square tube), with a tray or panel."""
    w, d, h, t, tube = p["width"], p["depth"], p["height"], p["top_thickness"], p["tube"]
    frame = p["color_frame"]
    b.box([d, w, t], [0, 0, h - t / 2], p["color_top"])
    for y in (-(w / 2 - 0.06), w / 2 - 0.06):
        b.box([d - 0.06, tube, tube], [0, y, tube / 2], frame)
        b.box([d - 0.06, tube, tube], [0, y, h - t - tube / 2], frame)
        for x in (-(d / 2 - 0.03 - tube / 2), d / 2 - 0.03 - tube / 2):
            b.box([tube, tube, h - t], [x, y, (h - t) / 2], frame)
    b.box([tube, w - 0.12, tube], [-(d / 2 - 0.03 - tube / 2), 0, h - t - 0.1], frame)
    if p["back"] == "tray":
        b.box([0.16, w - 0.3, 0.01], [-d / 2 + 0.12, 0, h - t - 0.12], frame)
        b.box([0.01, w - 0.3, 0.1], [-d / 2 + 0.04, 0, h - t - 0.07], frame)
    elif p["back"] == "panel":
        b.box([0.015, w - 0.14, 0.32], [-d / 2 + 0.05, 0, h - t - 0.2], p["color_panel"])
    if p["drawer"]:
        side = 1.0 if p["drawer_side"] == "left" else -1.0
        b.box([d * 0.7, 0.42, 0.12], [0.0, side * (w / 2 - 0.35), h - t - 0.06], p["color_panel"])
        b.box([0.02, 0.12, 0.015], [d * 0.35 + 0.01, side * (w / 2 - 0.35), h - t - 0.06], METAL[1])


# --- storage ------------------------------------------------------------------------


def _cube_shelf(p: dict[str, Any], b: _Parts) -> None:
    """An open grid of square compartments, some with a door, a drawer or a basket in them."""
    nc, nr, c, bt, d = int(p["n_cols"]), int(p["n_rows"]), p["cell"], p["board"], p["depth"]
    body = p["color_body"]
    z0 = 0.1 if p["legs"] else 0.0
    W, H = nc * c + (nc + 1) * bt, nr * c + (nr + 1) * bt
    if p["legs"]:
        for x in (-d / 2 + 0.04, d / 2 - 0.04):
            for y in (-W / 2 + 0.04, W / 2 - 0.04):
                b.cyl(0.02, 0.0, z0, METAL[0], xy=(x, y), sections=10)
    for i in range(nc + 1):
        y = -W / 2 + bt / 2 + i * (c + bt)
        b.box([d, bt, H], [0, y, z0 + H / 2], body)
    for j in range(nr + 1):
        z = z0 + bt / 2 + j * (c + bt)
        b.box([d, W - 2 * bt, bt], [0, 0, z], body)
    if p["back_panel"]:
        b.box([0.006, W - 2 * bt, H - 2 * bt], [-d / 2 + 0.003, 0, z0 + H / 2], body)
    rng = np.random.default_rng(int(p["fill_seed"]))
    for i in range(nc):
        for j in range(nr):
            u = rng.random()
            y = -W / 2 + bt + c / 2 + i * (c + bt)
            z = z0 + bt + c / 2 + j * (c + bt)
            if u < p["insert_fraction"] * 0.5:
                b.box([0.018, c - 0.006, c - 0.006], [d / 2 - 0.012, y, z], p["color_insert"])
                b.sphere(0.012, [d / 2 + 0.006, y + c * 0.3, z], METAL[1], subdivisions=1)
            elif u < p["insert_fraction"]:
                basket = FABRIC[int(rng.integers(len(FABRIC)))]
                b.box([d * 0.8, c * 0.86, c * 0.8], [0.0, y, z - c * 0.09], basket)


def _wardrobe(p: dict[str, Any], b: _Parts) -> None:
    """A tall wardrobe: two or three full-height doors with bar handles, a plinth and a cornice."""
    w, d, h, pl = p["width"], p["depth"], p["height"], p["plinth"]
    body, front = p["color_body"], p["color_front"]
    cornice = 0.05 if p["cornice"] else 0.0
    b.box([d - 0.04, w - 0.04, pl], [-0.02, 0, pl / 2], DARK)
    b.box([d, w, h - pl - cornice], [0, 0, pl + (h - pl - cornice) / 2], body)
    if cornice:
        b.box([d + 0.04, w + 0.04, cornice], [0.02, 0, h - cornice / 2], body)
    n = int(p["n_doors"])
    dw = (w - 0.01 - (n - 1) * 0.004) / n
    hd = h - pl - cornice - 0.02
    for i in range(n):
        y = -w / 2 + 0.005 + dw / 2 + i * (dw + 0.004)
        mirror = p["mirror"] and i == n // 2
        b.box([0.02, dw, hd], [d / 2 + 0.01, y, pl + 0.01 + hd / 2], (205, 215, 220) if mirror else front)
        hy = y + (dw / 2 - 0.05) * (1 if i % 2 == 0 else -1)
        b.box([0.02, 0.02, 0.45], [d / 2 + 0.04, hy, pl + hd * 0.52], METAL[1])
        b.box([0.02, 0.02, 0.02], [d / 2 + 0.025, hy, pl + hd * 0.52 - 0.2], METAL[1])
        b.box([0.02, 0.02, 0.02], [d / 2 + 0.025, hy, pl + hd * 0.52 + 0.2], METAL[1])


def _locker_bank(p: dict[str, Any], b: _Parts) -> None:
    """Steel lockers side by side: one to three doors per column, vent slits and a latch each."""
    nc, cw, d, h, nt = int(p["n_cols"]), p["col_width"], p["depth"], p["height"], int(p["n_tiers"])
    body = p["color_body"]
    w = nc * cw
    b.box([d - 0.03, w - 0.02, 0.1], [-0.015, 0, 0.05], DARK)
    b.box([d, w, h - 0.1], [0, 0, 0.1 + (h - 0.1) / 2], body)
    dh = (h - 0.12 - (nt - 1) * 0.006) / nt
    for i in range(nc):
        y = -w / 2 + cw / 2 + i * cw
        for j in range(nt):
            z = 0.11 + dh / 2 + j * (dh + 0.006)
            b.box([0.012, cw - 0.01, dh], [d / 2 + 0.006, y, z], p["color_door"])
            for k in range(4):
                b.box([0.004, cw * 0.55, 0.01], [d / 2 + 0.013, y, z + dh / 2 - 0.06 - 0.025 * k], DARK)
            b.box([0.02, 0.025, 0.08], [d / 2 + 0.02, y + cw / 2 - 0.05, z], METAL[2])


# --- doors --------------------------------------------------------------------------


def _door_frame(b: _Parts, p: dict[str, Any], opening_w: float, lh: float) -> None:
    """Jambs and head for an opening of ``opening_w``, and (``casing``) a stepped casing of
    two layers on both wall faces; without it the frame sits recessed in the wall."""
    fd, fw, cw, ct = p["frame_depth"], p["frame_width"], p["casing_width"], p["casing_thickness"]
    frame = p["color_frame"]
    gap = 0.003
    for s in (-1, 1):
        b.box([fd, fw, lh + gap], [0, s * (opening_w / 2 + gap + fw / 2), (lh + gap) / 2], frame)
    b.box([fd, opening_w + 2 * gap + 2 * fw, fw], [0, 0, lh + gap + fw / 2], frame)
    if not p["casing"]:
        return
    ow = opening_w + 2 * gap + 2 * fw
    for sx in (-1, 1):
        for layer, (width, thick) in enumerate(((cw, ct), (cw * 0.45, ct * 0.7))):
            x = sx * (fd / 2 + ct * (layer > 0) + thick / 2)
            for s in (-1, 1):
                yc = s * (ow / 2 - fw + width / 2) if layer == 0 else s * (ow / 2 - fw + cw - width / 2)
                b.box([thick, width, lh + gap + cw], [x, yc, (lh + gap + cw) / 2], frame)
            zc = lh + gap + cw / 2 if layer == 0 else lh + gap + cw - width / 2
            b.box([thick, ow + 2 * cw - 2 * fw, width if layer else cw], [x, 0, zc], frame)


def _handle(b: _Parts, p: dict[str, Any], lt: float, yh: float) -> None:
    for sx in (-1, 1):
        if p["handle"] == "knob":
            b.disc_x(0.028, sx * lt / 2, sx * (lt / 2 + 0.008), (yh, 0.98), METAL[1])
            b.rod(0.008, [sx * lt / 2, yh, 0.98], [sx * (lt / 2 + 0.05), yh, 0.98], METAL[1], 8)
            b.sphere(0.03, [sx * (lt / 2 + 0.06), yh, 0.98], METAL[1], subdivisions=1)
        else:
            b.rod(0.013, [sx * (lt / 2 + 0.055), yh, 0.7], [sx * (lt / 2 + 0.055), yh, 1.3], METAL[1], 10)
            for z in (0.75, 1.25):
                b.rod(0.009, [sx * lt / 2, yh, z], [sx * (lt / 2 + 0.055), yh, z], METAL[1], 8)


def _panel_door(p: dict[str, Any], b: _Parts) -> None:
    """A door leaf in a frame with a stepped casing: raised panels, a glass strip, or flush with kick plates."""
    lw, lh, lt = p["leaf_width"], p["leaf_height"], p["leaf_thickness"]
    leaf = p["color_leaf"]
    _door_frame(b, p, lw, lh)
    style = p["style"]
    if style == "glass_strip":
        gw, y0 = p["strip_width"], lw / 2 - 0.12 - p["strip_width"] / 2
        z0, z1 = 0.35, lh - 0.3
        b.box([lt, lw / 2 + y0 - gw / 2, lh], [0, (-lw / 2 + y0 - gw / 2) / 2, lh / 2], leaf)
        b.box([lt, lw / 2 - y0 - gw / 2, lh], [0, (lw / 2 + y0 + gw / 2) / 2, lh / 2], leaf)
        b.box([lt, gw, z0], [0, y0, z0 / 2], leaf)
        b.box([lt, gw, lh - z1], [0, y0, (z1 + lh) / 2], leaf)
        b.box([0.008, gw, z1 - z0], [0, y0, (z0 + z1) / 2], GLASS, glass=True)
    else:
        b.box([lt, lw, lh], [0, 0, lh / 2], leaf)
    if style in ("panels4", "panels6"):
        rows = 2 if style == "panels4" else 3
        shade = np.clip(np.asarray(leaf, dtype=np.float64) * 0.9, 0, 255)
        pw = (lw - 0.36) / 2
        zs = np.linspace(0.12, lh - 0.12, rows + 1)
        for k in range(rows):
            ph = zs[k + 1] - zs[k] - 0.12
            for y in (-(pw / 2 + 0.06), pw / 2 + 0.06):
                b.box([lt + 0.014, pw, ph], [0, y, (zs[k] + zs[k + 1]) / 2], shade)
    elif style == "flush_bands":
        for z0, z1 in ((0.0, 0.25), (1.1, 1.4)):
            b.box([lt + 0.004, lw - 0.04, z1 - z0], [0, 0, (z0 + z1) / 2 + 0.002], METAL[1])
    _handle(b, p, lt, lw / 2 - 0.08)


def _double_door(p: dict[str, Any], b: _Parts) -> None:
    """Two leaves meeting in the middle, each with a large glass pane or solid."""
    lw, lh, lt = p["leaf_width"], p["leaf_height"], p["leaf_thickness"]
    leaf = p["color_leaf"]
    ow = 2 * lw + 0.004
    _door_frame(b, p, ow, lh)
    for s in (-1, 1):
        yc = s * (lw / 2 + 0.002)
        if p["glass"]:
            rail = 0.12
            b.box([lt, rail, lh], [0, yc - lw / 2 + rail / 2, lh / 2], leaf)
            b.box([lt, rail, lh], [0, yc + lw / 2 - rail / 2, lh / 2], leaf)
            b.box([lt, lw - 2 * rail, 0.3], [0, yc, 0.15], leaf)
            b.box([lt, lw - 2 * rail, 0.15], [0, yc, lh - 0.075], leaf)
            b.box([0.008, lw - 2 * rail, lh - 0.45], [0, yc, 0.3 + (lh - 0.45) / 2], GLASS, glass=True)
        else:
            b.box([lt, lw, lh], [0, yc, lh / 2], leaf)
        for sx in (-1, 1):
            b.rod(0.012, [sx * (lt / 2 + 0.05), s * 0.06, 0.8], [sx * (lt / 2 + 0.05), s * 0.06, 1.2], METAL[1], 10)
            for z in (0.85, 1.15):
                b.rod(0.008, [sx * lt / 2, s * 0.06, z], [sx * (lt / 2 + 0.05), s * 0.06, z], METAL[1], 8)


# ----------------------------------------------------------------------------- registry

_F = Family
_DOOR_FRAME = {"frame_depth": (0.10, 0.18), "frame_width": (0.03, 0.05), "casing_width": (0.06, 0.1),
               "casing_thickness": (0.012, 0.02)}

#: Families with shapes the library has none of.
SHAPE_FAMILIES: dict[str, Family] = {f.name: f for f in [
    _F("cantilever_chair", "chair", "cantilever chair", build=_cantilever_chair,
       ranges={"seat_height": (0.44, 0.48), "seat_width": (0.43, 0.50), "seat_depth": (0.42, 0.48),
               "back_height": (0.36, 0.46), "tube_radius": (0.010, 0.014)},
       choices={"back_style": ("panel", "full")},
       colors={"color_seat": RATTAN + FABRIC + PLASTIC[:2], "color_frame": CHROME}),
    _F("slat_back_chair", "chair", "dining chair", build=_slat_back_chair,
       ranges={"seat_height": (0.44, 0.48), "seat_width": (0.42, 0.48), "seat_depth": (0.42, 0.48),
               "back_height": (0.40, 0.50), "leg_size": (0.034, 0.045)},
       choices={"n_slats": (3, 4, 5), "slat_style": ("vertical", "horizontal")},
       colors={"color_wood": WOOD + PAINT[:2], "color_seat": WOOD + FABRIC}),
    _F("tub_armchair", "chair", "armchair", build=_tub_armchair, symmetry="none",
       ranges={"radius": (0.36, 0.43), "seat_height": (0.40, 0.45), "leg_height": (0.06, 0.16),
               "shell_thickness": (0.08, 0.12), "arm_height": (0.56, 0.64), "back_top": (0.70, 0.82),
               "opening_deg": (100.0, 130.0)},
       choices={"base": ("legs", "disc")},
       colors={"color_body": FABRIC, "color_cushion": FABRIC, "color_legs": WOOD + METAL[:2]}),
    _F("sectional_sofa", "chair", "couch", build=_sectional_sofa,
       ranges={"seat_width": (0.58, 0.68), "depth": (0.85, 0.98), "seat_height": (0.40, 0.45),
               "back_top": (0.72, 0.84), "arm_height": (0.55, 0.63), "arm_width": (0.10, 0.2),
               "leg_height": (0.04, 0.1), "chaise_width": (0.75, 0.9), "chaise_length": (1.4, 1.7)},
       choices={"n_seats": (2, 1), "chaise_side": ("left", "right")},
       colors={"color_body": FABRIC, "color_cushion": FABRIC, "color_legs": METAL[:3] + WOOD[:2]}),
    # tables
    _F("trestle_table", "table", "dining table", build=_trestle_table, symmetry="2",
       ranges={"length": (1.6, 2.4), "width": (0.8, 1.0), "height": (0.73, 0.77), "top_thickness": (0.035, 0.06),
               "leg_size": (0.05, 0.075), "end_inset": (0.22, 0.35)},
       choices={"style": ("A", "X")}, colors={"color_top": WOOD, "color_frame": WOOD + PAINT[5:6]}),
    _F("cross_base_table", "table", "round table", build=_cross_base_table,
       symmetry=lambda p: "inf" if p["shape"] == "round" else "4",
       ranges={"top_size": (0.75, 1.05), "height": (0.72, 0.76), "top_thickness": (0.025, 0.04),
               "column_radius": (0.035, 0.05), "foot_span": (0.55, 0.72)},
       choices={"shape": ("round", "square")}, colors={"color_top": WOOD + LAMINATE + PAINT[:1],
                                                      "color_frame": CHROME + METAL[:1]}),
    _F("sled_desk", "table", "desk", build=_sled_desk,
       symmetry=lambda p: "2" if p["back"] == "none" and not p["drawer"] else "none",
       ranges={"width": (1.3, 1.9), "depth": (0.65, 0.8), "height": (0.72, 0.76), "top_thickness": (0.02, 0.03),
               "tube": (0.025, 0.04)},
       choices={"back": ("tray", "panel", "none"), "drawer": (True, False), "drawer_side": ("left", "right")},
       colors={"color_top": LAMINATE + WOOD, "color_frame": CHROME + PAINT[:1], "color_panel": LAMINATE + PAINT}),
    # storage
    _F("cube_shelf", "storage", "shelf", build=_cube_shelf,
       ranges={"cell": (0.32, 0.38), "board": (0.016, 0.04), "depth": (0.34, 0.40), "insert_fraction": (0.1, 0.6),
               "fill_seed": (0.0, 1_000_000.0)},
       choices={"n_cols": (2, 3, 4), "n_rows": (2, 3, 4), "legs": (False, True), "back_panel": (False, True)},
       colors={"color_body": PAINT[:2] + WOOD[:3] + PAINT[5:6], "color_insert": PAINT + WOOD}),
    _F("wardrobe", "storage", "wardrobe", build=_wardrobe,
       ranges={"width": (0.9, 1.5), "depth": (0.55, 0.62), "height": (1.9, 2.2), "plinth": (0.06, 0.1)},
       choices={"n_doors": (2, 3), "cornice": (True, False), "mirror": (False, True)},
       colors={"color_body": WOOD + PAINT[:2], "color_front": WOOD + PAINT}),
    _F("locker_bank", "storage", "locker", build=_locker_bank,
       ranges={"col_width": (0.3, 0.4), "depth": (0.45, 0.5), "height": (1.75, 1.95)},
       choices={"n_cols": (2, 3, 4), "n_tiers": (1, 2, 3)}, colors={"color_body": LOCKER, "color_door": LOCKER}),
    # doors
    _F("panel_door", "door", "door", build=_panel_door,
       ranges={"leaf_width": (0.8, 0.95), "leaf_height": (2.0, 2.12), "leaf_thickness": (0.035, 0.045),
               "strip_width": (0.1, 0.18), **_DOOR_FRAME},
       choices={"style": ("panels4", "panels6", "glass_strip", "flush_bands"), "handle": ("knob", "bar"),
                "casing": (True, False)},
       colors={"color_leaf": PAINT + WOOD, "color_frame": PAINT[:2] + WOOD[1:2] + METAL[:1]}),
    _F("double_door", "door", "double door", build=_double_door,
       ranges={"leaf_width": (0.62, 0.8), "leaf_height": (2.0, 2.15), "leaf_thickness": (0.04, 0.05), **_DOOR_FRAME},
       choices={"glass": (True, False), "casing": (True, False)},
       colors={"color_leaf": PAINT + WOOD, "color_frame": PAINT[:2] + METAL[:1]}),
]}


def _out_of_range(name: str, based_on: str, label: str | None = None, **ranges: tuple[float, float]) -> Family:
    lib = procedural.FAMILIES[based_on]
    return dataclasses.replace(lib, name=name, label=label or lib.label, ranges={**lib.ranges, **ranges})


#: Library generators with sizes outside the library's ranges (widened by ``VARIANT_ENVELOPE``).
RANGE_FAMILIES: dict[str, Family] = {f.name: f for f in [
    _out_of_range("low_back_office_chair", "office_chair", back_height=(0.26, 0.34)),
    _out_of_range("wide_stacking_chair", "stacking_chair", seat_width=(0.57, 0.62)),
    _out_of_range("large_round_table", "round_table", top_radius=(0.72, 0.85), base_radius=(0.36, 0.42)),
    _out_of_range("large_square_table", "square_table", side=(1.05, 1.2)),
    _out_of_range("long_desk", "desk", width=(2.1, 2.4)),
    _out_of_range("long_coffee_table", "coffee_table", length=(1.5, 1.8)),
    _out_of_range("wide_bookshelf", "bookshelf", width=(1.2, 1.6)),
    _out_of_range("low_sideboard", "cabinet", label="sideboard", height=(0.45, 0.6), width=(1.3, 1.8)),
    _out_of_range("wide_door", "door", leaf_width=(1.1, 1.2)),
    _out_of_range("ultrawide_monitor", "monitor", screen_width=(0.82, 0.95)),
    dataclasses.replace(procedural.FAMILIES["sofa"], name="four_seat_sofa", choices={"n_seats": (4,)}),
]}

#: The library family each out-of-range family reuses.
BASED_ON: dict[str, str] = {
    "low_back_office_chair": "office_chair", "wide_stacking_chair": "stacking_chair",
    "large_round_table": "round_table", "large_square_table": "square_table", "long_desk": "desk",
    "long_coffee_table": "coffee_table", "wide_bookshelf": "bookshelf", "low_sideboard": "cabinet",
    "wide_door": "door", "ultrawide_monitor": "monitor", "four_seat_sofa": "sofa",
}

#: Every held-out family.
HELDOUT_FAMILIES: dict[str, Family] = {**SHAPE_FAMILIES, **RANGE_FAMILIES}


def heldout_family(name: str) -> Family:
    fam = HELDOUT_FAMILIES.get(name)
    if fam is None:
        raise ValueError(f"unknown held-out family {name!r}; known: {', '.join(sorted(HELDOUT_FAMILIES))}")
    return fam


def is_held_out(family: str, params: dict[str, Any]) -> bool:
    """Whether ``params`` of a held-out ``family`` lie outside everything the library and its
    variants can produce (a shape family always does; an out-of-range one must have a
    parameter outside the library's range widened by ``VARIANT_ENVELOPE``, or a choice the
    library never makes)."""
    if family in SHAPE_FAMILIES:
        return family not in procedural.FAMILIES
    lib = procedural.FAMILIES[BASED_ON[family]]
    for k, (lo, hi) in lib.ranges.items():
        v = float(params[k])
        if v < lo * (1 - VARIANT_ENVELOPE) or v > hi * (1 + VARIANT_ENVELOPE):
            return True
    return any(params[k] not in opts for k, opts in lib.choices.items())


def generate_heldout(family: str, params: dict[str, Any]) -> ProceduralAsset:
    """Build the held-out asset of ``family`` with ``params`` (pure; missing keys take mid-range defaults)."""
    fam = heldout_family(family)
    p = procedural._normalise(fam, dict(params))
    for k in ("n_cols", "n_rows", "n_tiers", "n_slats", "n_seats", "n_doors"):
        if k in p:
            p[k] = int(p[k])
    parts = _Parts()
    fam.build(p, parts)
    mesh, glass_ranges = parts.mesh()
    p["symmetry"] = fam.symmetry_of(p)
    p["glass_faces"] = glass_ranges
    label = _LABELS[fam.name](p) if fam.name in _LABELS else fam.label
    return ProceduralAsset(mesh=mesh, family=fam.name, category=fam.category, label=label, params=p)


# Fine labels that depend on the parameters.
_LABELS = {"cross_base_table": lambda p: "round table" if p["shape"] == "round" else "square table"}


def sample_heldout(family: str, rng: np.random.Generator, **overrides: Any) -> ProceduralAsset:
    """A random asset of a held-out ``family`` (``overrides`` fix some parameters)."""
    p = heldout_family(family).sample_params(rng)
    p.update(overrides)
    return generate_heldout(family, p)


def families_of(category: str) -> list[str]:
    """Held-out family names of a category, in a fixed order."""
    return [name for name, f in HELDOUT_FAMILIES.items() if f.category == category]


__all__ = [
    "BASED_ON", "HELDOUT_FAMILIES", "RANGE_FAMILIES", "SHAPE_FAMILIES", "VARIANT_ENVELOPE",
    "families_of", "generate_heldout", "heldout_family", "is_held_out", "sample_heldout",
]

