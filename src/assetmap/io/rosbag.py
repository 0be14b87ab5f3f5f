"""ROS 2 bags and ROS 1 / RealSense ``.bag`` recordings as a ``FrameSource`` (via ``rosbags``).

Conventions (see ``docs/datasets.md``):
- colour: ``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8, mono8) or ``CompressedImage``
  (jpeg / png); depth: ``Image`` 16UC1 / mono16 (``depth_scale`` metres per unit,
  default 0.001, or the RealSense "Depth Units" option) or 32FC1 (metres), or
  ``CompressedImage`` png / ``compressedDepth``;
- intrinsics from the colour ``CameraInfo`` (or given); depth whose size or intrinsics
  differ from colour is reprojected into the colour camera;
- timestamps: message header stamps (the log time where a header stamp is zero);
  colour and depth are paired by nearest stamp within ``max_dt``; the pose is taken
  at the colour stamp;
- poses: camera (colour optical frame) to world, from ``/tf`` + ``/tf_static``
  (chained from ``world_frame`` to ``camera_frame``, interpolated) or from a
  ``nav_msgs/Odometry`` / ``geometry_msgs/PoseStamped`` topic (chained to the camera by
  TF when its child frame is not the camera frame), or none (identity, static camera).

The bag is read twice, message by message: once for stamps and the small messages
(TF, camera info, odometry), once to decode the selected images; it is never loaded
whole.
"""

from __future__ import annotations

import functools
import logging
import math
import struct
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from assetmap.geometry.camera import CameraIntrinsics
from assetmap.geometry.se3 import invert
from assetmap.io.open import (
    PNG_SIGNATURE,
    associate_stamps,
    interpolate_pose,
    select_indices,
    verify_png,
)
from assetmap.io.schema import MAX_IMAGE_SIDE
from assetmap.io.units import DepthUnitCheck, check_depth_units, checked
from assetmap.types import Frame

log = logging.getLogger(__name__)

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF = "tf2_msgs/msg/TFMessage"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
FLOAT32 = "std_msgs/msg/Float32"
POSE_TYPES = (ODOMETRY, POSE_STAMPED)
IMAGE_TYPES = (IMAGE, COMPRESSED)
COLOR_ENCODINGS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}


@contextmanager
def _bag_errors(path: Path, doing: str = "the bag is truncated or corrupt") -> Iterator[None]:
    """Turn whatever ``rosbags`` raises on a damaged file into a ``ValueError`` naming the bag.

    ``rosbags`` parses untrusted bytes (YAML, sqlite, mcap records, CDR / ROS 1 messages)
    and raises many types on damage (its own errors, ``UnicodeDecodeError``,
    ``struct.error``, ``KeyError``, ``IndexError``, sqlite errors ...). Our own errors,
    which already name the bag, pass through unchanged.
    """
    try:
        yield
    except ValueError as e:
        if str(e).startswith(str(path)):
            raise
        if type(e) is ValueError:  # ours or numpy's, about the content: name the bag
            raise ValueError(f"{path}: {e}") from None
        raise ValueError(f"{path}: {doing} ({type(e).__name__}: {e})") from None
    except Exception as e:  # a parser of untrusted bytes: any failure means a damaged bag
        raise ValueError(f"{path}: {doing} ({type(e).__name__}: {e})") from None


def _bag_path(path: Path) -> Path:
    """What rosbags opens: a ROS 2 bag's folder (or a standalone .db3 / .mcap file), a ROS 1 bag's file."""
    if path.is_file() and path.name == "metadata.yaml":
        return path.parent
    if path.is_file() and path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        return path.parent
    return path


@functools.cache
def _default_typestore() -> Any:
    """The ROS 2 Humble types, for bags without embedded definitions (built once: it is
    only read, never extended)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _open_reader(path: Path) -> Any:
    from rosbags.highlevel import AnyReader

    if path.is_file() and path.suffix not in (".bag", ".db3", ".mcap"):
        raise ValueError(f"{path}: not a bag file (expected .bag, .db3 or .mcap, or a ROS 2 bag folder)")
    with _bag_errors(path, "cannot read the bag (truncated or not a bag?)"):
        reader = AnyReader([path], default_typestore=_default_typestore())
        try:
            reader.open()
        except BaseException:
            _close(reader)
            raise
    return reader


def _close(reader: Any) -> None:
    """Close a reader that may be half open (a damaged bag)."""
    try:
        reader.close()
    except Exception as e:  # closing a damaged or half-open bag: nothing more to do
        log.debug("closing the bag reader: %s", e)


def is_realsense_bag(path: str | Path) -> bool:
    """Whether a ``.bag`` has the RealSense recorder's topic layout (``/device_0/...``)."""
    reader = _open_reader(_bag_path(Path(path)))
    try:
        return any(c.topic.startswith("/device_0/") for c in reader.connections)
    finally:
        _close(reader)


def _strip(frame_id: str) -> str:
    return frame_id.lstrip("/")


