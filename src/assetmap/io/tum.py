"""TUM RGB-D benchmark sequences (``rgb.txt``, ``depth.txt``, ``groundtruth.txt``).

Conventions (see ``docs/datasets.md``):
- ``rgb.txt`` / ``depth.txt``: ``timestamp path`` per line, ``#`` comments; seconds.
- ``groundtruth.txt``: ``timestamp tx ty tz qx qy qz qw``, camera (OpenCV optical frame)
  to world, metres; the motion-capture world frame is z-up.
- depth PNG uint16, metres = value / 5000, 0 = invalid.
- each RGB image is paired with the depth image nearest in time (at most ``max_dt``),
  and the pose is interpolated (linear + slerp) at the RGB timestamp.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from assetmap.geometry.camera import CameraIntrinsics
from assetmap.io.atomic import read_json, read_text
from assetmap.io.open import (
    associate_stamps,
    interpolate_pose,
    read_depth_png,
    read_rgb,
    select_indices,
)
from assetmap.io.schema import TumIntrinsicsModel, validate
from assetmap.io.units import DepthUnitCheck, check_depth_units, checked
from assetmap.types import Frame

log = logging.getLogger(__name__)

# Calibrations published with the benchmark (colour camera, 640 x 480).
TUM_INTRINSICS = {
    "fr1": CameraIntrinsics(640, 480, 517.3, 516.5, 318.6, 255.3),
    "fr2": CameraIntrinsics(640, 480, 520.9, 521.0, 325.1, 249.7),
    "fr3": CameraIntrinsics(640, 480, 535.4, 539.2, 320.1, 247.6),
}
# The ROS default the benchmark recommends when the camera is unknown.
TUM_DEFAULT_INTRINSICS = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
TUM_DEPTH_SCALE = 5000.0


#: A quaternion whose norm is off 1 by more than this is normalised with a warning (and counted).
QUAT_NORM_TOLERANCE = 1e-3


@dataclass
class ListFixes:
    """What reading one TUM list file repaired (each logged as a warning)."""

    out_of_order: int = 0
    """Lines whose timestamp was earlier than the line before (the rows were sorted)."""
    duplicates: int = 0
    """Lines that repeated an earlier line exactly (dropped)."""
    nonunit_quaternions: int = 0
    """Trajectory rows whose quaternion norm was off 1 by more than ``QUAT_NORM_TOLERANCE``."""
    invalid_poses: int = 0
    """Trajectory rows with non-finite values or a zero quaternion (skipped)."""


def read_stamped_list(path: Path, n_fields: int | None = None) -> list[tuple[float, list[str], int]]:
    """Parse a TUM list file: ``timestamp field ...`` per line, ``#`` comments skipped.

    Args:
        path: the file.
        n_fields: fields each line must have after its timestamp (None: any number).

    Returns:
        ``(stamp, fields, line number)`` per data line, in file order.

    Raises:
        ValueError: naming the file and line for a missing or binary file, a bad
            timestamp or a wrong number of fields.
    """
    if not path.exists():
        raise ValueError(f"{path}: not found (a TUM sequence needs rgb.txt, depth.txt, groundtruth.txt)")
    text = read_text(path, "TUM list")
    rows = []
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if not parts:
            raise ValueError(f"{path}:{lineno}: no timestamp (a line of separators only)")
        try:
            stamp = float(parts[0])
        except ValueError:
            raise ValueError(f"{path}:{lineno}: bad timestamp {parts[0][:40]!r}") from None
        if not np.isfinite(stamp):
            raise ValueError(f"{path}:{lineno}: timestamp is not finite")
        if n_fields is not None and len(parts) - 1 != n_fields:
            expected = "timestamp path" if n_fields == 1 else f"a timestamp and {n_fields} values"
            raise ValueError(f"{path}:{lineno}: {len(parts)} fields, expected {expected}")
        rows.append((stamp, parts[1:], lineno))
    return rows


def read_image_list(path: Path) -> tuple[list[tuple[float, str, int]], ListFixes]:
    """An ``rgb.txt`` / ``depth.txt``: ``(stamp, relative path, line)`` sorted by stamp.

    Out-of-order lines are sorted and exact repeats dropped, each counted and logged.

    Raises:
        ValueError: naming the file and lines when one stamp lists two different images or
            one image is listed at two stamps, and for the errors of ``read_stamped_list``.
    """
    rows = read_stamped_list(path, n_fields=1)
    fixes = ListFixes(out_of_order=sum(1 for a, b in zip(rows, rows[1:], strict=False) if b[0] < a[0]))
    order = sorted(range(len(rows)), key=lambda k: (rows[k][0], k))
    out: list[tuple[float, str, int]] = []
    by_path: dict[str, tuple[float, int]] = {}
    for k in order:
        stamp, (rel,), lineno = rows[k]
        if out and out[-1][0] == stamp:
            if out[-1][1] == rel:
                fixes.duplicates += 1
                continue
            raise ValueError(f"{path}:{lineno}: timestamp {stamp:.6f} also lists {out[-1][1]!r} (line {out[-1][2]})")
        if rel in by_path:
            raise ValueError(f"{path}:{lineno}: {rel!r} is already listed at {by_path[rel][0]:.6f} (line {by_path[rel][1]})")
        by_path[rel] = (stamp, lineno)
        out.append((stamp, rel, lineno))
    _log_fixes(path, fixes)
    return out, fixes


def read_trajectory(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a TUM trajectory file (see ``read_trajectory_checked``).

    Returns:
        stamps (N,) seconds sorted, positions (N, 3) metres, quaternions (N, 4) x y z w.
    """
    stamps, pos, quat, _ = read_trajectory_checked(path)
    return stamps, pos, quat


