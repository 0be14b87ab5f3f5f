"""``assetmap synth``: generate a synthetic RGB-D sequence with ground truth."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal


@dataclass
class Synth:
    """Generate a synthetic scene, drive a low camera through it and write a sequence folder
    (RGB, depth, poses, ground-truth objects, instance masks, scene.usda/glb, previews)."""

    out: Path
    """Output sequence folder."""
    scene: Literal["small_office", "hallway", "lounge", "unseen_office", "unseen_lounge", "unseen_suite"] = "small_office"
    """Scene kind: the in-library split (small_office, hallway, lounge) or the unseen split (furniture not in the library)."""
    seed: int = 0
    """Seed of layout, trajectory and noise (same seed, same sequence)."""
    trajectory_seed: int | None = None
    """Seed of the trajectory and sensor noise only (default: --seed): the same room, another sequence."""
    frames: int | None = None
    """Number of frames (default: the scene's default trajectory, 130 / 380 / 340; unseen 150 / 320 / 300)."""
    fps: float | None = None
    """Frame rate, Hz (ignored when --frames is given)."""
    clean: bool = False
    """Ideal sensor: no depth noise, holes, flying pixels, glass effects, RGB noise or odometry drift."""
    variant_fraction: float = 0.3
    """Fraction of furniture that are unseen variants of library assets (in-library scenes only)."""
    library_seed: int = 0
    """Seed of the asset library the scene draws from (match the library you map with; in-library scenes only)."""
    width: int = 640
    """Image width, pixels."""
    height: int = 480
    """Image height, pixels."""

    def run(self) -> int:
        from dataclasses import replace

        from rich.table import Table

        from assetmap.console import console, progress
        from assetmap.synth.scenes import SceneConfig
        from assetmap.synth.sensor import SensorConfig
        from assetmap.synth.sequence import SynthConfig, synthesize
        from assetmap.synth.trajectory import TrajectoryConfig

        if self.frames is not None and self.frames < 1:
            raise ValueError(f"--frames must be >= 1, got {self.frames}")
        if self.fps is not None and not self.fps > 0:
            raise ValueError(f"--fps must be positive, got {self.fps}")
        if not 0.0 <= self.variant_fraction <= 1.0:
            raise ValueError(f"--variant-fraction must be in [0, 1], got {self.variant_fraction}")
        scene_config = None  # the unseen kinds draw their own rooms (UnseenConfig defaults)
        if self.scene in ("small_office", "hallway", "lounge"):
            defaults = {"small_office": SceneConfig(), "hallway": SceneConfig(wall_height_m=2.6),
                        "lounge": SceneConfig(wall_height_m=3.0)}[self.scene]
            scene_config = replace(defaults, variant_fraction=self.variant_fraction, library_seed=self.library_seed)
        config = SynthConfig(
            scene=self.scene, seed=self.seed, trajectory_seed=self.trajectory_seed,
            scene_config=scene_config,
            trajectory=TrajectoryConfig(fps=self.fps, frames=self.frames),
            sensor=SensorConfig.clean() if self.clean else SensorConfig(),
            width=self.width, height=self.height,
        )
        with progress() as bar:
            task = bar.add_task(f"{self.scene} seed {self.seed}", total=None)

            def on_frame(done: int, total: int) -> None:
                bar.update(task, completed=done, total=total)

            result = synthesize(config, self.out, on_frame=on_frame)
        table = Table(title=f"{result.out_dir}")
        table.add_column("")
        table.add_column("value")
        table.add_row("frames", f"{result.n_frames} at {result.trajectory.fps:.2f} Hz")
        table.add_row("objects", ", ".join(f"{k} {v}" for k, v in result.scene.counts().items()))
        table.add_row("variants", str(result.scene.metadata["variants"]))
        if "sources" in result.scene.metadata:
            table.add_row("sources", ", ".join(f"{k} {v}" for k, v in result.scene.metadata["sources"].items()))
        table.add_row("ms / frame", ", ".join(f"{k} {v:.1f}" for k, v in result.timings_ms.items()))
        console.print(table)
        return 0


COMMANDS = {"synth": Synth}
