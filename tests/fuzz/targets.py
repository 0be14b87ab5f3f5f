"""The fuzz targets: one per reader, each a set of fixtures, a loader and its invariants.

A loader reads a (possibly damaged) fixture through the project's public entry point
(``open_source``, ``evaluate_files``, ``AssetLibrary.import_mesh``) and returns a
``Result``: one digest per item (frame, object, mesh), the content digests used to find
duplicated or reordered frames, the count of what the reader reported skipping, and
the first broken invariant ("garbage"), if any. ``harness.classify`` compares it with
the result of the undamaged fixture.
"""

from __future__ import annotations

import hashlib
import math
import shutil
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import fixtures as fx

#: How a file's damage can be told apart (see ``harness.classify``): PNG and text
#: formats are checked; JPEG, bag payloads and glTF buffers carry no checksum.
KIND_BY_SUFFIX = {".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg", ".bag": "nochecksum", ".db3": "nochecksum",
                  ".mcap": "nochecksum", ".glb": "nochecksum"}


@dataclass
class Result:
    """What a loader read."""

    items: list[Any] = field(default_factory=list)
    """One comparable digest per frame / object / mesh, in the order read."""
    contents: list[str] = field(default_factory=list)
    """Content digest (pixels) per frame: duplicated frames share one."""
    skips: int = 0
    """Items the reader reported skipping or dropping (its own counters)."""
    garbage: str | None = None
    """The first invariant the output breaks (non-finite values, frames out of order)."""


@dataclass
class Fixture:
    """One fixture of a target: the path the reader opens and how to read it."""

    entry: Path
    """What the loader opens (a folder or a file)."""
    load: Callable[[Path, Path], Result]
    """``load(entry, scratch_dir) -> Result``."""
    root: Path
    """The folder holding the fixture's files (each may be damaged)."""

    def files(self) -> list[tuple[Path, str]]:
        """Every file of the fixture with its kind (``text``, ``png``, ``jpeg``, ``nochecksum``)."""
        out = []
        for p in sorted(self.root.rglob("*")):
            if p.is_file():
                out.append((p, KIND_BY_SUFFIX.get(p.suffix.lower(), "text")))
        return out


@dataclass
class Target:
    """A reader under test: how to build its fixtures."""

    name: str
    """Short name (the table row)."""
    description: str
    """What is read, and through which entry point."""
    build: Callable[[Path], list[Fixture]]
    """Build the fixtures under a folder."""


# --- frame sources ---------------------------------------------------------------------


def _digest(*arrays: np.ndarray) -> str:
    h = hashlib.blake2b(digest_size=12)
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str(a.shape).encode() + a.dtype.str.encode())
        h.update(a.tobytes())
    return h.hexdigest()


def read_frames(frames: Iterable, source: Any = None) -> Result:
    """Consume a frame iterator, checking the invariants a valid sequence has."""
    res = Result()
    last = -math.inf
    for f in frames:
        T = np.asarray(f.T_world_cam)
        if not (math.isfinite(f.stamp) and np.all(np.isfinite(T)) and np.all(np.isfinite(f.depth_m))):
            res.garbage = res.garbage or f"frame {f.index}: non-finite stamp, pose or depth"
        if np.any(f.depth_m < 0):
            res.garbage = res.garbage or f"frame {f.index}: negative depth"
        if not f.stamp > last:
            res.garbage = res.garbage or f"frame {f.index}: stamp {f.stamp} not after {last} (frames out of order)"
        last = f.stamp
        K = f.intrinsics
        content = _digest(f.rgb, f.depth_m)
        res.contents.append(content)
        res.items.append((round(float(f.stamp), 9), _digest(np.round(T, 9)), content, K.to_dict()))
    if source is not None:
        res.skips = skip_count(source)
    return res


def skip_count(source: Any) -> int:
    """Sum of what a reader reports skipping or repairing (its documented counters)."""
    n = 0
    for attr in ("n_unpaired", "n_without_pose", "n_invalid_pose", "n_out_of_order"):
        n += int(getattr(source, attr, 0) or 0)
    for fixes in (getattr(source, "fixes", None) or {}).values():
        n += fixes.out_of_order + fixes.duplicates + fixes.invalid_poses + fixes.nonunit_quaternions
    return n + int(getattr(source, "n_nonunit_quaternions", 0) or 0)


def _open(entry: Path, **opts: Any) -> Result:
    from assetmap.io.open import open_source

    src = open_source(entry, **opts)
    res = read_frames(src, src)
    if len(res.items) != len(src):
        res.garbage = res.garbage or f"len() says {len(src)} frames, iteration gave {len(res.items)}"
    return res


def _load_folder(entry: Path, scratch: Path) -> Result:
    from assetmap.io.folder import FolderSource

    res = _open(entry)
    gt = FolderSource(entry, poses="ground_truth")
    res_gt = read_frames(gt)
    masks = [gt.instance_mask(k) for k in range(len(gt))]
    res.items += res_gt.items + [_digest(m) for m in masks if m is not None]
    res.garbage = res.garbage or res_gt.garbage
    return res


def _load_folder_incomplete(entry: Path, scratch: Path) -> Result:
    return _open(entry, allow_incomplete=True)


def _build_folder_json(root: Path) -> list[Fixture]:
    done = fx.build_folder(root / "complete")
    open_ = fx.build_folder(root / "interrupted", complete=False)
    return [_json_only(Fixture(done, _load_folder, done)), _json_only(Fixture(open_, _load_folder_incomplete, open_))]