def read_trajectory_checked(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, ListFixes]:
    """Read a TUM trajectory file, sorted by stamp, with what was repaired.

    Rows with non-finite values or a zero quaternion are skipped, exact repeats dropped,
    out-of-order rows sorted, quaternions normalised (those off unit norm by more than
    ``QUAT_NORM_TOLERANCE`` counted): each logged as a warning.

    Returns:
        stamps (N,) seconds, positions (N, 3) metres, quaternions (N, 4) x y z w, fixes.

    Raises:
        ValueError: naming the file and line of a malformed row, of two different poses
            at one stamp, or when no valid pose is left.
    """
    rows = read_stamped_list(path, n_fields=7)
    fixes = ListFixes(out_of_order=sum(1 for a, b in zip(rows, rows[1:], strict=False) if b[0] < a[0]))
    parsed = []
    for stamp, fields, lineno in rows:
        try:
            v = np.array([float(x) for x in fields])
        except ValueError:
            raise ValueError(f"{path}:{lineno}: pose row is not numeric (timestamp tx ty tz qx qy qz qw)") from None
        nq = float(np.linalg.norm(v[3:]))
        if not np.all(np.isfinite(v)) or nq < 1e-6:
            fixes.invalid_poses += 1
            log.warning("%s:%d: pose row (t=%.4f) is invalid (non-finite or zero quaternion); skipped", path, lineno, stamp)
            continue
        if abs(nq - 1.0) > QUAT_NORM_TOLERANCE:
            fixes.nonunit_quaternions += 1
        parsed.append((stamp, v[:3], v[3:] / nq, lineno, v))
    parsed.sort(key=lambda r: (r[0], r[3]))
    kept: list[tuple] = []
    for row in parsed:
        if kept and kept[-1][0] == row[0]:
            if np.array_equal(kept[-1][4], row[4]):
                fixes.duplicates += 1
                continue
            raise ValueError(f"{path}:{row[3]}: a second, different pose at timestamp {row[0]:.6f} (line {kept[-1][3]})")
        kept.append(row)
    if not kept:
        raise ValueError(f"{path}: no valid poses")
    _log_fixes(path, fixes)
    return (np.array([r[0] for r in kept]), np.array([r[1] for r in kept]), np.array([r[2] for r in kept]), fixes)


