"""``assetmap info``: versions, and every stage backend with whether it loads here (and
if not, why and how to install it)."""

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
        console.print(backend_table())
        return 0


def backend_table():
    """A rich table of every registered backend: stage, name, loads here, why not / how to."""
    from rich.markup import escape
    from rich.table import Table

    from assetmap import backends
    from assetmap.config import MapperConfig

    cfg = MapperConfig()
    table = Table(title="backends (choose with --segmenter / --embedder / --physics; auto = best available)")
    for col in ("stage", "name", "loads", "what it is / why not"):
        table.add_column(col)
    for spec in backends.REGISTRY:
        try:
            avail = backends.availability(spec.stage, spec.name, cfg)
        except Exception as e:  # a backend module that fails to import is reported, not fatal
            avail = backends.Availability(False, f"{type(e).__name__}: {e}")
        default = " (default)" if spec.name == _default(cfg, spec.stage) else ""
        note = spec.summary if avail else f"{avail.reason}" + (f"; {avail.hint}" if avail.hint else "")
        table.add_row(spec.stage, spec.name + default, "[green]yes[/]" if avail else "[red]no[/]", escape(note))
    return table


def _default(cfg, stage: str) -> str:
    return {"segmenter": cfg.segmenter.backend, "embedder": cfg.retrieval.embedder, "physics": cfg.physics,
            "generator": cfg.growth.generator}[stage]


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
