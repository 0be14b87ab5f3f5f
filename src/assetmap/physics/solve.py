"""The settling optimisation: rest on the support, de-penetrate by the smallest motion.

Given bodies at their pre-settling poses, a live contact-query scene
(:class:`~assetmap.physics.protocol.ContactQueries`) and the static structure,
:func:`solve` moves the free bodies as little as it can:

1. **Support.** Each free body rests on the floor, or on the object below it whose top
   is within the translation cap of its bottom and covers ``support_overlap`` of its
   footprint (a monitor on a desk). Floor bodies get the exact height from their
   collider's lowest vertex; bodies on objects are lifted out of or lowered onto their
   support by bisection on the contact query. A support moving carries the bodies on it.
2. **De-penetration.** Gauss-Seidel sweeps over the overlapping pairs: each pair is
   re-measured (penetration depth and normal, EPA on the convex parts) and separated
   along the horizontal part of its contact normal. The push is split between the two
   bodies by their motion metrics (mass, yaw inertia, and the soft constraint of their
   observed points), and includes the yaw the contact's lever arm asks for (a
   position-based-dynamics step: the correction of least metric norm). When one body
   has ``yield_ratio`` times the other's evidence (explained observed points x confidence), the
   other takes the whole correction, unless it cannot move. Walls push only towards
   their room side. A static or held body does not move.
3. **Caps.** A body whose motion reaches the translation or yaw cap stops there (it
   becomes fixed for the rest of the solve); pairs still penetrating at the end are
   reported as conflicts, bodies whose support is out of reach as failures. The caller
   decides what to do with them (re-rank, hold, drop).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from assetmap.geometry.boxes import OrientedBox
from assetmap.geometry.se3 import rot_z, wrap_angle, yaw_of
from assetmap.physics.protocol import (
    FLOOR,
    BodyKey,
    ClosestPoint,
    ContactQueries,
    Structure,
    Wall,
    structure_key,
)

__all__ = ["Conflict", "SolveOutcome", "SolverBody", "SolverSettings", "motion_metric", "solve", "structure_aabb"]

_MIN_HORIZONTAL_NORMAL = 0.3
_MIN_GYRATION_M = 0.25
_SLOP_M = 0.0005
_BISECTION_STEPS = 16


@dataclass
class SolverBody:
    """One object for the solver.

    Attributes:
        key: object id.
        T_world_object: (4, 4) pre-settling asset-to-world pose.
        vertices: (V, 3) collider vertices, asset frame, *scaled*, metres.
        metric: (3, 3) motion metric over (x m, y m, yaw rad): the cost of a motion dq is
            dq^T metric dq (see :func:`motion_metric`).
        fixed: held where it is (a static category, an object that exploded).
        hold_xy: held in x, y and yaw (a horizontal move the caller refused), but still
            put on its support.
        static: of a static category (a door, which sits in a wall: no wall contact).
        ignored_structure: indices of structure elements it does not collide with.
        evidence: how well observed it is (confidence x observed points it explains; 0: unknown).
    """

    key: int
    T_world_object: np.ndarray
    vertices: np.ndarray
    metric: np.ndarray
    fixed: bool = False
    hold_xy: bool = False
    static: bool = False
    ignored_structure: frozenset[int] = frozenset()
    evidence: float = 0.0


@dataclass(frozen=True)
class SolverSettings:
    """The numbers :func:`solve` runs with (from ``SettleConfig``)."""

    max_translation_m: float
    max_rotation_rad: float
    tolerance_m: float
    conflict_depth_m: float
    max_sweeps: int
    support_overlap: float
    floor_z: float
    yield_ratio: float = 2.0


@dataclass(frozen=True)
class Conflict:
    """A pair still interpenetrating after the solve.

    Attributes:
        a: object id.
        b: the other body: an object id or ``structure_key(k)``.
        depth_m: penetration depth, metres.
    """

    a: int
    b: BodyKey
    depth_m: float


@dataclass
class SolveOutcome:
    """Where the solve left the bodies.

    Attributes:
        T_world_object: object id -> (4, 4) settled pose (fixed bodies: unchanged).
        support: object id -> FLOOR or the supporting object's id (absent for fixed bodies).
        conflicts: pairs still penetrating deeper than ``conflict_depth_m``.
        failures: object id -> why it cannot be settled within the caps (support out of
            reach, motion over a cap).
        capped: objects whose motion reached a cap.
        sweeps: de-penetration sweeps run.
    """

    T_world_object: dict[int, np.ndarray]
    support: dict[int, BodyKey]
    conflicts: list[Conflict] = field(default_factory=list)
    failures: dict[int, str] = field(default_factory=dict)
    capped: set[int] = field(default_factory=set)
    sweeps: int = 0


def motion_metric(mass_kg: float, vertices: np.ndarray, T_world_object: np.ndarray, yaw_stiffness: float,
                  points_world: np.ndarray | None = None, normals_world: np.ndarray | None = None,
                  points_weight: float = 0.0, n_observed: int | None = None) -> np.ndarray:
    """(3, 3) metric of small motions (dx, dy, dyaw about the object's origin).

    ``mass * diag(1, 1, yaw_stiffness * r_g^2) + points_weight * n_observed * H``:
    r_g^2 is the footprint's squared radius of gyration (at least 0.25^2 m^2); H is the
    mean of J J^T over the given (subsampled) observed points with J = (n_x, n_y,
    (r x n)_z) (n: the point's surface normal, r: its lever arm from the origin), and
    ``n_observed`` how many points they stand for (default: as many as given). Each
    observed point is a spring holding the surface it lies on: a motion that slides an
    observed surface along itself costs little, one that moves it off its points costs
    ``points_weight`` kg-equivalent per point.
    """
    local_xy = vertices[:, :2]
    ext = local_xy.max(0) - local_xy.min(0)
    r_g2 = float(ext @ ext) / 12.0
    # A floor on r_g: turning a small object 10 degrees is no cheaper than a 4 cm slide.
    M = float(mass_kg) * np.diag([1.0, 1.0, yaw_stiffness * max(r_g2, _MIN_GYRATION_M ** 2)])
    if points_world is not None and normals_world is not None and len(points_world) and points_weight > 0:
        r = points_world[:, :2] - T_world_object[:2, 3]
        n = normals_world[:, :2]
        J = np.column_stack([n[:, 0], n[:, 1], r[:, 0] * n[:, 1] - r[:, 1] * n[:, 0]])
        count = len(J) if n_observed is None else n_observed
        M = M + points_weight * count * (J.T @ J) / len(J)
    return M


def _cross2(r: np.ndarray, n: np.ndarray) -> float:
    return float(r[0] * n[1] - r[1] * n[0])


def _deepest(points: list[ClosestPoint]) -> ClosestPoint | None:
    return min(points, key=lambda c: c.distance_m) if points else None


def structure_aabb(s: Structure) -> np.ndarray:
    """(2, 3) axis-aligned [min, max] bounds of a structure element, world frame."""
    if isinstance(s, Wall):
        s = s.box
    if isinstance(s, OrientedBox):
        c = s.corners()
        return np.array([c.min(0), c.max(0)])
    return np.asarray(s.bounds, dtype=np.float64)


class _Solver:
    def __init__(self, bodies: Sequence[SolverBody], queries: ContactQueries, structure: Sequence[Structure],
                 settings: SolverSettings):
        self.q = queries
        self.s = settings
        self.bodies = {b.key: b for b in bodies}
        self.keys = sorted(self.bodies)
        self.T = {b.key: b.T_world_object.copy() for b in bodies}
        self.T0 = {b.key: b.T_world_object.copy() for b in bodies}
        self.frozen = {b.key for b in bodies if b.fixed}
        # Bodies that may only move vertically (onto their support).
        self.level = {b.key for b in bodies if b.hold_xy and not b.fixed}
        self.minv = {b.key: np.linalg.inv(b.metric) for b in bodies}
        self.structure = list(structure)
        self.structure_aabb = [structure_aabb(s) for s in self.structure]
        self.support: dict[int, BodyKey] = {}
        self.dependents: dict[int, list[int]] = {}
        self.failures: dict[int, str] = {}
        self.capped: set[int] = set()
        self._aabb: dict[int, np.ndarray] = {}
        for k in self.keys:
            self.q.set_pose(k, self.T[k])
            self._update_aabb(k)

    # -- geometry ----------------------------------------------------------------

    def world_vertices(self, k: int) -> np.ndarray:
        T = self.T[k]
        return self.bodies[k].vertices @ T[:3, :3].T + T[:3, 3]

    def _update_aabb(self, k: int) -> None:
        v = self.world_vertices(k)
        self._aabb[k] = np.array([v.min(0), v.max(0)])

    def aabbs(self) -> np.ndarray:
        """(N, 2, 3) axis-aligned bounds of the bodies at their current poses, in key order."""
        return np.stack([self._aabb[k] for k in self.keys])

    def descendants(self, k: int) -> list[int]:
        out, todo = [], list(self.dependents.get(k, []))
        while todo:
            d = todo.pop(0)
            out.append(d)
            todo.extend(self.dependents.get(d, []))
        return out

    # -- moving ------------------------------------------------------------------

    def move(self, k: int, dq: np.ndarray, dz: float = 0.0) -> None:
        """Move body k by (dx, dy, dyaw about its origin) and dz, within its caps; carry
        the bodies it supports."""
        if k in self.frozen:
            return
        T_old = self.T[k]
        T_new = T_old.copy()
        T_new[:3, :3] = rot_z(float(dq[2])) @ T_old[:3, :3]
        T_new[:3, 3] += np.array([dq[0], dq[1], dz])
        T_new = self._capped(k, T_new)
        G = T_new @ np.linalg.inv(T_old)
        for m in [k, *self.descendants(k)]:
            self.T[m] = T_new if m == k else G @ self.T[m]
            self.q.set_pose(m, self.T[m])
            self._update_aabb(m)

    def _capped(self, k: int, T_new: np.ndarray) -> np.ndarray:
        s = self.s
        T0 = self.T0[k]
        out = T_new.copy()
        dyaw = float(wrap_angle(yaw_of(T_new[:3, :3]) - yaw_of(T0[:3, :3])))
        if abs(dyaw) > s.max_rotation_rad + 1e-12:
            excess = dyaw - math.copysign(s.max_rotation_rad, dyaw)
            out[:3, :3] = rot_z(-excess) @ out[:3, :3]
            self.capped.add(k)
        d = out[:3, 3] - T0[:3, 3]
        if float(np.linalg.norm(d)) > s.max_translation_m + 1e-12:
            budget = math.sqrt(max(s.max_translation_m ** 2 - d[2] ** 2, 0.0))
            horizontal = float(np.linalg.norm(d[:2]))
            if horizontal > 0:
                d[:2] *= budget / horizontal
            out[:3, 3] = T0[:3, 3] + d
            self.capped.add(k)
        if k in self.capped:
            self.frozen.add(k)
        return out

    # -- support -----------------------------------------------------------------

    def find_supports(self) -> None:
        s = self.s
        boxes = self.aabbs()
        index = {k: i for i, k in enumerate(self.keys)}
        for k in self.keys:
            if k in self.frozen:
                continue
            lo, hi = boxes[index[k]]
            area = float(np.prod(np.maximum(hi[:2] - lo[:2], 1e-6)))
            best: tuple[float, BodyKey] | None = None
            if abs(lo[2] - s.floor_z) <= s.max_translation_m:
                best = (abs(lo[2] - s.floor_z), FLOOR)
            for j in self.keys:
                if j == k:
                    continue
                jlo, jhi = boxes[index[j]]
                if not (jlo[2] < lo[2] - 0.05 and jhi[2] > s.floor_z + 0.05):
                    continue  # not clearly below k, or flat on the floor
                if abs(jhi[2] - lo[2]) > s.max_translation_m:
                    continue
                overlap = np.minimum(hi[:2], jhi[:2]) - np.maximum(lo[:2], jlo[:2])
                if np.any(overlap <= 0) or float(np.prod(overlap)) < s.support_overlap * area:
                    continue
                cand = (abs(jhi[2] - lo[2]), j)
                if best is None or cand[0] < best[0] - 1e-9:
                    best = cand
            if best is None:
                self.failures[k] = (f"no support within {s.max_translation_m:.2f} m: its bottom is "
                                    f"{lo[2] - s.floor_z:.2f} m above the floor and nothing is below it")
                self.frozen.add(k)
                continue
            self.support[k] = best[1]
            if best[1] != FLOOR:
                self.dependents.setdefault(int(best[1]), []).append(k)

    def rest_all(self, only_on_objects: bool = False) -> None:
        """Put every free body on its support, lowest bottoms first."""
        boxes = self.aabbs()
        order = sorted(self.support, key=lambda k: (boxes[self.keys.index(k)][0, 2], k))
        for k in order:
            if k in self.frozen or k in self.failures:
                continue
            sup = self.support[k]
            if sup == FLOOR:
                if only_on_objects:
                    continue
                dz = self.s.floor_z - float(self.world_vertices(k)[:, 2].min())
                if abs(dz) <= self.s.tolerance_m:
                    continue  # resting already
                if abs(dz) > self.s.max_translation_m:
                    what = "sunk" if dz > 0 else "floating"
                    self.failures[k] = f"{what} {abs(dz):.2f} m {'into' if dz > 0 else 'above'} the floor"
                    self.frozen.add(k)
                    continue
                self.move(k, np.zeros(3), dz)
            else:
                self._rest_on(k, int(sup))

    def _clear(self, k: int, support: int, h: float, T_base: np.ndarray) -> bool:
        T = T_base.copy()
        T[2, 3] += h
        self.q.set_pose(k, T)
        c = _deepest(self.q.closest(k, support, 0.0))
        return c is None or c.distance_m >= -self.s.tolerance_m / 2

    def _rest_on(self, k: int, support: int) -> None:
        cap = self.s.max_translation_m
        T_base = self.T[k].copy()
        if self._clear(k, support, 0.0, T_base):
            if not self._clear(k, support, -self.s.tolerance_m, T_base):
                self.q.set_pose(k, T_base)
                return  # resting already
            if self._clear(k, support, -cap, T_base):
                self.q.set_pose(k, T_base)
                self.failures[k] = f"floating more than {cap:.2f} m above its support, object {support}"
                self.frozen.add(k)
                return
            lo, hi = -cap, 0.0
        else:
            if not self._clear(k, support, cap, T_base):
                self.q.set_pose(k, T_base)
                self.failures[k] = f"sunk more than {cap:.2f} m into its support, object {support}"
                self.frozen.add(k)
                return
            lo, hi = 0.0, cap
        for _ in range(_BISECTION_STEPS):
            mid = (lo + hi) / 2
            if self._clear(k, support, mid, T_base):
                hi = mid
            else:
                lo = mid
        self.q.set_pose(k, T_base)
        if abs(hi) > 1e-5:
            self.move(k, np.zeros(3), hi)

    # -- de-penetration ------------------------------------------------------------

    def pairs(self, include_fixed: bool) -> list[tuple[int, BodyKey]]:
        boxes = self.aabbs()
        lo, hi = boxes[:, 0], boxes[:, 1]
        overlap = np.all((lo[:, None] <= hi[None]) & (lo[None] <= hi[:, None]), axis=2)
        out: list[tuple[int, BodyKey]] = []
        for i, a in enumerate(self.keys):
            for j in np.nonzero(overlap[i, i + 1:])[0] + i + 1:
                b = self.keys[j]
                if not include_fixed and self._still(a) and self._still(b):
                    continue
                out.append((a, b))
            if self.bodies[a].static:
                continue  # doors sit in walls
            if not include_fixed and self._still(a):
                continue
            for s_idx, sb in enumerate(self.structure_aabb):
                if s_idx in self.bodies[a].ignored_structure:
                    continue
                if np.all(lo[i] <= sb[1]) and np.all(sb[0] <= hi[i]):
                    out.append((a, structure_key(s_idx)))
        return out

    def is_support_pair(self, a: int, b: BodyKey) -> bool:
        return self.support.get(a) == b or (isinstance(b, int) and self.support.get(b) == a)

    def sweep(self) -> float:
        worst = 0.0
        for a, b in self.pairs(include_fixed=False):
            if isinstance(b, int) and self.is_support_pair(a, b):
                continue
            c = _deepest(self.q.closest(a, b, 0.0))
            if c is None or -c.distance_m <= self.s.tolerance_m:
                continue
            worst = max(worst, -c.distance_m)
            if isinstance(b, int):
                self.separate(a, b, c)
            else:
                self.push_out(a, int(b.split(":", 1)[1]), c)
        return worst

    def _jacobian(self, k: int, point: np.ndarray, direction: np.ndarray) -> np.ndarray:
        r = point[:2] - self.T[k][:2, 3]
        return np.array([direction[0], direction[1], _cross2(r, direction)])

    def _minv(self, k: int) -> np.ndarray:
        return np.zeros((3, 3)) if self._still(k) else self.minv[k]

    def _still(self, k: int) -> bool:
        """Whether body k cannot move horizontally."""
        return k in self.frozen or k in self.level

    def separate(self, a: int, b: int, c: ClosestPoint) -> None:
        depth = -c.distance_m
        nh = c.normal[:2]
        length = float(np.linalg.norm(nh))
        if length >= _MIN_HORIZONTAL_NORMAL:
            direction, need = nh / length, depth / length
        else:
            # A vertical contact between bodies that do not support each other (a chair's
            # back under a table top): slide them apart, origin from origin.
            d = self.T[a][:2, 3] - self.T[b][:2, 3]
            nd = float(np.linalg.norm(d))
            direction = d / nd if nd > 1e-6 else np.array([1.0, 0.0])
            need = depth
        need += _SLOP_M
        Ja = self._jacobian(a, c.point_a, direction)
        Jb = -self._jacobian(b, c.point_b, direction)
        Ma, Mb = self._minv(a), self._minv(b)
        # The better-observed of the two yields only what the other cannot take.
        ea, eb = self.bodies[a].evidence, self.bodies[b].evidence
        if ea > 0 and ea >= self.s.yield_ratio * eb and not self._still(b):
            Ma = np.zeros((3, 3))
        elif eb > 0 and eb >= self.s.yield_ratio * ea and not self._still(a):
            Mb = np.zeros((3, 3))
        w = float(Ja @ Ma @ Ja + Jb @ Mb @ Jb)
        if w <= 0:
            return
        lam = need / w
        self.move(a, Ma @ Ja * lam)
        self.move(b, Mb @ Jb * lam)

    def push_out(self, a: int, s_idx: int, c: ClosestPoint) -> None:
        s = self.structure[s_idx]
        if isinstance(s, Wall):
            direction, need, point = self._wall_need(a, s, c)
        else:
            nh = c.normal[:2]
            length = float(np.linalg.norm(nh))
            if length < _MIN_HORIZONTAL_NORMAL:
                return  # a horizontal slab of structure: nothing to slide out of
            direction, need, point = nh / length, -c.distance_m / length, c.point_a
        need += _SLOP_M
        J = self._jacobian(a, point, direction)
        M = self._minv(a)
        w = float(J @ M @ J)
        if w > 0:
            self.move(a, M @ J * (need / w))

    def _wall_need(self, a: int, wall: Wall, c: ClosestPoint) -> tuple[np.ndarray, float, np.ndarray]:
        """Direction (into the room), distance and deepest point to bring body a in front of a wall."""
        box, n_in = wall.box, wall.inward
        along = np.abs(box.R_world_box.T @ n_in)
        face = float(n_in @ box.center + along @ (box.size / 2))
        v = self.world_vertices(a)
        local = (v - box.center) @ box.R_world_box
        lateral = along < 0.5
        within = np.all(np.abs(local[:, lateral]) <= box.size[lateral] / 2, axis=1)
        depth_v = face - v @ n_in
        if np.any(within & (depth_v > 0)):
            i = int(np.argmax(np.where(within, depth_v, -np.inf)))
            return n_in[:2], float(depth_v[i]), v[i]
        cos = max(float(c.normal[:2] @ n_in[:2]), _MIN_HORIZONTAL_NORMAL)
        return n_in[:2], -c.distance_m / cos, c.point_a

    # -- what is left ----------------------------------------------------------------

    def conflicts(self) -> list[Conflict]:
        out = []
        for a, b in self.pairs(include_fixed=True):
            if not isinstance(b, int) and self.bodies[a].static:
                continue
            c = _deepest(self.q.closest(a, b, 0.0))
            if c is not None and -c.distance_m > self.s.conflict_depth_m:
                out.append(Conflict(a, b, -c.distance_m))
        return out

    def cap_failures(self) -> None:
        s = self.s
        for k in self.keys:
            if k in self.failures:
                continue
            d = float(np.linalg.norm(self.T[k][:3, 3] - self.T0[k][:3, 3]))
            dyaw = abs(float(wrap_angle(yaw_of(self.T[k][:3, :3]) - yaw_of(self.T0[k][:3, :3]))))
            if d > s.max_translation_m + 1e-6:
                self.failures[k] = f"carried {d:.2f} m by its support (cap {s.max_translation_m:.2f} m)"
            elif dyaw > s.max_rotation_rad + 1e-6:
                self.failures[k] = f"carried {math.degrees(dyaw):.1f} deg by its support"


def solve(bodies: Sequence[SolverBody], queries: ContactQueries, structure: Sequence[Structure],
          settings: SolverSettings) -> SolveOutcome:
    """Settle ``bodies`` (in ``queries``, which hold them and the structure) by the
    smallest motions within the caps; see the module docstring."""
    solver = _Solver(bodies, queries, structure, settings)
    solver.find_supports()
    solver.rest_all()
    sweeps = 0
    while sweeps < settings.max_sweeps:
        sweeps += 1
        if solver.sweep() <= settings.tolerance_m:
            break
    solver.rest_all(only_on_objects=True)
    solver.cap_failures()
    return SolveOutcome(T_world_object=solver.T, support=dict(solver.support), conflicts=solver.conflicts(),
                        failures=dict(solver.failures), capped=set(solver.capped), sweeps=sweeps)
