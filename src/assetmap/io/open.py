"""Open any supported RGB-D recording as a ``FrameSource``, and the helpers readers share.

``open_source(path)`` looks at the files and picks the reader: the project's folder
format, TUM RGB-D, ScanNet exported frames, 7-Scenes, a ROS 2 bag or a RealSense ROS 1
``.bag``. Conventions of each format are in ``docs/datasets.md``.

The helpers below (frame selection, image decoding, depth-unit sanity check, nearest
timestamp association) are used by every reader so that they behave alike.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from assetmap.io.source import FrameSource

log = logging.getLogger(__name__)

FORMATS = ("auto", "folder", "tum", "scannet", "7scenes", "rosbag", "realsense")

# Median valid depth outside this range (metres) means the depth scale is wrong: indoor
# RGB-D sensors see 0.2-10 m, so 20 "m" is millimetres (or 1/5000 m) read as metres.
DEPTH_MEDIAN_MAX_M = 20.0
DEPTH_MEDIAN_MIN_M = 0.02


def open_source(
    path: str | Path,
    format: str = "auto",
    stride: int = 1,
    max_frames: int | None = None,
    **opts: Any,
) -> FrameSource:
    """Open a recording as a ``FrameSource``.

    Args:
        path: a folder (folder format, TUM, ScanNet, 7-Scenes, ROS 2 bag) or a file
            (ROS 1 / RealSense ``.bag``, a ROS 2 ``.db3`` / ``.mcap``).
        format: one of ``FORMATS``; ``auto`` detects it from the files.
        stride: keep every ``stride``-th frame.
        max_frames: stop after this many frames (after the stride); None = all.
        **opts: reader options (e.g. ``intrinsics`` for TUM, ``rgb_topic`` or
            ``world_frame`` for bags); see each reader's signature.

    Raises:
        ValueError: unknown format, undetectable format, or a reader's own error.
    """
    path = Path(path)
    if format not in FORMATS:
        raise ValueError(f"unknown format {format!r}; expected one of {', '.join(FORMATS)}")
    if not path.exists():
        raise ValueError(f"{path}: no such file or folder")
    if format == "auto":
        format = detect_format(path)
        log.info("%s: detected format %s", path, format)
    if format == "folder":
        from assetmap.io.folder import FolderSource

        _no_opts(opts, "folder")
        return FolderSource(path, stride=stride, max_frames=max_frames)
    if format == "tum":
        from assetmap.io.tum import TumSource

        return TumSource(path, stride=stride, max_frames=max_frames, **opts)
    if format == "scannet":
        from assetmap.io.scannet import ScanNetSource

        return ScanNetSource(path, stride=stride, max_frames=max_frames, **opts)
    if format == "7scenes":
        from assetmap.io.sevenscenes import SevenScenesSource

        return SevenScenesSource(path, stride=stride, max_frames=max_frames, **opts)
    from assetmap.io.rosbag import RosbagSource

    if format == "realsense":
        opts.setdefault("layout", "realsense")
    return RosbagSource(path, stride=stride, max_frames=max_frames, **opts)


def detect_format(path: str | Path) -> str:
    """Name the format of ``path`` from the files it holds (see ``FORMATS``).

    Raises:
        ValueError: when no format matches, saying what was looked for.
    """
    path = Path(path)
    if path.is_file():
        if path.suffix == ".bag":
            from assetmap.io.rosbag import is_realsense_bag

            return "realsense" if is_realsense_bag(path) else "rosbag"
        if path.suffix in (".db3", ".mcap") or path.name == "metadata.yaml":
            return "rosbag"
        raise ValueError(f"{path}: not a recognised recording file (expected .bag, .db3, .mcap)")
    if (path / "sequence.json").is_file():
        return "folder"
    if (path / "rgb.txt").is_file() and (path / "depth.txt").is_file():
        return "tum"
    if (path / "color").is_dir() and (path / "depth").is_dir() and (path / "pose").is_dir():
        return "scannet"
    if any(path.glob("frame-*.color.png")) or any(p.is_dir() for p in path.glob("seq-*")):
        return "7scenes"
    if (path / "metadata.yaml").is_file() or any(path.glob("*.db3")) or any(path.glob("*.mcap")):
        return "rosbag"
    raise ValueError(
        f"{path}: cannot tell the format (looked for sequence.json, rgb.txt + depth.txt, "
        "color/ + depth/ + pose/, frame-*.color.png or seq-*/, metadata.yaml or *.db3 / *.mcap); "
        "pass format= explicitly"
    )


def _no_opts(opts: dict[str, Any], fmt: str) -> None:
    if opts:
        raise ValueError(f"format {fmt} takes no options, got {', '.join(sorted(opts))}")


# --- helpers shared by the readers -------------------------------------------------


def select_indices(n: int, stride: int = 1, max_frames: int | None = None) -> list[int]:
    """Positions ``0, stride, 2 stride, ...`` of ``n`` items, at most ``max_frames`` of them."""
    if int(stride) < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    if max_frames is not None and int(max_frames) < 0:
        raise ValueError(f"max_frames must be >= 0 or None, got {max_frames}")
    idx = list(range(0, n, int(stride)))
    return idx if max_frames is None else idx[: int(max_frames)]


def read_rgb(path: Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """Read a colour image as (H, W, 3) uint8 RGB, resized to ``size`` = (W, H) if given.

    Raises:
        ValueError: naming the file when it is missing or cannot be decoded.
    """
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            img = img.convert("RGB")
            if size is not None and img.size != tuple(size):
                img = img.resize(tuple(size), Image.Resampling.BILINEAR)
            return np.asarray(img, dtype=np.uint8).copy()
    except FileNotFoundError:
        raise ValueError(f"{path}: colour image not found") from None
    except (UnidentifiedImageError, OSError, SyntaxError) as e:
        raise ValueError(f"{path}: cannot decode colour image ({e})") from None


def read_depth_png(path: Path, scale_m: float, invalid: int | None = None) -> np.ndarray:
    """Read a 16-bit depth PNG as (H, W) float32 metres = value * ``scale_m``; 0 = invalid.

    Args:
        path: the PNG file.
        scale_m: metres per unit (TUM 1/5000, ScanNet and 7-Scenes 1/1000).
        invalid: a raw value that also means "no depth" (7-Scenes uses 65535).

    Raises:
        ValueError: naming the file when it is missing, undecodable or not single-channel.
    """
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            raw = np.asarray(img)
    except FileNotFoundError:
        raise ValueError(f"{path}: depth image not found") from None
    except (UnidentifiedImageError, OSError, SyntaxError) as e:
        raise ValueError(f"{path}: cannot decode depth image ({e})") from None
    if raw.ndim != 2:
        raise ValueError(f"{path}: depth image must be single-channel, got shape {raw.shape}")
    if raw.dtype == np.uint8:
        raise ValueError(f"{path}: depth image is 8-bit; expected 16-bit depth units")
    raw = raw.astype(np.int64, copy=False)
    depth = raw.astype(np.float32) * np.float32(scale_m)
    bad = raw <= 0
    if invalid is not None:
        bad |= raw == invalid
    depth[bad] = 0.0
    return depth


def check_depth_units(depth_m: np.ndarray, where: str, fix: str = "the depth scale") -> None:
    """Refuse depth whose median valid value cannot be metres of an indoor scene.

    Args:
        depth_m: (H, W) depth, supposedly metres, 0 = invalid.
        where: file / frame named in the error.
        fix: the option that sets the scale, named in the error.

    Raises:
        ValueError: median > ``DEPTH_MEDIAN_MAX_M`` (millimetres read as metres) or
            < ``DEPTH_MEDIAN_MIN_M`` (metres divided twice).
    """
    d = depth_m[::4, ::4]
    valid = d[np.isfinite(d) & (d > 0)]
    if valid.size < 16:
        return
    med = float(np.median(valid))
    if med > DEPTH_MEDIAN_MAX_M:
        raise ValueError(
            f"{where}: median depth {med:.1f} m looks like millimetres (or raw sensor units) read as "
            f"metres; fix {fix} (e.g. 0.001 m per unit for millimetre depth)"
        )
    if med < DEPTH_MEDIAN_MIN_M:
        raise ValueError(
            f"{where}: median depth {med:.4f} m is too small for an RGB-D sensor (metres scaled "
            f"twice?); fix {fix} (e.g. 1.0 for depth already in metres)"
        )


def associate_stamps(
    stamps_a: Sequence[float] | np.ndarray, stamps_b: Sequence[float] | np.ndarray, max_dt: float
) -> list[tuple[int, int]]:
    """Pair each stamp of ``a`` with the nearest unused stamp of ``b`` within ``max_dt`` seconds.

    Pairs are accepted greedily in order of increasing time difference (as TUM's
    ``associate.py`` does), so each ``b`` is used at most once.

    Returns:
        ``(i_a, i_b)`` index pairs, sorted by ``i_a``.
    """
    a = np.asarray(stamps_a, dtype=np.float64)
    b = np.asarray(stamps_b, dtype=np.float64)
    if a.size == 0 or b.size == 0:
        return []
    order_b = np.argsort(b, kind="stable")
    bs = b[order_b]
    # Candidates: the two neighbours of each a in sorted b.
    cand: list[tuple[float, int, int]] = []
    pos = np.searchsorted(bs, a)
    for i, p in enumerate(pos):
        for q in (p - 1, p, p + 1):
            if 0 <= q < bs.size:
                dt = abs(float(bs[q] - a[i]))
                if dt <= max_dt:
                    cand.append((dt, i, int(order_b[q])))
    cand.sort()
    used_a: set[int] = set()
    used_b: set[int] = set()
    pairs = []
    for _dt, i, j in cand:
        if i in used_a or j in used_b:
            continue
        used_a.add(i)
        used_b.add(j)
        pairs.append((i, j))
    pairs.sort()
    return pairs


def interpolate_pose(
    stamps: np.ndarray, positions: np.ndarray, quats_xyzw: np.ndarray, t: float, max_gap: float
) -> np.ndarray | None:
    """Camera pose at time ``t`` from a pose track: linear position, slerp rotation.

    Args:
        stamps: (N,) increasing seconds.
        positions: (N, 3) metres.
        quats_xyzw: (N, 4) unit quaternions (x, y, z, w).
        t: query time, seconds.
        max_gap: largest allowed time between ``t`` and the nearest track sample
            used, seconds; outside the track or across a larger gap gives None.

    Returns:
        (4, 4) transform, or None when ``t`` cannot be interpolated.
    """
    from scipy.spatial.transform import Rotation, Slerp

    n = stamps.size
    if n == 0:
        return None
    k = int(np.searchsorted(stamps, t))
    T = np.eye(4)
    if k < n and abs(stamps[k] - t) < 1e-9:
        T[:3, :3] = Rotation.from_quat(quats_xyzw[k]).as_matrix()
        T[:3, 3] = positions[k]
        return T
    if k == 0 or k == n:
        j = 0 if k == 0 else n - 1
        if abs(stamps[j] - t) > max_gap:
            return None
        T[:3, :3] = Rotation.from_quat(quats_xyzw[j]).as_matrix()
        T[:3, 3] = positions[j]
        return T
    t0, t1 = stamps[k - 1], stamps[k]
    if min(t - t0, t1 - t) > max_gap:
        return None
    w = (t - t0) / (t1 - t0)
    slerp = Slerp([t0, t1], Rotation.from_quat(quats_xyzw[k - 1 : k + 1]))
    T[:3, :3] = slerp([t]).as_matrix()[0]
    T[:3, 3] = (1 - w) * positions[k - 1] + w * positions[k]
    return T
