"""Walls of the observed room as static colliders for settling."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from assetmap.geometry.boxes import OrientedBox
from assetmap.physics.protocol import Wall

__all__ = ["walls_to_structure"]

_INSIDE_U_MARGIN_M = 1.0


def walls_to_structure(
    walls: Iterable[Mapping[str, Any]],
    floor_z: float,
    height: float,
    *,
    thickness_m: float = 0.1,
    inside_xy: np.ndarray | None = None,
    outermost: bool = True,
    min_observations: int = 1,
) -> list[Wall]:
    """Thin static boxes behind the observed wall planes, each knowing the room's side.

    Args:
        walls: dicts ``{normal, offset, u_range, z_range}`` (``WallPlane.to_dict()``):
            a wall is the vertical plane ``normal . p = offset``; ``u`` is the coordinate
            along ``(-n_y, n_x, 0)`` and ``u_range`` its seen extent, metres. ``z_range``
            is read only for validation (the box spans the full height).
        floor_z: floor height, metres (world z): the boxes start there...
        height: ...and are this tall, metres.
        thickness_m: thickness of each box, metres; it lies behind the plane, so the
            plane is its room-side face.
        inside_xy: (N, 2) or (2,) world points known to be in the room (the camera
            positions): each wall's room side is where most of those within its
            u-range (plus 1 m) are, or most of all of them when none is. None: each
            ``normal`` is taken to point into the room.
        outermost: keep only the outermost of parallel walls facing the same way whose
            extents overlap: a vertical plane in front of another one (a desk's side,
            a cabinet front merged into a plane) is not the room's boundary.
        min_observations: skip walls whose dict says they were seen in fewer frames
            (key ``n_observations``; walls without it are kept).

    Returns:
        One :class:`~assetmap.physics.protocol.Wall` per kept wall, in input order.
    """
    if height <= 0 or thickness_m <= 0:
        raise ValueError(f"walls_to_structure: height and thickness_m must be positive, got {height}, {thickness_m}")
    inside = None
    if inside_xy is not None:
        inside = np.atleast_2d(np.asarray(inside_xy, dtype=np.float64))
        if inside.ndim != 2 or inside.shape[1] != 2 or len(inside) == 0 or not np.all(np.isfinite(inside)):
            raise ValueError(f"walls_to_structure: inside_xy must be finite (N, 2) points, got shape {inside.shape}")
    out = []
    for k, w in enumerate(walls):
        if int(w.get("n_observations", min_observations)) < min_observations:
            continue
        try:
            normal = np.asarray(w["normal"], dtype=np.float64).reshape(-1)
            offset = float(w["offset"])
            u_lo, u_hi = (float(v) for v in w["u_range"])
            z_lo, z_hi = (float(v) for v in w["z_range"])
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"walls_to_structure: wall {k}: expected normal, offset, u_range, z_range ({e})") from None
        n = np.array([normal[0], normal[1], 0.0]) if normal.shape in ((2,), (3,)) else np.zeros(3)
        norm = float(np.linalg.norm(n))
        if norm < 1e-9 or not np.isfinite(norm) or not np.isfinite(offset):
            raise ValueError(f"walls_to_structure: wall {k}: normal must be a finite horizontal vector, got {normal}")
        if not u_hi > u_lo or not z_hi >= z_lo:
            raise ValueError(f"walls_to_structure: wall {k}: empty u_range {[u_lo, u_hi]} or z_range {[z_lo, z_hi]}")
        n, offset = n / norm, offset / norm
        tangent = np.array([-n[1], n[0], 0.0])
        if inside is not None:
            signed = inside @ n[:2] - offset
            along = inside @ tangent[:2]
            near = (along > u_lo - _INSIDE_U_MARGIN_M) & (along < u_hi + _INSIDE_U_MARGIN_M)
            votes = signed[near] if near.any() else signed
            if np.count_nonzero(votes < 0) > np.count_nonzero(votes > 0):
                n = -n  # the room is on the other side; the plane stays where it is
                offset = -offset
                tangent = -tangent
                u_lo, u_hi = -u_hi, -u_lo
        u_mid = (u_lo + u_hi) / 2
        on_plane = n * offset + tangent * u_mid
        center = on_plane - n * (thickness_m / 2) + np.array([0.0, 0.0, floor_z + height / 2])
        R = np.column_stack([n, tangent, [0.0, 0.0, 1.0]])
        box = OrientedBox(center, np.array([thickness_m, u_hi - u_lo, height]), R)
        out.append(Wall(box=box, inward=n))
    if outermost:
        out = [w for i, w in enumerate(out) if not any(_behind(w, v) for j, v in enumerate(out) if j != i)]
    return out


def _behind(front: Wall, back: Wall, max_angle_deg: float = 10.0, min_overlap_m: float = 0.3) -> bool:
    """Whether ``back`` faces the same way as ``front``, lies behind it and overlaps it along its length."""
    if float(front.inward @ back.inward) < np.cos(np.radians(max_angle_deg)):
        return False
    face_front = float(front.inward @ front.box.center) + front.box.size[0] / 2
    face_back = float(front.inward @ back.box.center) + back.box.size[0] / 2
    if face_back >= face_front - 1e-3:
        return False
    tangent = front.box.R_world_box[:, 1]
    def span(w: Wall) -> tuple[float, float]:
        c, half = float(tangent @ w.box.center), w.box.size[1] / 2
        return c - half, c + half
    (a0, a1), (b0, b1) = span(front), span(back)
    return min(a1, b1) - max(a0, b0) > min_overlap_m
