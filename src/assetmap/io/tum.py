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

import json
import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from assetmap.geometry.camera import CameraIntrinsics
from assetmap.io.open import (
    associate_stamps,
    check_depth_units,
    interpolate_pose,
    read_depth_png,
    read_rgb,
    select_indices,
)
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


def read_stamped_list(path: Path) -> list[tuple[float, list[str]]]:
    """Parse a TUM list file: ``timestamp field ...`` per line, ``#`` comments skipped.

    Raises:
        ValueError: naming the file and line for a missing file or a bad timestamp.
    """
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ValueError(f"{path}: not found (a TUM sequence needs rgb.txt, depth.txt, groundtruth.txt)") from None
    rows = []
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        try:
            stamp = float(parts[0])
        except ValueError:
            raise ValueError(f"{path}:{lineno}: bad timestamp {parts[0]!r}") from None
        if not np.isfinite(stamp):
            raise ValueError(f"{path}:{lineno}: timestamp is not finite")
        rows.append((stamp, parts[1:]))
    return rows


def read_trajectory(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a TUM trajectory file.

    Returns:
        stamps (N,) seconds sorted, positions (N, 3) metres, quaternions (N, 4) x y z w.

    Raises:
        ValueError: naming the file and line of a malformed or non-finite row.
    """
    rows = read_stamped_list(path)
    stamps, pos, quat = [], [], []
    for k, (stamp, fields) in enumerate(rows):
        if len(fields) != 7:
            raise ValueError(f"{path}: pose row {k} has {len(fields) + 1} values, expected 8 (timestamp tx ty tz qx qy qz qw)")
        try:
            v = np.array([float(x) for x in fields])
        except ValueError:
            raise ValueError(f"{path}: pose row {k} is not numeric") from None
        if not np.all(np.isfinite(v)) or np.linalg.norm(v[3:]) < 1e-6:
            log.warning("%s: pose row %d (t=%.4f) is invalid; skipped", path, k, stamp)
            continue
        stamps.append(stamp)
        pos.append(v[:3])
        quat.append(v[3:] / np.linalg.norm(v[3:]))
    if not stamps:
        raise ValueError(f"{path}: no valid poses")
    order = np.argsort(stamps, kind="stable")
    return np.asarray(stamps)[order], np.asarray(pos)[order], np.asarray(quat)[order]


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
    ) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise ValueError(f"{self.path}: not a folder (a TUM sequence is a folder with rgb.txt, depth.txt)")
        rgb = read_stamped_list(self.path / "rgb.txt")
        depth = read_stamped_list(self.path / "depth.txt")
        self._traj = read_trajectory(self.path / "groundtruth.txt")
        self._intrinsics, file_scale = self._load_intrinsics(intrinsics)
        self.depth_scale = float(depth_scale or file_scale or TUM_DEPTH_SCALE)
        if self.depth_scale <= 0:
            raise ValueError(f"{self.path}: depth_scale must be positive, got {self.depth_scale}")

        pairs = associate_stamps([s for s, _ in rgb], [s for s, _ in depth], max_dt)
        self.n_unpaired = len(rgb) - len(pairs)
        items = []
        self.n_without_pose = 0
        for i, j in pairs:
            stamp = rgb[i][0]
            T = interpolate_pose(*self._traj, stamp, max_pose_dt)
            if T is None:
                self.n_without_pose += 1
                continue
            items.append((stamp, self.path / rgb[i][1][0], self.path / depth[j][1][0], T))
        if self.n_unpaired or self.n_without_pose:
            log.info(
                "%s: %d RGB images without depth within %.3f s, %d frames without a pose within %.3f s: skipped",
                self.path, self.n_unpaired, max_dt, self.n_without_pose, max_pose_dt,
            )
        if not items:
            raise ValueError(
                f"{self.path}: no frame has both depth (within {max_dt} s) and a ground-truth pose "
                f"(within {max_pose_dt} s); {len(rgb)} RGB, {len(depth)} depth images"
            )
        self._items = [items[k] for k in select_indices(len(items), stride, max_frames)]
        self.n_available = len(items)

    def _load_intrinsics(self, given: CameraIntrinsics | None) -> tuple[CameraIntrinsics, float | None]:
        file = self.path / "intrinsics.json"
        scale = None
        if file.is_file():
            try:
                d = json.loads(file.read_text())
                scale = d.get("depth_scale")
                from_file = CameraIntrinsics.from_dict(d)
            except (json.JSONDecodeError, ValueError, TypeError) as e:
                raise ValueError(f"{file}: bad intrinsics ({e})") from None
            if given is None:
                return from_file, scale
        if given is not None:
            return given, scale
        K = tum_intrinsics_for(self.path)
        if K is None:
            log.warning(
                "%s: no intrinsics.json and the name says no fr1/fr2/fr3; using the ROS default "
                "fx=fy=525, cx=319.5, cy=239.5", self.path,
            )
            K = TUM_DEFAULT_INTRINSICS
        return K, scale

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
        K = self._intrinsics
        for index, (stamp, rgb_path, depth_path, T) in enumerate(self._items):
            rgb = read_rgb(rgb_path)
            depth = read_depth_png(depth_path, 1.0 / self.depth_scale)
            where = f"{depth_path} (frame {index})"
            if depth.shape != K.shape or rgb.shape[:2] != K.shape:
                raise ValueError(
                    f"{where}: rgb {rgb.shape[:2]} / depth {depth.shape} do not match the intrinsics' "
                    f"{K.shape} (height, width)"
                )
            check_depth_units(depth, where, fix=f"depth_scale (now {self.depth_scale:g} units per metre)")
            yield Frame(index, stamp, rgb, depth, K, T, source=str(rgb_path))
