"""ScanNet scenes exported by its SensReader (``color/``, ``depth/``, ``pose/``, ``intrinsic/``).

Conventions (see ``docs/datasets.md``):
- ``color/<i>.jpg`` (1296 x 968) and ``depth/<i>.png`` (640 x 480, uint16 millimetres,
  0 = invalid) for frame number ``i``; frames ordered by number.
- ``pose/<i>.txt``: 4 x 4 camera-to-world (OpenCV camera axes), metres; lost-tracking
  frames hold ``-inf``: they are skipped and counted.
- ``intrinsic/intrinsic_depth.txt``: 4 x 4 (upper-left 3 x 3 = K) of the depth camera.
  Colour is resized to the depth size and the frame uses the depth intrinsics (ScanNet's
  exported colour is approximately registered to depth after resizing); without that
  file the colour intrinsics are scaled to the depth size.
- no timestamps in the export: ``stamp = i / fps``. The world frame is the scan's, z-up
  only approximately (ScanNet aligns scans to gravity with ``axisAlignment`` in the
  scene's .txt, which this reader does not apply).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from assetmap.geometry.camera import CameraIntrinsics
from assetmap.io.open import check_depth_units, read_depth_png, read_rgb, select_indices
from assetmap.types import Frame

log = logging.getLogger(__name__)


def read_matrix(path: Path, shape: tuple[int, int] = (4, 4)) -> np.ndarray:
    """Read a whitespace-separated matrix text file (may hold ``-inf``).

    Raises:
        ValueError: naming the file when it is missing or not of ``shape``.
    """
    try:
        values = [float(x) for x in path.read_text().split()]
    except FileNotFoundError:
        raise ValueError(f"{path}: not found") from None
    except ValueError as e:
        raise ValueError(f"{path}: not a numeric matrix ({e})") from None
    if len(values) != shape[0] * shape[1]:
        raise ValueError(f"{path}: expected {shape[0]}x{shape[1]} values, got {len(values)}")
    return np.asarray(values, dtype=np.float64).reshape(shape)


def intrinsics_from_matrix(M: np.ndarray, width: int, height: int) -> CameraIntrinsics:
    return CameraIntrinsics(width, height, M[0, 0], M[1, 1], M[0, 2], M[1, 2])


def _frame_number(p: Path) -> int:
    try:
        return int(p.stem)
    except ValueError:
        raise ValueError(f"{p}: ScanNet frame files are named <number>{p.suffix}") from None


class ScanNetSource:
    """A ScanNet exported scene as a ``FrameSource``.

    Args:
        path: the scene folder holding ``color/``, ``depth/``, ``pose/``, ``intrinsic/``.
        stride: keep every ``stride``-th frame (of those with a finite pose).
        max_frames: stop after this many frames.
        intrinsics: override the intrinsics of the (depth-sized) frames.
        depth_scale: raw depth units per metre (ScanNet: 1000).
        fps: frame rate used for timestamps (the export has none).
    """

    def __init__(
        self,
        path: str | Path,
        stride: int = 1,
        max_frames: int | None = None,
        intrinsics: CameraIntrinsics | None = None,
        depth_scale: float = 1000.0,
        fps: float = 30.0,
    ) -> None:
        self.path = Path(path)
        for sub in ("color", "depth", "pose"):
            if not (self.path / sub).is_dir():
                raise ValueError(f"{self.path}: missing {sub}/ (a ScanNet export has color/, depth/, pose/, intrinsic/)")
        if depth_scale <= 0 or fps <= 0:
            raise ValueError(f"{self.path}: depth_scale and fps must be positive")
        self.depth_scale = float(depth_scale)
        self.fps = float(fps)
        depth_files = sorted(self.path.glob("depth/*.png"), key=_frame_number)
        if not depth_files:
            raise ValueError(f"{self.path / 'depth'}: no depth PNGs")
        self._intrinsics = intrinsics or self._load_intrinsics(depth_files[0])
        items = []
        self.n_invalid_pose = 0
        for d in depth_files:
            i = _frame_number(d)
            pose_file = self.path / "pose" / f"{i}.txt"
            T = read_matrix(pose_file)
            if not np.all(np.isfinite(T)):
                self.n_invalid_pose += 1
                continue
            items.append((i, self.path / "color" / f"{i}.jpg", d, T, pose_file))
        if self.n_invalid_pose:
            log.info("%s: %d frames with an invalid (-inf) pose skipped", self.path, self.n_invalid_pose)
        if not items:
            raise ValueError(f"{self.path}: every pose is invalid (-inf)")
        self.n_available = len(items)
        self._items = [items[k] for k in select_indices(len(items), stride, max_frames)]

    def _load_intrinsics(self, first_depth: Path) -> CameraIntrinsics:
        from PIL import Image

        with Image.open(first_depth) as img:
            w, h = img.size
        f_depth = self.path / "intrinsic" / "intrinsic_depth.txt"
        if f_depth.is_file():
            return intrinsics_from_matrix(read_matrix(f_depth), w, h)
        f_color = self.path / "intrinsic" / "intrinsic_color.txt"
        if not f_color.is_file():
            raise ValueError(f"{self.path / 'intrinsic'}: neither intrinsic_depth.txt nor intrinsic_color.txt found")
        firsts = sorted(self.path.glob("color/*.jpg"), key=_frame_number)
        if not firsts:
            raise ValueError(f"{self.path / 'color'}: no colour JPEGs")
        with Image.open(firsts[0]) as img:
            cw, ch = img.size
        M = read_matrix(f_color)
        sx, sy = w / cw, h / ch
        return CameraIntrinsics(w, h, M[0, 0] * sx, M[1, 1] * sy, (M[0, 2] + 0.5) * sx - 0.5, (M[1, 2] + 0.5) * sy - 0.5)

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intrinsics

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[Frame]:
        K = self._intrinsics
        for index, (number, color_path, depth_path, T, pose_file) in enumerate(self._items):
            depth = read_depth_png(depth_path, 1.0 / self.depth_scale)
            where = f"{depth_path} (frame {index})"
            if depth.shape != K.shape:
                raise ValueError(f"{where}: depth size {depth.shape} differs from the intrinsics' {K.shape}")
            rgb = read_rgb(color_path, size=(K.width, K.height))
            check_depth_units(depth, where, fix=f"depth_scale (now {self.depth_scale:g} units per metre)")
            try:
                yield Frame(index, number / self.fps, rgb, depth, K, T, source=str(color_path))
            except ValueError as e:
                raise ValueError(f"{pose_file}: {e}") from None
