"""What a run observed of a slot, as an :class:`~assetmap.growth.protocol.Observation`.

The fused surface points of the slot(s) with the world volume's normals for them, the
keyframes that looked at them (pose, intrinsics, depth, the object's mask there) and,
for generators that read images, an RGB image of each view: the frame itself when the
run can read its frames back (``frame_reader``), else the fused colours splatted into the
keyframe's camera.

Also the "well observed" measures the growth stage tests (:func:`observation_quality`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from assetmap.growth.protocol import Observation, View
from assetmap.types import Frame

log = logging.getLogger(__name__)

FrameReader = Callable[[int], Frame]
"""Reads a frame of the run by its frame index (full-resolution RGB for image generators)."""


@dataclass(frozen=True)
class ObservationQuality:
    """How well a slot was observed.

    Attributes:
        points: fused surface points.
        keyframes: keyframes that saw at least a quarter of it.
        multi_view: share of its points seen (in view, unoccluded) by two or more keyframes.
        stability: least ratio, over the three box axes, of the extent seen by the first
            two thirds of its keyframes (in time) to the extent seen by all: 1 when the
            later views added nothing to its size.
        extent: (3,) axis-aligned extent of its points, metres.
    """

    points: int
    keyframes: int
    multi_view: float
    stability: float
    extent: tuple[float, float, float]

    def to_dict(self) -> dict:
        return {"points": self.points, "keyframes": self.keyframes, "multi_view": round(self.multi_view, 3),
                "stability": round(self.stability, 3), "extent_m": [round(v, 3) for v in self.extent]}


def visibility(points_world: np.ndarray, keyframes: list, tolerance_m: float = 0.1) -> np.ndarray:
    """(K, N) bool: which of (N, 3) world points each keyframe saw (in view, depth within
    ``tolerance_m`` of the point's)."""
    pts = np.asarray(points_world, np.float64).reshape(-1, 3)
    out = np.zeros((len(keyframes), len(pts)), bool)
    for i, kf in enumerate(keyframes):
        cam = (pts - kf.T_world_cam[:3, 3]) @ kf.T_world_cam[:3, :3]
        z = cam[:, 2]
        front = z > 0.1
        if not front.any():
            continue
        u = np.floor(kf.K[0, 0] * cam[front, 0] / z[front] + kf.K[0, 2] + 0.5).astype(np.int64)
        v = np.floor(kf.K[1, 1] * cam[front, 1] / z[front] + kf.K[1, 2] + 0.5).astype(np.int64)
        h, w = kf.depth_m.shape
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        d = np.zeros(len(u), np.float32)
        d[inside] = kf.depth_m[v[inside], u[inside]]
        seen = inside & (d > 0) & (np.abs(d - z[front]) < tolerance_m)
        idx = np.flatnonzero(front)
        out[i, idx[seen]] = True
    return out


def observation_quality(points_world: np.ndarray, keyframes: list, frames: list[int]) -> ObservationQuality:
    """The measures of :class:`ObservationQuality` for a slot's points and the indices of
    the keyframes that saw it (``SlotState.frames``)."""
    pts = np.asarray(points_world, np.float64).reshape(-1, 3)
    by_index = {kf.index: kf for kf in keyframes}
    kfs = sorted((by_index[i] for i in set(frames) if i in by_index), key=lambda k: k.index)
    extent = tuple(float(v) for v in (np.ptp(pts, axis=0) if len(pts) else np.zeros(3)))
    if not kfs or not len(pts):
        return ObservationQuality(len(pts), len(kfs), 0.0, 0.0, extent)
    seen = visibility(pts, kfs)
    multi = float(np.mean(seen.sum(0) >= 2))
    early = seen[: max(1, int(np.ceil(2 * len(kfs) / 3)))].any(0)
    ever = seen.any(0)
    if early.sum() < 3 or ever.sum() < 3:
        return ObservationQuality(len(pts), len(kfs), multi, 0.0, extent)
    full = np.percentile(pts[ever], 98, axis=0) - np.percentile(pts[ever], 2, axis=0)
    part = np.percentile(pts[early], 98, axis=0) - np.percentile(pts[early], 2, axis=0)
    stability = float(np.min(np.minimum(part, full) / np.maximum(full, 1e-6)))
    return ObservationQuality(len(pts), len(kfs), multi, stability, extent)


def surface_normals(volume, keys: np.ndarray) -> np.ndarray:
    """(N, 3) float32 normals of the world volume's surface voxels ``keys`` (zero rows for
    keys no longer on the surface)."""
    surf = volume.surface
    out = np.zeros((len(keys), 3), np.float32)
    if not len(surf) or not len(keys):
        return out
    order = np.argsort(surf.keys, kind="stable")
    sorted_keys = surf.keys[order]
    j = np.minimum(np.searchsorted(sorted_keys, keys), len(sorted_keys) - 1)
    hit = sorted_keys[j] == keys
    out[hit] = surf.normals[order[j[hit]]]
    return out


def build_observation(slots: list, volume, floor_z: float, walls: list[dict], label: str | None = None,
                      max_views: int = 48, images: int = 0, frame_reader: FrameReader | None = None) -> Observation:
    """The :class:`Observation` of one object made of ``slots`` (``SlotState``, the largest
    first) in the run's world ``volume``.

    Args:
        slots: the slot states merged into this object.
        volume: the run's :class:`~assetmap.fusion.volume.WorldVolume`.
        floor_z: floor height, metres.
        walls: the run's wall dicts (``normal . p = offset``).
        label: the segmenter's label, or None.
        max_views: keyframes kept (those nearest the object that have it in front).
        images: how many views (those seeing the most of it) get an RGB image (and every
            view a mask of the object; with 0, the masks are left empty).
        frame_reader: reads a frame by index for those images (None: fused colours splatted).
    """
    pts = np.vstack([s.points() for s in slots]).astype(np.float32)
    cols = np.vstack([s.colors() for s in slots])
    keys = np.concatenate([s.keys for s in slots])
    weights = np.concatenate([s.counts for s in slots]).astype(np.float32)
    normals = surface_normals(volume, keys)
    centre = (pts.min(0) + pts.max(0)) / 2
    kfs = [k for k in volume.keyframes if float(k.T_world_cam[:3, 2] @ (centre - k.T_world_cam[:3, 3])) > 0]
    kfs.sort(key=lambda k: float(np.linalg.norm(k.T_world_cam[:3, 3] - centre)))
    kfs = kfs[:max_views]
    sample = pts[:: max(1, len(pts) // 400)]
    seen = visibility(sample, kfs)
    # Masks only for generators that read images (the observation mesher carves with depth).
    views = [View(kf.T_world_cam, kf.K, kf.depth_m.astype(np.float32),
                  _mask(pts, kf) if images > 0 else np.zeros(kf.depth_m.shape, bool), frame=kf.index) for kf in kfs]
    if images > 0 and views:
        best = np.argsort(-seen.sum(1), kind="stable")[:images]
        for i in best.tolist():
            views[i] = _with_image(views[i], pts, volume, frame_reader)
    planes = np.array([list(w["normal"]) + [-float(w["offset"])] for w in walls], np.float64).reshape(-1, 4)
    return Observation(slots[0].slot_id, pts, normals, cols, float(floor_z), views, label,
                       tuple(s.slot_id for s in slots), planes, weights)


def _mask(pts: np.ndarray, kf, tolerance_m: float = 0.1, voxel_m: float = 0.03) -> np.ndarray:
    """(h, w) bool: the view's pixels that saw the object: each point splatted over the
    pixels its voxel covers (nearest point first), kept where the view's depth agrees
    with it (the background around the object is left out)."""
    h, w = kf.depth_m.shape
    cam = (pts.astype(np.float64) - kf.T_world_cam[:3, 3]) @ kf.T_world_cam[:3, :3]
    z = cam[:, 2]
    front = z > 0.1
    zbuf = np.full((h, w), np.inf)
    if not front.any():
        return np.zeros((h, w), bool)
    zf = z[front]
    u = np.floor(kf.K[0, 0] * cam[front, 0] / zf + kf.K[0, 2] + 0.5).astype(np.int64)
    v = np.floor(kf.K[1, 1] * cam[front, 1] / zf + kf.K[1, 2] + 0.5).astype(np.int64)
    radius = np.ceil(0.5 * kf.K[0, 0] * voxel_m / zf).astype(np.int64) - 1
    for r in np.unique(np.clip(radius, 0, 12)).tolist():
        sel = np.clip(radius, 0, 12) == r
        for du in range(-r, r + 1):
            for dv in range(-r, r + 1):
                uu, vv = u[sel] + du, v[sel] + dv
                ok = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
                np.minimum.at(zbuf, (vv[ok], uu[ok]), zf[sel][ok])
    depth = kf.depth_m.astype(np.float64)
    return np.isfinite(zbuf) & (depth > 0) & (np.abs(depth - zbuf) < tolerance_m)


def _with_image(view: View, pts: np.ndarray, volume, frame_reader: FrameReader | None) -> View:
    """``view`` with an RGB image: the frame itself (its depth, K and mask at full
    resolution), or the fused coloured surface splatted into the keyframe's camera."""
    if frame_reader is not None:
        try:
            frame = frame_reader(view.frame)
        except (ValueError, KeyError, IndexError) as e:
            log.warning("frame %d not readable for its image (%s); using fused colours", view.frame, e)
        else:
            full = _FrameView(frame.T_world_cam, frame.intrinsics.K, frame.depth_m)
            return View(full.T_world_cam, full.K, full.depth_m, _mask(pts, full), frame.rgb, view.frame)
    surf = volume.surface
    h, w = view.depth_m.shape
    rgb = np.zeros((h, w, 3), np.uint8)
    if len(surf):
        cam = (surf.points.astype(np.float64) - view.T_world_cam[:3, 3]) @ view.T_world_cam[:3, :3]
        z = cam[:, 2]
        front = z > 0.1
        u = np.floor(view.K[0, 0] * cam[front, 0] / z[front] + view.K[0, 2] + 0.5).astype(np.int64)
        v = np.floor(view.K[1, 1] * cam[front, 1] / z[front] + view.K[1, 2] + 0.5).astype(np.int64)
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        u, v, zf, c = u[inside], v[inside], z[front][inside], surf.colors[front][inside]
        order = np.argsort(-zf, kind="stable")  # far first: the nearest written last wins
        rgb[v[order], u[order]] = c[order]
    return View(view.T_world_cam, view.K, view.depth_m, view.mask, rgb, view.frame)


@dataclass(frozen=True)
class _FrameView:
    """A full frame as :func:`_mask` reads a keyframe."""

    T_world_cam: np.ndarray
    K: np.ndarray
    depth_m: np.ndarray


def frame_reader_for(source) -> FrameReader | None:
    """A :data:`FrameReader` over a source with random access (``source[k]`` in increasing
    frame-index order, as the folder source), or None."""
    if not (hasattr(source, "__getitem__") and hasattr(source, "__len__")):
        return None

    def read(index: int) -> Frame:
        lo, hi = 0, len(source) - 1
        k = min(max(index, lo), hi)
        frame = source[k]
        if frame.index == index:
            return frame
        while lo <= hi:  # frame indices increase with position
            k = (lo + hi) // 2
            frame = source[k]
            if frame.index == index:
                return frame
            if frame.index < index:
                lo = k + 1
            else:
                hi = k - 1
        raise KeyError(f"frame {index} is not in the source")

    return read
