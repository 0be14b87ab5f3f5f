"""Depth-unit checks: refuse depth in the wrong unit, and name the likely scale.

Depth read with the wrong scale looks like a valid scene of another size, so each
check compares it with a reference that does not depend on it. Every reader uses both
levels:

- ``check_depth_units(depth_m, where, fix)``, per frame: the median valid depth must lie
  in 2 cm - 20 m (millimetres read as metres give a median in the thousands).
- ``DepthUnitCheck``, over the first frames of a sequence, for errors of 1.5x and more
  (the 5x of TUM millimetre PNGs read at 1/5000, or ``depth_scale: 5000`` on a
  millimetre sequence, whose medians stay plausible):

  * **motion**: poses are metric whatever the depth says. The depth of one keyframe,
    re-projected into a later one at least ``min_baseline_m`` away, agrees with that
    frame's depth only at the right scale; the correction factor (0.05x - 20x) that
    makes most points agree is the scale error. Agreement is counted above what the
    rotation alone gives (no translation: an infinitely far scene), so a scene without
    parallax, whatever its scale, proves nothing.
  * **floor**: where the world's floor height is known (``floor_z``: the motion-capture
    world of TUM recordings, synthetic sequences, gravity-aligned folders), the drop
    from the camera to the lowest up-facing surface it sees must equal the camera's
    height above that floor. Table tops make the drop shorter, never longer, so the
    90th percentile of the up-facing drops is used, and only a consistent ratio over
    three or more frames counts.

  A cue refuses when it is decisive and the other one does not vouch for the scale;
  either cue, once it agrees with the scale, ends the check (nothing more is computed).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable, Iterator
from typing import Literal

import numpy as np

from assetmap.types import Frame

log = logging.getLogger(__name__)

# Median valid depth outside this range (metres) means the depth scale is wrong: indoor
# RGB-D sensors see 0.2-10 m, so 20 "m" is millimetres (or 1/5000 m) read as metres.
DEPTH_MEDIAN_MAX_M = 20.0
DEPTH_MEDIAN_MIN_M = 0.02

#: Depth off by this factor or more is refused.
REFUSE_FACTOR = 1.5
#: A cue whose estimate is within this factor of 1 vouches for the scale.
AGREE_FACTOR = 1.25
#: Corrections tried by the motion cue (true depth = c * read depth); index 20 is 1.0.
CORRECTIONS = np.exp(np.linspace(np.log(0.05), np.log(20.0), 41))
_ONE = 20

# Common depth scales, with a name for the error message.
_PER_METRE_NAMES = {1.0: "metres", 100.0: "centimetres", 1000.0: "millimetres",
                    5000.0: "TUM's 1/5000 m", 10000.0: "0.1 mm"}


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


class DepthUnitCheck:
    """Sequence-level depth-unit check, fed the frames a reader yields (see the module doc).

    Args:
        where: the recording, named in the error.
        scale: the depth scale in use.
        scale_unit: ``"per_metre"`` (raw units per metre: folder, TUM, ScanNet,
            7-Scenes) or ``"metres"`` (metres per raw unit: bags).
        fix: where the scale is set, named in the error (``"depth_scale in sequence.json"``).
        floor_z: floor height of the world frame, metres, when known (z-up worlds); None
            disables the floor cue.
        max_frames: frames examined at most; the check then stops undecided.
        min_baseline_m: camera travel between two keyframes of the motion cue, metres.
        poses: where the poses come from, named in the error: a description
            (``"groundtruth.txt"``), or a function from a frame index to its pose file.
        intrinsics: where the intrinsics come from, named in the error (wrong intrinsics
            or poses also make the depth disagree with the motion).

    Attributes:
        verdict: ``"pending"``, ``"ok"`` (a cue agreed with the scale) or
            ``"undecided"`` (``max_frames`` seen, nothing decisive).
    """

    def __init__(
        self,
        where: str,
        scale: float,
        scale_unit: Literal["per_metre", "metres"],
        fix: str,
        floor_z: float | None = None,
        max_frames: int = 60,
        min_baseline_m: float = 0.1,
        poses: str | Callable[[int], str] = "the recorded poses",
        intrinsics: str = "",
    ) -> None:
        self.where = where
        self.scale = float(scale)
        self.scale_unit = scale_unit
        self.fix = fix
        self.floor_z = None if floor_z is None else float(floor_z)
        self.max_frames = int(max_frames)
        self.min_baseline_m = float(min_baseline_m)
        self.poses = poses
        self.intrinsics = intrinsics
        self.verdict = "pending"
        self.n_seen = 0
        self.floor_ratios: list[float] = []
        self.motion_scores = np.zeros(len(CORRECTIONS))
        self.n_pairs = 0
        self._pair_peaks: list[float] = []
        self._keyframes: list[tuple[np.ndarray, np.ndarray, int]] = []
        self._medians: list[float] = []
        self._motion_frames: set[int] = set()
        self._floor_frames: list[int] = []

    def observe(self, frame: Frame) -> None:
        """Add one frame (in sequence order); raises ``ValueError`` once the scale is shown wrong."""
        if self.verdict != "pending":
            return
        self.n_seen += 1
        d = frame.depth_m
        valid = d[::4, ::4]
        valid = valid[valid > 0]
        if valid.size:
            self._medians.append(float(np.median(valid)))
        if self.floor_z is not None:
            r = floor_ratio(frame, self.floor_z)
            if r is not None:
                self.floor_ratios.append(r)
                self._floor_frames.append(frame.index)
        self._add_motion(frame)
        self._decide(frame)
        if self.verdict == "pending" and self.n_seen >= self.max_frames:
            self.verdict = "undecided"
            log.debug("%s: depth-unit check undecided after %d frames (no motion or floor evidence)", self.where, self.n_seen)

    # -- cues --------------------------------------------------------------------------

    def _add_motion(self, frame: Frame) -> None:
        c = frame.T_world_cam[:3, 3]
        if self._keyframes and np.linalg.norm(c - self._keyframes[-1][0][:3, 3]) < self.min_baseline_m:
            return
        for T_prev, d_prev, i_prev in self._keyframes[-2:]:
            if np.linalg.norm(c - T_prev[:3, 3]) < self.min_baseline_m:
                continue
            s, s_rot = motion_scores(d_prev, T_prev, frame.depth_m, frame.T_world_cam, frame.intrinsics)
            gain = s - s_rot
            # A pair with no overlap, or no parallax, says nothing about the scale.
            if gain.max() >= 0.1:
                self.motion_scores += gain
                self.n_pairs += 1
                self._pair_peaks.append(float(CORRECTIONS[int(np.argmax(gain))]))
                self._motion_frames |= {i_prev, frame.index}
        self._keyframes = [*self._keyframes[-1:], (frame.T_world_cam.copy(), frame.depth_m.copy(), frame.index)]

    def _motion_estimate(self) -> tuple[float, bool, bool]:
        """(correction c*, decisive that the scale is wrong, vouches for the scale)."""
        if self.n_pairs < 2:
            return 1.0, False, False
        s = self.motion_scores
        k = int(np.argmax(s))
        c = _refine_peak(s, k)
        ok = abs(math.log(c)) <= math.log(AGREE_FACTOR)
        # Refusing needs more: three pairs, two thirds of them peaking near the pooled
        # peak on their own, and that peak clearly above the read scale's agreement (a
        # pose error, odometry drift or a moving object spoils one pair, not most).
        agree = sum(abs(math.log(p / c)) <= math.log(1.6) for p in self._pair_peaks)
        wrong = (self.n_pairs >= 3 and abs(math.log(c)) > math.log(REFUSE_FACTOR) and agree >= 2 * self.n_pairs / 3
                 and s[k] >= 1.5 * max(s[_ONE], 0.02 * self.n_pairs) and s[k] / self.n_pairs >= 0.1)
        return c, wrong, ok

    def _floor_estimate(self) -> tuple[float, bool, bool]:
        """(ratio read / true depth, decisive that the scale is wrong, vouches for the scale)."""
        if len(self.floor_ratios) < 3:
            return 1.0, False, False
        r = np.asarray(self.floor_ratios)
        med = float(np.median(r))
        spread = float(np.subtract(*np.percentile(r, [75, 25]))) / med
        wrong = abs(math.log(med)) > math.log(REFUSE_FACTOR) and spread < 0.3
        ok = abs(math.log(med)) <= math.log(AGREE_FACTOR)
        return med, wrong, ok

    def _decide(self, frame: Frame) -> None:
        c, motion_wrong, motion_ok = self._motion_estimate()
        r_floor, floor_wrong, floor_ok = self._floor_estimate()
        if (motion_wrong and not floor_ok) or (floor_wrong and not motion_ok):
            ratio = r_floor if floor_wrong else 1.0 / c
            evidence, used = [], set()
            if motion_wrong:
                evidence.append(f"the camera motion ({self.n_pairs} keyframe pairs agree best with depth x{c:.2f})")
                used |= self._motion_frames
            if floor_wrong:
                evidence.append(f"the camera height ({len(self.floor_ratios)} frames see the floor at "
                                f"{r_floor:.2f}x the camera's height above it)")
                used |= set(self._floor_frames)
            inputs = f"poses from {self._poses_of(used)}" + (f", intrinsics from {self.intrinsics}" if self.intrinsics else "")
            raise ValueError(self._message(ratio, " and ".join(evidence), frame)
                             + f" (or the poses or intrinsics are wrong: {inputs})")
        if (motion_ok and self.n_pairs >= 3) or (floor_ok and len(self.floor_ratios) >= 5):
            self.verdict = "ok"
            log.debug("%s: depth units agree with %s", self.where, "the motion" if motion_ok else "the floor")

    def _poses_of(self, frames: set[int]) -> str:
        if isinstance(self.poses, str):
            return self.poses
        shown = sorted(frames)[:8]
        return ", ".join(self.poses(i) for i in shown) + (" ..." if len(frames) > len(shown) else "")

    def _message(self, ratio: float, evidence: str, frame: Frame) -> str:
        factor = 1.0 / ratio if ratio < 1 else ratio
        med = float(np.median(self._medians)) if self._medians else float("nan")
        if self.scale_unit == "per_metre":
            likely, unit = _snap(self.scale * ratio, _PER_METRE_NAMES), "units per metre"
            name = _PER_METRE_NAMES.get(likely, "")
        else:
            inv = _snap(ratio / self.scale, _PER_METRE_NAMES)
            likely = 1.0 / inv if inv in _PER_METRE_NAMES else float(f"{self.scale / ratio:.2g}")
            unit, name = "m per unit", _PER_METRE_NAMES.get(inv, "")
        return (
            f"{self.where}: depth looks {factor:.1f}x too {'small' if ratio < 1 else 'large'} "
            f"(median {med:.2f} m over {len(self._medians)} frames, up to frame {frame.index}) for {evidence}; "
            f"the likely depth scale is {likely:g} {unit}{f' ({name})' if name else ''}, not {self.scale:g}; "
            f"fix {self.fix}"
        )


def checked(frames: Iterable[Frame], check: DepthUnitCheck | None) -> Iterator[Frame]:
    """Yield ``frames``, feeding each to ``check`` first (None: no sequence check)."""
    for f in frames:
        if check is not None:
            check.observe(f)
        yield f


# --- the cues, as functions ----------------------------------------------------------------


def _grid_step(width: int, height: int) -> int:
    """Pixel step of an about 80-pixel-wide sampling grid."""
    return max(1, round(max(width, height) / 80))


def motion_scores(
    depth_a: np.ndarray, T_world_a: np.ndarray, depth_b: np.ndarray, T_world_b: np.ndarray, K
) -> tuple[np.ndarray, float]:
    """Agreement of frame A's depth with frame B's for each of ``CORRECTIONS``.

    Args:
        depth_a, depth_b: (H, W) read depth, 0 = invalid.
        T_world_a, T_world_b: (4, 4) camera-to-world poses, metres.
        K: ``CameraIntrinsics`` of both.

    Returns:
        (len(CORRECTIONS),) fraction of A's sampled valid pixels that, with both depths
        multiplied by the correction, land in B within 3 % (or 2 cm) of B's depth; and
        the same fraction without the translation (the rotation alone).
    """
    step = _grid_step(K.width, K.height)
    d = depth_a[::step, ::step]
    v, u = np.nonzero(d > 0)
    out = np.zeros(len(CORRECTIONS))
    if v.size < 16:
        return out, 0.0
    z = d[v, u].astype(np.float64)
    rays = np.stack([(u * step - K.cx) / K.fx, (v * step - K.cy) / K.fy, np.ones(u.size)], axis=1)
    T_b_a = np.linalg.solve(T_world_b, T_world_a)
    R, t = T_b_a[:3, :3], T_b_a[:3, 3]
    rotated = (rays * z[:, None]) @ R.T
    P = CORRECTIONS[:, None, None] * rotated[None] + t  # (C, N, 3): every correction at once
    scores = _agreement(P, CORRECTIONS[:, None], depth_b, K)
    return scores, float(_agreement(rotated[None], np.ones((1, 1)), depth_b, K)[0])


def _agreement(P: np.ndarray, c: np.ndarray, depth_b: np.ndarray, K) -> np.ndarray:
    """(C,) fraction of the points ``P`` (C, N, 3) (B's camera frame) that meet B's depth
    times ``c`` (C, 1), B's depth interpolated bilinearly where its 4 neighbours agree."""
    z = P[..., 2]
    ok = z > 0.05
    with np.errstate(divide="ignore", invalid="ignore"):
        x = P[..., 0] / z * K.fx + K.cx
        y = P[..., 1] / z * K.fy + K.cy
    ok &= (x >= 0) & (x < K.width - 1) & (y >= 0) & (y < K.height - 1)
    x0, y0 = np.floor(np.where(ok, x, 0)).astype(np.int64), np.floor(np.where(ok, y, 0)).astype(np.int64)
    fx_, fy_ = np.where(ok, x, 0) - x0, np.where(ok, y, 0) - y0
    d00, d01 = depth_b[y0, x0], depth_b[y0, x0 + 1]
    d10, d11 = depth_b[y0 + 1, x0], depth_b[y0 + 1, x0 + 1]
    lo = np.minimum(np.minimum(d00, d01), np.minimum(d10, d11))
    hi = np.maximum(np.maximum(d00, d01), np.maximum(d10, d11))
    # Across a depth edge, interpolation would invent a surface: use the nearest pixel.
    smooth = (lo > 0) & (hi - lo < 0.05 * hi)
    bil = (d00 * (1 - fx_) + d01 * fx_) * (1 - fy_) + (d10 * (1 - fx_) + d11 * fx_) * fy_
    near = np.where(fy_ < 0.5, np.where(fx_ < 0.5, d00, d01), np.where(fx_ < 0.5, d10, d11))
    db = np.where(smooth, bil, near) * c
    good = ok & (db > 0) & (np.abs(z - db) < np.maximum(0.03 * z, 0.02))
    return good.sum(axis=1) / z.shape[1]


def floor_ratio(frame: Frame, floor_z: float, max_tilt_deg: float = 10.0) -> float | None:
    """Drop from the camera to the up-facing surfaces it sees, over its height above the floor.

    Normals come from neighbouring pixels, so they do not depend on the depth scale.
    Returns the 90th percentile of the ratio over up-facing points (about 1 when the
    floor is in view and the depth is right), or None without enough of them or when the
    camera is less than 15 cm above ``floor_z``.
    """
    K, T = frame.intrinsics, frame.T_world_cam
    height = float(T[2, 3] - floor_z)
    if height < 0.15:
        return None
    step = _grid_step(K.width, K.height)
    d = frame.depth_m[::step, ::step].astype(np.float64)
    if d.shape[0] < 3 or d.shape[1] < 3:
        return None
    vv, uu = np.mgrid[0 : d.shape[0], 0 : d.shape[1]] * step
    P = np.stack([(uu - K.cx) / K.fx * d, (vv - K.cy) / K.fy * d, d], axis=-1)
    c = P[1:-1, 1:-1]
    right, left, down, up = P[1:-1, 2:], P[1:-1, :-2], P[2:, 1:-1], P[:-2, 1:-1]
    ok = c[..., 2] > 0
    for q in (right, left, down, up):
        ok &= (q[..., 2] > 0) & (np.abs(q[..., 2] - c[..., 2]) < 0.05 * c[..., 2])
    n = np.cross(right - left, down - up)
    norm = np.linalg.norm(n, axis=-1)
    ok &= norm > 0
    if ok.sum() < 50:
        return None
    n_world = (n[ok] / norm[ok, None]) @ T[:3, :3].T
    z_world = c[ok] @ T[2, :3] + T[2, 3]
    facing = np.abs(n_world[:, 2]) > np.cos(np.radians(max_tilt_deg))
    drops = (T[2, 3] - z_world[facing]) / height
    drops = drops[drops > 0.02]
    if drops.size < max(30, 0.02 * ok.sum()):
        return None
    return float(np.percentile(drops, 90))


def _refine_peak(scores: np.ndarray, k: int) -> float:
    """Correction at the peak of ``scores``, refined by a parabola in log space."""
    logc = np.log(CORRECTIONS)
    if 0 < k < len(scores) - 1:
        a, b, c = scores[k - 1], scores[k], scores[k + 1]
        den = a - 2 * b + c
        if den < 0:
            off = 0.5 * (a - c) / den
            return float(np.exp(logc[k] + off * (logc[1] - logc[0])))
    return float(CORRECTIONS[k])


def _snap(value: float, names: dict[float, str]) -> float:
    """``value`` rounded to a common depth scale within 20 %, else to 2 significant digits."""
    for nice in names:
        if abs(math.log(value / nice)) < math.log(1.2):
            return nice
    return float(f"{value:.2g}")
