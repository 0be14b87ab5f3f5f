"""Trajectories: the TUM text format and TUM's error measures.

TUM format (one pose per line, ``#`` comments): ``stamp tx ty tz qx qy qz qw``, the
camera-to-world pose (``T_world_cam``), seconds, metres, unit quaternion.

Errors, as TUM RGB-D's ``evaluate_ate.py`` / ``evaluate_rpe.py`` define them
(Sturm et al. 2012):

- **ATE** (absolute trajectory error): the estimate is rigidly aligned to the ground
  truth (Horn's closed form, rotation and translation, no scale), then the RMSE of the
  position differences;
- **RPE** (relative pose error) over a step of ``delta`` poses: the RMSE of the
  translation (and the mean rotation angle) of ``inv(inv(Q_i) Q_i+d) inv(P_i) P_i+d``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from assetmap.geometry.se3 import check_transform, from_quat_wxyz, invert, quat_wxyz
from assetmap.io.atomic import atomic_write_text


def write_tum(path: str | Path, stamps: np.ndarray, T_world_cam: np.ndarray, header: str = "") -> Path:
    """Write (N,) stamps and (N, 4, 4) poses as a TUM trajectory file (atomically)."""
    T = np.asarray(T_world_cam, np.float64).reshape(-1, 4, 4)
    stamps = np.asarray(stamps, np.float64).reshape(-1)
    if len(stamps) != len(T):
        raise ValueError(f"write_tum {path}: {len(stamps)} stamps for {len(T)} poses")
    lines = [f"# {line}" for line in header.splitlines()] + ["# timestamp tx ty tz qx qy qz qw"]
    for s, P in zip(stamps, T, strict=True):
        w, x, y, z = quat_wxyz(P[:3, :3])
        t = P[:3, 3]
        lines.append(f"{s:.6f} {t[0]:.6f} {t[1]:.6f} {t[2]:.6f} {x:.8f} {y:.8f} {z:.8f} {w:.8f}")
    path = Path(path)
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(N,) stamps and (N, 4, 4) ``T_world_cam`` of a TUM trajectory file; a malformed
    line is a ValueError naming the file and line."""
    path = Path(path)
    stamps, poses = [], []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            values = [float(v) for v in parts]
        except ValueError:
            raise ValueError(f"{path}:{lineno}: not a number in {line!r}") from None
        if len(values) != 8:
            raise ValueError(f"{path}:{lineno}: expected 8 values (stamp tx ty tz qx qy qz qw), got {len(values)}")
        s, tx, ty, tz, qx, qy, qz, qw = values
        T = np.eye(4)
        T[:3, :3] = from_quat_wxyz(np.array([qw, qx, qy, qz]))
        T[:3, 3] = (tx, ty, tz)
        stamps.append(s)
        poses.append(check_transform(T, f"{path}:{lineno}"))
    return np.array(stamps), np.array(poses).reshape(-1, 4, 4)


def align_rigid(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """(4, 4) rigid ``T`` minimising ``sum |T p_i - q_i|^2`` for (N, 3) points (Horn /
    Umeyama without scale)."""
    mp, mq = P.mean(0), Q.mean(0)
    U, _, Vt = np.linalg.svd((Q - mq).T @ (P - mp))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = mq - R @ mp
    return T


@dataclass(frozen=True)
class TrajectoryErrors:
    """A trajectory's errors against ground truth.

    Attributes:
        poses: poses compared.
        ate_rmse_m: ATE RMSE after rigid alignment, metres.
        ate_max_m: largest aligned position error, metres.
        rpe_trans_rmse_m: RPE translation RMSE over ``rpe_delta`` poses, metres.
        rpe_rot_mean_deg: mean RPE rotation over ``rpe_delta`` poses, degrees.
        rpe_delta: the step, in poses.
        final_error_m: position error of the last pose without alignment (the drift at the end).
    """

    poses: int
    ate_rmse_m: float
    ate_max_m: float
    rpe_trans_rmse_m: float
    rpe_rot_mean_deg: float
    rpe_delta: int
    final_error_m: float

    def to_dict(self) -> dict:
        return asdict(self)


def trajectory_errors(T_est: np.ndarray, T_gt: np.ndarray, rpe_delta: int = 1) -> TrajectoryErrors:
    """ATE and RPE of (N, 4, 4) estimated poses against (N, 4, 4) ground truth (same
    frames, same order)."""
    T_est = np.asarray(T_est, np.float64).reshape(-1, 4, 4)
    T_gt = np.asarray(T_gt, np.float64).reshape(-1, 4, 4)
    if len(T_est) != len(T_gt) or len(T_est) == 0:
        raise ValueError(f"trajectory_errors: {len(T_est)} estimated and {len(T_gt)} ground-truth poses")
    A = align_rigid(T_est[:, :3, 3], T_gt[:, :3, 3])
    aligned = T_est[:, :3, 3] @ A[:3, :3].T + A[:3, 3]
    e = np.linalg.norm(aligned - T_gt[:, :3, 3], axis=1)
    trans, rot = [], []
    for i in range(len(T_est) - rpe_delta):
        j = i + rpe_delta
        E = invert(invert(T_gt[i]) @ T_gt[j]) @ (invert(T_est[i]) @ T_est[j])
        trans.append(float(np.linalg.norm(E[:3, 3])))
        rot.append(float(np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1.0, 1.0)))))
    return TrajectoryErrors(
        poses=len(T_est), ate_rmse_m=float(np.sqrt(np.mean(e ** 2))), ate_max_m=float(e.max()),
        rpe_trans_rmse_m=float(np.sqrt(np.mean(np.square(trans)))) if trans else 0.0,
        rpe_rot_mean_deg=float(np.mean(rot)) if rot else 0.0, rpe_delta=rpe_delta,
        final_error_m=float(np.linalg.norm(T_est[-1, :3, 3] - T_gt[-1, :3, 3])))
