"""A RealSense D435-like sensor model applied to ideal renders, and odometry drift.

Every effect is switchable in ``SensorConfig``; ``SensorConfig.clean()`` turns them all
off (the ideal sensor the tests use).

Depth noise model (active stereo): the depth error of a stereo camera grows with the
square of range, ``sigma_z = z^2 * subpixel / (f * baseline)``. With the D435's
50 mm baseline, a 615 px focal length and 0.08 px sub-pixel disparity noise this is
about ``0.0026 z^2`` m; a floor of 1 mm covers the near range::

    sigma(z) = depth_sigma0_m + depth_sigma_k * z^2          (metres)

giving 1.6 mm at 0.5 m, 1.1 cm at 2 m and 4.3 cm at 4 m.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
from scipy import ndimage, special

from assetmap.geometry.se3 import check_transform, rot_z, wrap_angle, yaw_of
from assetmap.synth.render import RenderOutput


@dataclass
class SensorConfig:
    """What the simulated depth camera and odometry get wrong."""

    depth_noise: bool = True
    """Add range-dependent Gaussian depth noise."""
    depth_sigma0_m: float = 0.001
    """Noise floor, metres."""
    depth_sigma_k: float = 0.0026
    """Quadratic noise coefficient, metres per metre squared (sigma = sigma0 + k z^2)."""
    range_limits: bool = True
    """Invalidate depth outside [min_range_m, max_range_m]."""
    min_range_m: float = 0.2
    """Minimum measurable depth, metres."""
    max_range_m: float = 6.0
    """Maximum measurable depth, metres."""
    holes: bool = True
    """Random dropout, blob-shaped holes and dropout at grazing angles."""
    dropout_prob: float = 0.004
    """Probability of an isolated invalid pixel."""
    blobs_per_frame: float = 2.5
    """Mean number of blob holes per frame (Poisson)."""
    blob_radius_px: tuple[float, float] = (3.0, 14.0)
    """Range of blob radii, pixels."""
    stereo_shadow: bool = True
    """Invalidate background pixels the projector/second imager cannot see: a band left of
    every foreground edge, as wide as the disparity difference (the D435's occlusion band)."""
    baseline_m: float = 0.05
    """Stereo baseline for the occlusion band, metres."""
    grazing_deg: float = 82.0
    """Incidence angle beyond which depth drops out (with growing probability)."""
    flying_pixels: bool = True
    """Mixed foreground/background depths at depth edges."""
    flying_prob: float = 0.35
    """Probability that an edge pixel reads a mix of its neighbours."""
    edge_jump_m: float = 0.10
    """Depth jump to a neighbour that makes a pixel an edge pixel, metres."""
    glass: bool = True
    """No valid depth on glass, except patches that read the surface behind it."""
    glass_behind_prob: float = 0.15
    """Fraction of glass pixels (in patches) reading the depth behind the pane."""
    rgb_noise: bool = True
    """Shot + read noise and vignetting on RGB."""
    rgb_read_sigma: float = 1.8
    """Read noise, 8-bit levels."""
    rgb_shot_gain: float = 0.12
    """Shot noise: variance grows as gain x level."""
    vignetting: float = 0.22
    """Brightness lost at the image corners."""
    motion_blur: bool = True
    """Blur RGB along the image motion during the exposure."""
    exposure_s: float = 0.012
    """Exposure time for motion blur, seconds."""
    odometry_noise: bool = True
    """Drift on the poses handed to the mapper (ground truth saved separately)."""
    odom_trans_frac: float = 0.01
    """Translation drift, fraction of the distance travelled (1 sigma)."""
    odom_yaw_deg_per_m: float = 0.4
    """Yaw drift per metre travelled, degrees (1 sigma)."""
    odom_yaw_frac: float = 0.01
    """Yaw drift as a fraction of the yaw turned (1 sigma)."""
    odom_scale_sigma: float = 0.005
    """Spread of the sequence's systematic distance scale error (drawn once per sequence)."""
    odom_yaw_bias_deg_per_m: float = 0.15
    """Spread of the sequence's systematic yaw bias per metre (drawn once per sequence)."""

    @classmethod
    def clean(cls) -> SensorConfig:
        """The ideal sensor: exact depth everywhere (glass measured at its surface), no noise."""
        switches = {f.name: False for f in fields(cls) if f.type in ("bool", bool)}
        return cls(**switches)

    def with_(self, **changes) -> SensorConfig:
        return replace(self, **changes)


def depth_sigma(z_m: np.ndarray, config: SensorConfig) -> np.ndarray:
    """Standard deviation (metres) of the depth noise at depth ``z_m``."""
    z = np.asarray(z_m, dtype=np.float64)
    return config.depth_sigma0_m + config.depth_sigma_k * z * z


class SensorModel:
    """Turn ideal renders into RealSense-like RGB-D.

    Args:
        config: the effects to apply.
        fx: focal length of the depth camera, pixels (for the stereo occlusion band).
    """

    def __init__(self, config: SensorConfig | None = None, fx: float = 615.0) -> None:
        self.config = config or SensorConfig()
        self.fx = float(fx)
        self._vig: np.ndarray | None = None
        self._bank: np.ndarray | None = None

    def depth(self, render: RenderOutput, rng: np.random.Generator) -> np.ndarray:
        """(H, W) float32 measured depth, metres, 0 = invalid."""
        cfg = self.config
        depth = render.depth_m.astype(np.float32).copy()
        H, W = depth.shape
        if cfg.glass and render.glass.any():
            # IR passes glass: mostly no match, in patches the surface behind is seen.
            behind = _blob_field(render.glass.shape, rng, sigma_px=6.0) < cfg.glass_behind_prob
            g = render.glass
            depth[g] = np.where(behind[g], render.depth_through_m[g], 0.0)
        if cfg.stereo_shadow:
            depth[_stereo_shadow(depth, cfg.baseline_m * self.fx)] = 0.0
        if cfg.flying_pixels:
            depth = _flying_pixels(depth, cfg, rng)
        if cfg.depth_noise:
            noise = self._normals(H * W, rng).reshape(H, W)
            sigma = cfg.depth_sigma0_m + cfg.depth_sigma_k * depth * depth
            depth = np.where(depth > 0, depth + noise * sigma.astype(np.float32), 0.0)
            depth = np.maximum(depth, 0.0)
        if cfg.holes:
            u = rng.random((H, W), dtype=np.float32)
            # Dropout grows from 0 at the grazing angle to 1 at 90 degrees incidence.
            cos_g = np.float32(np.cos(np.radians(cfg.grazing_deg)))
            p_graze = np.clip((cos_g - render.cos_incidence) / cos_g, 0.0, 1.0)
            drop = u < np.maximum(p_graze, cfg.dropout_prob)
            drop |= _blob_holes((H, W), cfg, rng)
            depth[drop] = 0.0
        if cfg.range_limits:
            depth[(depth < cfg.min_range_m) | (depth > cfg.max_range_m)] = 0.0
        return depth.astype(np.float32, copy=False)

    def rgb(
        self, render: RenderOutput, rng: np.random.Generator, blur_px: np.ndarray | None = None
    ) -> np.ndarray:
        """(H, W, 3) uint8 measured colour.

        Args:
            render: the ideal view.
            rng: noise source.
            blur_px: (2,) image motion (du, dv) during the exposure, pixels; see
                ``image_motion_px``. None: no motion blur.
        """
        cfg = self.config
        img = render.rgb
        if cfg.motion_blur and blur_px is not None:
            img = _motion_blur(img, np.asarray(blur_px, dtype=np.float64))
        if not cfg.rgb_noise:
            return np.ascontiguousarray(img, dtype=np.uint8) if img.dtype != np.uint8 else img.copy()
        levels = np.arange(256, dtype=np.float32)
        sigma_lut = np.sqrt(cfg.rgb_read_sigma**2 + cfg.rgb_shot_gain * levels).astype(np.float32)
        noise = self._normals(img.size, rng).reshape(img.shape) * sigma_lut[img]
        out = img.astype(np.float32) * self._vignette(img.shape[:2])[..., None] + noise
        return np.clip(out + 0.5, 0, 255).astype(np.uint8)

    def _normals(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` standard normal float32 values: a random window of a bank drawn once from ``rng``
        (drawing a million Gaussians per frame costs more than the rest of the sensor)."""
        size = max(1 << 22, 2 * n)
        if self._bank is None or len(self._bank) < size:
            self._bank = rng.standard_normal(size, dtype=np.float32)
        start = int(rng.integers(0, len(self._bank) - n + 1))
        return self._bank[start:start + n]

    def _vignette(self, shape: tuple[int, int]) -> np.ndarray:
        if self._vig is None or self._vig.shape != shape:
            H, W = shape
            yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
            r2 = ((xx - W / 2) / (W / 2)) ** 2 + ((yy - H / 2) / (H / 2)) ** 2
            self._vig = (1.0 - self.config.vignetting * r2 / 2.0).astype(np.float32)
        return self._vig

    def image_motion_px(self, T_prev: np.ndarray, T_cur: np.ndarray, dt_s: float, fx: float) -> np.ndarray:
        """(2,) pixels the image centre moves during one exposure, from the camera's rotation."""
        R_rel = T_prev[:3, :3].T @ T_cur[:3, :3]  # rotation in the previous camera frame
        rvec = _log_so3(R_rel) / max(dt_s, 1e-6)  # rad/s, camera axes
        # Rotation about camera y (yaw) moves the image along u; about x (pitch) along v.
        return np.array([rvec[1], -rvec[0]]) * fx * self.config.exposure_s


def _log_so3(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def _blob_field(shape: tuple[int, int], rng: np.random.Generator, sigma_px: float) -> np.ndarray:
    """Smooth random field with uniform marginals in [0, 1] (for patchy masks)."""
    H, W = shape
    s = 4
    small = rng.standard_normal((H // s + 2, W // s + 2))
    small = ndimage.gaussian_filter(small, sigma_px / s)
    small /= max(float(small.std()), 1e-12)
    big = ndimage.zoom(small, s, order=1)[:H, :W]
    # Gaussian field -> uniform marginals (probability integral transform).
    return special.ndtr(big / max(float(big.std()), 1e-12))


def _blob_holes(shape: tuple[int, int], cfg: SensorConfig, rng: np.random.Generator) -> np.ndarray:
    H, W = shape
    mask = np.zeros(shape, dtype=bool)
    for _ in range(rng.poisson(cfg.blobs_per_frame)):
        cy, cx = rng.uniform(0, H), rng.uniform(0, W)
        ry = rng.uniform(*cfg.blob_radius_px)
        rx = ry * rng.uniform(0.5, 2.0)
        y0, y1 = int(max(cy - ry, 0)), int(min(cy + ry + 1, H))
        x0, x1 = int(max(cx - rx, 0)), int(min(cx + rx + 1, W))
        if y1 <= y0 or x1 <= x0:
            continue
        yy, xx = np.mgrid[y0:y1, x0:x1]
        jitter = rng.uniform(0.7, 1.0, size=yy.shape)
        mask[y0:y1, x0:x1] |= ((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 <= jitter
    return mask


def _stereo_shadow(depth: np.ndarray, f_times_b: float) -> np.ndarray:
    """(H, W) bool pixels hidden from the second view of a stereo pair whose baseline
    points to +u: pixel u is hidden when some pixel u + s (s > 0) is nearer by a
    disparity of at least s. ``M(u) = max_s (disp(u + s) - s)`` is built by doubling
    the range of s (max-plus convolution with a linear kernel)."""
    disp = np.where(depth > 0, f_times_b / np.maximum(depth, 1e-6), 0.0).astype(np.float32)
    H, W = disp.shape
    M = np.full((H, W), -np.inf, dtype=np.float32)
    M[:, :-1] = disp[:, 1:] - 1.0  # s = 1
    span, max_s = 1, float(disp.max())
    while span < max_s and span < W:
        shifted = np.full((H, W), -np.inf, dtype=np.float32)
        shifted[:, :-span] = M[:, span:] - span
        np.maximum(M, shifted, out=M)
        span *= 2
    return (M > disp + 0.5) & (depth > 0)


def _flying_pixels(depth: np.ndarray, cfg: SensorConfig, rng: np.random.Generator) -> np.ndarray:
    """Edge pixels read a random mix of their depth and a neighbour's across the edge."""
    out = depth.copy()
    other = np.zeros_like(depth)
    jump = np.zeros_like(depth)
    # Horizontal and vertical neighbour pairs; each pixel keeps its largest jump.
    for axis in (1, 0):
        a = depth[:, :-1] if axis == 1 else depth[:-1]
        b = depth[:, 1:] if axis == 1 else depth[1:]
        j = np.where((a > 0) & (b > 0), np.abs(a - b), 0.0)
        for theirs, sl in ((b, np.s_[:, :-1] if axis == 1 else np.s_[:-1]),
                           (a, np.s_[:, 1:] if axis == 1 else np.s_[1:])):
            better = j > jump[sl]
            jump[sl] = np.where(better, j, jump[sl])
            other[sl] = np.where(better, theirs, other[sl])
    edge = np.flatnonzero((jump > cfg.edge_jump_m).ravel())
    if len(edge) == 0:
        return out
    fly = edge[rng.random(len(edge)) < cfg.flying_prob]
    t = rng.uniform(0.15, 0.85, size=len(fly)).astype(np.float32)
    flat = out.ravel()
    flat[fly] = (1 - t) * depth.ravel()[fly] + t * other.ravel()[fly]
    return out


def _motion_blur(img: np.ndarray, motion: np.ndarray) -> np.ndarray:
    """Average of up to 7 shifted copies along the motion vector (edges clamped)."""
    length = float(np.hypot(*motion))
    if length < 1.0:
        return img
    taps = int(min(np.ceil(length), 6)) + 1
    H, W = img.shape[:2]
    pad = int(np.ceil(length / 2)) + 1
    padded = np.pad(img, ((pad, pad), (pad, pad), (0, 0)), mode="edge").astype(np.uint16)
    acc = np.zeros(img.shape, dtype=np.uint16)
    for f in np.linspace(-0.5, 0.5, taps):
        du, dv = int(round(f * motion[0])), int(round(f * motion[1]))
        acc += padded[pad + dv:pad + dv + H, pad + du:pad + du + W]
    return ((acc + taps // 2) // taps).astype(np.uint8)


def odometry_poses(T_world_cam_gt: np.ndarray, config: SensorConfig, rng: np.random.Generator) -> np.ndarray:
    """(N, 4, 4) odometry poses: the ground truth with planar drift accumulated step by step.

    Like a legged robot's odometry fused with an IMU, the drift is in x, y and yaw only
    (gravity keeps roll, pitch and height right). Each step's error has a random part with
    a standard deviation proportional to the distance travelled and the yaw turned in that
    step, and a systematic part (a distance scale error and a yaw bias per metre, drawn
    once per sequence). The first pose is exact.
    """
    T_gt = np.asarray(T_world_cam_gt, dtype=np.float64)
    if T_gt.ndim != 3 or T_gt.shape[1:] != (4, 4):
        raise ValueError(f"odometry_poses: expected (N, 4, 4) poses, got {T_gt.shape}")
    for i in range(len(T_gt)):
        check_transform(T_gt[i], f"odometry_poses: pose {i}")
    if not config.odometry_noise or len(T_gt) < 2:
        return T_gt.copy()
    # Drift transform D_k: T_odom_k = D_k @ T_gt_k, D a planar rigid motion.
    out = np.empty_like(T_gt)
    out[0] = T_gt[0]
    D = np.eye(4)
    scale_err = rng.normal(0.0, config.odom_scale_sigma)
    yaw_bias = np.radians(rng.normal(0.0, config.odom_yaw_bias_deg_per_m))
    for k in range(1, len(T_gt)):
        dist = float(np.linalg.norm(T_gt[k, :2, 3] - T_gt[k - 1, :2, 3]))
        dyaw = abs(float(wrap_angle(yaw_of(_heading(T_gt[k])) - yaw_of(_heading(T_gt[k - 1])))))
        sig_t = config.odom_trans_frac * dist
        sig_y = np.radians(config.odom_yaw_deg_per_m) * dist + config.odom_yaw_frac * dyaw
        step_xy = D[:2, :2] @ (T_gt[k, :2, 3] - T_gt[k - 1, :2, 3])
        dxy = rng.normal(0.0, sig_t, size=2) + scale_err * step_xy
        dpsi = rng.normal(0.0, sig_y) + yaw_bias * dist
        # The error enters at the current robot position: rotate about it, then shift.
        p = (D @ T_gt[k])[:3, 3]
        E = np.eye(4)
        E[:3, :3] = rot_z(dpsi)
        E[:3, 3] = p - rot_z(dpsi) @ p + np.r_[dxy, 0.0]
        D = E @ D
        out[k] = D @ T_gt[k]
    return out


def _heading(T_world_cam: np.ndarray) -> np.ndarray:
    """Rotation whose x axis is the camera's optical axis projected on the floor."""
    z = T_world_cam[:3, 2]
    return rot_z(float(np.arctan2(z[1], z[0])))