class _FilteredFixture(Fixture):
    def __init__(self, base: Fixture, keep: Callable[[Path], bool]) -> None:
        super().__init__(base.entry, base.load, base.root)
        self._keep = keep

    def files(self) -> list[tuple[Path, str]]:
        return [(p, k) for p, k in super().files() if self._keep(p)]


def _json_only(f: Fixture) -> Fixture:
    return _FilteredFixture(f, lambda p: p.suffix in (".json", ".jsonl"))


def _build_folder_images(root: Path) -> list[Fixture]:
    seq = fx.build_folder(root)
    return [_FilteredFixture(Fixture(seq, _load_folder, seq), lambda p: p.suffix == ".png")]


def _build_tum(root: Path) -> list[Fixture]:
    seq = fx.build_tum(root)
    return [Fixture(seq, lambda e, s: _open(e), seq)]


def _build_scannet(root: Path) -> list[Fixture]:
    scene = fx.build_scannet(root)
    return [Fixture(scene, lambda e, s: _open(e), scene)]


def _build_sevenscenes(root: Path) -> list[Fixture]:
    scene = fx.build_sevenscenes(root)
    return [Fixture(scene, lambda e, s: _open(e, intrinsics=fx.K), scene)]


def _build_bags(root: Path) -> list[Fixture]:
    out = []
    for kind in ("ros2_db3", "ros2_mcap", "ros1", "realsense"):
        (root / kind).mkdir(parents=True)
        entry = fx.build_bag(root / kind, kind)
        opts = {"poses": "none"} if kind == "realsense" else {}
        out.append(Fixture(entry, lambda e, s, opts=opts: _open(e, **opts), root / kind))
    return out


# --- eval inputs -----------------------------------------------------------------------


def _finite(value: Any) -> bool:
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    if isinstance(value, (list, tuple)):
        return all(_finite(v) for v in value)
    if isinstance(value, float):
        return math.isfinite(value)
    return True


def _load_eval(entry: Path, scratch: Path) -> Result:
    from assetmap.evaluation.inputs import evaluate_files

    result, preds, gts = evaluate_files(entry / "map.json", entry / "gt" / "objects.json")
    res = Result()
    for o in [*preds, *gts]:
        box = o.box
        vals = [*box.center.tolist(), *box.size.tolist(), float(o.yaw)]
        if not all(math.isfinite(v) for v in vals):
            res.garbage = res.garbage or f"object {o.id}: non-finite box or yaw"
        res.items.append((o.id, o.label, tuple(round(v, 9) for v in vals)))
    ids = [o.id for o in preds]
    if len(set(ids)) != len(ids):
        res.garbage = res.garbage or "duplicate predicted object ids accepted"
    metrics = result.to_dict()
    if not _finite(metrics):
        res.garbage = res.garbage or "non-finite metric"
    res.items.append(hashlib.blake2b(repr(sorted(metrics.items())).encode(), digest_size=12).hexdigest())
    return res


def _build_eval(root: Path) -> list[Fixture]:
    entry = fx.build_eval(root)
    return [Fixture(entry, _load_eval, entry)]


# --- asset import ----------------------------------------------------------------------


def _load_mesh(entry: Path, scratch: Path) -> Result:
    from assetmap.assets.library import MAX_EXTENT_M, MIN_EXTENT_M, AssetLibrary

    lib_dir = scratch / "library"
    shutil.rmtree(lib_dir, ignore_errors=True)
    lib = AssetLibrary.create(lib_dir)
    asset = lib.import_mesh(entry, "chair")
    res = Result()
    ext = np.asarray(asset.extents)
    if not np.all(np.isfinite(ext)) or not (MIN_EXTENT_M <= ext.max() <= MAX_EXTENT_M):
        res.garbage = f"extents {ext.tolist()} accepted"
    if not np.all(np.isfinite(np.asarray(lib.mesh(asset.asset_id).vertices))):
        res.garbage = res.garbage or "non-finite vertices accepted"
    res.items.append(tuple(np.round(ext, 9).tolist()))
    res.items.append((asset.asset_id, asset.category, asset.label, lib.entry(asset.asset_id)["sha256"]))
    return res


def _build_meshes(root: Path) -> list[Fixture]:
    out = []
    for fmt in ("glb", "obj"):
        entry = fx.build_mesh(root / fmt, fmt)
        out.append(Fixture(entry, _load_mesh, root / fmt))
    return out


TARGETS: dict[str, Target] = {t.name: t for t in (
    Target("folder_json", "sequence.json, gt/poses.json, frames.jsonl of a complete and an interrupted folder "
           "(FolderSource through open_source)", _build_folder_json),
    Target("folder_images", "rgb/, depth/, gt/instances/ PNGs of a sequence folder", _build_folder_images),
    Target("tum", "TUM rgb.txt, depth.txt, groundtruth.txt, intrinsics.json and PNGs (TumSource)", _build_tum),
    Target("scannet", "ScanNet export: pose/, intrinsic/ text, depth PNGs, colour JPEGs (ScanNetSource)", _build_scannet),
    Target("7scenes", "7-Scenes frame-*.pose.txt, .depth.png, .color.png (SevenScenesSource)", _build_sevenscenes),
    Target("bags", "ROS 2 .db3 folder, standalone .mcap, ROS 1 .bag, RealSense .bag (RosbagSource)", _build_bags),
    Target("eval", "map.json and gt/objects.json (evaluate_files, what `assetmap eval` reads)", _build_eval),
    Target("assets", "a GLB and an OBJ chair (AssetLibrary.import_mesh, what `assetmap assets import` runs)",
           _build_meshes),
)}
