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
so the frames of a sequence whose writer was interrupted or failed are all on disk.
Such a sequence stays marked ``"complete": false``, and the reader refuses it unless
asked (``allow_incomplete=True``); it then takes the frames of ``sequence.json`` and
the journal's.
"""

from __future__ import annotations

import io
import json
import logging
import math
import operator
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from PIL import Image

from assetmap.geometry.camera import CameraIntrinsics
from assetmap.geometry.se3 import check_transform
from assetmap.io.atomic import read_json, read_text, write_json
from assetmap.io.open import open_image
from assetmap.io.schema import (
    GT_POSES_SCHEMA,
    SEQUENCE_SCHEMA,
    FrameEntryModel,
    GtPosesModel,
    SequenceModel,
    validate,
)
from assetmap.io.units import DepthUnitCheck, check_depth_units, checked
from assetmap.types import Frame

log = logging.getLogger(__name__)

GT_SCHEMA = "assetmap.gt/1"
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


def _open_image(path: Path, what: str, expected: tuple[int, int] | None) -> Image.Image:
    try:
        found = path.is_file()
    except OSError as e:  # a name too long for the file system, ...
        raise ValueError(f"{path}: cannot open {what} file ({e.strerror or e})") from None
    if not found:
        raise ValueError(f"{path}: {what} file not found")
    try:
        return open_image(path, what, expected)
    except ValueError as e:
        raise ValueError(str(e).replace(f"cannot decode {what} image", f"unreadable {what} PNG", 1)) from None


def read_rgb_png(path: str | Path, expected: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an 8-bit PNG (grey or RGBA are converted).

    Args:
        expected: refuse a file of any other (width, height), before decoding it.
    """
    path = Path(path)
    img = _open_image(path, "rgb", expected)
    try:
        if img.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
            raise ValueError(f"{path}: rgb PNG is {img.mode} (16/32-bit single channel), expected 8-bit colour")
        return np.asarray(img if img.mode == "RGB" else img.convert("RGB"), dtype=np.uint8).copy()
    finally:
        img.close()


