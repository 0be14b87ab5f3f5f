"""``assetmap info``: versions and which optional backends can load here."""

from __future__ import annotations

import importlib
from dataclasses import dataclass


@dataclass
class Info:
    """Print the versions of assetmap's libraries and which optional backends are available."""

    def run(self) -> int:
        from rich.table import Table

        from assetmap import __version__
        from assetmap.console import console

        table = Table(title=f"assetmap {__version__}")
        table.add_column("package")
        table.add_column("version")
        for module, dist in [
            ("numpy", "numpy"), ("scipy", "scipy"), ("open3d", "open3d-cpu"), ("faiss", "faiss-cpu"),
            ("pxr", "usd-core"), ("trimesh", "trimesh"), ("pybullet", "pybullet"), ("coacd", "coacd"),
            ("rosbags", "rosbags"), ("torch", "torch"), ("ultralytics", "ultralytics"),
            ("open_clip", "open_clip_torch"), ("rerun", "rerun-sdk"),
        ]:
            table.add_row(dist, _version(module, dist))
        console.print(table)
        return 0


def _version(module: str, dist: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        pass
    try:
        mod = importlib.import_module(module)
    except Exception:
        return "[dim]not installed[/]"
    return str(getattr(mod, "__version__", "installed"))


COMMANDS = {"info": Info}
