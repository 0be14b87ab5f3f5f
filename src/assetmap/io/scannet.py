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
from assetmap.io.atomic import read_text
from assetmap.io.open import open_image, read_depth_png, read_rgb, select_indices
from assetmap.io.units import DepthUnitCheck, check_depth_units, checked
from assetmap.types import Frame

log = logging.getLogger(__name__)


def read_matrix(path: Path, shape: tuple[int, int] = (4, 4)) -> np.ndarray:
    """Read a whitespace-separated matrix text file (may hold ``-inf``).

    Raises:
        ValueError: naming the file (and line) when it is missing, not text, not numeric
            or not of ``shape``.
    """
    if not path.exists():
        raise ValueError(f"{path}: not found")
    values = []
    for lineno, line in enumerate(read_text(path, "matrix file").splitlines(), 1):
        for token in line.split():
            try:
                values.append(float(token))
            except ValueError:
                raise ValueError(f"{path}:{lineno}: not a numeric matrix (bad value {token[:40]!r})") from None
    if len(values) != shape[0] * shape[1]:
        raise ValueError(f"{path}: expected {shape[0]}x{shape[1]} values, got {len(values)}")
    return np.asarray(values, dtype=np.float64).reshape(shape)


def intrinsics_from_matrix(M: np.ndarray, width: int, height: int, path: Path | str = "intrinsics") -> CameraIntrinsics:
    """Intrinsics of a (4, 4) or (3, 3) matrix whose upper-left 3 x 3 is K; errors name ``path``."""
    try:
        return CameraIntrinsics(width, height, M[0, 0], M[1, 1], M[0, 2], M[1, 2])
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


def _image_size(path: Path, what: str) -> tuple[int, int]:
    """(width, height) from an image's header; errors name the file."""
    img = open_image(path, what)
    try:
        return img.size
    finally:
        img.close()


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
        check_units: check the depth scale against the camera motion over the first
            frames (``assetmap.io.units``); the per-frame median check always runs.
    """

    def __init__(
        self,
        path: str | Path,
        stride: int = 1,
        max_frames: int | None = None,
        intrinsics: CameraIntrinsics | None = None,
        depth_scale: float = 1000.0,
        fps: float = 30.0,
        check_units: bool = True,
    ) -> None:
        self.path = Path(path)
        for sub in ("color", "depth", "pose"):
            if not (self.path / sub).is_dir():
                raise ValueError(f"{self.path}: missing {sub}/ (a ScanNet export has color/, depth/, pose/, intrinsic/)")
        for name, v in (("depth_scale", depth_scale), ("fps", fps)):
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"{self.path}: {name} must be a positive number, got {v!r}")
        self.depth_scale = float(depth_scale)
        self.fps = float(fps)
        self.check_units = bool(check_units)
        self.unit_check: DepthUnitCheck | None = None  # the latest iteration's check (its verdict)
        self.floor_z = None  # the scan's own frame: z roughly up, floor height unknown
        numbered: dict[int, Path] = {}
        for d in self.path.glob("depth/*.png"):
            i = _frame_number(d)
            if i in numbered:
                raise ValueError(f"{d}: frame number {i} is also {numbered[i].name} (one file per frame)")
            numbered[i] = d
        if not numbered:
            raise ValueError(f"{self.path / 'depth'}: no depth PNGs")
        depth_files = [numbered[i] for i in sorted(numbered)]
        self._intrinsics_from = "the intrinsics option"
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
            if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
                raise ValueError(f"{pose_file}: bottom row must be 0 0 0 1, got {T[3].tolist()}")
            items.append((i, self.path / "color" / f"{i}.jpg", d, T, pose_file))
        if self.n_invalid_pose:
            log.info("%s: %d frames with an invalid (-inf) pose skipped", self.path, self.n_invalid_pose)
        if not items:
            raise ValueError(f"{self.path}: every pose is invalid (-inf)")
        self.n_available = len(items)
        self._items = [items[k] for k in select_indices(len(items), stride, max_frames)]

    def _load_intrinsics(self, first_depth: Path) -> CameraIntrinsics:
        w, h = _image_size(first_depth, "depth")
        f_depth = self.path / "intrinsic" / "intrinsic_depth.txt"
        if f_depth.is_file():
            self._intrinsics_from = str(f_depth)
            return intrinsics_from_matrix(read_matrix(f_depth), w, h, f_depth)
        f_color = self.path / "intrinsic" / "intrinsic_color.txt"
        if not f_color.is_file():
            raise ValueError(f"{self.path / 'intrinsic'}: neither intrinsic_depth.txt nor intrinsic_color.txt found")
        firsts = sorted(self.path.glob("color/*.jpg"), key=_frame_number)
        if not firsts:
            raise ValueError(f"{self.path / 'color'}: no colour JPEGs")
        cw, ch = _image_size(firsts[0], "colour")
        M = read_matrix(f_color)
        self._intrinsics_from = f"{f_color} scaled to {first_depth}'s size"
        sx, sy = w / cw, h / ch
        try:
            return CameraIntrinsics(w, h, M[0, 0] * sx, M[1, 1] * sy, (M[0, 2] + 0.5) * sx - 0.5, (M[1, 2] + 0.5) * sy - 0.5)
        except ValueError as e:
            raise ValueError(f"{f_color}: {e}") from None

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intrinsics

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[Frame]:
        fix = f"depth_scale (now {self.depth_scale:g} units per metre)"
        units = DepthUnitCheck(str(self.path), self.depth_scale, "per_metre", fix,
                               poses=lambda i: str(self._items[i][4]), intrinsics=self._intrinsics_from,
                               ) if self.check_units else None
        self.unit_check = units
        return checked(self._frames(fix), units)

    def _frames(self, fix: str) -> Iterator[Frame]:
        K = self._intrinsics
        for index, (number, color_path, depth_path, T, pose_file) in enumerate(self._items):
            depth = read_depth_png(depth_path, 1.0 / self.depth_scale, expected=(K.width, K.height))
            where = f"{depth_path} (frame {index})"
            rgb = read_rgb(color_path, size=(K.width, K.height))
            check_depth_units(depth, where, fix=fix)
            try:
                yield Frame(index, number / self.fps, rgb, depth, K, T, source=str(color_path))
            except ValueError as e:
                raise ValueError(f"{pose_file}: {e}") from None
