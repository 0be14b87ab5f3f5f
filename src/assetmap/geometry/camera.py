"""Pinhole camera intrinsics, depth unprojection and point projection.

Camera frame convention (OpenCV): x right, y down, z forward (optical axis).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from assetmap.geometry.se3 import transform_points


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of an image of ``width`` x ``height`` pixels.

    ``fx, fy`` are focal lengths and ``cx, cy`` the principal point, all in pixels.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"CameraIntrinsics: image size must be positive, got {self.width}x{self.height}")
        for name in ("fx", "fy", "cx", "cy"):
            v = float(getattr(self, name))
            if not np.isfinite(v):
                raise ValueError(f"CameraIntrinsics: {name} is not finite ({v})")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"CameraIntrinsics: focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        for name in ("fx", "fy", "cx", "cy"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @property
    def K(self) -> np.ndarray:
        """(3, 3) calibration matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width), as numpy images are indexed."""
        return (self.height, self.width)

    @classmethod
    def realsense_d435(cls, width: int = 640, height: int = 480) -> CameraIntrinsics:
        """Typical D435 colour-aligned depth intrinsics (about 69 x 42 degrees FOV)."""
        sx, sy = width / 640.0, height / 480.0
        return cls(width, height, 615.0 * sx, 615.0 * sy, 320.0 * sx, 240.0 * sy)

    def scaled(self, factor: float) -> CameraIntrinsics:
        """Intrinsics of the image resized by ``factor`` (pixel-centre convention)."""
        return CameraIntrinsics(
            round(self.width * factor), round(self.height * factor),
            self.fx * factor, self.fy * factor,
            (self.cx + 0.5) * factor - 0.5, (self.cy + 0.5) * factor - 0.5,
        )

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("width", "height", "fx", "fy", "cx", "cy")}

    @classmethod
    def from_dict(cls, d: dict) -> CameraIntrinsics:
        try:
            return cls(d["width"], d["height"], d["fx"], d["fy"], d["cx"], d["cy"])
        except KeyError as e:
            raise ValueError(f"CameraIntrinsics: missing key {e.args[0]!r}") from None


def pixel_rays(K: CameraIntrinsics) -> np.ndarray:
    """(H, W, 3) camera-frame rays with z = 1 through every pixel centre."""
    u = np.arange(K.width, dtype=np.float64)
    v = np.arange(K.height, dtype=np.float64)
    uu, vv = np.meshgrid(u, v)
    return np.stack([(uu - K.cx) / K.fx, (vv - K.cy) / K.fy, np.ones_like(uu)], axis=-1)


def unproject_depth(
    depth_m: np.ndarray,
    K: CameraIntrinsics,
    mask: np.ndarray | None = None,
    T_world_cam: np.ndarray | None = None,
    stride: int = 1,
) -> np.ndarray:
    """Unproject a depth image into points.

    Args:
        depth_m: (H, W) depth along the optical axis, metres; 0 or non-finite is invalid.
        K: intrinsics matching the image size.
        mask: optional (H, W) bool selecting pixels.
        T_world_cam: optional camera-to-world transform; points are returned in world frame
            when given, camera frame otherwise.
        stride: take every ``stride``-th pixel in both directions.

    Returns:
        (N, 3) float32 points of the valid selected pixels, row-major pixel order.
    """
    depth_m = np.asarray(depth_m)
    if depth_m.shape != K.shape:
        raise ValueError(f"unproject_depth: depth shape {depth_m.shape} does not match intrinsics {K.shape}")
    if mask is not None and mask.shape != depth_m.shape:
        raise ValueError(f"unproject_depth: mask shape {mask.shape} does not match depth {depth_m.shape}")
    v, u = np.mgrid[0:K.height:stride, 0:K.width:stride]
    z = depth_m[::stride, ::stride].astype(np.float32)
    valid = np.isfinite(z) & (z > 0)
    if mask is not None:
        valid &= mask[::stride, ::stride]
    z = z[valid]
    x = (u[valid].astype(np.float32) - K.cx) / K.fx * z
    y = (v[valid].astype(np.float32) - K.cy) / K.fy * z
    points = np.stack([x, y, z], axis=1).astype(np.float32)
    if T_world_cam is not None:
        points = transform_points(T_world_cam, points).astype(np.float32)
    return points


def project_points(points_cam: np.ndarray, K: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Project (N, 3) camera-frame points to pixels.

    Returns:
        (N, 2) float pixel coordinates (u, v) and an (N,) bool of points in front of
        the camera and inside the image.
    """
    points_cam = np.asarray(points_cam, dtype=np.float64)
    z = points_cam[:, 2]
    front = z > 1e-6
    zs = np.where(front, z, 1.0)
    uv = np.stack([points_cam[:, 0] / zs * K.fx + K.cx, points_cam[:, 1] / zs * K.fy + K.cy], axis=1)
    inside = front & (uv[:, 0] >= -0.5) & (uv[:, 0] < K.width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < K.height - 0.5)
    return uv, inside