def _log_fixes(path: Path, fixes: ListFixes) -> None:
    if fixes.out_of_order:
        log.warning("%s: %d lines were out of time order; sorted by timestamp", path, fixes.out_of_order)
    if fixes.duplicates:
        log.warning("%s: %d duplicated lines dropped", path, fixes.duplicates)
    if fixes.nonunit_quaternions:
        log.warning("%s: %d quaternions were off unit norm by more than %g; normalised",
                    path, fixes.nonunit_quaternions, QUAT_NORM_TOLERANCE)


def tum_intrinsics_for(path: Path) -> CameraIntrinsics | None:
    """The benchmark calibration for a sequence named ``...freiburg1...`` / ``fr2`` etc."""
    name = str(path).lower()
    for key, K in TUM_INTRINSICS.items():
        if f"freiburg{key[-1]}" in name or key in name:
            return K
    return None


class TumSource:
    """A TUM RGB-D sequence as a ``FrameSource``.

    Args:
        path: the sequence folder (holding rgb.txt, depth.txt, groundtruth.txt).
        stride: keep every ``stride``-th associated frame.
        max_frames: stop after this many frames (after the stride).
        intrinsics: camera intrinsics; None = ``intrinsics.json`` in the folder, else the
            benchmark calibration by sequence name (fr1/fr2/fr3), else the ROS default.
        max_dt: largest RGB-depth time difference for a pair, seconds.
        max_pose_dt: largest time from an RGB stamp to a ground-truth pose, seconds;
            frames farther from any pose are skipped and counted.
        depth_scale: raw depth units per metre (TUM: 5000); ``intrinsics.json`` may set it.
        check_units: check the depth scale against the camera motion and height over the
            first frames (``assetmap.io.units``); the per-frame median check always runs.

    Attributes:
        n_unpaired, n_without_pose: RGB images skipped for want of depth / a pose.
        fixes: per list file (``"rgb.txt"`` ...), the lines sorted, dropped or normalised.
        floor_z: floor height of the world, metres: 0 for the benchmark's recordings
            (motion-capture world, z up), None when the name does not say fr1/fr2/fr3.
    """

    def __init__(
        self,
        path: str | Path,
        stride: int = 1,
        max_frames: int | None = None,
        intrinsics: CameraIntrinsics | None = None,
        max_dt: float = 0.02,
        max_pose_dt: float = 0.05,
        depth_scale: float | None = None,
        check_units: bool = True,
    ) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise ValueError(f"{self.path}: not a folder (a TUM sequence is a folder with rgb.txt, depth.txt)")
        for name, v in (("max_dt", max_dt), ("max_pose_dt", max_pose_dt)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{self.path}: {name} must be a non-negative number of seconds, got {v!r}")
        self.check_units = bool(check_units)
        self.unit_check: DepthUnitCheck | None = None  # the latest iteration's check (its verdict)
        rgb, rgb_fixes = read_image_list(self.path / "rgb.txt")
        depth, depth_fixes = read_image_list(self.path / "depth.txt")
        *self._traj, traj_fixes = read_trajectory_checked(self.path / "groundtruth.txt")
        self.fixes = {"rgb.txt": rgb_fixes, "depth.txt": depth_fixes, "groundtruth.txt": traj_fixes}
        self._intrinsics, file_scale, self._scale_file = self._load_intrinsics(intrinsics)
        scale = depth_scale if depth_scale is not None else file_scale if file_scale is not None else TUM_DEPTH_SCALE
        if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
            raise ValueError(f"{self.path}: depth_scale must be a positive number of units per metre, got {scale!r}")
        self.depth_scale = float(scale)
        if depth_scale is not None:
            self._scale_file = "the depth_scale option"
        self.floor_z = 0.0 if tum_intrinsics_for(self.path) is not None else None

        pairs = associate_stamps([s for s, _, _ in rgb], [s for s, _, _ in depth], max_dt)
        self.n_unpaired = len(rgb) - len(pairs)
        items = []
        self.n_without_pose = 0
        for i, j in pairs:
            stamp = rgb[i][0]
            T = interpolate_pose(*self._traj, stamp, max_pose_dt)
            if T is None:
                self.n_without_pose += 1
                continue
            items.append((stamp, self.path / rgb[i][1], self.path / depth[j][1], T, (rgb[i][2], depth[j][2])))
        if self.n_unpaired or self.n_without_pose:
            log.info(
                "%s: %d RGB images without depth within %.3f s, %d frames without a pose within %.3f s: skipped",
                self.path, self.n_unpaired, max_dt, self.n_without_pose, max_pose_dt,
            )
        if not items:
            raise ValueError(
                f"{self.path}: no frame has both depth (within {max_dt} s) and a ground-truth pose "
                f"(within {max_pose_dt} s): rgb.txt lists {len(rgb)} images, depth.txt {len(depth)}, "
                f"groundtruth.txt {len(self._traj[0])} poses from {self._traj[0][0]:.3f} to {self._traj[0][-1]:.3f} s"
            )
        self._items = [items[k] for k in select_indices(len(items), stride, max_frames)]
        self.n_available = len(items)

    def _load_intrinsics(self, given: CameraIntrinsics | None) -> tuple[CameraIntrinsics, float | None, str]:
        """(intrinsics, depth scale from intrinsics.json or None, where the scale comes from)."""
        file = self.path / "intrinsics.json"
        scale = None
        where = "the depth_scale option (TUM default 5000)"
        if file.is_file():
            model = validate(TumIntrinsicsModel, read_json(file, "intrinsics file"), file)
            scale = model.depth_scale
            if scale is not None:
                where = f"depth_scale in {file}"
            from_file = CameraIntrinsics(model.width, model.height, model.fx, model.fy, model.cx, model.cy)
            if given is None:
                self._intrinsics_from = str(file)
                return from_file, scale, where
        if given is not None:
            self._intrinsics_from = "the intrinsics option"
            return given, scale, where
        K = tum_intrinsics_for(self.path)
        self._intrinsics_from = "the benchmark calibration for this sequence name"
        if K is None:
            log.warning(
                "%s: no intrinsics.json and the name says no fr1/fr2/fr3; using the ROS default "
                "fx=fy=525, cx=319.5, cy=239.5", self.path,
            )
            K = TUM_DEFAULT_INTRINSICS
            self._intrinsics_from = "the ROS default"
        return K, scale, where

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intrinsics

    @property
    def stamps(self) -> list[float]:
        """RGB timestamps of the frames the iteration yields, seconds."""
        return [it[0] for it in self._items]

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[Frame]:
        units = DepthUnitCheck(
            str(self.path), self.depth_scale, "per_metre", f"{self._scale_file} (now {self.depth_scale:g} units per metre)",
            floor_z=self.floor_z, poses=str(self.path / "groundtruth.txt"), intrinsics=self._intrinsics_from,
        ) if self.check_units else None
        self.unit_check = units
        return checked(self._frames(), units)

    def _frames(self) -> Iterator[Frame]:
        K = self._intrinsics
        size = (K.width, K.height, f"intrinsics from {self._intrinsics_from}")
        for index, (stamp, rgb_path, depth_path, T, lines) in enumerate(self._items):
            try:
                rgb = read_rgb(rgb_path, expected=size)
                depth = read_depth_png(depth_path, 1.0 / self.depth_scale, expected=size)
            except ValueError as e:
                listed = f"{self.path / 'rgb.txt'}:{lines[0]}, {self.path / 'depth.txt'}:{lines[1]}"
                raise ValueError(f"{e} (frame {index}, listed at {listed})") from None
            where = f"{depth_path} (frame {index})"
            check_depth_units(depth, where, fix=f"{self._scale_file} (now {self.depth_scale:g} units per metre)")
            yield Frame(index, stamp, rgb, depth, K, T, source=str(rgb_path))
