"""PyBullet backend: DIRECT mode (no GUI), one physics client per call, always closed.

Settling runs in two phases:

1. **De-penetration** with gravity off: every step the contact solver pushes
   interpenetrating bodies apart (split impulse: the push moves positions without
   adding momentum) and all velocities are zeroed afterwards, so deep initial overlaps
   (a chair registered 5 cm into a table) separate quasi-statically instead of
   exploding. It ends when no contact is deeper than ``depenetration_tolerance_m``.
   Pairs still interlocked after it (a monitor's stand pushed through a desk top, which
   the minimal-translation push cannot undo) are separated by lifting the upper body
   (higher bottom, else the lighter one) by up to ``max_lift_m``.
2. **Gravity** until every dynamic body has stayed below the rest thresholds for
   ``rest_window_s``, or ``max_time_s``.

Upright objects have their roll and pitch inertia raised a thousandfold over the largest
principal inertia, and any roll/pitch rate or tilt left over is removed at every rest
check: gravity and contacts still translate and yaw them, but cannot tip them over
(the paper's yaw-only placement). Speeds above ``max_speed_mps`` are clamped.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence

import numpy as np
import trimesh

from assetmap.geometry.boxes import OrientedBox
from assetmap.geometry.se3 import from_quat_wxyz, invert, make_transform, quat_wxyz
from assetmap.physics.config import SettleConfig
from assetmap.physics.protocol import ContactReport, RigidBody, SimulationOutcome, Structure

log = logging.getLogger(__name__)

__all__ = ["PyBulletPhysics", "is_available"]

_UPRIGHT_INERTIA_FACTOR = 1e3
_SUPPORT_QUERY_M = 0.5
_SUPPORT_NORMAL_Z = 0.5
_CHECK_EVERY_S = 1.0 / 60.0
_STALL_STEPS = 15


def is_available() -> bool:
    """Whether pybullet imports here."""
    try:
        import pybullet  # noqa: F401
    except ImportError:
        return False
    return True


def _xyzw(R: np.ndarray) -> list[float]:
    w, x, y, z = quat_wxyz(R)
    return [float(x), float(y), float(z), float(w)]


class _World:
    """A PyBullet DIRECT client holding the floor, the structure and the bodies."""

    def __init__(self, cfg: SettleConfig, bodies: Sequence[RigidBody], structure: Sequence[Structure]):
        import pybullet as p

        self.p = p
        self.cfg = cfg
        self.cid = p.connect(p.DIRECT)
        try:
            self._build(bodies, structure)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        if self.cid is not None and self.p.isConnected(self.cid):
            self.p.disconnect(self.cid)
        self.cid = None

    def __enter__(self) -> _World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _build(self, bodies: Sequence[RigidBody], structure: Sequence[Structure]) -> None:
        p, cid, cfg = self.p, self.cid, self.cfg
        p.setPhysicsEngineParameter(
            fixedTimeStep=cfg.time_step_s, numSolverIterations=cfg.solver_iterations, deterministicOverlappingPairs=1,
            useSplitImpulse=1, splitImpulsePenetrationThreshold=0.0, physicsClientId=cid,
        )
        plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
        self.floor = p.createMultiBody(0.0, plane, basePosition=[0, 0, cfg.floor_z], physicsClientId=cid)
        self.structure_ids: list[int] = []
        for k, s in enumerate(structure):
            self.structure_ids.append(self._add_structure(k, s))
        for uid in [self.floor, *self.structure_ids]:
            p.changeDynamics(uid, -1, lateralFriction=cfg.friction, restitution=cfg.restitution, physicsClientId=cid)

        shapes: dict[tuple[str, tuple[float, ...]], int] = {}
        self.uid: dict[int, int] = {}
        self.T_com_object: dict[int, np.ndarray] = {}
        self.dynamic: list[int] = []
        for b in bodies:
            skey = (str(b.parts.path), tuple(np.round(b.scale, 9)))
            if skey not in shapes:
                shapes[skey] = p.createCollisionShape(
                    p.GEOM_MESH, fileName=str(b.parts.path), meshScale=[float(s) for s in b.scale],
                    physicsClientId=cid)
            com_object = b.parts.centroid * b.scale
            T = b.T_world_object
            uid = p.createMultiBody(
                baseMass=0.0 if b.static else float(b.mass_kg), baseCollisionShapeIndex=shapes[skey],
                basePosition=T[:3, 3].tolist(), baseOrientation=_xyzw(T[:3, :3]),
                baseInertialFramePosition=com_object.tolist(), physicsClientId=cid)
            p.changeDynamics(uid, -1, lateralFriction=cfg.friction, restitution=cfg.restitution,
                             linearDamping=cfg.linear_damping, angularDamping=cfg.angular_damping,
                             physicsClientId=cid)
            if not b.static:
                if b.upright:
                    inertia = np.asarray(p.getDynamicsInfo(uid, -1, physicsClientId=cid)[2])
                    locked = float(inertia.max() * _UPRIGHT_INERTIA_FACTOR)
                    # Pass the mass again: changeDynamics zeroes it when only the inertia is set.
                    p.changeDynamics(uid, -1, mass=float(b.mass_kg),
                                     localInertiaDiagonal=[locked, locked, float(inertia[2])],
                                     physicsClientId=cid)
                self.dynamic.append(uid)
            self.uid[b.key] = uid
            self.T_com_object[b.key] = invert(make_transform(t=com_object))
        self.key_of = {u: k for k, u in self.uid.items()}

    def _add_structure(self, k: int, s: Structure) -> int:
        p, cid = self.p, self.cid
        if isinstance(s, OrientedBox):
            shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=(s.size / 2).tolist(), physicsClientId=cid)
            return p.createMultiBody(0.0, shape, basePosition=s.center.tolist(),
                                     baseOrientation=_xyzw(s.R_world_box), physicsClientId=cid)
        if isinstance(s, trimesh.Trimesh):
            shape = p.createCollisionShape(
                p.GEOM_MESH, vertices=np.asarray(s.vertices, dtype=np.float64).tolist(),
                indices=np.asarray(s.faces, dtype=np.int32).reshape(-1).tolist(),
                flags=p.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=cid)
            return p.createMultiBody(0.0, shape, physicsClientId=cid)
        raise ValueError(f"structure[{k}]: expected an OrientedBox or a trimesh.Trimesh, got {type(s).__name__}")

    # -- state -----------------------------------------------------------------

    def pose(self, key: int) -> np.ndarray:
        """(4, 4) asset-to-world pose of a body (PyBullet reports its inertial frame)."""
        pos, (x, y, z, w) = self.p.getBasePositionAndOrientation(self.uid[key], physicsClientId=self.cid)
        T_world_com = make_transform(from_quat_wxyz([w, x, y, z]), pos)
        return T_world_com @ self.T_com_object[key]

    def deepest_contact(self) -> float:
        """Deepest current contact penetration, metres (0 when none)."""
        pts = self.p.getContactPoints(physicsClientId=self.cid)
        return max([0.0, *(-c[8] for c in pts)])

    def lift_interlocked(self, tolerance_m: float, max_lift_m: float, step_m: float = 0.005) -> int:
        """Lift the upper body of every pair still penetrating deeper than ``tolerance_m``.

        The body with the higher bottom (ties: the lighter one) rises in ``step_m``
        increments until the pair is clear or it rose ``max_lift_m`` (then it goes back).
        Returns the number of bodies lifted.
        """
        p, cid = self.p, self.cid
        dynamic = set(self.dynamic)
        pairs = {}
        for c in p.getContactPoints(physicsClientId=cid):
            a, b, d = c[1], c[2], c[8]
            if d < -tolerance_m and (a in dynamic or b in dynamic) and a != b:
                pairs[(min(a, b), max(a, b))] = min(d, pairs.get((min(a, b), max(a, b)), 0.0))
        lifted = 0
        for a, b in sorted(pairs, key=lambda ab: pairs[ab]):
            if a == self.floor or b == self.floor or a in self.structure_ids or b in self.structure_ids:
                continue
            upper = self._upper(a, b, dynamic)
            other = b if upper == a else a
            pos, orn = p.getBasePositionAndOrientation(upper, physicsClientId=cid)
            rise = step_m
            while rise <= max_lift_m + 1e-9:
                p.resetBasePositionAndOrientation(upper, [pos[0], pos[1], pos[2] + rise], orn, physicsClientId=cid)
                # Fully clear (not just within tolerance), so it drops onto its support.
                if not p.getClosestPoints(upper, other, 0.0, physicsClientId=cid):
                    break
                rise += step_m
            else:
                p.resetBasePositionAndOrientation(upper, pos, orn, physicsClientId=cid)
                log.warning("settling: objects %s and %s stay interlocked (lift > %.2f m needed)",
                            self.key_of.get(a), self.key_of.get(b), max_lift_m)
                continue
            lifted += 1
            log.info("settling: lifted object %s by %.3f m out of object %s",
                     self.key_of.get(upper), rise, self.key_of.get(other))
        return lifted

    def _upper(self, a: int, b: int, dynamic: set[int]) -> int:
        if a not in dynamic:
            return b
        if b not in dynamic:
            return a
        za, zb = self.aabb(a)[0, 2], self.aabb(b)[0, 2]
        if abs(za - zb) > 1e-3:
            return a if za > zb else b
        ma = self.p.getDynamicsInfo(a, -1, physicsClientId=self.cid)[0]
        mb = self.p.getDynamicsInfo(b, -1, physicsClientId=self.cid)[0]
        return a if ma <= mb else b

    def enforce(self, upright: set[int], max_speed: float, tilt_tol_rad: float = 3e-3) -> tuple[float, float, int]:
        """Remove roll/pitch motion and tilt of upright bodies, clamp speeds.

        Returns the largest linear (m/s) and angular (rad/s) speed before the clamp and
        how many bodies were clamped.
        """
        p, cid = self.p, self.cid
        lin_max, ang_max, clamped = 0.0, 0.0, 0
        for uid in self.dynamic:
            v, w = p.getBaseVelocity(uid, physicsClientId=cid)
            speed = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
            lin_max = max(lin_max, speed)
            fix = False
            if uid in upright:
                if abs(w[0]) > 1e-6 or abs(w[1]) > 1e-6:
                    w, fix = (0.0, 0.0, w[2]), True
                pos, (x, y, z, qw) = p.getBasePositionAndOrientation(uid, physicsClientId=cid)
                R = from_quat_wxyz([qw, x, y, z])
                if R[2, 2] < math.cos(tilt_tol_rad):
                    yaw = math.atan2(R[1, 0], R[0, 0])
                    p.resetBasePositionAndOrientation(uid, pos, [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)],
                                                      physicsClientId=cid)
            ang_max = max(ang_max, math.sqrt(w[0] ** 2 + w[1] ** 2 + w[2] ** 2))
            if speed > max_speed:
                v, fix = tuple(c * max_speed / speed for c in v), True
                clamped += 1
            if fix:
                p.resetBaseVelocity(uid, v, w, physicsClientId=cid)
        return lin_max, ang_max, clamped

    def zero_velocities(self) -> None:
        for uid in self.dynamic:
            self.p.resetBaseVelocity(uid, [0, 0, 0], [0, 0, 0], physicsClientId=self.cid)

    def closest(self, a: int, b: int, distance: float) -> list[tuple[float, float]]:
        """(distance_m, normal_z from b towards a) of the closest points of two bodies."""
        pts = self.p.getClosestPoints(a, b, distance, physicsClientId=self.cid)
        return [(float(c[8]), float(c[7][2])) for c in pts]

    def aabb(self, uid: int) -> np.ndarray:
        lo, hi = self.p.getAABB(uid, physicsClientId=self.cid)
        return np.array([lo, hi], dtype=np.float64)


class PyBulletPhysics:
    """The default :class:`~assetmap.physics.protocol.Physics` backend."""

    name = "pybullet"

    def __init__(self, config: SettleConfig | None = None):
        if not is_available():
            raise ValueError("physics backend 'pybullet' needs the pybullet package: pip install pybullet")
        self.config = config or SettleConfig()

    def simulate(self, bodies: Sequence[RigidBody], structure: Sequence[Structure] = ()) -> SimulationOutcome:
        cfg = self.config
        t0 = time.perf_counter()
        with _World(cfg, bodies, structure) as world:
            p, cid = world.p, world.cid
            steps = 0
            if world.dynamic:
                p.setGravity(0, 0, 0, physicsClientId=cid)
                n_depen = math.ceil(cfg.depenetration_max_time_s / cfg.time_step_s)
                history: list[float] = []
                resolved = False
                for _ in range(n_depen):
                    p.stepSimulation(physicsClientId=cid)
                    steps += 1
                    world.zero_velocities()
                    history.append(world.deepest_contact())
                    if history[-1] <= cfg.depenetration_tolerance_m:
                        resolved = True
                        break
                    # Stuck (interlocked): the deepest contact stopped shrinking.
                    if len(history) > _STALL_STEPS and history[-1] > 0.98 * history[-1 - _STALL_STEPS]:
                        break
                if not resolved:
                    if world.lift_interlocked(cfg.depenetration_tolerance_m, cfg.max_lift_m):
                        world.zero_velocities()
            depen_steps = steps
            at_rest, max_speed = True, 0.0
            if world.dynamic:
                p.setGravity(0, 0, -9.81, physicsClientId=cid)
                check = max(1, round(_CHECK_EVERY_S / cfg.time_step_s))
                need = max(1, math.ceil(cfg.rest_window_s / (check * cfg.time_step_s)))
                quiet, at_rest, lin, clamped = 0, False, 0.0, 0
                upright = {world.uid[b.key] for b in bodies if b.upright and not b.static}
                for k in range(1, math.ceil(cfg.max_time_s / cfg.time_step_s) + 1):
                    p.stepSimulation(physicsClientId=cid)
                    steps += 1
                    if k % check:
                        continue
                    lin, ang, n_clamped = world.enforce(upright, cfg.max_speed_mps)
                    clamped += n_clamped
                    max_speed = max(max_speed, lin)
                    quiet = quiet + 1 if (lin < cfg.rest_linear_mps and ang < cfg.rest_angular_radps) else 0
                    if quiet >= need:
                        at_rest = True
                        break
                if clamped:
                    log.warning("settling: clamped %d body speeds above %.1f m/s", clamped, cfg.max_speed_mps)
                if not at_rest:
                    log.warning("settling: not at rest after %.1f s simulated (speed %.3f m/s)", cfg.max_time_s, lin)
            poses = {b.key: world.pose(b.key) if not b.static else b.T_world_object.copy() for b in bodies}
        return SimulationOutcome(
            T_world_object=poses, simulated_time_s=steps * cfg.time_step_s,
            depenetration_time_s=depen_steps * cfg.time_step_s, steps=steps, at_rest=at_rest,
            max_speed_mps=max_speed, wall_time_s=time.perf_counter() - t0)

    def contacts(self, bodies: Sequence[RigidBody], structure: Sequence[Structure] = ()) -> ContactReport:
        report = ContactReport()
        with _World(self.config, bodies, structure) as world:
            keys = [b.key for b in bodies]
            static = {b.key for b in bodies if b.static}
            boxes = {k: world.aabb(world.uid[k]) for k in keys}
            for i, a in enumerate(keys):
                ua = world.uid[a]
                # Penetrations with the other objects (each pair once).
                for b in keys[i + 1:]:
                    if a in static and b in static:
                        continue
                    if not _aabb_overlap(boxes[a], boxes[b], 0.0):
                        continue
                    d = min([0.0, *(dist for dist, _ in world.closest(ua, world.uid[b], 0.0))])
                    if d < 0:
                        report.penetrations.append((a, b, -d))
                floor = world.closest(ua, world.floor, 1e3)
                floor_gap = min(dist for dist, _ in floor) if floor else float(boxes[a][0, 2] - self.config.floor_z)
                if floor_gap < 0:
                    report.floor_penetration_m[a] = -floor_gap
                deepest = 0.0
                for sid in world.structure_ids:
                    if _aabb_overlap(boxes[a], world.aabb(sid), 0.0):
                        deepest = max([deepest, *(-dist for dist, _ in world.closest(ua, sid, 0.0))])
                if deepest > 0:
                    report.structure_penetration_m[a] = deepest
                # Support: the nearest body below (contact normal pointing up towards a).
                gap = floor_gap
                for b in keys:
                    if b == a or boxes[b][0, 2] >= boxes[a][0, 2] + 1e-3:
                        continue
                    if not _aabb_overlap(boxes[a][:, :2], boxes[b][:, :2], 0.0):
                        continue
                    for dist, nz in world.closest(ua, world.uid[b], _SUPPORT_QUERY_M):
                        if nz > _SUPPORT_NORMAL_Z:
                            gap = min(gap, dist)
                report.support_gap_m[a] = max(0.0, gap)
        return report


def _aabb_overlap(a: np.ndarray, b: np.ndarray, margin: float) -> bool:
    """Whether two (2, D) [min, max] boxes overlap, with ``margin`` slack."""
    return bool(np.all(a[0] <= b[1] + margin) and np.all(b[0] <= a[1] + margin))
