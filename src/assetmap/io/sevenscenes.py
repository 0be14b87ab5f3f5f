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
from assetmap.io.open import check_depth_units, read_depth_png, read_rgb, select_indices
from assetmap.io.scannet import read_matrix
from assetmap.types import Frame

log = logging.getLogger(__name__)

SEVENSCENES_INTRINSICS = CameraIntrinsics(640, 480, 585.0, 585.0, 320.0, 240.0)
_FRAME = re.compile(r"frame-(\d+)\.color\.png$")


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
    ) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise ValueError(f"{self.path}: not a folder")
        if depth_scale <= 0 or fps <= 0:
            raise ValueError(f"{self.path}: depth_scale and fps must be positive")
        self.depth_scale = float(depth_scale)
        self.fps = float(fps)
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
            numbered = []
            for p in seq.iterdir():
                m = _FRAME.match(p.name)
                if m:
                    numbered.append((int(m.group(1)), p))
            numbered.sort()
            for number, color in numbered:
                stem = color.name[: -len(".color.png")]
                pose_path = seq / f"{stem}.pose.txt"
                T = read_matrix(pose_path)
                if not np.all(np.isfinite(T)):
                    # Rare in 7-Scenes, but a lost pose must not reach the map.
                    self.n_invalid_pose += 1
                    continue
                # Poses are written with ~6 digits: re-orthonormalise the rotation.
                U, _, Vt = np.linalg.svd(T[:3, :3])
                T[:3, :3] = U @ Vt
                items.append((offset + number / self.fps, color, seq / f"{stem}.depth.png", T))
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
        K = self._intrinsics
        for index, (stamp, color_path, depth_path, T) in enumerate(self._items):
            depth = read_depth_png(depth_path, 1.0 / self.depth_scale, invalid=65535)
            rgb = read_rgb(color_path)
            where = f"{depth_path} (frame {index})"
            if depth.shape != K.shape or rgb.shape[:2] != K.shape:
                raise ValueError(f"{where}: rgb {rgb.shape[:2]} / depth {depth.shape} differ from the intrinsics' {K.shape}")
            check_depth_units(depth, where, fix=f"depth_scale (now {self.depth_scale:g} units per metre)")
            yield Frame(index, stamp, rgb, depth, K, T, source=str(color_path))