def _raw_header(raw: bytes | memoryview, is2: bool) -> tuple[float, str] | None:
    """(stamp seconds, frame_id) from a serialised message that starts with a Header.

    Both CDR (after its 4-byte encapsulation header) and ROS 1 (after ``seq``) put
    ``stamp.sec, stamp.nanosec`` at bytes 4..12 and the frame id string after it.
    """
    raw = bytes(raw[:512])
    if len(raw) < 16:
        return None
    endian = "<" if (not is2 or raw[1] == 1) else ">"
    sec, nsec, n = struct.unpack_from(endian + ("iII" if is2 else "III"), raw, 4)
    # CDR strings count their terminating NUL, ROS 1 strings do not.
    size = max(n - 1, 0) if is2 else n
    name = raw[16 : 16 + size].decode("utf-8", "replace") if 16 + n <= len(raw) else ""
    return sec + nsec * 1e-9, name


def _stamp_of(header: Any) -> float:
    st = header.stamp
    return float(st.sec + st.nanosec * 1e-9) if hasattr(st, "sec") else float(st.secs + st.nsecs * 1e-9)


#: A quaternion whose norm is off 1 by more than this is normalised with a warning (and counted).
QUAT_NORM_TOLERANCE = 1e-3


def _transform_matrix(translation: Any, rotation: Any) -> tuple[np.ndarray, np.ndarray, bool]:
    """(translation, unit quaternion x y z w, whether the quaternion was off unit norm)."""
    t = np.array([translation.x, translation.y, translation.z], dtype=np.float64)
    q = np.array([rotation.x, rotation.y, rotation.z, rotation.w], dtype=np.float64)
    nq = np.linalg.norm(q)
    if not np.all(np.isfinite(t)) or not np.isfinite(nq) or nq < 1e-9:
        raise ValueError("non-finite transform")
    return t, q / nq, abs(nq - 1.0) > QUAT_NORM_TOLERANCE


def _to_matrix(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q).as_matrix()
    T[:3, 3] = t
    return T


@dataclass
class _Track:
    """Time series of one transform (TF edge or pose topic), appended then frozen."""

    parent: str
    stamps: list[float] = field(default_factory=list)
    positions: list[np.ndarray] = field(default_factory=list)
    quats: list[np.ndarray] = field(default_factory=list)
    arrays: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def add(self, stamp: float, t: np.ndarray, q: np.ndarray) -> None:
        self.stamps.append(stamp)
        self.positions.append(t)
        self.quats.append(q)

    def freeze(self) -> None:
        s = np.asarray(self.stamps)
        order = np.argsort(s, kind="stable")
        p, q = np.asarray(self.positions)[order], np.asarray(self.quats)[order]
        # Keep quaternions in one hemisphere so slerp takes the short way.
        for k in range(1, len(q)):
            if q[k] @ q[k - 1] < 0:
                q[k] = -q[k]
        self.arrays = (s[order], p, q)

    def at(self, t: float, max_dt: float) -> np.ndarray | None:
        assert self.arrays is not None
        return interpolate_pose(*self.arrays, t, max_dt)


class TfBuffer:
    """Static and dynamic TF edges (child -> parent) with interpolated look-up."""

    def __init__(self) -> None:
        self.static: dict[str, tuple[str, np.ndarray]] = {}
        self.dynamic: dict[str, _Track] = {}
        self.n_invalid = 0
        self.n_nonunit_quaternions = 0

    def add(self, msg: Any, static: bool) -> None:
        for tr in msg.transforms:
            parent, child = _strip(tr.header.frame_id), _strip(tr.child_frame_id)
            try:
                t, q, off_unit = _transform_matrix(tr.transform.translation, tr.transform.rotation)
            except ValueError:
                self.n_invalid += 1
                continue
            self.n_nonunit_quaternions += off_unit
            if not parent or not child or parent == child:
                self.n_invalid += 1
                continue
            if static:
                self.static[child] = (parent, _to_matrix(t, q))
            else:
                self.dynamic.setdefault(child, _Track(parent)).add(_stamp_of(tr.header), t, q)

    def freeze(self) -> None:
        for track in self.dynamic.values():
            track.freeze()

    @property
    def frames(self) -> set[str]:
        names = set(self.static) | set(self.dynamic)
        names |= {p for p, _ in self.static.values()} | {tr.parent for tr in self.dynamic.values()}
        return names

    def parent(self, child: str) -> str | None:
        if child in self.dynamic:
            return self.dynamic[child].parent
        if child in self.static:
            return self.static[child][0]
        return None

    def chain(self, frame: str) -> list[str]:
        """``frame`` and its ancestors up to the root."""
        out = [frame]
        while (p := self.parent(out[-1])) is not None and p not in out:
            out.append(p)
        return out

    def root(self, frame: str) -> str:
        return self.chain(frame)[-1]

    def _to_ancestor(self, frame: str, ancestor: str, t: float, max_dt: float) -> np.ndarray | None:
        T = np.eye(4)
        f = frame
        while f != ancestor:
            if f in self.dynamic:
                edge = self.dynamic[f].at(t, max_dt)
                if edge is None:
                    return None
                parent = self.dynamic[f].parent
            else:
                parent, edge = self.static[f]
            T = edge @ T
            f = parent
        return T

    def lookup(self, target: str, source: str, t: float, max_dt: float) -> np.ndarray | None:
        """``T_target_source`` at time ``t``, or None when not connected or out of range."""
        ca, cb = self.chain(target), self.chain(source)
        common = next((f for f in cb if f in ca), None)
        if common is None:
            return None
        T_common_source = self._to_ancestor(source, common, t, max_dt)
        T_common_target = self._to_ancestor(target, common, t, max_dt)
        if T_common_source is None or T_common_target is None:
            return None
        return invert(T_common_target) @ T_common_source


