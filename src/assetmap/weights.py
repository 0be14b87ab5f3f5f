"""Where model weights files are found, and the offline switches of the model libraries.

A backend names the file it needs (``yoloe-11l-seg.pt``) and may be given a path in its
config. :func:`locate` looks, in order:

1. the configured path: a path with a folder part (``/models/yoloe.pt``,
   ``weights/yoloe.pt``) is used as it is, found or not;
2. otherwise the bare file name (the configured one, or the backend's default) in each
   folder of ``$ASSETMAP_WEIGHTS`` (``os.pathsep``-separated), then in the cache folder
   ``~/.cache/assetmap/weights`` (``$XDG_CACHE_HOME/assetmap/weights`` when set).

Nothing is ever downloaded: a missing file is a :class:`WeightsMissing` error naming the
file, every place looked in and how to obtain it. :func:`offline` sets the variables that
make ultralytics and the Hugging Face libraries fail at once instead of reaching for the
network.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from assetmap.backends import Availability, BackendUnavailable

__all__ = ["WEIGHTS_ENV", "WeightsMissing", "WeightsRequest", "cache_dir", "locate", "offline", "search_dirs"]

WEIGHTS_ENV = "ASSETMAP_WEIGHTS"
"""Environment variable: folders (``os.pathsep``-separated) holding weights files."""

OFFLINE_ENV = {
    "YOLO_OFFLINE": "1",  # ultralytics: no online checks, no asset downloads
    "YOLO_AUTOINSTALL": "false",  # ultralytics: never pip-install a missing requirement
    "HF_HUB_OFFLINE": "1",  # huggingface_hub: no hub requests
    "TRANSFORMERS_OFFLINE": "1",
}
"""What :func:`offline` sets before a model library is imported."""


class WeightsMissing(BackendUnavailable):
    """A weights file a backend needs is not where it was looked for."""


@dataclass(frozen=True)
class WeightsRequest:
    """One weights file a backend needs.

    Attributes:
        what: what it is, for messages (``"YOLOE prompt-free weights"``).
        default_name: the file name looked for when the config names none.
        configured: the config's path or file name, or None.
        obtain: how to get the file (where it is published), for the error's hint.
    """

    what: str
    default_name: str
    configured: Path | str | None = None
    obtain: str = ""

    def candidates(self) -> list[Path]:
        """Every path looked at, in order."""
        if self.configured is not None:
            p = Path(self.configured).expanduser()
            if p.parent != Path(".") or p.is_absolute():
                return [p]
            name = p.name
        else:
            name = self.default_name
        return [d / name for d in search_dirs()]

    def find(self) -> Path | None:
        """The first candidate that is a file, or None."""
        return next((p for p in self.candidates() if p.is_file()), None)

    def missing_reason(self) -> str:
        looked = ", ".join(str(p) for p in self.candidates())
        return f"{self.what} not found (looked for {looked})"

    def hint(self) -> str:
        name = Path(self.configured).name if self.configured is not None else self.default_name
        where = f"; {self.obtain}" if self.obtain else ""
        return (f"put {name} in {cache_dir()} or in a folder named by ${WEIGHTS_ENV}, or give its path "
                f"in the config{where}; nothing is downloaded at run time")

    def availability(self) -> Availability:
        return Availability(True) if self.find() is not None else Availability(False, self.missing_reason(), self.hint())

    def require(self) -> Path:
        """The file's path; :class:`WeightsMissing` (naming it and how to obtain it) when absent."""
        path = self.find()
        if path is None:
            raise WeightsMissing(f"{self.missing_reason()}; {self.hint()}")
        return path


def cache_dir() -> Path:
    """The per-user weights cache folder (``$XDG_CACHE_HOME`` or ``~/.cache``, then ``assetmap/weights``)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "assetmap" / "weights"


def search_dirs() -> list[Path]:
    """Folders searched for a bare file name: ``$ASSETMAP_WEIGHTS``'s, then :func:`cache_dir`."""
    env = os.environ.get(WEIGHTS_ENV, "")
    dirs = [Path(d).expanduser() for d in env.split(os.pathsep) if d]
    return [*dirs, cache_dir()]


def locate(what: str, default_name: str, configured: Path | str | None = None, obtain: str = "") -> Path:
    """The path of a weights file (see the module docstring for the search order).

    Raises:
        WeightsMissing: the file is in none of the places looked at.
    """
    return WeightsRequest(what, default_name, configured, obtain).require()


def offline() -> None:
    """Make the model libraries refuse the network (call before importing them)."""
    os.environ.update(OFFLINE_ENV)
