"""Checkpoints of a run: one file, committed atomically, that knows which run it belongs to.

``OUT/checkpoint.npz`` holds the mapper's arrays and, under ``__state__``, its JSON
state together with the run's fingerprint (the source, the configuration and the
library) and a digest of the frames mapped so far. A resume refuses a checkpoint whose
fingerprint differs from the run's, and one whose frame digest differs from the frames
the source yields again (another sequence of the same length), with a message that says
what differs. Being one file renamed into place, a kill can never leave half of a
checkpoint beside the other half of an older one.
"""

from __future__ import annotations

import hashlib
import json
import logging
import zipfile
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from assetmap.io.atomic import write_npz
from assetmap.types import Frame

log = logging.getLogger(__name__)

SCHEMA = "assetmap.checkpoint/2"
NAME = "checkpoint.npz"
_STATE_KEY = "__state__"


def _digest(data: Any) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class RunFingerprint:
    """What makes two runs the same run.

    Attributes:
        source: the source's folder, frame count, and stride, frame limit, poses and
            depth scale where the source says.
        config: digest of the resolved ``MapperConfig`` (less ``fit_workers``: any count
            makes the same map).
        library: digest of the asset library's catalog (its meshes' hashes included).
    """

    source: dict[str, Any]
    config: str
    library: str

    @classmethod
    def of(cls, source, config, library) -> RunFingerprint:
        src: dict[str, Any] = {"frames": len(source)}
        for attr in ("root", "path", "stride", "max_frames", "poses", "depth_scale"):
            value = getattr(source, attr, None)
            if value is not None and not callable(value):
                src[attr] = str(value) if isinstance(value, Path) else value
        catalog = library.catalog_hash() if hasattr(library, "catalog_hash") else \
            _digest(sorted(a.asset_id for a in library))
        settings = {k: v for k, v in config.to_dict().items() if k != "fit_workers"}
        return cls(src, _digest(settings), catalog)

    def to_dict(self) -> dict[str, Any]:
        return {"source": self.source, "config": self.config, "library": self.library}

    def mismatch(self, other: dict[str, Any]) -> str | None:
        """What differs from a recorded fingerprint, or None."""
        diffs = []
        mine = self.to_dict()
        for key in ("source", "config", "library"):
            if other.get(key) != mine[key]:
                if key == "source":
                    theirs = other.get("source") or {}
                    for k in sorted(set(theirs) | set(self.source)):
                        if theirs.get(k) != self.source.get(k):
                            diffs.append(f"source {k}: checkpoint {theirs.get(k)!r}, this run {self.source.get(k)!r}")
                else:
                    diffs.append(f"the {key} differs")
        return "; ".join(diffs) or None


class FrameDigest:
    """A running digest of the frames a run has consumed (index, stamp, file)."""

    def __init__(self) -> None:
        self._h = hashlib.sha256()
        self.count = 0

    def add(self, frame: Frame) -> None:
        self._h.update(f"{frame.index}|{frame.stamp!r}|{frame.source}\n".encode())
        self.count += 1

    @property
    def hexdigest(self) -> str:
        return self._h.hexdigest()[:16]


@dataclass
class Checkpoint:
    """A loaded checkpoint: where to resume and the mapper's state."""

    next_frame: int
    frames_digest: str
    state: dict[str, Any]
    arrays: dict[str, np.ndarray]


def contents(fingerprint: RunFingerprint, next_frame: int, frames: FrameDigest, state: dict[str, Any],
             arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The arrays of a checkpoint file (:class:`Writer` writes them): copies of ``arrays``
    and the metadata, encoded now, so the mapper may go on changing its own state while
    another thread writes them."""
    meta = {"schema": SCHEMA, "fingerprint": fingerprint.to_dict(), "next_frame": int(next_frame),
            "frames_digest": frames.hexdigest, "state": state}
    blob = json.dumps(meta, allow_nan=False).encode()  # fails before anything is written
    if _STATE_KEY in arrays:
        raise ValueError(f"checkpoint: array name {_STATE_KEY!r} is reserved")
    out = {k: np.array(v, copy=True) for k, v in arrays.items()}
    out[_STATE_KEY] = np.frombuffer(blob, np.uint8)
    return out


class Writer:
    """Writes a run's checkpoints on one background thread, so the frame loop does not wait
    for the compression and the disk (about 1 s for a world volume of 80 MB on 2 cores;
    zlib lets the other core do it).

    The arrays are copied and the state encoded when :meth:`save` is called, so the
    mapper goes on at once. One write at a time: :meth:`save` first waits for the last
    one, and raises its error. Every file is still committed atomically: a run killed
    mid-write keeps its previous checkpoint.
    """

    def __init__(self, path: str | Path, fingerprint: RunFingerprint):
        self.path = Path(path)
        self.fingerprint = fingerprint
        self._pool: ThreadPoolExecutor | None = None
        self._pending: Future | None = None

    def save(self, next_frame: int, frames: FrameDigest, state: dict[str, Any], arrays: dict[str, np.ndarray],
             wait: bool = False) -> None:
        """Start writing a checkpoint (``wait``: and return once it is on disk)."""
        self.wait()
        data = contents(self.fingerprint, next_frame, frames, state, arrays)
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="checkpoint")
        self._pending = self._pool.submit(write_npz, self.path, data)
        if wait:
            self.wait()

    def wait(self) -> None:
        """Return once the last checkpoint saved is on disk; raise its write's error."""
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def close(self, quiet: bool = False) -> None:
        """Wait for the last write and stop the thread (``quiet``: log a failed write
        instead of raising it, while another error is on its way up)."""
        try:
            self.wait()
        except Exception as e:
            if not quiet:
                raise
            log.error("writing the checkpoint %s failed: %s", self.path, e)
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
                self._pool = None


def load(path: str | Path, fingerprint: RunFingerprint) -> Checkpoint:
    """Read a checkpoint, refusing one of another run (a ValueError that says what differs)."""
    path = Path(path)
    try:
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(arrays.pop(_STATE_KEY).tobytes())
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(f"{path}: not a readable assetmap checkpoint ({e}); delete it to start afresh") from None
    if meta.get("schema") != SCHEMA:
        raise ValueError(f"{path}: checkpoint schema {meta.get('schema')!r}, expected {SCHEMA!r}; "
                         "delete it to start afresh")
    why = fingerprint.mismatch(meta.get("fingerprint") or {})
    if why:
        raise ValueError(f"{path}: this checkpoint belongs to another run ({why}); resume with the same "
                         "sequence, options and library, or delete it to start afresh")
    return Checkpoint(int(meta["next_frame"]), str(meta["frames_digest"]), meta["state"], arrays)