# --- image decoding -----------------------------------------------------------------


def _image_array(msg: Any, dtype: np.dtype, channels: int, where: str) -> np.ndarray:
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    itemsize = np.dtype(dtype).itemsize
    if h <= 0 or w <= 0:
        raise ValueError(f"{where}: empty image {w}x{h}")
    if step < w * channels * itemsize or data.size < h * step:
        raise ValueError(f"{where}: image data holds {data.size} bytes, expected {h} rows of {step} (truncated message?)")
    rows = data[: h * step].reshape(h, step)[:, : w * channels * itemsize]
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<") if itemsize > 1 else np.dtype(dtype)
    arr = np.ascontiguousarray(rows).view(dt).reshape(h, w, channels) if channels > 1 else np.ascontiguousarray(rows).view(dt).reshape(h, w)
    return arr.astype(np.dtype(dtype).newbyteorder("="), copy=False)


def _decode_png_or_jpeg(data: bytes, where: str) -> np.ndarray:
    import io

    from PIL import Image

    if data.startswith(PNG_SIGNATURE):
        verify_png(data, where)
    try:
        with Image.open(io.BytesIO(data)) as img:
            w, h = img.size
            if max(w, h) > MAX_IMAGE_SIDE or min(w, h) < 1:
                raise ValueError(f"{where}: compressed image header says {w}x{h} pixels (corrupt?)")
            if img.mode in ("I;16", "I;16B", "I;16L", "I"):
                raw = np.asarray(img).copy()
                if raw.max(initial=0) > 65535 or raw.min(initial=0) < 0:
                    raise ValueError(f"{where}: compressed depth holds values outside 0-65535")
                return raw
            return np.asarray(img.convert("RGB"), dtype=np.uint8).copy()
    except ValueError as e:
        if str(e).startswith(where):
            raise
        raise ValueError(f"{where}: cannot decode compressed image (ValueError: {e})") from None
    except (OSError, SyntaxError, EOFError, IndexError, TypeError, Image.DecompressionBombError) as e:
        raise ValueError(f"{where}: cannot decode compressed image ({type(e).__name__}: {e})") from None


