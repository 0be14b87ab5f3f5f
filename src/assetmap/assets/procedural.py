"""Procedural furniture: deterministic generators that build meshes from simple parts.

Every asset follows the library conventions: z up, metres, origin at the footprint
centre (centre of the x-y bounding box) on the floor (min z = 0), the object's front
faces +x (a chair's seat opens toward +x, a door leaf lies in the y-z plane, a
cabinet's doors face +x).

A mesh is the concatenation of closed parts (boxes, cylinders, rounded boxes, tori),
each with its own colour stored per face (``mesh.visual.face_colors``, uint8 RGBA).
Parts are vertex-disjoint, so a per-vertex colour export (glTF) keeps the colours.

Glass is marked in two ways that always agree:

* ``params["glass_faces"]``: a list of ``[start, stop)`` face-index ranges, written to
  the catalog, and
* ``mesh.metadata["glass"]``: a (F,) bool mask, for code holding the mesh.

Use :func:`glass_mask` to get the mask from either. Renderers must treat those faces
as transparent to depth (no valid depth through glass).

``generate(family, params)`` is a pure function of ``params``; ``sample_variant``
perturbs the continuous parameters and colours of an asset to make an unseen variant
of the same family; ``library_specs(seed)`` lists the assets of the standard library.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import trimesh

log = logging.getLogger(__name__)

RGB = tuple[int, int, int]

# Palettes (RGB) shared by families.
WOOD: tuple[RGB, ...] = ((181, 136, 94), (140, 98, 62), (205, 170, 125), (110, 75, 50), (222, 200, 160))
METAL: tuple[RGB, ...] = ((60, 60, 64), (150, 152, 158), (30, 30, 32), (200, 200, 205))
FABRIC: tuple[RGB, ...] = (
    (45, 70, 120), (160, 40, 45), (70, 110, 70), (90, 90, 95), (200, 120, 40),
    (40, 40, 45), (120, 85, 150), (30, 120, 130), (180, 175, 165),
)
LAMINATE: tuple[RGB, ...] = ((235, 235, 230), (210, 200, 185), (170, 170, 172), (120, 90, 60), (60, 60, 62))
PLASTIC: tuple[RGB, ...] = ((25, 25, 28), (230, 230, 232), (200, 60, 50), (60, 120, 190), (240, 200, 60))
GLASS: RGB = (170, 210, 225)
DARK: RGB = (20, 20, 24)


@dataclass
class ProceduralAsset:
    """A generated asset.

    Attributes:
        mesh: z up, metres, origin at footprint centre on the floor, front = +x; per-face
            colours in ``mesh.visual.face_colors``; ``mesh.metadata["glass"]`` (F,) bool.
        family: generator family, e.g. ``"office_chair"``.
        category: canonical category (chair / table / door / storage / monitor / other / clutter).
        label: fine label, e.g. ``"office chair"``.
        params: every generator parameter (JSON-able), incl. ``family``, ``symmetry``,
            ``glass_faces``.
    """

    mesh: trimesh.Trimesh
    family: str
    category: str
    label: str
    params: dict[str, Any]

    @property
    def glass(self) -> np.ndarray:
        """(F,) bool mask of glass faces."""
        return glass_mask(self.params, len(self.mesh.faces))


# ----------------------------------------------------------------------------- parts


def _rot_y(a: float) -> np.ndarray:
    return trimesh.transformations.rotation_matrix(a, [0.0, 1.0, 0.0])


def _translate(t: Any) -> np.ndarray:
    return trimesh.transformations.translation_matrix(np.asarray(t, dtype=np.float64))


_SPHERE_DIRS = trimesh.creation.icosphere(subdivisions=1).vertices


class _Parts:
    """Accumulates closed coloured parts; :meth:`mesh` joins them (vertex-disjoint)."""

    def __init__(self) -> None:
        self.meshes: list[trimesh.Trimesh] = []
        self.colors: list[RGB] = []
        self.glass: list[bool] = []

    def add(self, mesh: trimesh.Trimesh, color: Any, glass: bool = False) -> None:
        c = tuple(int(v) for v in color)[:3]
        self.meshes.append(mesh)
        self.colors.append(c)  # type: ignore[arg-type]
        self.glass.append(bool(glass))

    def box(self, size: Any, center: Any, color: Any, T: np.ndarray | None = None, glass: bool = False) -> None:
        """Axis-aligned box of ``size`` (3,) centred at ``center``; then ``T`` (about the origin) if given."""
        M = _translate(center)
        if T is not None:
            M = T @ M
        self.add(trimesh.creation.box(extents=np.asarray(size, dtype=np.float64), transform=M), color, glass)

    def rbox(self, size: Any, center: Any, color: Any, radius: float = 0.02, T: np.ndarray | None = None) -> None:
        """Box with rounded edges and corners (convex hull of corner spheres)."""
        size = np.asarray(size, dtype=np.float64)
        r = float(min(radius, 0.49 * size.min()))
        half = size / 2.0 - r
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
        pts = (corners[:, None, :] + r * _SPHERE_DIRS[None, :, :]).reshape(-1, 3)
        m = trimesh.convex.convex_hull(pts)
        M = _translate(center)
        if T is not None:
            M = T @ M
        m.apply_transform(M)
        self.add(m, color)

    def cyl(self, radius: float, z0: float, z1: float, color: Any, xy: Any = (0.0, 0.0), sections: int = 24) -> None:
        """Vertical cylinder from ``z0`` to ``z1`` at ``xy``."""
        h = z1 - z0
        M = _translate([xy[0], xy[1], z0 + h / 2.0])
        self.add(trimesh.creation.cylinder(radius=radius, height=h, sections=sections, transform=M), color)

    def rod(self, radius: float, p0: Any, p1: Any, color: Any, sections: int = 12) -> None:
        """Cylinder between two points."""
        seg = np.array([p0, p1], dtype=np.float64)
        self.add(trimesh.creation.cylinder(radius=radius, segment=seg, sections=sections), color)

    def disc_x(self, radius: float, x0: float, x1: float, yz: Any, color: Any, sections: int = 20) -> None:
        """Cylinder along x from ``x0`` to ``x1`` centred at ``(y, z)``."""
        h = x1 - x0
        M = _translate([x0 + h / 2.0, yz[0], yz[1]]) @ _rot_y(np.pi / 2)
        self.add(trimesh.creation.cylinder(radius=radius, height=h, sections=sections, transform=M), color)

    def sphere(self, radius: float, center: Any, color: Any, subdivisions: int = 2) -> None:
        m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
        m.apply_translation(np.asarray(center, dtype=np.float64))
        self.add(m, color)

    def torus(self, major: float, minor: float, z: float, color: Any) -> None:
        M = _translate([0.0, 0.0, z])
        self.add(trimesh.creation.torus(major, minor, major_sections=32, minor_sections=10, transform=M), color)

    def mesh(self) -> tuple[trimesh.Trimesh, list[list[int]]]:
        """Join the parts, move the origin to the footprint centre on the floor.

        Returns:
            the mesh with face colours and ``metadata["glass"]``, and the glass face ranges.
        """
        if not self.meshes:
            raise ValueError("procedural asset has no parts")
        verts, faces, colors, glass_ranges = [], [], [], []
        nv = nf = 0
        for m, c, g in zip(self.meshes, self.colors, self.glass, strict=True):
            verts.append(np.asarray(m.vertices, dtype=np.float64))
            faces.append(np.asarray(m.faces, dtype=np.int64) + nv)
            colors.append(np.tile(np.array([*c, 255], dtype=np.uint8), (len(m.faces), 1)))
            if g:
                if glass_ranges and glass_ranges[-1][1] == nf:
                    glass_ranges[-1][1] = nf + len(m.faces)
                else:
                    glass_ranges.append([nf, nf + len(m.faces)])
            nv += len(m.vertices)
            nf += len(m.faces)
        V = np.concatenate(verts)
        lo, hi = V.min(axis=0), V.max(axis=0)
        V = V - np.array([(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, lo[2]])
        mesh = trimesh.Trimesh(
            vertices=V, faces=np.concatenate(faces), face_colors=np.concatenate(colors), process=False
        )
        mesh.metadata["glass"] = glass_mask({"glass_faces": glass_ranges}, len(mesh.faces))
        return mesh, glass_ranges


def glass_mask(params_or_ranges: dict[str, Any] | list, n_faces: int) -> np.ndarray:
    """(n_faces,) bool mask of glass faces from ``params["glass_faces"]`` (or the ranges themselves)."""
    ranges = params_or_ranges.get("glass_faces", []) if isinstance(params_or_ranges, dict) else params_or_ranges
    mask = np.zeros(int(n_faces), dtype=bool)
    for start, stop in ranges or []:
        if not (0 <= start <= stop <= n_faces):
            raise ValueError(f"glass face range [{start}, {stop}) outside 0..{n_faces}")
        mask[int(start) : int(stop)] = True
    return mask


# ----------------------------------------------------------------------------- families


@dataclass(frozen=True)
class Family:
    """A furniture family: parameter ranges, colour palettes and a build function.

    Attributes:
        name: family id, e.g. ``"office_chair"``.
        category: canonical category of every asset of the family.
        label: fine label.
        ranges: continuous parameters, sampled uniformly in ``[lo, hi]`` (metres unless named otherwise).
        choices: discrete parameters, sampled uniformly from the tuple.
        colors: colour slots, each sampled from a palette (stored as ``[r, g, b]`` ints).
        build: ``build(params, parts)`` adds the parts; coordinates need not be centred.
        symmetry: yaw symmetry hint ``"none" | "2" | "4" | "inf"``, or a function of params.
    """

    name: str
    category: str
    label: str
    ranges: dict[str, tuple[float, float]]
    build: Callable[[dict[str, Any], _Parts], None]
    choices: dict[str, tuple[Any, ...]] = field(default_factory=dict)
    colors: dict[str, tuple[RGB, ...]] = field(default_factory=dict)
    symmetry: str | Callable[[dict[str, Any]], str] = "none"

    def sample_params(self, rng: np.random.Generator) -> dict[str, Any]:
        """Draw a full parameter set (JSON-able), incl. ``family``."""
        p: dict[str, Any] = {"family": self.name}
        for k, (lo, hi) in self.ranges.items():
            v = float(rng.uniform(lo, hi))
            p[k] = int(round(v)) if k in _INT_PARAMS else round(v, 4)
        for k, opts in self.choices.items():
            v = opts[int(rng.integers(len(opts)))]
            p[k] = v.item() if isinstance(v, np.generic) else v
        for k, pal in self.colors.items():
            base = np.array(pal[int(rng.integers(len(pal)))], dtype=np.float64)
            p[k] = [int(v) for v in np.clip(base + rng.normal(0.0, 6.0, 3), 0, 255).round()]
        return p

    def defaults(self) -> dict[str, Any]:
        """Mid-range parameters: used for keys missing from the params given to :func:`generate`."""
        p: dict[str, Any] = {"family": self.name}
        p.update({k: round((lo + hi) / 2.0, 4) for k, (lo, hi) in self.ranges.items()})
        p.update({k: opts[0] for k, opts in self.choices.items()})
        p.update({k: list(pal[0]) for k, pal in self.colors.items()})
        return p

    def symmetry_of(self, params: dict[str, Any]) -> str:
        return self.symmetry(params) if callable(self.symmetry) else self.symmetry


# --- chairs -------------------------------------------------------------------------


def _office_chair(p: dict[str, Any], b: _Parts) -> None:
    hs, w, d, t = p["seat_height"], p["seat_width"], p["seat_depth"], 0.07
    R, frame, seat = p["base_radius"], p["color_frame"], p["color_seat"]
    for i in range(5):
        a = 2 * np.pi * i / 5 + np.pi / 5  # no leg straight ahead
        tip = np.array([R * np.cos(a), R * np.sin(a)])
        b.rod(0.016, [0, 0, 0.1], [tip[0] * 0.92, tip[1] * 0.92, 0.055], frame)
        b.sphere(0.025, [tip[0], tip[1], 0.025], DARK, subdivisions=1)
        b.rod(0.008, [tip[0] * 0.92, tip[1] * 0.92, 0.06], [tip[0], tip[1], 0.04], frame, sections=6)
    b.cyl(0.045, 0.07, 0.13, frame)
    b.cyl(0.022, 0.12, hs - t - 0.03, METAL[1])
    b.box([0.22, 0.2, 0.04], [0, 0, hs - t - 0.02], frame)
    b.rbox([d, w, t], [0, 0, hs - t / 2], seat, radius=0.025)
    hb, tilt = p["back_height"], np.deg2rad(p["back_tilt_deg"])
    bw = w * 0.92
    # Backrest centre: above the rear edge of the seat, leaning back (top toward -x).
    z_c = hs + 0.05 + np.cos(tilt) * hb / 2
    x_c = -d / 2 + 0.03 - np.sin(tilt) * hb / 2
    b.rbox([0.06, bw, hb], [0, 0, 0], seat, radius=0.025, T=_translate([x_c, 0, z_c]) @ _rot_y(-tilt))
    b.box([0.2, 0.05, 0.03], [-d / 2 + 0.05, 0, hs - t - 0.015], frame)
    b.box([0.03, 0.05, 0.16], [-d / 2, 0, hs - t + 0.02], frame)
    if p["has_arms"]:
        for s in (-1, 1):
            y = s * (w / 2 + 0.035)
            b.box([0.04, 0.03, 0.22], [-0.02, y, hs - t + 0.1], frame)
            b.rbox([0.26, 0.07, 0.035], [0.0, y, hs + 0.2], DARK, radius=0.012)


def _stacking_chair(p: dict[str, Any], b: _Parts) -> None:
    hs, w, d, t = p["seat_height"], p["seat_width"], p["seat_depth"], 0.03
    frame, seat = p["color_frame"], p["color_seat"]
    r = 0.012
    xs, ys = d / 2 - 0.025, w / 2 - 0.025
    for y in (-ys, ys):
        b.rod(r, [xs + 0.01, y, 0], [xs, y, hs - t], frame)  # front legs
        b.rod(r, [-xs - 0.03, y, 0], [-xs, y, hs - t], frame)  # rear legs, slight splay
        b.rod(r, [-xs, y, hs - t], [-xs - 0.05, y, hs + p["back_height"]], frame)  # back posts
        b.rod(0.008, [xs, y, 0.18], [-xs, y, 0.18], frame, sections=8)
    b.rbox([d, w, t], [0, 0, hs - t / 2], seat, radius=0.012)
    bh = p["back_panel_height"]
    zc = hs + p["back_height"] - bh / 2 - 0.01
    xc = -xs - 0.05 * (zc - hs + t) / (p["back_height"] + t)  # follow the leaning posts
    b.rbox([0.025, w - 0.02, bh], [0, 0, 0], seat, radius=0.01, T=_translate([xc, 0, zc]) @ _rot_y(-0.1))


def _stool(p: dict[str, Any], b: _Parts) -> None:
    hs, r, frame = p["seat_height"], p["seat_radius"], p["color_frame"]
    b.cyl(r, hs - 0.04, hs, p["color_seat"], sections=32)
    top, bot = r * 0.6, r * 0.95
    for i in range(4):
        a = np.pi / 4 + i * np.pi / 2
        b.rod(0.015, [bot * np.cos(a), bot * np.sin(a), 0], [top * np.cos(a), top * np.sin(a), hs - 0.04], frame)
    rr = (top + (bot - top) * (1 - 0.22 / hs)) / np.sqrt(2)
    for i in range(4):
        a0, a1 = np.pi / 4 + i * np.pi / 2, np.pi / 4 + (i + 1) * np.pi / 2
        p0 = np.sqrt(2) * rr * np.array([np.cos(a0), np.sin(a0)])
        p1 = np.sqrt(2) * rr * np.array([np.cos(a1), np.sin(a1)])
        b.rod(0.009, [p0[0], p0[1], 0.22], [p1[0], p1[1], 0.22], frame, sections=8)


def _barstool(p: dict[str, Any], b: _Parts) -> None:
    hs, r, frame = p["seat_height"], p["seat_radius"], p["color_frame"]
    b.cyl(r, hs - 0.06, hs, p["color_seat"], sections=32)
    if p["style"] == "pedestal":
        b.cyl(p["base_radius"], 0.0, 0.025, frame, sections=32)
        b.cyl(0.03, 0.02, hs - 0.05, METAL[1])
        b.torus(p["base_radius"] * 0.95, 0.012, 0.3, frame)
        for i in range(4):
            a = i * np.pi / 2
            b.rod(0.008, [0.03 * np.cos(a), 0.03 * np.sin(a), 0.3],
                  [p["base_radius"] * 0.95 * np.cos(a), p["base_radius"] * 0.95 * np.sin(a), 0.3], frame, 6)
    else:
        top, bot = r * 0.7, p["base_radius"] * 1.3
        for i in range(4):
            a = np.pi / 4 + i * np.pi / 2
            b.rod(0.015, [bot * np.cos(a), bot * np.sin(a), 0], [top * np.cos(a), top * np.sin(a), hs - 0.06], frame)
        s = (top + (bot - top) * (1 - 0.3 / hs)) / np.sqrt(2)
        for x0, y0, x1, y1 in ((s, s, s, -s), (s, -s, -s, -s), (-s, -s, -s, s), (-s, s, s, s)):
            b.rod(0.01, [x0, y0, 0.3], [x1, y1, 0.3], frame, sections=8)
    if p["has_back"]:
        b.rod(0.012, [-r * 0.8, -r * 0.5, hs], [-r * 0.95, -r * 0.5, hs + 0.25], frame, 8)
        b.rod(0.012, [-r * 0.8, r * 0.5, hs], [-r * 0.95, r * 0.5, hs + 0.25], frame, 8)
        b.rbox([0.03, r * 1.6, 0.12], [-r * 0.98, 0, hs + 0.22], p["color_seat"], radius=0.01)


def _lounge_chair(p: dict[str, Any], b: _Parts) -> None:
    w, d, hs, leg = p["width"], p["depth"], p["seat_height"], p["leg_height"]
    arm_w, arm_h, back_h, back_t = p["arm_width"], p["arm_height"], p["back_top"], 0.18
    body, cush = p["color_body"], p["color_cushion"]
    for x in (d / 2 - 0.06, -d / 2 + 0.06):
        for y in (w / 2 - 0.06, -w / 2 + 0.06):
            b.cyl(0.022, 0.0, leg + 0.01, p["color_legs"], xy=(x, y), sections=12)
    base_top = hs - 0.12
    b.rbox([d, w, base_top - leg], [0, 0, (leg + base_top) / 2], body, radius=0.03)
    b.rbox([d - back_t - 0.02, w - 2 * arm_w, 0.14], [back_t / 2, 0, hs - 0.06], cush, radius=0.04)
    b.rbox([back_t, w, back_h - leg], [-d / 2 + back_t / 2, 0, (leg + back_h) / 2], body, radius=0.04)
    for s in (-1, 1):
        b.rbox([d, arm_w, arm_h - leg], [0, s * (w - arm_w) / 2, (leg + arm_h) / 2], body, radius=0.04)


def _sofa(p: dict[str, Any], b: _Parts) -> None:
    n = int(p["n_seats"])
    arm_w, d, hs, leg = p["arm_width"], p["depth"], p["seat_height"], p["leg_height"]
    w = n * p["seat_width"] + 2 * arm_w
    back_h, back_t, arm_h = p["back_top"], 0.2, p["arm_height"]
    body, cush = p["color_body"], p["color_cushion"]
    for x in (d / 2 - 0.05, -d / 2 + 0.05):
        for y in (w / 2 - 0.05, -w / 2 + 0.05):
            b.cyl(0.02, 0.0, leg + 0.01, p["color_legs"], xy=(x, y), sections=12)
    base_top = hs - 0.14
    b.rbox([d, w, base_top - leg], [0, 0, (leg + base_top) / 2], body, radius=0.03)
    b.rbox([back_t, w, back_h - leg], [-d / 2 + back_t / 2, 0, (leg + back_h) / 2], body, radius=0.05)
    for s in (-1, 1):
        b.rbox([d, arm_w, arm_h - leg], [0, s * (w - arm_w) / 2, (leg + arm_h) / 2], body, radius=0.05)
    sw = p["seat_width"]
    for i in range(n):
        y = -n * sw / 2 + sw * (i + 0.5)
        b.rbox([d - back_t - 0.02, sw - 0.01, 0.15], [back_t / 2, y, hs - 0.075], cush, radius=0.04)
        b.rbox([0.14, sw - 0.02, back_h - hs - 0.06], [-d / 2 + back_t + 0.07, y, (hs + back_h - 0.06) / 2],
               cush, radius=0.05)


def _bench(p: dict[str, Any], b: _Parts) -> None:
    L, d, h, t = p["length"], p["depth"], p["seat_height"], p["top_thickness"]
    frame, top = p["color_frame"], p["color_top"]
    if p["style"] == "slats":
        n = 4
        gap = 0.012
        sw = (d - (n - 1) * gap) / n
        for i in range(n):
            x = -d / 2 + sw / 2 + i * (sw + gap)
            b.box([sw, L, t], [x, 0, h - t / 2], top)
        b.box([d * 0.9, 0.05, 0.04], [0, -L / 2 + 0.12, h - t - 0.02], frame)
        b.box([d * 0.9, 0.05, 0.04], [0, L / 2 - 0.12, h - t - 0.02], frame)
    else:
        b.rbox([d, L, t], [0, 0, h - t / 2], top, radius=0.008)
    for y in (-L / 2 + 0.12, L / 2 - 0.12):
        for x in (-d / 2 + 0.04, d / 2 - 0.04):
            b.box([0.04, 0.04, h - t], [x, y, (h - t) / 2], frame)
        b.box([d - 0.08, 0.03, 0.03], [0, y, 0.12], frame)


# --- tables -------------------------------------------------------------------------


def _legs_rect(b: _Parts, dx: float, dy: float, h: float, size: float, color: Any, inset: float = 0.04) -> None:
    for x in (-dx / 2 + inset, dx / 2 - inset):
        for y in (-dy / 2 + inset, dy / 2 - inset):
            b.box([size, size, h], [x, y, h / 2], color)


def _desk(p: dict[str, Any], b: _Parts) -> None:
    w, d, h, t = p["width"], p["depth"], p["height"], p["top_thickness"]
    b.box([d, w, t], [0, 0, h - t / 2], p["color_top"])
    _desk_support(p, b, w, d, h, t)


def _desk_support(p: dict[str, Any], b: _Parts, w: float, d: float, h: float, t: float) -> None:
    frame = p["color_frame"]
    if p["legs"] == "panel":
        for y in (-w / 2 + 0.0125, w / 2 - 0.0125):
            b.box([d - 0.02, 0.025, h - t], [0, y, (h - t) / 2], frame)
    else:
        _legs_rect(b, d, w, h - t, 0.05, frame)
    if p["modesty_panel"]:
        b.box([0.018, w - 0.06, 0.35], [-d / 2 + 0.06, 0, h - t - 0.175 - 0.02], frame)


def _l_desk(p: dict[str, Any], b: _Parts) -> None:
    w, d, h, t = p["width"], p["depth"], p["height"], p["top_thickness"]
    rl, rw = p["return_length"], p["return_width"]
    s = 1.0 if p["return_side"] == "left" else -1.0
    top, frame = p["color_top"], p["color_frame"]
    b.box([d, w, t], [0, 0, h - t / 2], top)
    # The return runs toward the front (+x) from one end of the main top.
    yr = s * (w / 2 - rw / 2)
    b.box([rl, rw, t], [d / 2 + rl / 2, yr, h - t / 2], top)
    legs = [(-d / 2 + 0.04, -w / 2 + 0.04), (-d / 2 + 0.04, w / 2 - 0.04), (d / 2 - 0.04, -s * (w / 2 - 0.04)),
            (d / 2 + rl - 0.04, yr + rw / 2 - 0.04), (d / 2 + rl - 0.04, yr - rw / 2 + 0.04)]
    for x, y in legs:
        b.box([0.05, 0.05, h - t], [x, y, (h - t) / 2], frame)
    b.box([0.018, w - 0.1, 0.35], [-d / 2 + 0.06, 0, h - t - 0.195], frame)


def _pedestal(b: _Parts, w: float, d: float, h: float, n: int, body: Any, front: Any, handle: Any,
              x_front: float, y: float, z0: float = 0.0) -> None:
    """A drawer pedestal: carcass of ``w`` (y) x ``d`` (x) x ``h``, drawer fronts at ``x_front``."""
    b.box([d, w, h], [x_front - d / 2, y, z0 + h / 2], body)
    gap = 0.006
    hd = (h - 0.03 - (n + 1) * gap) / n
    for i in range(n):
        zc = z0 + 0.03 + gap + hd / 2 + i * (hd + gap)
        b.box([0.018, w - 0.012, hd], [x_front + 0.009, y, zc], front)
        b.box([0.02, min(0.12, w * 0.4), 0.015], [x_front + 0.028, y, zc + hd * 0.3], handle)


def _pedestal_desk(p: dict[str, Any], b: _Parts) -> None:
    w, d, h, t = p["width"], p["depth"], p["height"], p["top_thickness"]
    b.box([d, w, t], [0, 0, h - t / 2], p["color_top"])
    s = 1.0 if p["pedestal_side"] == "left" else -1.0
    pw = p["pedestal_width"]
    _pedestal(b, pw, d - 0.05, h - t, int(p["n_drawers"]), p["color_frame"], p["color_drawer"], METAL[1],
              x_front=d / 2 - 0.02, y=s * (w / 2 - pw / 2))
    for x in (-d / 2 + 0.04, d / 2 - 0.04):
        b.box([0.05, 0.05, h - t], [x, -s * (w / 2 - 0.04), (h - t) / 2], p["color_frame"])
    b.box([0.018, w - pw - 0.08, 0.35], [-d / 2 + 0.06, -s * pw / 2, h - t - 0.195], p["color_frame"])


def _round_table(p: dict[str, Any], b: _Parts) -> None:
    r, h, t = p["top_radius"], p["height"], p["top_thickness"]
    b.cyl(r, h - t, h, p["color_top"], sections=48)
    b.cyl(p["column_radius"], 0.02, h - t, p["color_frame"])
    b.cyl(p["base_radius"], 0.0, 0.03, p["color_frame"], sections=40)


def _square_table(p: dict[str, Any], b: _Parts) -> None:
    s, h, t = p["side"], p["height"], p["top_thickness"]
    b.box([s, s, t], [0, 0, h - t / 2], p["color_top"])
    _legs_rect(b, s, s, h - t, p["leg_size"], p["color_frame"])
    for x in (-s / 2 + 0.06, s / 2 - 0.06):  # apron
        b.box([0.02, s - 0.12, 0.08], [x, 0, h - t - 0.04], p["color_frame"])
        b.box([s - 0.12, 0.02, 0.08], [0, x, h - t - 0.04], p["color_frame"])


def _meeting_table(p: dict[str, Any], b: _Parts) -> None:
    L, W, h, t = p["length"], p["width"], p["height"], p["top_thickness"]
    b.rbox([W, L, t], [0, 0, h - t / 2], p["color_top"], radius=0.01)
    frame = p["color_frame"]
    if p["legs"] == "panel":
        for y in (-L / 2 + 0.25, L / 2 - 0.25):
            b.box([W * 0.7, 0.04, h - t], [0, y, (h - t) / 2], frame)
            b.box([W * 0.85, 0.08, 0.03], [0, y, 0.015], frame)
        b.box([0.02, L - 0.5, 0.25], [0, 0, h - t - 0.125], frame)
    else:
        _legs_rect(b, W, L, h - t, 0.06, frame, inset=0.08)


def _high_top(p: dict[str, Any], b: _Parts) -> None:
    s, h, t = p["top_size"], p["height"], p["top_thickness"]
    if p["shape"] == "round":
        b.cyl(s / 2, h - t, h, p["color_top"], sections=48)
    else:
        b.box([s, s, t], [0, 0, h - t / 2], p["color_top"])
    b.cyl(0.04, 0.02, h - t, p["color_frame"])
    b.cyl(p["base_radius"], 0.0, 0.025, p["color_frame"], sections=40)
    b.torus(p["base_radius"] * 0.7, 0.012, 0.28, METAL[1])
    for i in range(4):
        a = i * np.pi / 2
        b.rod(0.008, [0.04 * np.cos(a), 0.04 * np.sin(a), 0.28],
              [p["base_radius"] * 0.7 * np.cos(a), p["base_radius"] * 0.7 * np.sin(a), 0.28], METAL[1], 6)


def _side_table(p: dict[str, Any], b: _Parts) -> None:
    s, h, t = p["side"], p["height"], p["top_thickness"]
    b.box([s, s, t], [0, 0, h - t / 2], p["color_top"])
    _legs_rect(b, s, s, h - t, 0.035, p["color_frame"], inset=0.03)
    if p["lower_shelf"]:
        b.box([s - 0.04, s - 0.04, 0.015], [0, 0, 0.15], p["color_top"])


def _coffee_table(p: dict[str, Any], b: _Parts) -> None:
    L, W, h, t = p["length"], p["width"], p["height"], p["top_thickness"]
    b.rbox([W, L, t], [0, 0, h - t / 2], p["color_top"], radius=0.008)
    _legs_rect(b, W, L, h - t, 0.045, p["color_frame"], inset=0.05)
    if p["lower_shelf"]:
        b.box([W - 0.06, L - 0.06, 0.018], [0, 0, 0.1], p["color_top"])


# --- storage ------------------------------------------------------------------------


def _cabinet(p: dict[str, Any], b: _Parts) -> None:
    w, d, h, pl = p["width"], p["depth"], p["height"], p["plinth"]
    body, front = p["color_body"], p["color_front"]
    b.box([d - 0.03, w - 0.03, pl], [-0.015, 0, pl / 2], DARK)
    b.box([d, w, h - pl], [0, 0, pl + (h - pl) / 2], body)
    n = int(p["n_doors"])
    dw = (w - 0.01 - (n - 1) * 0.004) / n
    hd = h - pl - 0.02
    for i in range(n):
        y = -w / 2 + 0.005 + dw / 2 + i * (dw + 0.004)
        b.box([0.018, dw, hd], [d / 2 + 0.009, y, pl + 0.01 + hd / 2], front)
        hy = y + (dw / 2 - 0.04) * (1 if i % 2 == 0 else -1) if n > 1 else y + dw / 2 - 0.05
        zh = pl + 0.01 + min(hd * 0.5, 1.0)
        b.box([0.025, 0.015, 0.14], [d / 2 + 0.03, hy, zh], METAL[1])


def _drawer_unit(p: dict[str, Any], b: _Parts) -> None:
    w, d, h = p["width"], p["depth"], p["height"]
    z0 = 0.0
    if p["casters"]:
        z0 = 0.05
        for x in (-d / 2 + 0.05, d / 2 - 0.05):
            for y in (-w / 2 + 0.05, w / 2 - 0.05):
                b.sphere(0.025, [x, y, 0.025], DARK, subdivisions=1)
    _pedestal(b, w, d, h - z0, int(p["n_drawers"]), p["color_body"], p["color_front"], METAL[1],
              x_front=d / 2, y=0.0, z0=z0)


def _bookshelf(p: dict[str, Any], b: _Parts) -> None:
    w, d, h, t = p["width"], p["depth"], p["height"], 0.02
    body = p["color_body"]
    for y in (-w / 2 + t / 2, w / 2 - t / 2):
        b.box([d, t, h], [0, y, h / 2], body)
    b.box([0.008, w - 2 * t, h - 2 * t], [-d / 2 + 0.004, 0, h / 2], body)
    n = int(p["n_shelves"])
    rng = np.random.default_rng(int(p["book_seed"]))
    zs = np.linspace(0.06, h - t / 2, n + 1)
    b.box([d, w - 2 * t, 0.06], [0, 0, 0.03], body)  # plinth/bottom
    b.box([d, w, t], [0, 0, h - t / 2], body)
    inner_w = w - 2 * t
    for i in range(1, n + 1):
        if i < n:
            b.box([d - 0.01, inner_w, t], [0.005, 0, zs[i]], body)
        z_floor = zs[i - 1] + (t / 2 if i > 1 else 0.0)
        gap = zs[i] - t / 2 - z_floor
        if rng.random() < p["book_fill"]:
            y = -inner_w / 2 + 0.01
            y_end = -inner_w / 2 + inner_w * rng.uniform(0.4, 0.95)
            while y < y_end:
                bt = float(rng.uniform(0.02, 0.05))
                bh = float(min(gap - 0.02, rng.uniform(0.18, 0.3)))
                bd = float(min(d - 0.04, rng.uniform(0.15, 0.24)))
                col = FABRIC[int(rng.integers(len(FABRIC)))]
                b.box([bd, bt, bh], [-d / 2 + 0.012 + bd / 2, y + bt / 2, z_floor + bh / 2 + 1e-3], col)
                y += bt + 0.002


def _shelf(p: dict[str, Any], b: _Parts) -> None:
    w, d, h = p["width"], p["depth"], p["height"]
    frame, board = p["color_frame"], p["color_board"]
    for x in (-d / 2 + 0.015, d / 2 - 0.015):
        for y in (-w / 2 + 0.015, w / 2 - 0.015):
            b.box([0.03, 0.03, h], [x, y, h / 2], frame)
    n = int(p["n_levels"])
    for z in np.linspace(0.1, h - 0.015, n):
        b.box([d, w, 0.025], [0, 0, z], board)


# --- others -------------------------------------------------------------------------


def _door(p: dict[str, Any], b: _Parts) -> None:
    lw, lh, lt = p["leaf_width"], p["leaf_height"], p["leaf_thickness"]
    fd, fw = p["frame_depth"], p["frame_width"]
    cw, ct = p["casing_width"], p["casing_thickness"]
    leaf, frame = p["color_leaf"], p["color_frame"]
    gap = 0.003
    # Jambs and head: fill the wall opening, depth = frame_depth (the wall thickness).
    for s in (-1, 1):
        b.box([fd, fw, lh + gap], [0, s * (lw / 2 + gap + fw / 2), (lh + gap) / 2], frame)
    b.box([fd, lw + 2 * gap + 2 * fw, fw], [0, 0, lh + gap + fw / 2], frame)
    # Casings on both wall faces: protrude ct beyond the wall.
    ow = lw + 2 * gap + 2 * fw
    for sx in (-1, 1):
        x = sx * (fd / 2 + ct / 2)
        # The casing's inner edge lines up with the jambs' inner faces (the opening).
        for s in (-1, 1):
            b.box([ct, cw, lh + gap + cw], [x, s * (ow / 2 + cw / 2 - fw), (lh + gap + cw) / 2], frame)
        b.box([ct, ow + 2 * cw - 2 * fw, cw], [x, 0, lh + gap + cw / 2], frame)
    # Leaf (closed, centred in the frame).
    if p["glass"]:
        gw, gh = lw * p["pane_width_frac"], lh * p["pane_height_frac"]
        z_top = lh - 0.15
        z_bot = z_top - gh
        side = (lw - gw) / 2
        b.box([lt, side, lh], [0, -lw / 2 + side / 2, lh / 2], leaf)
        b.box([lt, side, lh], [0, lw / 2 - side / 2, lh / 2], leaf)
        b.box([lt, gw, z_bot], [0, 0, z_bot / 2], leaf)
        b.box([lt, gw, lh - z_top], [0, 0, (z_top + lh) / 2], leaf)
        b.box([0.008, gw, gh], [0, 0, (z_bot + z_top) / 2], GLASS, glass=True)
    else:
        b.box([lt, lw, lh], [0, 0, lh / 2], leaf)
    # Lever handles on both faces, opposite the hinge side (+y).
    yh = lw / 2 - 0.08
    for sx in (-1, 1):
        b.disc_x(0.025, sx * lt / 2, sx * (lt / 2 + 0.01), (yh, 1.0), METAL[1])
        b.rod(0.01, [sx * (lt / 2 + 0.05), yh, 1.0], [sx * (lt / 2 + 0.05), yh - 0.12, 1.0], METAL[1], 8)
        b.rod(0.01, [sx * (lt / 2 + 0.005), yh, 1.0], [sx * (lt / 2 + 0.055), yh, 1.0], METAL[1], 8)


def _phone_booth(p: dict[str, Any], b: _Parts) -> None:
    w, d, h, t = p["width"], p["depth"], p["height"], 0.05
    body, inner = p["color_body"], p["color_inner"]
    b.box([d, w, 0.08], [0, 0, 0.04], body)  # floor
    b.box([d, w, 0.1], [0, 0, h - 0.05], body)  # roof
    b.box([t, w, h - 0.18], [-d / 2 + t / 2, 0, h / 2], body)  # back
    for s in (-1, 1):
        b.box([d - t, t, h - 0.18], [t / 2, s * (w / 2 - t / 2), h / 2], body)
    # Glass front (+x) in a thin frame; the glass is its own part.
    fx = d / 2 - 0.02
    frame = METAL[0]
    b.box([0.04, w - 2 * t, 0.05], [fx, 0, 0.08 + 0.025], frame)
    b.box([0.04, w - 2 * t, 0.05], [fx, 0, h - 0.1 - 0.025], frame)
    b.box([0.012, w - 2 * t, h - 0.28], [fx, 0, h / 2], GLASS, glass=True)
    b.box([0.03, 0.02, 0.3], [fx + 0.03, w / 2 - t - 0.08, 1.05], METAL[1])
    # Inside: a small shelf-desk and a seat pad (visible through the glass).
    b.box([0.35, w - 2 * t, 0.03], [-d / 2 + t + 0.175, 0, 1.0], inner)
    b.rbox([0.35, 0.4, 0.08], [-d / 2 + t + 0.2, 0, 0.5], inner, radius=0.02)
    b.box([0.3, 0.3, 0.42], [-d / 2 + t + 0.2, 0, 0.08 + 0.21], body)


def _monitor(p: dict[str, Any], b: _Parts) -> None:
    sw, sh, st = p["screen_width"], p["screen_height"], p["screen_thickness"]
    z0 = p["screen_bottom"]
    body = p["color_body"]
    b.box([0.2, 0.24, 0.015], [-0.02, 0, 0.0075], body)  # base plate
    b.box([0.03, 0.06, z0 + sh * 0.6], [-0.09, 0, (z0 + sh * 0.6) / 2 + 0.01], body)  # neck
    b.box([0.05, 0.12, 0.12], [-0.065, 0, z0 + sh * 0.5], body)  # mount
    b.rbox([st, sw, sh], [-0.04 + st / 2, 0, z0 + sh / 2], body, radius=0.005)
    b.box([0.004, sw - 0.02, sh - 0.025], [-0.04 + st + 0.002, 0, z0 + sh / 2 + 0.004], DARK)  # screen faces +x


def _power_outlet(p: dict[str, Any], b: _Parts) -> None:
    pw, ph, pt = p["plate_width"], p["plate_height"], p["plate_thickness"]
    b.rbox([pt, pw, ph], [pt / 2, 0, ph / 2], p["color_plate"], radius=0.003)
    n = int(p["n_sockets"])
    for i in range(n):
        z = ph * (i + 1) / (n + 1)
        b.disc_x(0.018, pt - 0.002, pt + 0.002, (0.0, z), (70, 70, 72))
        for s in (-1, 1):
            b.disc_x(0.0025, pt + 0.001, pt + 0.003, (s * 0.0095, z), DARK, sections=8)


# --- clutter (synthetic scenes only, not in the library) ----------------------------


def _clutter_plant(p: dict[str, Any], b: _Parts) -> None:
    r, hp = p["pot_radius"], p["pot_height"]
    b.cyl(r, 0.0, hp, p["color_pot"], sections=24)
    rng = np.random.default_rng(int(p["leaf_seed"]))
    n = int(p["n_blobs"])
    for _ in range(n):
        a = rng.uniform(0, 2 * np.pi)
        rad = rng.uniform(0.0, r * 1.2)
        rb = rng.uniform(0.6, 1.1) * r
        z = hp + rng.uniform(0.3, 1.0) * p["foliage_height"]
        b.sphere(rb, [rad * np.cos(a), rad * np.sin(a), z], p["color_leaf"], subdivisions=1)
    b.cyl(0.012, hp - 0.01, hp + p["foliage_height"] * 0.6, (90, 70, 40), sections=8)


def _clutter_bin(p: dict[str, Any], b: _Parts) -> None:
    b.cyl(p["radius"], 0.0, p["height"], p["color_bin"], sections=28)
    b.torus(p["radius"], 0.008, p["height"], p["color_bin"])


def _clutter_box(p: dict[str, Any], b: _Parts) -> None:
    sx, sy, sz = p["size_x"], p["size_y"], p["size_z"]
    b.box([sx, sy, sz], [0, 0, sz / 2], p["color_box"])
    b.box([sx + 0.002, 0.05, 0.002], [0, 0, sz + 0.001], (200, 180, 120))


def _sym_barstool(p: dict[str, Any]) -> str:
    if p["has_back"]:
        return "none"
    return "inf" if p["style"] == "pedestal" else "4"


def _sym_desk(p: dict[str, Any]) -> str:
    return "none" if p["modesty_panel"] else "2"


def _sym_high_top(p: dict[str, Any]) -> str:
    return "inf" if p["shape"] == "round" else "4"


_F = Family
FAMILIES: dict[str, Family] = {f.name: f for f in [
    # chairs
    _F("office_chair", "chair", "office chair", build=_office_chair,
       ranges={"seat_height": (0.43, 0.50), "seat_width": (0.46, 0.54), "seat_depth": (0.44, 0.50),
               "back_height": (0.42, 0.66), "back_tilt_deg": (5.0, 14.0), "base_radius": (0.30, 0.34)},
       choices={"has_arms": (True, False)}, colors={"color_seat": FABRIC, "color_frame": METAL[:3]}),
    _F("stacking_chair", "chair", "stacking chair", build=_stacking_chair,
       ranges={"seat_height": (0.44, 0.47), "seat_width": (0.42, 0.48), "seat_depth": (0.41, 0.47),
               "back_height": (0.36, 0.44), "back_panel_height": (0.16, 0.26)},
       colors={"color_seat": FABRIC + PLASTIC + WOOD, "color_frame": METAL}),
    _F("stool", "chair", "stool", build=_stool, symmetry="4",
       ranges={"seat_height": (0.44, 0.50), "seat_radius": (0.18, 0.21)},
       colors={"color_seat": WOOD + PLASTIC, "color_frame": METAL + WOOD}),
    _F("barstool", "chair", "barstool", build=_barstool, symmetry=_sym_barstool,
       ranges={"seat_height": (0.72, 0.80), "seat_radius": (0.16, 0.20), "base_radius": (0.20, 0.25)},
       choices={"style": ("pedestal", "legs"), "has_back": (False, True)},
       colors={"color_seat": FABRIC + WOOD + PLASTIC, "color_frame": METAL}),
    _F("lounge_chair", "chair", "lounge chair", build=_lounge_chair,
       ranges={"width": (0.72, 0.95), "depth": (0.75, 0.90), "seat_height": (0.38, 0.44),
               "back_top": (0.72, 0.90), "arm_height": (0.55, 0.65), "arm_width": (0.10, 0.18),
               "leg_height": (0.06, 0.14)},
       colors={"color_body": FABRIC, "color_cushion": FABRIC, "color_legs": WOOD + METAL[:1]}),
    _F("sofa", "chair", "couch", build=_sofa,
       ranges={"seat_width": (0.55, 0.65), "depth": (0.82, 0.95), "seat_height": (0.40, 0.45),
               "back_top": (0.75, 0.88), "arm_height": (0.58, 0.66), "arm_width": (0.12, 0.22),
               "leg_height": (0.05, 0.12)},
       choices={"n_seats": (2, 3)},
       colors={"color_body": FABRIC, "color_cushion": FABRIC, "color_legs": WOOD + METAL[:1]}),
    _F("bench", "chair", "bench", build=_bench, symmetry="2",
       ranges={"length": (1.2, 1.8), "depth": (0.34, 0.44), "seat_height": (0.43, 0.47),
               "top_thickness": (0.035, 0.06)},
       choices={"style": ("slats", "board")}, colors={"color_top": WOOD, "color_frame": METAL + WOOD}),
    # tables
    _F("desk", "table", "desk", build=_desk, symmetry=_sym_desk,
       ranges={"width": (1.2, 1.8), "depth": (0.6, 0.8), "height": (0.72, 0.76), "top_thickness": (0.022, 0.032)},
       choices={"legs": ("post", "panel"), "modesty_panel": (True, False)},
       colors={"color_top": LAMINATE, "color_frame": METAL + LAMINATE}),
    _F("l_desk", "table", "desk", build=_l_desk,
       ranges={"width": (1.4, 1.8), "depth": (0.7, 0.8), "height": (0.72, 0.76), "top_thickness": (0.022, 0.032),
               "return_length": (0.6, 1.0), "return_width": (0.5, 0.6)},
       choices={"return_side": ("left", "right")}, colors={"color_top": LAMINATE, "color_frame": METAL}),
    _F("pedestal_desk", "table", "desk", build=_pedestal_desk,
       ranges={"width": (1.2, 1.6), "depth": (0.65, 0.8), "height": (0.72, 0.76), "top_thickness": (0.022, 0.032),
               "pedestal_width": (0.38, 0.45)},
       choices={"pedestal_side": ("left", "right"), "n_drawers": (3, 4)},
       colors={"color_top": LAMINATE + WOOD, "color_frame": LAMINATE, "color_drawer": LAMINATE}),
    _F("round_table", "table", "round table", build=_round_table, symmetry="inf",
       ranges={"top_radius": (0.40, 0.60), "height": (0.72, 0.76), "top_thickness": (0.025, 0.035),
               "column_radius": (0.035, 0.06), "base_radius": (0.25, 0.33)},
       colors={"color_top": LAMINATE + WOOD, "color_frame": METAL}),
    _F("square_table", "table", "square table", build=_square_table, symmetry="4",
       ranges={"side": (0.70, 0.90), "height": (0.72, 0.76), "top_thickness": (0.025, 0.035),
               "leg_size": (0.04, 0.06)},
       colors={"color_top": LAMINATE + WOOD, "color_frame": METAL + WOOD}),
    _F("meeting_table", "table", "meeting table", build=_meeting_table, symmetry="2",
       ranges={"length": (1.8, 3.0), "width": (0.9, 1.2), "height": (0.72, 0.76), "top_thickness": (0.025, 0.04)},
       choices={"legs": ("post", "panel")}, colors={"color_top": LAMINATE + WOOD, "color_frame": METAL}),
    _F("high_top", "table", "high-top table", build=_high_top, symmetry=_sym_high_top,
       ranges={"top_size": (0.6, 0.8), "height": (1.02, 1.08), "top_thickness": (0.025, 0.035),
               "base_radius": (0.25, 0.32)},
       choices={"shape": ("round", "square")}, colors={"color_top": LAMINATE + WOOD, "color_frame": METAL}),
    _F("side_table", "table", "side table", build=_side_table, symmetry="4",
       ranges={"side": (0.40, 0.55), "height": (0.50, 0.60), "top_thickness": (0.02, 0.03)},
       choices={"lower_shelf": (True, False)}, colors={"color_top": WOOD + LAMINATE, "color_frame": METAL + WOOD}),
    _F("coffee_table", "table", "coffee table", build=_coffee_table, symmetry="2",
       ranges={"length": (0.9, 1.3), "width": (0.5, 0.7), "height": (0.38, 0.45), "top_thickness": (0.025, 0.04)},
       choices={"lower_shelf": (True, False)}, colors={"color_top": WOOD + LAMINATE, "color_frame": METAL + WOOD}),
    # storage
    _F("cabinet", "storage", "cabinet", build=_cabinet,
       ranges={"width": (0.8, 1.2), "depth": (0.4, 0.55), "height": (0.75, 2.0), "plinth": (0.04, 0.08)},
       choices={"n_doors": (2, 1)}, colors={"color_body": LAMINATE, "color_front": LAMINATE + WOOD}),
    _F("drawer_unit", "storage", "drawer unit", build=_drawer_unit,
       ranges={"width": (0.40, 0.45), "depth": (0.50, 0.60), "height": (0.55, 0.72)},
       choices={"n_drawers": (3, 4), "casters": (True, False)},
       colors={"color_body": LAMINATE, "color_front": LAMINATE + PLASTIC}),
    _F("bookshelf", "storage", "bookshelf", build=_bookshelf,
       ranges={"width": (0.7, 1.0), "depth": (0.28, 0.38), "height": (1.1, 2.0), "book_fill": (0.4, 0.9),
               "book_seed": (0, 1_000_000)},
       choices={"n_shelves": (4, 5, 3)}, colors={"color_body": WOOD + LAMINATE}),
    _F("shelf", "storage", "shelf", build=_shelf, symmetry="2",
       ranges={"width": (0.9, 1.2), "depth": (0.35, 0.5), "height": (1.5, 2.0)},
       choices={"n_levels": (4, 5)}, colors={"color_frame": METAL, "color_board": METAL + LAMINATE}),
    # others
    _F("door", "door", "door", build=_door,
       ranges={"leaf_width": (0.85, 0.95), "leaf_height": (2.0, 2.1), "leaf_thickness": (0.038, 0.045),
               "frame_depth": (0.12, 0.16), "frame_width": (0.04, 0.06), "casing_width": (0.06, 0.09),
               "casing_thickness": (0.012, 0.02), "pane_width_frac": (0.3, 0.6), "pane_height_frac": (0.3, 0.6)},
       choices={"glass": (True, False)}, colors={"color_leaf": WOOD + LAMINATE, "color_frame": LAMINATE + METAL}),
    _F("phone_booth", "door", "phone booth", build=_phone_booth,
       ranges={"width": (1.0, 1.2), "depth": (1.0, 1.2), "height": (2.2, 2.3)},
       colors={"color_body": LAMINATE + FABRIC, "color_inner": FABRIC}),
    _F("monitor", "monitor", "monitor", build=_monitor,
       ranges={"screen_width": (0.50, 0.70), "screen_height": (0.30, 0.42), "screen_thickness": (0.02, 0.05),
               "screen_bottom": (0.08, 0.15)},
       colors={"color_body": ((25, 25, 28), (60, 60, 64), (200, 200, 205))}),
    _F("power_outlet", "other", "power outlet", build=_power_outlet,
       ranges={"plate_width": (0.07, 0.09), "plate_height": (0.11, 0.14), "plate_thickness": (0.008, 0.012)},
       choices={"n_sockets": (2, 1)}, colors={"color_plate": ((240, 240, 236), (200, 200, 198), (60, 60, 62))}),
]}

CLUTTER_FAMILIES: dict[str, Family] = {f.name: f for f in [
    _F("clutter_plant", "clutter", "potted plant", build=_clutter_plant, symmetry="none",
       ranges={"pot_radius": (0.10, 0.2), "pot_height": (0.18, 0.35), "foliage_height": (0.3, 0.9),
               "n_blobs": (4, 9), "leaf_seed": (0, 1_000_000)},
       colors={"color_pot": PLASTIC + ((150, 80, 50),), "color_leaf": ((50, 110, 45), (70, 140, 60), (40, 90, 50))}),
    _F("clutter_bin", "clutter", "bin", build=_clutter_bin, symmetry="inf",
       ranges={"radius": (0.12, 0.2), "height": (0.3, 0.55)}, colors={"color_bin": PLASTIC + METAL}),
    _F("clutter_box", "clutter", "box", build=_clutter_box, symmetry="2",
       ranges={"size_x": (0.2, 0.6), "size_y": (0.2, 0.6), "size_z": (0.15, 0.5)},
       colors={"color_box": ((170, 130, 85), (190, 150, 100), (150, 115, 75))}),
]}

#: Clutter kinds accepted by :func:`generate_clutter`.
CLUTTER_KINDS: tuple[str, ...] = tuple(name.removeprefix("clutter_") for name in CLUTTER_FAMILIES)

# Which params are integers (sampled from a range, rounded).
_INT_PARAMS = {"book_seed", "leaf_seed", "n_blobs"}

# (family, count, per-index fixed overrides): the standard library. Counts follow the
# seed paper's database: 27 chairs, 24 tables, 7 others; plus 8 storage pieces.
LIBRARY_PLAN: list[tuple[str, int, list[dict[str, Any]]]] = [
    ("office_chair", 6, [{"has_arms": True}, {"has_arms": False}]),
    ("stacking_chair", 5, []),
    ("stool", 3, []),
    ("barstool", 3, [{"style": "pedestal", "has_back": False}, {"style": "legs", "has_back": False},
                     {"has_back": True}]),
    ("lounge_chair", 3, []),
    ("sofa", 4, [{"n_seats": 2}, {"n_seats": 3}, {"n_seats": 2}, {"n_seats": 3}]),
    ("bench", 3, [{"style": "slats"}, {"style": "board"}]),
    ("desk", 4, [{"legs": "post"}, {"legs": "panel"}]),
    ("l_desk", 2, [{"return_side": "left"}, {"return_side": "right"}]),
    ("pedestal_desk", 2, []),
    ("round_table", 4, []),
    ("square_table", 3, []),
    ("meeting_table", 3, [{"legs": "post"}, {"legs": "panel"}]),
    ("high_top", 2, [{"shape": "round"}, {"shape": "square"}]),
    ("side_table", 2, []),
    ("coffee_table", 2, []),
    ("door", 3, [{"glass": True}, {"glass": False}, {"glass": True}]),
    ("phone_booth", 1, []),
    ("monitor", 2, []),
    ("power_outlet", 1, []),
    ("cabinet", 2, [{"n_doors": 2}, {"n_doors": 1}]),
    ("drawer_unit", 2, [{"casters": True}, {"casters": False}]),
    ("bookshelf", 2, []),
    ("shelf", 2, []),
]


def _family(name: str) -> Family:
    fam = FAMILIES.get(name) or CLUTTER_FAMILIES.get(name)
    if fam is None:
        known = ", ".join(sorted([*FAMILIES, *CLUTTER_FAMILIES]))
        raise ValueError(f"unknown asset family {name!r}; known: {known}")
    return fam


def _normalise(fam: Family, params: dict[str, Any]) -> dict[str, Any]:
    p = fam.defaults()
    p.update({k: v for k, v in params.items() if k not in ("glass_faces", "symmetry", "category", "label")})
    p["family"] = fam.name
    for k in _INT_PARAMS & set(p):
        p[k] = int(round(float(p[k])))
    for k, (lo, _hi) in fam.ranges.items():
        try:
            v = float(p[k])
        except (TypeError, ValueError):
            raise ValueError(f"{fam.name}: parameter {k}={p[k]!r} is not a number") from None
        if not np.isfinite(v) or (v <= 0 and lo > 0):
            raise ValueError(f"{fam.name}: parameter {k}={p[k]!r} must be a positive finite number")
        p[k] = v
    return p


def generate(family: str, params: dict[str, Any]) -> ProceduralAsset:
    """Build the asset of ``family`` with ``params`` (a pure function of its inputs).

    Missing parameters take the family's mid-range defaults. The returned params hold
    every parameter used, plus ``family``, ``symmetry`` and ``glass_faces``.
    """
    fam = _family(family)
    p = _normalise(fam, dict(params))
    parts = _Parts()
    fam.build(p, parts)
    mesh, glass_ranges = parts.mesh()
    p["symmetry"] = fam.symmetry_of(p)
    p["glass_faces"] = glass_ranges
    return ProceduralAsset(mesh=mesh, family=fam.name, category=fam.category, label=fam.label, params=p)


def sample_variant(family: str, params: dict[str, Any], rng: np.random.Generator, strength: float = 0.15) -> dict[str, Any]:
    """Parameters of an unseen variant: continuous dimensions scaled by ``1 +- strength``
    (uniform), colours shifted, discrete choices kept. The result stays within the family's
    ranges widened by ``strength`` so generators stay valid.
    """
    if not 0.0 <= strength <= 0.5:
        raise ValueError(f"sample_variant: strength must be in [0, 0.5], got {strength}")
    fam = _family(family)
    p = _normalise(fam, dict(params))
    out = dict(p)
    for k, (lo, hi) in fam.ranges.items():
        if k in _INT_PARAMS:
            continue
        v = float(p[k]) * (1.0 + strength * float(rng.uniform(-1.0, 1.0)))
        out[k] = round(float(np.clip(v, lo * (1.0 - strength), hi * (1.0 + strength))), 4)
    for k in fam.colors:
        c = np.asarray(p[k], dtype=np.float64) + rng.normal(0.0, 120.0 * strength, 3)
        out[k] = [int(v) for v in np.clip(c, 0, 255).round()]
    for k in ("book_seed", "leaf_seed"):
        if k in out:
            out[k] = int(rng.integers(0, 1_000_000))
    return out


def library_specs(seed: int = 0) -> list[tuple[str, str, dict[str, Any]]]:
    """The standard library: ``(asset_id, family, params)`` for every asset, deterministic in ``seed``.

    Ids are ``<family>_<nn>`` and do not depend on the seed; the parameters do.
    """
    rng = np.random.default_rng(seed)
    specs: list[tuple[str, str, dict[str, Any]]] = []
    for family, count, overrides in LIBRARY_PLAN:
        fam = FAMILIES[family]
        for i in range(count):
            p = fam.sample_params(rng)
            if i < len(overrides):
                p.update(overrides[i])
            specs.append((f"{family}_{i:02d}", family, p))
    return specs


def generate_clutter(kind: str, rng: np.random.Generator) -> ProceduralAsset:
    """A random clutter object (``kind`` in :data:`CLUTTER_KINDS`: plant, bin, box), category ``clutter``."""
    if kind not in CLUTTER_KINDS:
        raise ValueError(f"unknown clutter kind {kind!r}; known: {', '.join(CLUTTER_KINDS)}")
    fam = CLUTTER_FAMILIES[f"clutter_{kind}"]
    return generate(fam.name, fam.sample_params(rng))
