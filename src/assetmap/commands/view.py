"""``assetmap view``: a run as a rerun recording, written headless."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import tyro


@dataclass
class View:
    """Write a rerun recording (.rrd) of a run: frames, depth, slots' points, placed asset
    meshes, boxes and the trajectory. Needs the optional extra: pip install 'assetmap[viz]'."""

    run_dir: tyro.conf.Positional[Path]
    """An `assetmap run` output folder."""
    assets: Path | None = None
    """Asset library, for the meshes (default: none, boxes only)."""
    sequence: Path | None = None
    """The run's sequence folder (default: the source recorded in map.json)."""
    out: Path | None = None
    """Recording to write (default: RUN_DIR/run.rrd)."""
    max_frames: int | None = 200
    """Frames logged at most."""
    stride: int = 1
    """Log every N-th frame."""

    def run(self) -> int:
        from assetmap.console import console
        from assetmap.viz.rerun_export import write_run_rrd

        library = None
        if self.assets is not None:
            from assetmap.assets.library import AssetLibrary

            library = AssetLibrary.load(self.assets)
        out = self.out or self.run_dir / "run.rrd"
        with console.status("writing the rerun recording"):
            path = write_run_rrd(self.run_dir, out, library, self.sequence, self.max_frames, self.stride)
        console.print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB); open it with: rerun {path}")
        return 0


COMMANDS = {"view": View}