def decode_color(msg: Any, msgtype: str, where: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB from an ``Image`` or ``CompressedImage`` message."""
    if msgtype == COMPRESSED:
        arr = _decode_png_or_jpeg(bytes(np.asarray(msg.data, dtype=np.uint8)), where)
        if arr.ndim != 3:
            raise ValueError(f"{where}: compressed colour image decodes to shape {arr.shape}, not RGB")
        return arr
    enc = msg.encoding.lower()
    if enc not in COLOR_ENCODINGS:
        raise ValueError(f"{where}: colour encoding {msg.encoding!r} not supported (expected {', '.join(COLOR_ENCODINGS)})")
    ch = COLOR_ENCODINGS[enc]
    arr = _image_array(msg, np.uint8, ch, where)
    if ch == 1:
        return np.repeat(arr[:, :, None], 3, axis=2)
    if enc.startswith("bgr"):
        arr = arr[:, :, 2::-1]
    return np.ascontiguousarray(arr[:, :, :3])


def decode_depth(msg: Any, msgtype: str, where: str, scale_m: float) -> np.ndarray:
    """(H, W) float32 metres from a depth ``Image`` or ``CompressedImage``; 0 = invalid.

    Args:
        scale_m: metres per unit of integer (16UC1 / mono16 / png) depth.
    """
    if msgtype == COMPRESSED:
        data = bytes(np.asarray(msg.data, dtype=np.uint8))
        fmt = msg.format.lower()
        if "compresseddepth" in fmt:
            if "rvl" in fmt:
                raise ValueError(f"{where}: compressedDepth RVL is not supported; record png compressedDepth")
            if len(data) < 12:
                raise ValueError(f"{where}: compressedDepth message shorter than its 12-byte header")
            quant_a, quant_b = struct.unpack_from("<ff", data, 4)
            raw = _decode_png_or_jpeg(data[12:], where)
            if raw.ndim != 2:
                raise ValueError(f"{where}: compressedDepth PNG is not single-channel")
            if fmt.startswith("32fc1"):
                v = raw.astype(np.float64)
                with np.errstate(divide="ignore"):
                    depth = np.where(v > 0, quant_a / (v - quant_b), 0.0)
                return depth.astype(np.float32)
            return (raw.astype(np.float32) * np.float32(scale_m)).astype(np.float32)
        raw = _decode_png_or_jpeg(data, where)
        if raw.ndim != 2:
            raise ValueError(f"{where}: compressed depth ({msg.format!r}) is not single-channel 16-bit")
        return raw.astype(np.float32) * np.float32(scale_m)
    enc = msg.encoding.lower()
    if enc in ("16uc1", "mono16"):
        return _image_array(msg, np.uint16, 1, where).astype(np.float32) * np.float32(scale_m)
    if enc == "32fc1":
        d = _image_array(msg, np.float32, 1, where).astype(np.float32)
        return np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)
    raise ValueError(f"{where}: depth encoding {msg.encoding!r} not supported (expected 16UC1, mono16, 32FC1)")


def register_depth(
    depth_m: np.ndarray, K_depth: CameraIntrinsics, K_color: CameraIntrinsics, T_color_depth: np.ndarray
) -> np.ndarray:
    """Reproject a depth image into the colour camera (nearest surface wins).

    Args:
        depth_m: (H_d, W_d) metres in the depth camera.
        K_depth, K_color: intrinsics of the depth and colour images.
        T_color_depth: (4, 4) depth-camera points to colour-camera points.

    Returns:
        (H_c, W_c) float32 metres along the colour camera's axis, 0 = no depth.
    """
    from assetmap.geometry.camera import project_points, unproject_depth
    from assetmap.geometry.se3 import transform_points

    pts = transform_points(T_color_depth, unproject_depth(depth_m, K_depth).astype(np.float64))
    uv, _ = project_points(pts, K_color)
    front = pts[:, 2] > 1e-6
    uv, z = uv[front], pts[front, 2]
    out = np.full(K_color.width * K_color.height, np.inf)
    # A depth pixel covers about (colour focal / depth focal) colour pixels per axis:
    # fill every colour pixel whose centre lies in that footprint, so that a finer
    # colour image gets no holes (the z-buffer keeps the nearest surface).
    rx = max(1.0, K_color.fx / K_depth.fx) / 2 + 1e-6
    ry = max(1.0, K_color.fy / K_depth.fy) / 2 + 1e-6
    u0, v0 = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
    for dv in range(-int(np.ceil(ry)), int(np.ceil(ry)) + 2):
        vv = v0 + dv
        okv = (np.abs(vv - uv[:, 1]) <= ry) & (vv >= 0) & (vv < K_color.height)
        for du in range(-int(np.ceil(rx)), int(np.ceil(rx)) + 2):
            uu = u0 + du
            ok = okv & (np.abs(uu - uv[:, 0]) <= rx) & (uu >= 0) & (uu < K_color.width)
            np.minimum.at(out, vv[ok] * K_color.width + uu[ok], z[ok])
    out[~np.isfinite(out)] = 0.0
    return out.reshape(K_color.height, K_color.width).astype(np.float32)


def _intrinsics_of(msg: Any, where: str) -> CameraIntrinsics:
    k = np.asarray(msg.k if hasattr(msg, "k") else msg.K, dtype=np.float64)  # ROS 2 k, ROS 1 K
    try:
        if k.shape != (9,):
            raise ValueError(f"K has {k.size} values, expected 9")
        if not (0 < int(msg.width) <= MAX_IMAGE_SIDE and 0 < int(msg.height) <= MAX_IMAGE_SIDE):
            raise ValueError(f"image size {msg.width}x{msg.height} is out of range")
        return CameraIntrinsics(int(msg.width), int(msg.height), k[0], k[4], k[2], k[5])
    except ValueError as e:
        raise ValueError(f"{where}: unusable CameraInfo (uncalibrated camera?): {e}; pass intrinsics") from None


# --- topic selection ----------------------------------------------------------------


def _pick(topics: dict[str, str], types: tuple[str, ...], want: tuple[str, ...], avoid: tuple[str, ...]) -> str | None:
    cands = [t for t, ty in topics.items() if ty in types and not any(a in t.lower() for a in avoid)]
    for w in want:
        hits = sorted(t for t in cands if w in t.lower())
        if hits:
            # Prefer raw images over their compressed variants when both exist.
            hits.sort(key=lambda t: (topics[t] != IMAGE, len(t)))
            return hits[0]
    return None


def _info_for(image_topic: str, topics: dict[str, str]) -> str | None:
    infos = [t for t, ty in topics.items() if ty == CAMERA_INFO]
    base = image_topic
    suffixes = ("/compressedDepth", "/compressed", "/image_raw", "/image_rect_raw", "/image_rect", "/image/data", "/image")
    while any(base.endswith(s) for s in suffixes):
        base = next(base[: -len(s)] for s in suffixes if base.endswith(s))
    same = sorted((t for t in infos if t.startswith(base + "/")), key=len)
    return same[0] if same else None


class RosbagSource:
    """A ROS 2 bag, ROS 1 bag or RealSense ``.bag`` recording as a ``FrameSource``.

    Args:
        path: a ROS 2 bag folder (or its .db3 / .mcap) or a ROS 1 ``.bag`` file.
        stride: keep every ``stride``-th synchronised frame.
        max_frames: stop after this many frames.
        rgb_topic: colour image topic; None = auto-detect (names with color / rgb).
        depth_topic: depth image topic; None = auto-detect (names with depth).
        info_topic: colour CameraInfo topic; None = the one beside ``rgb_topic``.
        depth_info_topic: depth CameraInfo topic; None = the one beside ``depth_topic``.
        poses: ``auto`` (a pose topic if given, else TF, else a pose topic found in the
            bag), ``tf``, ``topic`` or ``none`` (identity: a static camera).
        pose_topic: ``nav_msgs/Odometry`` or ``geometry_msgs/PoseStamped`` topic.
        world_frame: TF world frame; None = the root of the camera's TF tree.
        camera_frame: the colour optical frame; None = the colour images' frame_id.
        max_dt: largest colour-depth stamp difference for a pair, seconds.
        max_pose_dt: largest distance in time from a frame to a pose sample, seconds.
        depth_scale: metres per unit of 16-bit depth; None = the RealSense "Depth Units"
            option when recorded, else 0.001.
        intrinsics: override the colour intrinsics (needed when no CameraInfo is recorded).
        layout: ``auto``, ``ros`` or ``realsense`` (``/device_0/sensor_*/...`` topics).
        check_units: check the depth scale against the camera motion over the first
            frames (``assetmap.io.units``); the per-frame median check always runs.

    Attributes:
        n_unpaired, n_without_pose: colour images skipped for want of depth / a pose.
        n_out_of_order: colour messages skipped because their stamp did not follow the
            previous one (duplicated or out-of-order messages).
        n_nonunit_quaternions: TF / pose quaternions whose norm was off 1 by more than
            ``QUAT_NORM_TOLERANCE`` (normalised, with a warning).
    """

    def __init__(
        self,
        path: str | Path,
        stride: int = 1,
        max_frames: int | None = None,
        rgb_topic: str | None = None,
        depth_topic: str | None = None,
        info_topic: str | None = None,
        depth_info_topic: str | None = None,
        poses: str = "auto",
        pose_topic: str | None = None,
        world_frame: str | None = None,
        camera_frame: str | None = None,
        max_dt: float = 0.02,
        max_pose_dt: float = 0.1,
        depth_scale: float | None = None,
        intrinsics: CameraIntrinsics | None = None,
        layout: str = "auto",
        check_units: bool = True,
    ) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise ValueError(f"{self.path}: no such bag")
        for name, v in (("max_dt", max_dt), ("max_pose_dt", max_pose_dt)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{self.path}: {name} must be a non-negative number of seconds, got {v!r}")
        self.check_units = bool(check_units)
        self.unit_check: DepthUnitCheck | None = None  # the latest iteration's check (its verdict)
        if poses not in ("auto", "tf", "topic", "none"):
            raise ValueError(f"poses must be auto, tf, topic or none, got {poses!r}")
        if layout not in ("auto", "ros", "realsense"):
            raise ValueError(f"layout must be auto, ros or realsense, got {layout!r}")
        self._bag = _bag_path(self.path)
        self.max_dt, self.max_pose_dt = float(max_dt), float(max_pose_dt)
        reader = _open_reader(self._bag)
        try:
            self._is2 = bool(reader.is2)
            for c in reader.connections:
                if not (isinstance(c.topic, str) and isinstance(c.msgtype, str)):
                    raise ValueError(f"{self.path}: a connection has topic {c.topic!r} of type {c.msgtype!r}, "
                                     "not names (corrupt bag metadata?)")
            topics = {c.topic: c.msgtype for c in reader.connections}
            self.topics = topics
            self._choose_topics(topics, rgb_topic, depth_topic, info_topic, depth_info_topic, pose_topic, poses, layout)
            self._scan(reader)
        finally:
            _close(reader)
        self._setup(world_frame, camera_frame, depth_scale, intrinsics, stride, max_frames)

    # -- pass 1 ----------------------------------------------------------------------

    def _choose_topics(
        self, topics: dict[str, str], rgb: str | None, depth: str | None, info: str | None,
        depth_info: str | None, pose_topic: str | None, poses: str, layout: str,
    ) -> None:
        listing = ", ".join(f"{t} [{ty}]" for t, ty in sorted(topics.items())) or "none"
        if layout == "auto":
            layout = "realsense" if any(t.startswith("/device_0/") for t in topics) else "ros"
        self.layout = layout
        if layout == "realsense":
            want_rgb, want_depth = ("color_0/image", "color"), ("depth_0/image", "depth")
        else:
            want_rgb, want_depth = ("color", "rgb", "image"), ("aligned_depth", "depth")
        self.rgb_topic = rgb or _pick(topics, IMAGE_TYPES, want_rgb, ("depth", "infra", "ir/", "mask", "label"))
        self.depth_topic = depth or _pick(topics, IMAGE_TYPES, want_depth, ("infra", "mask", "label", "confidence"))
        for role, topic in (("colour", self.rgb_topic), ("depth", self.depth_topic)):
            if topic is None:
                raise ValueError(f"{self.path}: no {role} image topic found; pass {'rgb' if role == 'colour' else 'depth'}_topic. Topics: {listing}")
            if topic not in topics:
                raise ValueError(f"{self.path}: topic {topic} not in the bag. Topics: {listing}")
            if topics[topic] not in IMAGE_TYPES:
                raise ValueError(f"{self.path}: {role} topic {topic} is {topics[topic]}, not Image / CompressedImage")
        self.info_topic = info or _info_for(self.rgb_topic, topics)
        self.depth_info_topic = depth_info or _info_for(self.depth_topic, topics)
        for topic in (self.info_topic, self.depth_info_topic):
            if topic is not None and topic not in topics:
                raise ValueError(f"{self.path}: topic {topic} not in the bag. Topics: {listing}")
        if pose_topic is not None:
            if pose_topic not in topics:
                raise ValueError(f"{self.path}: pose topic {pose_topic} not in the bag. Topics: {listing}")
            if topics[pose_topic] not in POSE_TYPES:
                raise ValueError(f"{self.path}: pose topic {pose_topic} is {topics[pose_topic]}, expected Odometry or PoseStamped")
        has_tf = any(ty == TF for ty in topics.values())
        found_pose = sorted(t for t, ty in topics.items() if ty in POSE_TYPES)
        has_dynamic_tf = any(ty == TF and "static" not in t for t, ty in topics.items())
        if poses == "auto":
            poses = "topic" if pose_topic else "tf" if has_dynamic_tf else "topic" if found_pose else "missing"
        if poses == "topic" and pose_topic is None:
            if not found_pose:
                raise ValueError(f"{self.path}: no Odometry / PoseStamped topic; pass pose_topic. Topics: {listing}")
            pose_topic = found_pose[0]
        if poses == "tf" and not has_tf:
            raise ValueError(f"{self.path}: poses='tf' but the bag has no /tf topic. Topics: {listing}")
        if poses == "missing":
            raise ValueError(
                f"{self.path}: no camera poses in the bag (no /tf, Odometry or PoseStamped topic); "
                "pass poses='none' for a static camera (identity poses) or record /tf or odometry"
            )
        self.poses, self.pose_topic = poses, pose_topic if poses == "topic" else None

    def _scan(self, reader: Any) -> None:
        """Pass 1: stamps of every image, the small messages kept whole."""
        wanted = {self.rgb_topic, self.depth_topic, self.info_topic, self.depth_info_topic, self.pose_topic}
        conns = [c for c in reader.connections if c.topic in wanted or c.msgtype == TF
                 or (self.layout == "realsense" and c.msgtype == FLOAT32 and "depth units" in c.topic.lower())]
        self._stamps: dict[str, list[float]] = {self.rgb_topic: [], self.depth_topic: []}
        self._frame_ids: dict[str, str] = {}
        self._infos: dict[str, CameraIntrinsics] = {}
        self._info_frames: dict[str, str] = {}
        self._info_errors: dict[str, str] = {}
        self.tf = TfBuffer()
        self._pose_track: _Track | None = None
        self._pose_child = ""
        self._n_pose_nonunit = 0
        self.realsense_depth_units: float | None = None
        with _bag_errors(self.path):
            for conn, logtime, raw in reader.messages(connections=conns):
                topic = conn.topic
                if topic in self._stamps:
                    hdr = _raw_header(raw, self._is2)
                    if hdr is None:
                        raise ValueError(f"{self.path}: message {len(self._stamps[topic])} on {topic} is truncated")
                    stamp, frame_id = hdr
                    self._stamps[topic].append(stamp if stamp > 0 else logtime * 1e-9)
                    self._frame_ids.setdefault(topic, _strip(frame_id))
                    continue
                msg = reader.deserialize(raw, conn.msgtype)
                if conn.msgtype == TF:
                    self.tf.add(msg, static="static" in topic)
                elif topic in (self.info_topic, self.depth_info_topic) and topic not in self._infos:
                    try:
                        self._infos[topic] = _intrinsics_of(msg, f"{self.path} {topic}")
                    except ValueError as e:  # only an error if these intrinsics are needed
                        self._info_errors[topic] = str(e)
                    self._info_frames[topic] = _strip(msg.header.frame_id)
                elif topic == self.pose_topic:
                    self._add_pose(msg, conn.msgtype)
                elif conn.msgtype == FLOAT32:
                    units = float(msg.data)
                    if not (math.isfinite(units) and 0 < units < 1.0):
                        raise ValueError(f"{self.path}: {topic} says the depth unit is {units!r} m; expected a small positive number (0.001)")
                    self.realsense_depth_units = units
        self.tf.freeze()
        if self._pose_track is not None:
            self._pose_track.freeze()
        for topic, stamps in self._stamps.items():
            if not stamps:
                raise ValueError(f"{self.path}: topic {topic} holds no messages")
            if not np.all(np.isfinite(stamps)):
                raise ValueError(f"{self.path}: topic {topic} has non-finite stamps")
        self.n_nonunit_quaternions = self.tf.n_nonunit_quaternions + self._n_pose_nonunit
        if self.n_nonunit_quaternions:
            log.warning("%s: %d TF / pose quaternions were off unit norm by more than %g; normalised",
                        self.path, self.n_nonunit_quaternions, QUAT_NORM_TOLERANCE)

    def _add_pose(self, msg: Any, msgtype: str) -> None:
        pose = msg.pose.pose if msgtype == ODOMETRY else msg.pose
        try:
            t, q, off_unit = _transform_matrix(pose.position, pose.orientation)
        except ValueError:
            return
        self._n_pose_nonunit += off_unit
        if self._pose_track is None:
            self._pose_track = _Track(_strip(msg.header.frame_id))
            self._pose_child = _strip(msg.child_frame_id) if msgtype == ODOMETRY else ""
        self._pose_track.add(_stamp_of(msg.header), t, q)

    # -- set-up: intrinsics, registration, synchronisation, poses -------------------------

    def _setup(
        self, world_frame: str | None, camera_frame: str | None, depth_scale: float | None,
        intrinsics: CameraIntrinsics | None, stride: int, max_frames: int | None,
    ) -> None:
        self.camera_frame = _strip(camera_frame or self._frame_ids.get(self.rgb_topic, "") or self._info_frames.get(self.info_topic or "", ""))
        self.depth_frame = _strip(self._frame_ids.get(self.depth_topic, ""))
        if depth_scale is not None:
            self.depth_scale = float(depth_scale)
        elif self.realsense_depth_units:
            self.depth_scale = self.realsense_depth_units
        else:
            self.depth_scale = 0.001
        if not (math.isfinite(self.depth_scale) and self.depth_scale > 0):
            raise ValueError(f"{self.path}: depth_scale must be a positive number of metres per unit, got {self.depth_scale}")
        self._intrinsics_given = intrinsics is not None
        if intrinsics is None:
            if self.info_topic in self._info_errors:
                raise ValueError(self._info_errors[self.info_topic])
            if self.info_topic is None or self.info_topic not in self._infos:
                raise ValueError(f"{self.path}: no CameraInfo for {self.rgb_topic}; pass info_topic or intrinsics")
            intrinsics = self._infos[self.info_topic]
        self._intrinsics = intrinsics
        self._K_depth = self._infos.get(self.depth_info_topic or "")
        self._T_color_depth = np.eye(4)
        linked = False
        if self.depth_frame and self.camera_frame and self.depth_frame != self.camera_frame:
            T = self.tf.lookup(self.camera_frame, self.depth_frame, self._stamps[self.rgb_topic][0], np.inf)
            if T is not None:
                self._T_color_depth, linked = T, True
        if self._K_depth is not None and self._K_depth != intrinsics and not linked:
            log.warning(
                "%s: depth (%s, frame %r) is not registered to colour (frame %r) and TF does not link "
                "them; reprojecting with an identity extrinsic (error: the sensor baseline, about 1-5 cm)",
                self.path, self.depth_topic, self.depth_frame, self.camera_frame,
            )

        rgb_st, depth_st = self._stamps[self.rgb_topic], self._stamps[self.depth_topic]
        # A colour stamp that does not follow the previous one (a duplicated or reordered
        # message) would yield frames out of time order: skip it and count it.
        in_order, last = [], -np.inf
        for i, t in enumerate(rgb_st):
            if t > last:
                in_order.append(i)
                last = t
        self.n_out_of_order = len(rgb_st) - len(in_order)
        if self.n_out_of_order:
            log.warning("%s: %d colour messages on %s are duplicated or out of time order; skipped",
                        self.path, self.n_out_of_order, self.rgb_topic)
        pairs = [(in_order[a], j) for a, j in associate_stamps([rgb_st[i] for i in in_order], depth_st, self.max_dt)]
        if not pairs:
            ds = np.sort(np.asarray(depth_st))
            pos = np.clip(np.searchsorted(ds, rgb_st), 1, len(ds) - 1) if len(ds) > 1 else np.zeros(len(rgb_st), int)
            near = np.min(np.abs(np.stack([ds[pos - 1 if len(ds) > 1 else pos], ds[pos]]) - np.asarray(rgb_st)), axis=0)
            raise ValueError(
                f"{self.path}: colour ({self.rgb_topic}) and depth ({self.depth_topic}) are not synchronised: "
                f"the nearest depth is {float(np.median(near)):.3f} s away (median), max_dt = {self.max_dt} s"
            )
        self.n_unpaired = len(in_order) - len(pairs)
        self.world_frame = self._resolve_world(world_frame)
        items = []
        self.n_without_pose = 0
        for i, j in pairs:
            T = self._pose_at(rgb_st[i])
            if T is None:
                self.n_without_pose += 1
                continue
            items.append((i, j, rgb_st[i], T))
        if not items:
            raise ValueError(
                f"{self.path}: no synchronised frame has a pose within {self.max_pose_dt} s "
                f"({len(pairs)} colour-depth pairs, poses from {self.poses}"
                f"{' ' + self.pose_topic if self.pose_topic else ''}, world {self.world_frame!r}, camera {self.camera_frame!r})"
            )
        if self.n_unpaired or self.n_without_pose:
            log.info("%s: %d colour images without depth within %.3f s, %d frames without a pose: skipped",
                     self.path, self.n_unpaired, self.max_dt, self.n_without_pose)
        self.n_available = len(items)
        self._items = [items[k] for k in select_indices(len(items), stride, max_frames)]

    def _resolve_world(self, world_frame: str | None) -> str:
        if self.poses == "none":
            return world_frame or self.camera_frame
        if self.poses == "tf":
            if not self.camera_frame:
                raise ValueError(f"{self.path}: colour images carry no frame_id; pass camera_frame")
            if self.camera_frame not in self.tf.frames:
                raise ValueError(f"{self.path}: camera frame {self.camera_frame!r} is not in TF (frames: {', '.join(sorted(self.tf.frames))}); pass camera_frame")
            world = _strip(world_frame) if world_frame else self.tf.root(self.camera_frame)
            if world not in self.tf.frames:
                raise ValueError(f"{self.path}: world frame {world!r} is not in TF (frames: {', '.join(sorted(self.tf.frames))})")
            return world
        assert self._pose_track is not None or self.pose_topic is not None
        if self._pose_track is None:
            raise ValueError(f"{self.path}: pose topic {self.pose_topic} holds no valid poses")
        child = self._pose_child or self.camera_frame
        if child != self.camera_frame and self.tf.lookup(child, self.camera_frame, self._pose_track.arrays[0][0], np.inf) is None:
            raise ValueError(
                f"{self.path}: {self.pose_topic} gives the pose of {child!r}, and TF does not link it to the "
                f"camera frame {self.camera_frame!r}; pass camera_frame={child!r} if that frame is the camera's optical frame"
            )
        world = self._pose_track.parent
        if world_frame and _strip(world_frame) != world:
            raise ValueError(f"{self.path}: {self.pose_topic} poses are in {world!r}, not world_frame {world_frame!r}")
        return world

    def _pose_at(self, t: float) -> np.ndarray | None:
        if self.poses == "none":
            return np.eye(4)
        if self.poses == "tf":
            return self.tf.lookup(self.world_frame, self.camera_frame, t, self.max_pose_dt)
        assert self._pose_track is not None
        T_world_child = self._pose_track.at(t, self.max_pose_dt)
        if T_world_child is None:
            return None
        child = self._pose_child or self.camera_frame
        if child == self.camera_frame:
            return T_world_child
        T_child_cam = self.tf.lookup(child, self.camera_frame, t, self.max_pose_dt)
        return None if T_child_cam is None else T_world_child @ T_child_cam

    # -- FrameSource -------------------------------------------------------------------

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intrinsics

    @property
    def stamps(self) -> list[float]:
        """Colour stamps of the frames the iteration yields, seconds."""
        return [it[2] for it in self._items]

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[Frame]:
        """Pass 2: decode only the selected images, yielding frames in colour-stamp order."""
        rgb_slot = {i: k for k, (i, _, _, _) in enumerate(self._items)}
        depth_slot = {j: k for k, (_, j, _, _) in enumerate(self._items)}
        pending: dict[int, dict[str, np.ndarray]] = {}
        counts = {self.rgb_topic: 0, self.depth_topic: 0}
        reader = _open_reader(self._bag)
        where = {"tf": "/tf", "topic": self.pose_topic, "none": "none (identity)"}.get(self.poses, self.poses)
        units = DepthUnitCheck(
            str(self.path), self.depth_scale, "metres", f"depth_scale (now {self.depth_scale:g} m per unit)",
            poses=f"{self.path} {where}",
            intrinsics=f"{self.path} {self.info_topic}" if self._intrinsics_given is False else "the intrinsics option",
        ) if self.check_units else None
        self.unit_check = units
        try:
            with _bag_errors(self.path):
                yield from checked(self._decode(reader, rgb_slot, depth_slot, pending, counts), units)
        finally:
            _close(reader)

    def _decode(self, reader: Any, rgb_slot: dict[int, int], depth_slot: dict[int, int],
                pending: dict[int, dict[str, np.ndarray]], counts: dict[str, int]) -> Iterator[Frame]:
        next_k = 0
        conns = [c for c in reader.connections if c.topic in counts]
        for conn, _logtime, raw in reader.messages(connections=conns):
            if next_k == len(self._items):
                break
            topic = conn.topic
            n = counts[topic]
            counts[topic] += 1
            slot = (rgb_slot if topic == self.rgb_topic else depth_slot).get(n)
            if slot is not None:
                where = f"{self.path} {topic} message {n} (frame {slot})"
                msg = reader.deserialize(raw, conn.msgtype)
                if topic == self.rgb_topic:
                    pending.setdefault(slot, {})["rgb"] = decode_color(msg, conn.msgtype, where)
                else:
                    pending.setdefault(slot, {})["depth"] = self._depth(msg, conn.msgtype, where)
            while next_k in pending and len(pending[next_k]) == 2:
                yield self._frame(next_k, pending.pop(next_k))
                next_k += 1
        if next_k < len(self._items):
            raise ValueError(f"{self.path}: bag ended after {next_k} of {len(self._items)} frames (truncated?)")

    def _depth(self, msg: Any, msgtype: str, where: str) -> np.ndarray:
        depth = decode_depth(msg, msgtype, where, self.depth_scale)
        check_depth_units(depth, where, fix=f"depth_scale (now {self.depth_scale:g} m per unit)")
        K = self._intrinsics
        if depth.shape == K.shape and (self._K_depth is None or self._K_depth == K) and np.allclose(self._T_color_depth, np.eye(4)):
            return depth
        if self._K_depth is None:
            raise ValueError(
                f"{where}: depth is {depth.shape[1]}x{depth.shape[0]} but colour is {K.width}x{K.height} and "
                "no depth CameraInfo is recorded to reproject it; pass depth_info_topic"
            )
        if depth.shape != self._K_depth.shape:
            raise ValueError(f"{where}: depth size {depth.shape} differs from its CameraInfo {self._K_depth.shape}")
        return register_depth(depth, self._K_depth, K, self._T_color_depth)

    def _frame(self, k: int, images: dict[str, np.ndarray]) -> Frame:
        i, _j, stamp, T = self._items[k]
        rgb = images["rgb"]
        K = self._intrinsics
        if rgb.shape[:2] != K.shape:
            raise ValueError(
                f"{self.path} {self.rgb_topic} message {i} (frame {k}): image is {rgb.shape[1]}x{rgb.shape[0]}, "
                f"the camera info says {K.width}x{K.height}"
            )
        return Frame(k, stamp, rgb, images["depth"], K, T, source=f"{self.path}:{self.rgb_topic}#{i}")
