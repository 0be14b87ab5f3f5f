"""Chairs tucked under a table top are split off it, even when the top is seen only from
below and at its edges (a camera at knee height); a sofa's back is not a table top."""

from __future__ import annotations

import numpy as np

from assetmap.fusion.volume import SurfaceVoxels
from assetmap.geometry.voxels import pack_keys, unpack_keys, voxel_keys
from assetmap.perception.volume import VolumeSegmenterConfig, _split_at_top

VOXEL = 0.03


def surface_of(parts: list[tuple[np.ndarray, np.ndarray]]) -> SurfaceVoxels:
    """One surface voxel per occupied 3 cm cell of the (points, normal) parts."""
    pts = np.concatenate([p for p, _ in parts])
    nrm = np.concatenate([np.broadcast_to(n, p.shape) for p, n in parts])
    keys, first = np.unique(pack_keys(voxel_keys(pts, VOXEL)), return_index=True)
    centres = ((unpack_keys(keys) + 0.5) * VOXEL).astype(np.float32)
    n = len(keys)
    return SurfaceVoxels(keys, np.zeros(n, np.int64), centres, nrm[first].astype(np.float32),
                         np.full((n, 3), 128, np.uint8), np.ones(n, np.int32))


def box_points(lo, hi, step=0.02) -> np.ndarray:
    axes = [np.arange(a, b + 1e-9, step) if b - a > step else np.array([(a + b) / 2]) for a, b in zip(lo, hi, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def round_table_seen_from_below() -> list:
    """A 1 m round top at 0.72 m seen sparsely (underside every 10 cm, its rim), a pedestal."""
    g = np.arange(-0.45, 0.46, 0.1)
    xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    xy = xy[np.linalg.norm(xy, axis=1) < 0.49]
    under = np.c_[xy, np.full(len(xy), 0.695)]
    a = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    rim = np.concatenate([np.c_[0.5 * np.cos(a), 0.5 * np.sin(a), np.full_like(a, z)] for z in (0.70, 0.72)])
    pedestal = box_points([-0.05, -0.05, 0.05], [0.05, 0.05, 0.68])
    return [(under, [0, 0, -1.0]), (rim, [1.0, 0, 0]), (pedestal, [1.0, 0, 0])]


def chair_tucked(x0: float) -> list:
    """A 0.4 m chair whose seat (0.45 m) reaches under the top's +x edge, its back at 0.94 m."""
    seat = box_points([x0, -0.2, 0.45], [x0 + 0.4, 0.2, 0.46])
    legs = np.concatenate([box_points([x, y, 0.0], [x + 0.03, y + 0.03, 0.44])
                           for x in (x0, x0 + 0.37) for y in (-0.2, 0.17)])
    back = box_points([x0 + 0.38, -0.2, 0.47], [x0 + 0.4, 0.2, 0.94])
    return [(seat, [0, 0, 1.0]), (legs, [1.0, 0, 0]), (back, [-1.0, 0, 0])]


def bridged_nodes(part: SurfaceVoxels, bridge: np.ndarray) -> np.ndarray:
    """The part's voxels plus occupied voxels joining two of its pieces (as the shell does)."""
    return np.unique(np.concatenate([part.keys, pack_keys(voxel_keys(bridge, VOXEL))]))


def test_a_chair_under_a_sparsely_seen_top_is_split_off():
    part = surface_of(round_table_seen_from_below() + chair_tucked(0.3))
    # The chair's back touches the rim in the occupied shell: one component to split.
    nodes = bridged_nodes(part, box_points([0.5, -0.02, 0.71], [0.7, 0.02, 0.72], 0.01))
    cfg = VolumeSegmenterConfig()
    horizontal_area = np.count_nonzero((np.abs(part.normals[:, 2]) > 0.85) & (part.points[:, 2] > 0.55)) * VOXEL**2
    assert horizontal_area < cfg.min_top_area_m2  # as seen: too little of the top for an area test
    pieces = _split_at_top(part, nodes, 0.0, VOXEL, cfg)
    assert len(pieces) == 2
    table, chair = sorted(pieces, key=lambda p: p.points[:, 0].mean())
    assert np.abs(table.points[:, :2]).max() <= 0.52  # the top, its rim and the pedestal
    assert chair.points[:, 0].min() >= 0.29 and chair.points[:, 2].max() >= 0.93  # seat, legs and back
    seat = (np.abs(part.points[:, 2] - 0.465) < 0.02) & (part.points[:, 0] > 0.3)
    assert np.isin(part.keys[seat], chair.keys).all()


def test_the_top_of_a_sofa_back_is_not_a_table_top():
    seat = box_points([0.0, 0.0, 0.44], [0.6, 2.0, 0.45])
    front = box_points([0.0, 0.0, 0.05], [0.01, 2.0, 0.43])
    back = box_points([0.55, 0.0, 0.45], [0.7, 2.0, 0.46]) + [0, 0, 0.33]  # the back's top, 15 cm deep
    back_face = box_points([0.55, 0.0, 0.46], [0.56, 2.0, 0.78])
    arms = np.concatenate([box_points([0.0, y, 0.62], [0.6, y + 0.15, 0.63]) for y in (0.0, 1.85)])
    part = surface_of([(seat, [0, 0, 1.0]), (front, [-1.0, 0, 0]), (back, [0, 0, 1.0]),
                       (back_face, [-1.0, 0, 0]), (arms, [0, 0, 1.0])])
    assert _split_at_top(part, part.keys, 0.0, VOXEL, VolumeSegmenterConfig()) == [part]
