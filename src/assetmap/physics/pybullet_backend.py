"""PyBullet backend: DIRECT mode (no GUI), one physics client per scene, always closed.

Three uses (see :class:`~assetmap.physics.protocol.Physics`):

- **Contact queries** (:meth:`PyBulletPhysics.queries`): bodies are placed and moved
  with ``resetBasePositionAndOrientation`` and measured pairwise with
  ``getClosestPoints`` (GJK/EPA on the convex parts: penetration depth and normal).
  Nothing is stepped. PyBullet inflates convex-hull mesh shapes by a collision margin of
  1 mm (measured: two touching hulls report -2 mm, a hull on the floor plane -1 mm);
  distances are reported with it removed, so 0 means touching.
- **Forward simulation** (:meth:`PyBulletPhysics.simulate`), the rest check: gravity
  from the given poses for a fixed time with PyBullet's own contact settings (split
  impulse only for shallow contacts, as in any engine), so a scene with deep overlaps
  explodes and shows it in its speeds. Upright objects have their roll and pitch
  inertia raised a thousandfold over the largest principal inertia, and any roll/pitch
  rate or tilt left over is removed every 1/60 s: gravity and contacts still translate
  and yaw them, but cannot tip them over (the paper's yaw-only placement).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence

import numpy as np
import trimesh

from assetmap.geometry.boxes import OrientedBox
from assetmap.geometry.se3 import invert, make_transform
from assetmap.physics.config import SettleConfig
from assetmap.physics.protocol import (
    FLOOR,
    BodyKey,
    ClosestPoint,
    RigidBody,
    SimulationOutcome,
    Structure,
    Wall,
)

log = logging.getLogger(__name__)

__all__ = ["PyBulletPhysics", "PyBulletQueries", "is_available"]

_UPRIGHT_INERTIA_FACTOR = 1e3
_CHECK_EVERY_S = 1.0 / 60.0
#: PyBullet's collision margin of convex-hull mesh shapes, metres (boxes and planes: 0).
_HULL_MARGIN_M = 0.001


def is_available() -> bool:
    """Whether pybullet imports here."""
    try:
        import pybullet  # noqa: F401
    except ImportError:
        return False
    return True


def _xyzw(R: np.ndarray) -> list[float]:
    """PyBullet's (x, y, z, w) quaternion of a rotation matrix (Shepperd's method: this
    runs for every pose set, where scipy's Rotation costs ~0.2 ms a call)."""
    m00, m01, m02 = float(R[0, 0]), float(R[0, 1]), float(R[0, 2])
    m10, m11, m12 = float(R[1, 0]), float(R[1, 1]), float(R[1, 2])
    m20, m21, m22 = float(R[2, 0]), float(R[2, 1]), float(R[2, 2])
    tr = m00 + m11 + m22
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [(m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s]
    elif m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2
        q = [0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s]
    elif m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2
        q = [(m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s]
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2
        q = [(m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s]
    n = math.sqrt(sum(c * c for c in q))
    return [c / n for c in q]


class _World:
    """A PyBullet DIRECT client holding the floor, the structure and the bodies.

    With ``dynamics`` the bodies get their masses, centres of mass at their colliders'
    centroids, friction and damping (for simulating); without, every body is a fixed
    query shape whose base frame is the asset frame.
    """

    def __init__(self, cfg: SettleConfig, bodies: Sequence[RigidBody], structure: Sequence[Structure],
                 dynamics: bool):
        import pybullet as p

        self.p = p
        self.cfg = cfg
        self.dynamics = dynamics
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
        p.setPhysicsEngineParameter(fixedTimeStep=cfg.time_step_s, numSolverIterations=cfg.solver_iterations,
                                    deterministicOverlappingPairs=1, physicsClientId=cid)
        plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
        self.floor = p.createMultiBody(0.0, plane, basePosition=[0, 0, cfg.floor_z], physicsClientId=cid)
        self.margin: dict[int, float] = {self.floor: 0.0}
        self.structure_ids: list[int] = []
        for k, s in enumerate(structure):
            uid, margin = self._add_structure(k, s)
            self.structure_ids.append(uid)
            self.margin[uid] = margin
        for uid in [self.floor, *self.structure_ids]:
            p.changeDynamics(uid, -1, lateralFriction=cfg.friction, restitution=cfg.restitution, physicsClientId=cid)

        shapes: dict[tuple[str, tuple[float, ...]], int] = {}
        self.uid: dict[int, int] = {}
        self.T_com_object: dict[int, np.ndarray] = {}
        self.dynamic: list[int] = []
        for b in bodies:
            if b.key in self.uid:
                raise ValueError(f"two bodies with key {b.key}")
            skey = (str(b.parts.path), tuple(np.round(b.scale, 9)))
            if skey not in shapes:
                shapes[skey] = p.createCollisionShape(
                    p.GEOM_MESH, fileName=str(b.parts.path), meshScale=[float(s) for s in b.scale],
                    physicsClientId=cid)
            com_object = b.parts.centroid * b.scale if self.dynamics else np.zeros(3)
            moving = self.dynamics and not b.static
            T = b.T_world_object
            uid = p.createMultiBody(
                baseMass=float(b.mass_kg) if moving else 0.0, baseCollisionShapeIndex=shapes[skey],
                basePosition=T[:3, 3].tolist(), baseOrientation=_xyzw(T[:3, :3]),
                baseInertialFramePosition=com_object.tolist(), physicsClientId=cid)
            self.margin[uid] = _HULL_MARGIN_M
            p.changeDynamics(uid, -1, lateralFriction=cfg.friction, restitution=cfg.restitution,
                             linearDamping=cfg.linear_damping, angularDamping=cfg.angular_damping,
                             physicsClientId=cid)
            if moving:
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

    def _add_structure(self, k: int, s: Structure) -> tuple[int, float]:
        p, cid = self.p, self.cid
        if isinstance(s, Wall):
            s = s.box
        if isinstance(s, OrientedBox):
            shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=(s.size / 2).tolist(), physicsClientId=cid)
            return p.createMultiBody(0.0, shape, basePosition=s.center.tolist(),
                                     baseOrientation=_xyzw(s.R_world_box), physicsClientId=cid), 0.0
        if isinstance(s, trimesh.Trimesh):
            shape = p.createCollisionShape(
                p.GEOM_MESH, vertices=np.asarray(s.vertices, dtype=np.float64).tolist(),
                indices=np.asarray(s.faces, dtype=np.int32).reshape(-1).tolist(),
                flags=p.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=cid)
            return p.createMultiBody(0.0, shape, physicsClientId=cid), 0.0
        raise ValueError(f"structure[{k}]: expected an OrientedBox, a Wall or a trimesh.Trimesh, "
                         f"got {type(s).__name__}")

    # -- state -----------------------------------------------------------------

    def resolve(self, key: BodyKey) -> int:
        """PyBullet body id of a :data:`BodyKey`."""
        if key == FLOOR:
            return self.floor
        if isinstance(key, str) and key.startswith("structure:"):
            k = int(key.split(":", 1)[1])
            if not 0 <= k < len(self.structure_ids):
                raise KeyError(key)
            return self.structure_ids[k]
        return self.uid[int(key)]

    def pose(self, key: int) -> np.ndarray:
        """(4, 4) asset-to-world pose of a body (PyBullet reports its inertial frame)."""
        pos, orn = self.p.getBasePositionAndOrientation(self.uid[key], physicsClientId=self.cid)
        R = np.asarray(self.p.getMatrixFromQuaternion(orn), dtype=np.float64).reshape(3, 3)
        return make_transform(R, pos) @ self.T_com_object[key]

    def set_pose(self, key: int, T_world_object: np.ndarray) -> None:
        T_world_com = T_world_object @ invert(self.T_com_object[key])
        self.p.resetBasePositionAndOrientation(self.uid[key], T_world_com[:3, 3].tolist(),
                                               _xyzw(T_world_com[:3, :3]), physicsClientId=self.cid)

    def closest_points(self, ua: int, ub: int, max_distance_m: float) -> list[ClosestPoint]:
        """Closest points of two PyBullet bodies with the margins removed."""
        ma, mb = self.margin.get(ua, 0.0), self.margin.get(ub, 0.0)
        out = []
        for c in self.p.getClosestPoints(ua, ub, max_distance_m + ma + mb, physicsClientId=self.cid):
            n = np.asarray(c[7], dtype=np.float64)
            out.append(ClosestPoint(float(c[8]) + ma + mb, n, np.asarray(c[5], dtype=np.float64) + n * ma,
                                    np.asarray(c[6], dtype=np.float64) - n * mb))
        return out

    def enforce(self, upright: set[int], tilt_tol_rad: float = 3e-3) -> dict[int, float]:
        """Remove roll/pitch motion and tilt of upright bodies; return each body's speed (m/s)."""
        p, cid = self.p, self.cid
        speeds = {}
        for uid in self.dynamic:
            v, w = p.getBaseVelocity(uid, physicsClientId=cid)
            speeds[uid] = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
            if uid not in upright:
                continue
            if abs(w[0]) > 1e-6 or abs(w[1]) > 1e-6:
                p.resetBaseVelocity(uid, v, (0.0, 0.0, w[2]), physicsClientId=cid)
            pos, orn = p.getBasePositionAndOrientation(uid, physicsClientId=cid)
            R = p.getMatrixFromQuaternion(orn)  # row-major 3x3
            if R[8] < math.cos(tilt_tol_rad):
                yaw = math.atan2(R[3], R[0])
                p.resetBasePositionAndOrientation(uid, pos, [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)],
                                                  physicsClientId=cid)
        return speeds


class PyBulletQueries:
    """:class:`~assetmap.physics.protocol.ContactQueries` on a PyBullet DIRECT client."""

    def __init__(self, config: SettleConfig, bodies: Sequence[RigidBody], structure: Sequence[Structure]):
        self._world = _World(config, bodies, structure, dynamics=False)

    def set_pose(self, key: int, T_world_object: np.ndarray) -> None:
        self._world.set_pose(key, T_world_object)

    def closest(self, a: BodyKey, b: BodyKey, max_distance_m: float = 0.0) -> list[ClosestPoint]:
        w = self._world
        return w.closest_points(w.resolve(a), w.resolve(b), max_distance_m)

    def close(self) -> None:
        self._world.close()

    def __enter__(self) -> PyBulletQueries:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class PyBulletPhysics:
    """The default :class:`~assetmap.physics.protocol.Physics` backend."""

    name = "pybullet"

    def __init__(self, config: SettleConfig | None = None):
        if not is_available():
            raise ValueError("physics backend 'pybullet' needs the pybullet package: pip install pybullet")
        self.config = config or SettleConfig()

    def queries(self, bodies: Sequence[RigidBody], structure: Sequence[Structure] = ()) -> PyBulletQueries:
        return PyBulletQueries(self.config, bodies, structure)

    def simulate(self, bodies: Sequence[RigidBody], structure: Sequence[Structure] = (),
                 duration_s: float = 1.0) -> SimulationOutcome:
        cfg = self.config
        t0 = time.perf_counter()
        with _World(cfg, bodies, structure, dynamics=True) as world:
            p, cid = world.p, world.cid
            max_speed = {b.key: 0.0 for b in bodies}
            steps = 0
            if world.dynamic and duration_s > 0:
                p.setGravity(0, 0, -9.81, physicsClientId=cid)
                check = max(1, round(_CHECK_EVERY_S / cfg.time_step_s))
                upright = {world.uid[b.key] for b in bodies if b.upright and not b.static}
                for k in range(1, math.ceil(duration_s / cfg.time_step_s) + 1):
                    p.stepSimulation(physicsClientId=cid)
                    steps += 1
                    if k % check:
                        continue
                    for uid, speed in world.enforce(upright).items():
                        key = world.key_of[uid]
                        max_speed[key] = max(max_speed[key], speed)
            poses = {b.key: world.pose(b.key) for b in bodies}
        return SimulationOutcome(T_world_object=poses, max_speed_mps=max_speed,
                                 simulated_time_s=steps * cfg.time_step_s, steps=steps,
                                 wall_time_s=time.perf_counter() - t0)
