"""Open any supported RGB-D recording as a ``FrameSource``, and the helpers readers share.

``open_source(path)`` looks at the files and picks the reader: the project's folder
format, TUM RGB-D, ScanNet exported frames, 7-Scenes, a ROS 2 bag or a RealSense ROS 1
``.bag``. Conventions of each format are in ``docs/datasets.md``.

The helpers below (frame selection, image decoding, nearest timestamp association) are
used by every reader so that they behave alike; the depth-unit checks are in
``assetmap.io.units``.
"""

from __future__ import annotations

import logging
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from assetmap.io.schema import MAX_IMAGE_SIDE
from assetmap.io.source import FrameSource
from assetmap.io.units import DEPTH_MEDIAN_MAX_M, DEPTH_MEDIAN_MIN_M, check_depth_units

log = logging.getLogger(__name__)

FORMATS = ("auto", "folder", "tum", "scannet", "7scenes", "rosbag", "realsense")
POSES = ("refined", "recorded", "ground_truth")
"""``--poses`` of ``run`` and ``batch``: the recorded poses refined against the map (the
caller turns on ``MapperConfig.localization``), as recorded, or a sequence folder's
``gt/poses.json``."""

__all__ = [
    "DEPTH_MEDIAN_MAX_M",
    "DEPTH_MEDIAN_MIN_M",
    "FORMATS",
    "POSES",
    "associate_stamps",
    "check_poses",
    "check_depth_units",
    "detect_format",
    "interpolate_pose",
    "open_image",
    "open_posed_source",
    "open_source",
    "read_depth_png",
    "read_rgb",
    "select_indices",
]


def open_source(
    path: str | Path,
    format: str = "auto",
    stride: int = 1,
    max_frames: int | None = None,
    allow_incomplete: bool = False,
    **opts: Any,
) -> FrameSource:
    """Open a recording as a ``FrameSource``.

    Args:
        path: a folder (folder format, TUM, ScanNet, 7-Scenes, ROS 2 bag) or a file
            (ROS 1 / RealSense ``.bag``, a ROS 2 ``.db3`` / ``.mcap``).
        format: one of ``FORMATS``; ``auto`` detects it from the files.
        stride: keep every ``stride``-th frame.
        max_frames: stop after this many frames (after the stride); None = all.
        allow_incomplete: read a sequence folder whose writer was interrupted or failed
            (``"complete": false``) instead of refusing it; other formats ignore it.
        **opts: reader options (e.g. ``intrinsics`` for TUM, ``rgb_topic`` or
            ``world_frame`` for bags, ``poses`` for folders, ``check_units=False`` to
            skip the sequence-level depth-unit check); see each reader's signature.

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

        _only_opts(opts, "folder", ("poses", "check_units"))
        return FolderSource(path, stride=stride, max_frames=max_frames, allow_incomplete=allow_incomplete, **opts)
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


def open_posed_source(path: str | Path, poses: str, format: str = "auto", stride: int = 1,
                      max_frames: int | None = None, allow_incomplete: bool = False) -> FrameSource:
    """``open_source`` with the poses ``run --poses`` names (one of ``POSES``):
    ``refined`` and ``recorded`` read the recording's own poses, ``ground_truth`` a
    sequence folder's ``gt/poses.json``.

    Raises:
        ValueError: an unknown ``poses``, or ``ground_truth`` with another format.
    """
    check_poses(poses)
    if poses != "ground_truth":
        return open_source(path, format=format, stride=stride, max_frames=max_frames,
                           allow_incomplete=allow_incomplete)
    from assetmap.io.folder import FolderSource

    if format not in ("auto", "folder"):
        raise ValueError(f"{path}: --poses {poses} needs a sequence folder, not --format {format}")
    return FolderSource(path, stride=stride, max_frames=max_frames, poses=poses, allow_incomplete=allow_incomplete)


def check_poses(poses: str, who: str = "") -> None:
    """ValueError unless ``poses`` is one of ``POSES`` (``who``: the message's prefix)."""
    if poses not in POSES:
        raise ValueError(f"{who}--poses must be refined, recorded or ground_truth, got {poses!r}")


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


def _only_opts(opts: dict[str, Any], fmt: str, allowed: tuple[str, ...]) -> None:
    unknown = sorted(set(opts) - set(allowed))
    if unknown:
        raise ValueError(f"format {fmt} takes only {', '.join(allowed)} as options, got {', '.join(unknown)}")


# --- helpers shared by the readers -------------------------------------------------


def select_indices(n: int, stride: int = 1, max_frames: int | None = None) -> list[int]:
    """Positions ``0, stride, 2 stride, ...`` of ``n`` items, at most ``max_frames`` of them."""
    if int(stride) < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    if max_frames is not None and int(max_frames) < 0:
        raise ValueError(f"max_frames must be >= 0 or None, got {max_frames}")
    idx = list(range(0, n, int(stride)))
    return idx if max_frames is None else idx[: int(max_frames)]


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def verify_png(data: bytes, where: str) -> None:
    """Check a PNG's chunk structure and every chunk's CRC; ``ValueError`` naming ``where``.

    PIL stops reading once it has the pixels and skips the CRCs of the image data, so
    damaged bytes can decode into different pixels without an error; the CRCs catch them.
    """
    if not data.startswith(PNG_SIGNATURE):
        raise ValueError(f"{where}: not a PNG file (bad signature)")
    pos = len(PNG_SIGNATURE)
    while True:
        if pos + 12 > len(data):
            raise ValueError(f"{where}: PNG ends without its IEND chunk (truncated?)")
        n = int.from_bytes(data[pos : pos + 4], "big")
        kind = data[pos + 4 : pos + 8]
        end = pos + 12 + n
        if end > len(data):
            raise ValueError(f"{where}: PNG chunk {kind!r} at byte {pos} runs past the end of the file (truncated?)")
        if zlib.crc32(data[pos + 4 : end - 4]) != int.from_bytes(data[end - 4 : end], "big"):
            raise ValueError(f"{where}: PNG chunk {kind!r} at byte {pos} fails its CRC (corrupt file)")
        if kind == b"IEND":
            return
        pos = end


def open_image(path: Path, what: str, expected: tuple[int, int] | None = None) -> Any:
    """Decode an image file; ``ValueError`` naming the file for anything wrong with it.

    A PNG's chunk CRCs are verified (``verify_png``). The header is checked before the
    pixels are decoded: a side over ``MAX_IMAGE_SIDE`` or, when ``expected`` =
    (width, height) is given, any other size is refused without allocating it (a third
    item of ``expected`` says where the size comes from, for the message).

    Returns:
        The loaded ``PIL.Image.Image``.
    """
    import io

    from PIL import Image

    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ValueError(f"{path}: {what} image not found") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: {what} image is a folder") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot read {what} image ({e.strerror or e})") from None
    if path.suffix.lower() == ".png" or data.startswith(PNG_SIGNATURE):
        verify_png(data, str(path))
    try:
        img = Image.open(io.BytesIO(data))
    except (OSError, SyntaxError, ValueError, EOFError, Image.DecompressionBombError) as e:
        raise ValueError(f"{path}: cannot decode {what} image ({type(e).__name__}: {e})") from None
    try:
        w, h = img.size
        if max(w, h) > MAX_IMAGE_SIDE or min(w, h) < 1:
            raise ValueError(f"{path}: {what} image header says {w}x{h} pixels (corrupt?)")
        if expected is not None and (w, h) != tuple(expected[:2]):
            said = f" ({expected[2]})" if len(expected) > 2 else ""
            raise ValueError(f"{path}: {what} image is {w}x{h}, expected {expected[0]}x{expected[1]}{said}")
        img.load()
    except ValueError as e:
        img.close()
        if str(e).startswith(str(path)):
            raise
        raise ValueError(f"{path}: cannot decode {what} image (ValueError: {e})") from None
    except (OSError, SyntaxError, EOFError, IndexError, TypeError, Image.DecompressionBombError) as e:
        img.close()
        raise ValueError(f"{path}: cannot decode {what} image ({type(e).__name__}: {e})") from None
    return img