def read_uint16_png(path: str | Path, what: str = "depth", expected: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W) uint16 of a 16-bit single-channel PNG.

    Args:
        expected: refuse a file of any other (width, height), before decoding it.
    """
    path = Path(path)
    img = _open_image(path, what, expected)
    try:
        mode = img.mode
        arr = np.asarray(img)
    finally:
        img.close()
    if arr.ndim != 2:
        raise ValueError(f"{path}: {what} PNG must be single-channel, got shape {arr.shape}")
    if arr.dtype == np.uint8 or mode in ("L", "P", "1"):
        raise ValueError(f"{path}: {what} PNG must be 16-bit, got 8-bit")
    if arr.dtype != np.uint16 and (arr.min(initial=0) < 0 or arr.max(initial=0) > 65535):
        raise ValueError(f"{path}: {what} PNG holds values outside 0-65535 (not 16-bit)")
    return arr.astype(np.uint16, copy=False)


def read_depth_png(path: str | Path, depth_scale: float = 1000.0, expected: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W) float32 depth in metres of a 16-bit PNG (``depth_scale`` units per metre)."""
    raw = read_uint16_png(path, "depth", expected)
    return (raw.astype(np.float32) / np.float32(depth_scale)).astype(np.float32)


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
    ground-truth poses were given) and removes the journal. Usable as a context manager:
    leaving the block with an exception (or a ``close()`` that fails) calls ``abort``
    instead, so a failed conversion stays marked incomplete.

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

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        if exc_type is None:
            self.close()
            return
        try:
            self.abort(f"{exc_type.__name__}: {exc}" if str(exc) else exc_type.__name__)
        except Exception as e:  # keep the original error; sequence.json already says incomplete
            log.error("%s: could not record the failure (%s); the sequence stays marked incomplete", self.out_dir, e)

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
        """Write ``sequence.json`` (and ``gt/poses.json``), remove the journal; returns the folder.

        A background write that failed is raised here, after ``abort`` marked the
        sequence incomplete.
        """
        if self._closed:
            return self.out_dir
        try:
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
        except BaseException as e:
            self.abort(f"{type(e).__name__}: {e}")
            raise
        (self.out_dir / JOURNAL).unlink(missing_ok=True)
        self._closed = True
        log.info("wrote %d frames to %s", len(self._frames), self.out_dir)
        return self.out_dir

    def abort(self, reason: str = "") -> Path:
        """Stop after a failure: ``sequence.json`` lists the frames up to the first one
        whose images are not all on disk, stays ``"complete": false`` and records
        ``reason`` under ``"error"``.

        Readers refuse such a sequence unless given ``allow_incomplete=True``.
        """
        if self._closed:
            return self.out_dir
        self._closed = True
        if self._pool is not None:
            for f in self._pending:
                try:
                    f.result()
                except Exception as e:  # the failure being recorded, or one after it
                    log.debug("%s: background write failed: %s", self.out_dir, e)
            self._pending = []
            self._pool.shutdown(wait=True)
        self._journal.close()
        journal = self.out_dir / JOURNAL
        stored = []
        try:
            for line in read_text(journal, "journal").splitlines():
                entry = json.loads(line)
                if entry.get("index") != len(stored):
                    break  # a background write failed before this frame: the sequence ends there
                entry.pop("T_world_cam_gt", None)
                stored.append(entry)
        except ValueError:  # a cut line: keep the journal, the reader recovers from it
            stored = None
        frames = stored if stored is not None else []
        gt = [g for f, g in zip(self._frames, self._gt_poses, strict=True) if stored is not None and f["index"] < len(stored)]
        if any(g is not None for g in gt):
            _write_gt_poses(self.out_dir / "gt" / "poses.json", frames, gt)
        self._write_header(complete=False, frames=frames, error=reason or "the writer was aborted")
        if stored is not None:
            journal.unlink(missing_ok=True)
        log.warning("%s: writing stopped after %d frames (%s); the sequence is marked incomplete",
                    self.out_dir, len(frames), reason or "aborted")
        return self.out_dir

    def _write_header(self, complete: bool, frames: list[dict[str, Any]] | None = None, error: str | None = None) -> None:
        header = {
            "schema": SEQUENCE_SCHEMA,
            "name": self.name,
            "source": self.source,
            "complete": complete,
            "intrinsics": self.intrinsics.to_dict(),
            "depth_scale": self.depth_scale,
            "metadata": self.metadata,
            "frames": self._frames if frames is None else frames,
        }
        if error is not None:
            header["error"] = error
        write_json(self.out_dir / "sequence.json", header, indent=None)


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
    """(N, 4, 4) ground-truth ``T_world_cam`` of a sequence folder, in frame order.

    Raises:
        ValueError: naming the file and entry: wrong schema, a malformed or non-rigid
            pose, indices that are not 0, 1, 2, ...
    """
    path = Path(seq_dir) / "gt" / "poses.json"
    data = read_json(path, "ground-truth poses file")
    if not isinstance(data, dict) or data.get("schema") != GT_POSES_SCHEMA:
        raise ValueError(f"{path}: expected schema {GT_POSES_SCHEMA!r}")
    model = validate(GtPosesModel, data, path)
    for k, f in enumerate(model.frames):
        if f.index != k:
            raise ValueError(f"{path}: frames[{k}] has index {f.index}; expected {k} (one pose per frame, in order)")
    if not model.frames:
        return np.zeros((0, 4, 4))
    return np.array([check_transform(f.T_world_cam, f"{path}: frames[{k}].T_world_cam") for k, f in enumerate(model.frames)])


# --------------------------------------------------------------------------- reader


