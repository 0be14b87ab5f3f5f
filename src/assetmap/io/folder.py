"""The project's own sequence folder format (``assetmap.sequence/1``): reader and writer.

Layout (documented in ``docs/format-sequence.md``)::

    SEQ/
      sequence.json          schema, name, source, intrinsics, depth_scale, frames
      rgb/000000.png         8-bit RGB
      depth/000000.png       16-bit depth, ``depth_scale`` units per metre (1000: mm); 0 = invalid
      frames.jsonl           journal of written frames while a writer is open (removed on close)
      gt/objects.json        optional ground-truth objects (``assetmap.gt/1``)
      gt/poses.json          optional ground-truth ``T_world_cam`` per frame
      gt/instances/000000.png  optional uint16 instance ids (0 = background)

The writer appends one journal line per frame after the frame's images are on disk,
so a sequence whose writer was interrupted still reads: the reader takes the frames
of ``sequence.json`` and, when the sequence is not marked complete, the journal's.
"""

from __future__ import annotations

import io
import json
import logging
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from assetmap.geometry.camera import CameraIntrinsics
from assetmap.geometry.se3 import check_transform
from assetmap.io.atomic import read_json, write_json
from assetmap.types import Frame

log = logging.getLogger(__name__)

SEQUENCE_SCHEMA = "assetmap.sequence/1"
GT_SCHEMA = "assetmap.gt/1"
GT_POSES_SCHEMA = "assetmap.gt_poses/1"
JOURNAL = "frames.jsonl"

__all__ = [
    "GT_SCHEMA",
    "SEQUENCE_SCHEMA",
    "FolderSequenceWriter",
    "FolderSource",
    "load_gt_objects",
    "load_gt_poses",
    "read_depth_png",
    "read_rgb_png",
    "write_gt_objects",
]


# --------------------------------------------------------------------------- images


def _write_png(path: Path, array: np.ndarray, compress_level: int = 1) -> None:
    """Write a PNG through a temporary file and a rename (no partial files on interruption)."""
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG", compress_level=compress_level)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(buf.getvalue())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _open_image(path: Path, what: str) -> Image.Image:
    if not path.is_file():
        raise ValueError(f"{path}: {what} file not found")
    try:
        img = Image.open(path)
        img.load()
    except (OSError, SyntaxError, ValueError) as e:
        raise ValueError(f"{path}: unreadable {what} PNG ({e})") from None
    return img