def read_rgb(path: Path, size: tuple[int, int] | None = None, expected: tuple[int, int] | None = None) -> np.ndarray:
    """Read a colour image as (H, W, 3) uint8 RGB, resized to ``size`` = (W, H) if given.

    Args:
        path: the image file (PNG, JPEG).
        size: resize to this (width, height) after decoding.
        expected: refuse a file of any other (width, height), before decoding it.

    Raises:
        ValueError: naming the file when it is missing, corrupt or of the wrong size.
    """
    from PIL import Image

    img = open_image(path, "colour", expected)
    try:
        if img.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
            raise ValueError(f"{path}: colour image is {img.mode} (single-channel 16/32-bit), expected 8-bit colour")
        rgb = img.convert("RGB")
        if size is not None and rgb.size != tuple(size):
            rgb = rgb.resize(tuple(size), Image.Resampling.BILINEAR)
        return np.asarray(rgb, dtype=np.uint8).copy()
    except (OSError, ValueError) as e:
        if str(e).startswith(str(path)):
            raise
        raise ValueError(f"{path}: cannot decode colour image ({e})") from None
    finally:
        img.close()


def read_depth_png(
    path: Path, scale_m: float, invalid: int | None = None, expected: tuple[int, int] | None = None
) -> np.ndarray:
    """Read a 16-bit depth PNG as (H, W) float32 metres = value * ``scale_m``; 0 = invalid.

    Args:
        path: the PNG file.
        scale_m: metres per unit (TUM 1/5000, ScanNet and 7-Scenes 1/1000).
        invalid: a raw value that also means "no depth" (7-Scenes uses 65535).
        expected: refuse a file of any other (width, height), before decoding it.

    Raises:
        ValueError: naming the file when it is missing, undecodable, not single-channel
            16-bit or of the wrong size.
    """
    img = open_image(path, "depth", expected)
    try:
        if img.mode not in ("I;16", "I;16B", "I;16L", "I"):
            if img.mode in ("L", "P", "1"):
                raise ValueError(f"{path}: depth image is 8-bit ({img.mode}); expected 16-bit depth units")
            raise ValueError(f"{path}: depth image must be single-channel 16-bit, got mode {img.mode}")
        raw = np.asarray(img)
    finally:
        img.close()
    if raw.ndim != 2:
        raise ValueError(f"{path}: depth image must be single-channel, got shape {raw.shape}")
    raw = raw.astype(np.int64, copy=False)
    if raw.max(initial=0) > 65535 or raw.min(initial=0) < 0:
        raise ValueError(f"{path}: depth image holds values outside 0-65535 (not 16-bit depth)")
    depth = raw.astype(np.float32) * np.float32(scale_m)
    bad = raw <= 0
    if invalid is not None:
        bad |= raw == invalid
    depth[bad] = 0.0
    return depth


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
