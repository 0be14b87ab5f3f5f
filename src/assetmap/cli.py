"""The ``assetmap`` command line.

Each command group lives in ``assetmap.commands.<group>`` as dataclasses whose fields
(with a docstring line under each) become the options; a group module exposes
``COMMANDS: dict[str, type]`` mapping subcommand names to those dataclasses, each with a
``run() -> int`` method. Command modules import heavy libraries inside ``run`` only, so
``assetmap --help`` stays fast.
"""

from __future__ import annotations

import importlib
import logging
import sys
from typing import Annotated, Union

import tyro

# Order = order in `assetmap --help`.
GROUP_MODULES = [
    "assetmap.commands.pipeline",
    "assetmap.commands.batch",
    "assetmap.commands.info",
    "assetmap.commands.eval",
    "assetmap.commands.view",
    "assetmap.commands.convert",
    "assetmap.commands.synth",
    "assetmap.commands.assets",
    "assetmap.commands.index",
    "assetmap.commands.settle",
    "assetmap.commands.plan",
]


def _commands() -> dict[str, type]:
    commands: dict[str, type] = {}
    for name in GROUP_MODULES:
        commands.update(importlib.import_module(name).COMMANDS)
    return commands


def build_parser_type() -> object:
    """The tyro type of the whole CLI: a union of one subcommand per command."""
    members = tuple(
        Annotated[cls, tyro.conf.subcommand(name, prefix_name=False)] for name, cls in _commands().items()
    )
    return Union[members]  # noqa: UP007 - tyro needs a typing.Union here


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``assetmap`` console script."""
    from assetmap.console import setup_logging

    setup_logging()
    cmd = tyro.cli(
        build_parser_type(),
        args=argv,
        prog="assetmap",
        description="assetmap: asset-centric metric-semantic maps from posed RGB-D.",
        config=(tyro.conf.OmitArgPrefixes, tyro.conf.OmitSubcommandPrefixes),
    )
    try:
        return int(cmd.run() or 0)
    except ValueError as e:
        # Bad input: a clear one-line message, never a bare traceback.
        logging.getLogger("assetmap").debug("error", exc_info=True)
        from assetmap.console import console

        console.print(f"[bold red]error:[/] {e}")
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
