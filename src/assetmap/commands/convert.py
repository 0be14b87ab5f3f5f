"""``assetmap convert SRC --out SEQUENCE_DIR``: any supported recording to the folder format."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import tyro


@dataclass
class Convert:
    """Convert a TUM / ScanNet / 7-Scenes sequence or a ROS 2 / RealSense bag to a sequence folder."""

    src: Annotated[tyro.conf.Positional[Path], tyro.conf.arg(metavar="SRC")]
    """The recording: a dataset folder, a ROS 2 bag folder or a .bag file."""
    out: Path
    """Sequence folder to write (sequence.json, rgb/, depth/)."""
    format: Literal["auto", "folder", "tum", "scannet", "7scenes", "rosbag", "realsense"] = "auto"
    """Input format; auto detects it from the files."""
    stride: int = 1
    """Keep every n-th frame."""
    max_frames: int | None = None
    """Stop after this many frames (after the stride)."""
    align_gravity: bool = False
    """Estimate the floor and rotate the world to z-up, floor at z = 0 (identity when already z-up)."""
    up: tuple[float, float, float] | None = None
    """Known up vector in the source world frame instead of estimating it (implies --align-gravity; rotation only, the floor is not moved)."""
    gravity_frames: int = 12
    """Frames spread over the sequence used to estimate the floor."""
    name: str = ""
    """Sequence name (default: the output folder's name)."""
    rgb_topic: str | None = None
    """Bags: colour image topic (default: auto-detect)."""
    depth_topic: str | None = None
    """Bags: depth image topic (default: auto-detect)."""
    info_topic: str | None = None
    """Bags: colour CameraInfo topic (default: the one beside the colour topic)."""
    poses: Literal["auto", "tf", "topic", "none"] = "auto"
    """Bags: where poses come from (none = identity, a static camera)."""
    pose_topic: str | None = None
    """Bags: nav_msgs/Odometry or geometry_msgs/PoseStamped topic."""
    world_frame: str | None = None
    """Bags: TF world frame (default: the root of the camera's TF tree)."""
    camera_frame: str | None = None
    """Bags: camera optical frame (default: the colour images' frame_id)."""
    max_dt: float | None = None
    """Largest colour-depth time difference for a pair, seconds (default: the reader's, 0.02)."""
    depth_scale: float | None = None
    """Override the reader's depth scale (TUM: units per metre; bags: metres per unit)."""

    def _reader_opts(self) -> dict[str, Any]:
        opts: dict[str, Any] = {}
        if self.max_dt is not None:
            opts["max_dt"] = self.max_dt
        if self.depth_scale is not None:
            opts["depth_scale"] = self.depth_scale
        bag = {
            "rgb_topic": self.rgb_topic, "depth_topic": self.depth_topic, "info_topic": self.info_topic,
            "pose_topic": self.pose_topic, "world_frame": self.world_frame, "camera_frame": self.camera_frame,
        }
        given = {k: v for k, v in bag.items() if v is not None}
        if self.poses != "auto":
            given["poses"] = self.poses
        if given:
            from assetmap.io.open import detect_format

            fmt = self.format if self.format != "auto" else detect_format(self.src)
            if fmt not in ("rosbag", "realsense"):
                raise ValueError(f"{', '.join('--' + k.replace('_', '-') for k in sorted(given))} only apply to bags, not {fmt}")
            opts.update(given)
        return opts

    def run(self) -> int:
        from assetmap.console import console, progress
        from assetmap.io.folder import FolderSequenceWriter
        from assetmap.io.gravity import (
            AlignedSource,
            estimate_gravity,
            frames_for_gravity,
            gravity_from_up,
        )
        from assetmap.io.open import open_source

        if self.out.exists() and any(self.out.iterdir()):
            raise ValueError(f"{self.out}: output folder exists and is not empty")
        opts = self._reader_opts()
        source = open_source(self.src, self.format, stride=self.stride, max_frames=self.max_frames, **opts)
        metadata: dict[str, Any] = {
            "converted_from": {"path": str(self.src), "format": self.format, "reader": type(source).__name__,
                               "stride": self.stride, "max_frames": self.max_frames},
        }
        # The floor height of the written world, when known: the units check of the
        # folder reader compares the camera height above it with the depth.
        floor_z = getattr(source, "floor_z", None)
        if self.align_gravity or self.up is not None:
            if self.up is not None:
                est = gravity_from_up(self.up)
            else:
                # Re-open with a coarse stride over the same frames, so that the estimate
                # decodes only the frames it uses.
                k = max(1, len(source) // max(1, self.gravity_frames))
                sample = open_source(self.src, self.format, stride=self.stride * k,
                                     max_frames=-(-len(source) // k), **opts)
                est = estimate_gravity(frames_for_gravity(sample, self.gravity_frames))
            metadata["gravity"] = est.to_dict()
            if not est.already_z_up:
                # Rotated: an estimated floor is moved to z = 0; a given up vector moves nothing.
                floor_z = 0.0 if est.method == "floor" else None
            console.print(
                f"gravity: up {est.tilt_deg:.2f} deg from +z"
                + (" (already z-up: poses kept as they are)" if est.already_z_up else "; poses rotated to z-up")
            )
            source = AlignedSource(source, est.T_world_source, est)
        if floor_z is not None:
            metadata["floor_z"] = float(floor_z)
        writer = FolderSequenceWriter(self.out, source.intrinsics, name=self.name, source=str(self.src), metadata=metadata)
        n = 0
        try:
            # Leaving this block with an error marks the sequence incomplete ("complete":
            # false, the error recorded): `assetmap run` then refuses it.
            with writer, progress() as bar:
                task = bar.add_task("convert", total=len(source))
                for frame in source:
                    writer.write(frame)
                    n += 1
                    bar.advance(task)
        except ValueError as e:
            raise ValueError(f"{e}\n{self.out}: conversion stopped after {n} frames; the sequence is marked incomplete") from None
        console.print(f"wrote [bold]{n}[/] frames to [bold]{self.out}[/]")
        return 0


COMMANDS = {"convert": Convert}