def read_rgb_png(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an 8-bit PNG (grey or RGBA are converted)."""
    path = Path(path)
    img = _open_image(path, "rgb")
    if img.mode != "RGB":
        img = img.convert("RGB")
    return np.asarray(img, dtype=np.uint8)


def read_uint16_png(path: str | Path, what: str = "depth") -> np.ndarray:
    """(H, W) uint16 of a 16-bit single-channel PNG."""
    path = Path(path)
    img = _open_image(path, what)
    arr = np.asarray(img)
    if arr.ndim != 2:
        raise ValueError(f"{path}: {what} PNG must be single-channel, got shape {arr.shape}")
    if arr.dtype == np.uint8:
        raise ValueError(f"{path}: {what} PNG must be 16-bit, got 8-bit")
    return arr.astype(np.uint16, copy=False)


def read_depth_png(path: str | Path, depth_scale: float = 1000.0) -> np.ndarray:
    """(H, W) float32 depth in metres of a 16-bit PNG (``depth_scale`` units per metre)."""
    return (read_uint16_png(path, "depth").astype(np.float32) / np.float32(depth_scale)).astype(np.float32)


def encode_depth(depth_m: np.ndarray, depth_scale: float = 1000.0) -> np.ndarray:
    """(H, W) uint16 of metric depth; invalid, negative or out-of-range values become 0."""
    d = np.asarray(depth_m, dtype=np.float64) * depth_scale
    d = np.where(np.isfinite(d) & (d > 0) & (d < 65535.5), np.rint(d), 0.0)
    return d.astype(np.uint16)


# --------------------------------------------------------------------------- writer


class FolderSequenceWriter:
    """Write a sequence folder frame by frame.

    ``write(frame)`` stores the RGB and depth PNGs, then appends the frame to a journal;
    ``close()`` writes ``sequence.json`` atomically (and ``gt/poses.json`` when
    ground-truth poses were given) and removes the journal. Usable as a context manager.

    Args:
        out_dir: sequence folder (created; existing frames in it are overwritten).
        intrinsics: intrinsics of every frame.
        name: sequence name recorded in ``sequence.json``.
        source: where the data came from (dataset path, ``"synthetic"`` ...).
        depth_scale: PNG units per metre (1000 = millimetres).
        metadata: extra JSON-able information stored under ``"metadata"``.
        background: encode and write the PNGs in a worker thread (PNG compression
            releases the GIL, so it overlaps with the caller's next frame); ``write``
            then returns at once and errors surface at a later ``write`` or ``close``.
            The arrays given to ``write`` must not be modified afterwards.
    """

    def __init__(
        self,
        out_dir: str | Path,
        intrinsics: CameraIntrinsics,
        name: str = "",
        source: str = "",
        depth_scale: float = 1000.0,
        metadata: dict[str, Any] | None = None,
        background: bool = False,
    ) -> None:
        if not depth_scale > 0:
            raise ValueError(f"FolderSequenceWriter: depth_scale must be positive, got {depth_scale}")
        self.out_dir = Path(out_dir)
        self.intrinsics = intrinsics
        self.name = name or self.out_dir.name
        self.source = source
        self.depth_scale = float(depth_scale)
        self.metadata = dict(metadata or {})
        self._frames: list[dict[str, Any]] = []
        self._gt_poses: list[list[list[float]] | None] = []
        self._closed = False
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.out_dir / JOURNAL).unlink(missing_ok=True)
        self._write_header(complete=False)
        self._journal = open(self.out_dir / JOURNAL, "a", encoding="utf-8")  # noqa: SIM115
        self._pool = None
        self._pending: list = []
        if background:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="seq-writer")

    def __enter__(self) -> FolderSequenceWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __len__(self) -> int:
        return len(self._frames)

    def write(
        self,
        frame: Frame,
        T_world_cam_gt: np.ndarray | None = None,
        instances: np.ndarray | None = None,
    ) -> None:
        """Store one frame (its index in the folder is the number of frames written so far).

        Args:
            frame: the frame; its ``T_world_cam`` is the pose handed to the mapper.
            T_world_cam_gt: optional (4, 4) ground-truth pose, saved in ``gt/poses.json``.
            instances: optional (H, W) uint16 ground-truth instance ids.
        """
        if self._closed:
            raise ValueError(f"{self.out_dir}: writer is closed")
        if frame.intrinsics.shape != self.intrinsics.shape:
            raise ValueError(
                f"{self.out_dir}: frame {frame.index} size {frame.intrinsics.shape} differs from "
                f"the sequence's {self.intrinsics.shape}"
            )
        i = len(self._frames)
        stem = f"{i:06d}.png"
        entry: dict[str, Any] = {
            "index": i,
            "stamp": float(frame.stamp),
            "rgb": f"rgb/{stem}",
            "depth": f"depth/{stem}",
            "T_world_cam": np.asarray(frame.T_world_cam, dtype=np.float64).tolist(),
        }
        inst = None
        if instances is not None:
            inst = np.asarray(instances)
            if inst.shape != self.intrinsics.shape:
                raise ValueError(f"{self.out_dir}: frame {i} instance mask shape {inst.shape} != {self.intrinsics.shape}")
            entry["instances"] = f"gt/instances/{stem}"
        gt = None
        if T_world_cam_gt is not None:
            gt = check_transform(T_world_cam_gt, f"frame {i}: T_world_cam_gt").tolist()
        job = (stem, frame.rgb, frame.depth_m, inst, {**entry, "T_world_cam_gt": gt})
        if self._pool is None:
            self._store(*job)
        self._frames.append(entry)
        self._gt_poses.append(gt)
        if self._pool is None:
            return
        # At most a few frames in flight; an error of an earlier frame is raised here.
        while len(self._pending) >= 3:
            self._pending.pop(0).result()
        self._pending.append(self._pool.submit(self._store, *job))

    def _store(self, stem: str, rgb: np.ndarray, depth_m: np.ndarray, inst: np.ndarray | None, line: dict) -> None:
        """Write one frame's images, then its journal line (so listed frames are complete)."""
        _write_png(self.out_dir / "rgb" / stem, np.ascontiguousarray(rgb))
        _write_png(self.out_dir / "depth" / stem, encode_depth(depth_m, self.depth_scale))
        if inst is not None:
            _write_png(self.out_dir / "gt" / "instances" / stem, inst.astype(np.uint16))
        self._journal.write(json.dumps(line) + "\n")
        self._journal.flush()

    def close(self) -> Path:
        """Write ``sequence.json`` (and ``gt/poses.json``), remove the journal; returns the folder."""
        if self._closed:
            return self.out_dir
        if self._pool is not None:
            try:
                for f in self._pending:
                    f.result()
            finally:
                self._pending = []
                self._pool.shutdown(wait=True)
        self._journal.close()
        if any(p is not None for p in self._gt_poses):
            _write_gt_poses(self.out_dir / "gt" / "poses.json", self._frames, self._gt_poses)
        self._write_header(complete=True)
        (self.out_dir / JOURNAL).unlink(missing_ok=True)
        self._closed = True
        log.info("wrote %d frames to %s", len(self._frames), self.out_dir)
        return self.out_dir

    def _write_header(self, complete: bool) -> None:
        write_json(
            self.out_dir / "sequence.json",
            {
                "schema": SEQUENCE_SCHEMA,
                "name": self.name,
                "source": self.source,
                "complete": complete,
                "intrinsics": self.intrinsics.to_dict(),
                "depth_scale": self.depth_scale,
                "metadata": self.metadata,
                "frames": self._frames,
            },
            indent=None,
        )


def _write_gt_poses(path: Path, frames: Sequence[dict], poses: Sequence[Any]) -> None:
    write_json(
        path,
        {
            "schema": GT_POSES_SCHEMA,
            "frames": [{"index": f["index"], "stamp": f["stamp"], "T_world_cam": p} for f, p in zip(frames, poses, strict=True)],
        },
        indent=None,
    )


def write_gt_objects(path: str | Path, objects: Sequence[dict[str, Any]], metadata: dict | None = None) -> Path:
    """Write ``gt/objects.json`` (``assetmap.gt/1``) from per-object dicts (see the format doc)."""
    for i, o in enumerate(objects):
        for key in ("id", "category", "box"):
            if key not in o:
                raise ValueError(f"{path}: object {i} has no {key!r}")
    return write_json(path, {"schema": GT_SCHEMA, "metadata": metadata or {}, "objects": list(objects)})


def load_gt_objects(path: str | Path) -> list[dict[str, Any]]:
    """Ground-truth objects of a sequence folder or a ``gt/objects.json`` file.

    Returns the object dicts (``id``, ``category``, ``label``, ``family``, ``asset_id``,
    ``variant_of``, ``params``, ``T_world_object``, ``box`` with ``center``/``size``/``yaw``).
    """
    path = Path(path)
    if path.is_dir():
        path = path / "gt" / "objects.json"
    data = read_json(path, "ground-truth objects file")
    if not isinstance(data, dict) or data.get("schema") != GT_SCHEMA:
        got = data.get("schema") if isinstance(data, dict) else type(data).__name__
        raise ValueError(f"{path}: expected schema {GT_SCHEMA!r}, got {got!r}")
    objects = data.get("objects")
    if not isinstance(objects, list):
        raise ValueError(f"{path}: 'objects' must be a list")
    for i, o in enumerate(objects):
        if not isinstance(o, dict) or "box" not in o or "category" not in o:
            raise ValueError(f"{path}: object {i} is missing 'category' or 'box'")
    return objects


def load_gt_poses(seq_dir: str | Path) -> np.ndarray:
    """(N, 4, 4) ground-truth ``T_world_cam`` of a sequence folder, in frame order."""
    path = Path(seq_dir) / "gt" / "poses.json"
    data = read_json(path, "ground-truth poses file")
    if not isinstance(data, dict) or data.get("schema") != GT_POSES_SCHEMA:
        raise ValueError(f"{path}: expected schema {GT_POSES_SCHEMA!r}")
    try:
        return np.array([check_transform(f["T_world_cam"], f"{path}: frame {f['index']}") for f in data["frames"]])
    except (KeyError, TypeError) as e:
        raise ValueError(f"{path}: malformed frame entry ({e})") from None


# --------------------------------------------------------------------------- reader


class FolderSource:
    """Read a sequence folder lazily (one frame in memory at a time); a ``FrameSource``.

    Args:
        path: the sequence folder (or its ``sequence.json``).
        stride: take every ``stride``-th frame.
        max_frames: stop after this many frames (after the stride).
        poses: ``"recorded"`` (the poses in sequence.json: odometry, for synthetic
            sequences with drift) or ``"ground_truth"`` (``gt/poses.json``: a perfectly
            localised robot, the seed paper's assumption).
    """

    def __init__(self, path: str | Path, stride: int = 1, max_frames: int | None = None,
                 poses: str = "recorded") -> None:
        path = Path(path)
        if path.name == "sequence.json":
            path = path.parent
        if not path.is_dir():
            raise ValueError(f"{path}: sequence folder not found")
        if int(stride) < 1:
            raise ValueError(f"{path}: stride must be >= 1, got {stride}")
        if max_frames is not None and int(max_frames) < 0:
            raise ValueError(f"{path}: max_frames must be >= 0, got {max_frames}")
        self.path = path
        meta_path = path / "sequence.json"
        meta = read_json(meta_path, "sequence file")
        if not isinstance(meta, dict) or meta.get("schema") != SEQUENCE_SCHEMA:
            got = meta.get("schema") if isinstance(meta, dict) else type(meta).__name__
            raise ValueError(f"{meta_path}: expected schema {SEQUENCE_SCHEMA!r}, got {got!r}")
        try:
            self._intrinsics = CameraIntrinsics.from_dict(meta["intrinsics"])
        except (KeyError, TypeError) as e:
            raise ValueError(f"{meta_path}: missing or malformed 'intrinsics' ({e})") from None
        except ValueError as e:
            raise ValueError(f"{meta_path}: {e}") from None
        self.depth_scale = float(meta.get("depth_scale", 1000.0))
        if not self.depth_scale > 0:
            raise ValueError(f"{meta_path}: depth_scale must be positive, got {self.depth_scale}")
        self.name = str(meta.get("name", path.name))
        self.source = str(meta.get("source", ""))
        self.metadata = dict(meta.get("metadata", {}))
        self.complete = bool(meta.get("complete", True))
        frames = meta.get("frames")
        if not isinstance(frames, list):
            raise ValueError(f"{meta_path}: 'frames' must be a list")
        if not self.complete:
            frames = self._recover(frames)
        for k, f in enumerate(frames):
            if not isinstance(f, dict) or not {"rgb", "depth", "T_world_cam"} <= f.keys():
                raise ValueError(f"{meta_path}: frame entry {k} needs 'rgb', 'depth' and 'T_world_cam'")
        if poses not in ("recorded", "ground_truth"):
            raise ValueError(f"{path}: poses must be 'recorded' or 'ground_truth', got {poses!r}")
        self._gt_poses = load_gt_poses(path) if poses == "ground_truth" else None
        self._all_frames = frames
        selected = frames[:: int(stride)]
        if max_frames is not None:
            selected = selected[: int(max_frames)]
        self._frames = selected

    def _recover(self, frames: list) -> list:
        """Frames of an interrupted writer: the journal's complete lines."""
        journal = self.path / JOURNAL
        if not journal.is_file():
            return frames
        recovered = list(frames)
        known = {f.get("index") for f in frames if isinstance(f, dict)}
        for line in journal.read_text(encoding="utf-8").splitlines():
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                break  # a line cut by the interruption
            if entry.get("index") not in known:
                recovered.append(entry)
        log.warning("%s: sequence was not closed; recovered %d frames from the journal", self.path, len(recovered))
        return recovered

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intrinsics

    def __len__(self) -> int:
        return len(self._frames)

    def __iter__(self) -> Iterator[Frame]:
        for k in range(len(self._frames)):
            yield self[k]

    def __getitem__(self, k: int) -> Frame:
        """The ``k``-th selected frame, read from disk."""
        entry = self._frames[k]
        index = int(entry.get("index", k))
        where = f"{self.path}: frame {index}"
        rgb_path = self.path / entry["rgb"]
        depth_path = self.path / entry["depth"]
        try:
            rgb = read_rgb_png(rgb_path)
            depth = read_depth_png(depth_path, self.depth_scale)
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None
        if rgb.shape[:2] != self._intrinsics.shape:
            raise ValueError(f"{where}: {rgb_path.name} is {rgb.shape[1]}x{rgb.shape[0]}, intrinsics say {self._intrinsics.width}x{self._intrinsics.height}")
        if depth.shape != self._intrinsics.shape:
            raise ValueError(f"{where}: {depth_path.name} is {depth.shape[1]}x{depth.shape[0]}, intrinsics say {self._intrinsics.width}x{self._intrinsics.height}")
        try:
            T = np.asarray(entry["T_world_cam"], dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: T_world_cam is not a 4x4 matrix of numbers") from None
        if self._gt_poses is not None:
            if index >= len(self._gt_poses):
                raise ValueError(f"{where}: gt/poses.json has no pose for frame {index}")
            T = self._gt_poses[index]
        return Frame(
            index=index,
            stamp=float(entry.get("stamp", index)),
            rgb=rgb,
            depth_m=depth,
            intrinsics=self._intrinsics,
            T_world_cam=T,
            source=str(rgb_path),
        )

    def instance_mask(self, k: int) -> np.ndarray | None:
        """(H, W) uint16 ground-truth instance ids of the ``k``-th selected frame, or None."""
        rel = self._frames[k].get("instances")
        if rel is None:
            return None
        return read_uint16_png(self.path / rel, "instance mask")

    def gt_poses(self) -> np.ndarray | None:
        """(N, 4, 4) ground-truth poses of the selected frames, or None when not stored."""
        if not (self.path / "gt" / "poses.json").is_file():
            return None
        poses = load_gt_poses(self.path)
        idx = [int(f.get("index", k)) for k, f in enumerate(self._frames)]
        if max(idx, default=-1) >= len(poses):
            raise ValueError(f"{self.path}: gt/poses.json has {len(poses)} poses, frames go to {max(idx)}")
        return poses[idx]