class FolderSource:
    """Read a sequence folder lazily (one frame in memory at a time); a ``FrameSource``.

    ``sequence.json`` (and the journal of an interrupted writer) is checked against the
    schema of ``assetmap.io.schema`` when the source is opened; frames must come in
    increasing index and stamp order, each image file listed once.

    Args:
        path: the sequence folder (or its ``sequence.json``).
        stride: take every ``stride``-th frame.
        max_frames: stop after this many frames (after the stride).
        poses: ``"recorded"`` (the poses in sequence.json: odometry, for synthetic
            sequences with drift) or ``"ground_truth"`` (``gt/poses.json``: a perfectly
            localised robot, the seed paper's assumption).
        allow_incomplete: read a sequence whose writer was interrupted or failed
            (``"complete": false``: the frames fully written before it stopped) instead
            of refusing it.
        check_units: check the depth scale against the camera motion (and the floor,
            when its height is known) over the first frames (``assetmap.io.units``);
            the per-frame median check always runs.

    Attributes:
        complete: whether the writer finished; False only with ``allow_incomplete``.
        floor_z: floor height of the world, metres, when known (``metadata.floor_z``,
            or 0 for synthetic sequences); None otherwise.
    """

    def __init__(self, path: str | Path, stride: int = 1, max_frames: int | None = None,
                 poses: str = "recorded", allow_incomplete: bool = False, check_units: bool = True) -> None:
        path = Path(path)
        if path.name == "sequence.json":
            path = path.parent
        if not path.is_dir():
            raise ValueError(f"{path}: sequence folder not found")
        stride = _integer(stride, 1, f"{path}: stride")
        max_frames = None if max_frames is None else _integer(max_frames, 0, f"{path}: max_frames")
        if poses not in ("recorded", "ground_truth"):
            raise ValueError(f"{path}: poses must be 'recorded' or 'ground_truth', got {poses!r}")
        self.path = path
        self.check_units = bool(check_units)
        self.unit_check: DepthUnitCheck | None = None  # the latest iteration's check (its verdict)
        meta_path = path / "sequence.json"
        meta = read_json(meta_path, "sequence file")
        if not isinstance(meta, dict) or meta.get("schema") != SEQUENCE_SCHEMA:
            got = meta.get("schema") if isinstance(meta, dict) else type(meta).__name__
            raise ValueError(f"{meta_path}: expected schema {SEQUENCE_SCHEMA!r}, got {got!r}")
        if "intrinsics" not in meta:
            raise ValueError(f"{meta_path}: missing 'intrinsics'")
        header = validate(SequenceModel, meta, meta_path)
        K = header.intrinsics
        self._intrinsics = CameraIntrinsics(K.width, K.height, K.fx, K.fy, K.cx, K.cy)
        self.depth_scale = float(header.depth_scale)
        self.name = header.name or path.name
        self.source = header.source
        self.metadata = dict(header.metadata)
        self.complete = header.complete
        frames = [_Listed(self._index(k, f), f, f"{meta_path}: frames[{k}]") for k, f in enumerate(header.frames)]
        if not self.complete:
            frames = self._recover(frames)
            if not allow_incomplete:
                why = f" ({header.error})" if header.error else " (interrupted?)"
                raise ValueError(
                    f"{meta_path}: the sequence is incomplete: its writer did not finish{why}; "
                    f"{len(frames)} frames were fully written. Pass allow_incomplete=True "
                    "(assetmap run --allow-incomplete) to read them, or write the sequence again"
                )
        self._check_order(frames)
        self.floor_z = self._floor_z()
        self._gt_poses = load_gt_poses(path) if poses == "ground_truth" else None
        selected = frames[::stride]
        if max_frames is not None:
            selected = selected[:max_frames]
        self._frames: list[_Listed] = selected
        if self._gt_poses is not None:
            last = frames[-1].index if frames else -1
            if last >= len(self._gt_poses):
                raise ValueError(f"{path / 'gt' / 'poses.json'}: {len(self._gt_poses)} poses, but sequence.json has frames up to index {last}")

    @staticmethod
    def _index(k: int, f: FrameEntryModel) -> int:
        return k if f.index is None else f.index

    @staticmethod
    def _check_order(frames: list[_Listed]) -> None:
        """Indices and stamps strictly increasing, each image listed once (else refuse)."""
        seen: dict[str, int] = {}
        prev_index, prev_stamp = -1, -math.inf
        for index, f, where in frames:
            stamp = float(index) if f.stamp is None else f.stamp
            if index <= prev_index:
                raise ValueError(f"{where}: index {index} is not after the previous frame's {prev_index} "
                                 "(frames must be listed once each, in order)")
            if stamp <= prev_stamp:
                raise ValueError(f"{where}: stamp {stamp:.6f} s (index {index}) is not after the "
                                 f"previous frame's {prev_stamp:.6f} s")
            for rel in (f.rgb, f.depth) + ((f.instances,) if f.instances else ()):
                key = os.path.normpath(rel)
                if key in seen:
                    raise ValueError(f"{where}: {rel!r} (index {index}) is already used by the frame of index {seen[key]}")
                seen[key] = index
            prev_index, prev_stamp = index, stamp

    def _floor_z(self) -> float | None:
        floor = self.metadata.get("floor_z")
        if isinstance(floor, (int, float)) and not isinstance(floor, bool) and math.isfinite(floor):
            return float(floor)
        return 0.0 if self.source == "synthetic" else None

    def _recover(self, frames: list[_Listed]) -> list[_Listed]:
        """Frames of an interrupted writer: those listed and the journal's complete lines."""
        journal = self.path / JOURNAL
        if not journal.is_file():
            return frames
        recovered = list(frames)
        known = {f.index for f in frames}
        lines = read_text(journal, "frame journal").splitlines()
        for lineno, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                entry = json.loads(line, parse_constant=_no_constant)
            except (json.JSONDecodeError, ValueError):
                if lineno == len(lines):
                    break  # the line the interruption cut
                raise ValueError(f"{journal}:{lineno}: not a JSON line (only the last line may be cut short)") from None
            if not isinstance(entry, dict):
                raise ValueError(f"{journal}:{lineno}: expected a JSON object, got {type(entry).__name__}")
            model = validate(FrameEntryModel, entry, journal, line=lineno)
            index = model.index if model.index is not None else len(recovered)
            if index not in known:
                recovered.append(_Listed(index, model, f"{journal}:{lineno}"))
                known.add(index)
        log.warning("%s: sequence was not closed; recovered %d frames from the journal", self.path, len(recovered))
        return recovered

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intrinsics

    def __len__(self) -> int:
        return len(self._frames)

    def __iter__(self) -> Iterator[Frame]:
        units = DepthUnitCheck(
            str(self.path), self.depth_scale, "per_metre",
            f"depth_scale in {self.path / 'sequence.json'} (now {self.depth_scale:g} units per metre)",
            floor_z=self.floor_z, poses=str(self.path / ("gt/poses.json" if self._gt_poses is not None else "sequence.json")),
            intrinsics=str(self.path / "sequence.json"),
        ) if self.check_units else None
        self.unit_check = units
        return checked((self[k] for k in range(len(self._frames))), units)

    def __getitem__(self, k: int) -> Frame:
        """The ``k``-th selected frame, read from disk."""
        index, entry, listed = self._frames[k]
        where = f"{listed} (frame {index})"
        rgb_path = self.path / entry.rgb
        depth_path = self.path / entry.depth
        size = (self._intrinsics.width, self._intrinsics.height, f"intrinsics of {self.path / 'sequence.json'}")
        try:
            rgb = read_rgb_png(rgb_path, expected=size)
            depth = read_depth_png(depth_path, self.depth_scale, expected=size)
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None
        check_depth_units(depth, f"{depth_path} ({where})",
                          fix=f"depth_scale in sequence.json (now {self.depth_scale:g} units per metre)")
        T = np.asarray(entry.T_world_cam, dtype=np.float64)
        if self._gt_poses is not None:
            T = self._gt_poses[index]
        try:
            return Frame(
                index=index,
                stamp=float(index if entry.stamp is None else entry.stamp),
                rgb=rgb,
                depth_m=depth,
                intrinsics=self._intrinsics,
                T_world_cam=T,
                source=str(rgb_path),
            )
        except ValueError as e:
            raise ValueError(f"{listed}: {e}") from None

    def instance_mask(self, k: int) -> np.ndarray | None:
        """(H, W) uint16 ground-truth instance ids of the ``k``-th selected frame, or None."""
        index, entry, listed = self._frames[k]
        if entry.instances is None:
            return None
        size = (self._intrinsics.width, self._intrinsics.height, f"intrinsics of {self.path / 'sequence.json'}")
        try:
            return read_uint16_png(self.path / entry.instances, "instance mask", expected=size)
        except ValueError as e:
            raise ValueError(f"{listed} (frame {index}): {e}") from None

    def gt_poses(self) -> np.ndarray | None:
        """(N, 4, 4) ground-truth poses of the selected frames, or None when not stored."""
        if not (self.path / "gt" / "poses.json").is_file():
            return None
        poses = load_gt_poses(self.path)
        idx = [f.index for f in self._frames]
        if max(idx, default=-1) >= len(poses):
            raise ValueError(f"{self.path}: gt/poses.json has {len(poses)} poses, frames go to {max(idx)}")
        return poses[idx]


class _Listed(NamedTuple):
    """A frame entry, its index and where it is listed (``sequence.json: frames[3]``, ``frames.jsonl:4``)."""

    index: int
    entry: FrameEntryModel
    where: str


def _integer(value: Any, minimum: int, name: str) -> int:
    try:
        if isinstance(value, bool):
            raise TypeError
        v = operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}") from None
    if v < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {v}")
    return v


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number")
