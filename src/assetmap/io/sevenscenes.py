"""Microsoft 7-Scenes (``seq-XX/frame-XXXXXX.color.png / .depth.png / .pose.txt``).

Conventions (see ``docs/datasets.md``):
- colour 640 x 480 PNG; depth 640 x 480 uint16 millimetres, 0 and 65535 = invalid;
- pose: 4 x 4 camera-to-world text, metres, in the KinectFusion world of the scene
  (NOT z-up: align with ``assetmap.io.gravity``);
- default intrinsics fx = fy = 585, cx = 320, cy = 240 (the dataset's stated depth
  camera). Colour and depth are NOT registered to each other in this dataset: the
  colour image is offset by the Kinect's colour-depth baseline (a few pixels), which
  this reader does not correct;
- no timestamps: ``stamp = frame number / fps``, sequences concatenated in name order.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from assetmap.geometry.camera import CameraIntrinsics
from assetmap.io.open import read_depth_png, read_rgb, select_indices
from assetmap.io.scannet import read_matrix
from assetmap.io.units import DepthUnitCheck, check_depth_units, checked
from assetmap.types import Frame

log = logging.getLogger(__name__)

SEVENSCENES_INTRINSICS = CameraIntrinsics(640, 480, 585.0, 585.0, 320.0, 240.0)
_FRAME = re.compile(r"frame-(\d+)\.color\.png$")
# The files round poses to about 6 digits; a rotation further from orthonormal is damaged.
_ORTHO_TOL = 1e-3


class SevenScenesSource:
    """A 7-Scenes scene (all its ``seq-*`` folders) or one sequence as a ``FrameSource``.

    Args:
        path: a scene folder holding ``seq-XX/`` folders, or one ``seq-XX`` folder.
        stride: keep every ``stride``-th frame.
        max_frames: stop after this many frames.
        sequences: names of the ``seq-XX`` folders to read (None = all, in name order).
        intrinsics: override the default intrinsics.
        depth_scale: raw depth units per metre (7-Scenes: 1000).
        fps: frame rate used for timestamps.
        check_units: check the depth scale against the camera motion over the first
            frames (``assetmap.io.units``); the per-frame median check always runs.
    """

    def __init__(
        self,
        path: str | Path,
        stride: int = 1,
        max_frames: int | None = None,
        sequences: list[str] | None = None,
        intrinsics: CameraIntrinsics | None = None,
        depth_scale: float = 1000.0,
        fps: float = 30.0,
        check_units: bool = True,
    ) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise ValueError(f"{self.path}: not a folder")
        for name, v in (("depth_scale", depth_scale), ("fps", fps)):
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"{self.path}: {name} must be a positive number, got {v!r}")
        self.depth_scale = float(depth_scale)
        self.fps = float(fps)
        self.check_units = bool(check_units)
        self.unit_check: DepthUnitCheck | None = None  # the latest iteration's check (its verdict)
        self.floor_z = None  # the KinectFusion world: not z-up
        self._given_intrinsics = intrinsics is not None
        self._intrinsics = intrinsics or SEVENSCENES_INTRINSICS
        if any(self.path.glob("frame-*.color.png")):
            seq_dirs = [self.path]
        else:
            seq_dirs = sorted(p for p in self.path.glob("seq-*") if p.is_dir())
            if sequences is not None:
                missing = set(sequences) - {p.name for p in seq_dirs}
                if missing:
                    raise ValueError(f"{self.path}: no sequence folder {', '.join(sorted(missing))}")
                seq_dirs = [p for p in seq_dirs if p.name in set(sequences)]
        items = []
        offset = 0.0
        self.n_invalid_pose = 0
        for seq in seq_dirs:
            by_number: dict[int, Path] = {}
            for p in seq.iterdir():
                m = _FRAME.match(p.name)
                if m:
                    number = int(m.group(1))
                    if number in by_number:
                        raise ValueError(f"{p}: frame number {number} is also {by_number[number].name} (one file per frame)")
                    by_number[number] = p
            numbered = sorted(by_number.items())
            for number, color in numbered:
                stem = color.name[: -len(".color.png")]
                pose_path = seq / f"{stem}.pose.txt"
                T = read_matrix(pose_path)
                if not np.all(np.isfinite(T)):
                    # Rare in 7-Scenes, but a lost pose must not reach the map.
                    self.n_invalid_pose += 1
                    continue
                R = T[:3, :3]
                if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6) or not np.allclose(R @ R.T, np.eye(3), atol=_ORTHO_TOL) \
                        or np.linalg.det(R) < 0:
                    raise ValueError(f"{pose_path}: not a rigid camera-to-world transform (rotation not orthonormal "
                                     "or bottom row not 0 0 0 1)")
                # Poses are written with ~6 digits: re-orthonormalise the rotation.
                U, _, Vt = np.linalg.svd(R)
                T[:3, :3] = U @ Vt
                items.append((offset + number / self.fps, color, seq / f"{stem}.depth.png", T, pose_path))
            if numbered:
                offset += (numbered[-1][0] + 1) / self.fps
        if not items:
            raise ValueError(f"{self.path}: no frame-XXXXXX.color.png files (in it or in seq-*/)")
        self.n_available = len(items)
        if self.n_invalid_pose:
            log.info("%s: %d frames with a non-finite pose skipped", self.path, self.n_invalid_pose)
        self._items = [items[k] for k in select_indices(len(items), stride, max_frames)]

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intrinsics

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[Frame]:
        fix = f"depth_scale (now {self.depth_scale:g} units per metre)"
        units = DepthUnitCheck(str(self.path), self.depth_scale, "per_metre", fix,
                               poses=lambda i: str(self._items[i][4]),
                               intrinsics="the intrinsics option" if self._given_intrinsics else "the 7-Scenes default",
                               ) if self.check_units else None
        self.unit_check = units
        return checked(self._frames(fix), units)

    def _frames(self, fix: str) -> Iterator[Frame]:
        K = self._intrinsics
        size = (K.width, K.height)
        for index, (stamp, color_path, depth_path, T, _pose_path) in enumerate(self._items):
            depth = read_depth_png(depth_path, 1.0 / self.depth_scale, invalid=65535, expected=size)
            rgb = read_rgb(color_path, expected=size)
            check_depth_units(depth, f"{depth_path} (frame {index})", fix=fix)
            yield Frame(index, stamp, rgb, depth, K, T, source=str(color_path))
