"""Scale-out on Ray: many sequences, or shards of a large library, as Ray tasks.

Ray is the optional ``scale`` extra (``pip install 'assetmap[scale]'``); nothing here
imports it until a batch runs, and this package imports its modules on first use (the
CLI reads ``RayConfig`` for ``--help`` without loading the pipeline).

    from assetmap.batch import RayConfig, make_jobs, ray_session, run_batch
    with ray_session(RayConfig(address=None)):          # a local Ray in this process
        result = run_batch(make_jobs(["seq_a", "seq_b"], "lib", "out"), MapperConfig())

Modules: ``cluster`` (connecting, task resources), ``sequences`` (the batch of
sequences), ``index`` (sharded embedding of a library). See ``docs/scale-out.md``.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "RayConfig": "cluster", "RaySession": "cluster", "ray_session": "cluster",
    "ray_embed_assets": "index",
    "BatchProgress": "sequences", "BatchResult": "sequences", "SequenceJob": "sequences",
    "SequenceOutcome": "sequences", "is_finished": "sequences", "make_jobs": "sequences",
    "map_sequence": "sequences", "run_batch": "sequences",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
