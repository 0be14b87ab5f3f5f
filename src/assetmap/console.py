"""The CLI's one rich console, logging set-up and progress bars (CLI only; the library logs)."""

from __future__ import annotations

import logging
import os

from rich.console import Console
from rich.logging import RichHandler
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

console = Console(stderr=True)


def setup_logging(level: str | None = None) -> None:
    """Route library logs to the console; ``ASSETMAP_LOG=DEBUG`` shows everything."""
    level = level or os.environ.get("ASSETMAP_LOG", "INFO")
    logging.basicConfig(
        level=level.upper(),
        format="%(message)s",
        handlers=[RichHandler(console=console, show_path=False, rich_tracebacks=True)],
        force=True,
    )
    for noisy in ("trimesh", "PIL", "matplotlib", "faiss", "faiss.loader"):
        logging.getLogger(noisy).setLevel(logging.WARNING)


def progress(*extra_columns: TextColumn) -> Progress:
    """A progress bar with count, elapsed and remaining time (transient off a TTY too)."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        *extra_columns,
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        disable=not console.is_terminal and os.environ.get("ASSETMAP_PROGRESS") != "1",
    )
