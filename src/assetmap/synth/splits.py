"""The benchmark's two splits of synthetic scene kinds.

* ``in_library``: the built-in scenes (:mod:`assetmap.synth.scenes`), furnished 70 % with
  exact copies of library assets and 30 % with unseen variants of them.
* ``unseen``: rooms furnished only with models that are not in the mapping library
  (:mod:`assetmap.synth.unseen`): held-out procedural families and sizes, and
  third-party CAD models. Measure generalisation here; do not tune on ``in_library``.
"""

from __future__ import annotations

IN_LIBRARY: tuple[str, ...] = ("small_office", "hallway", "lounge")
"""Scene kinds furnished from the mapping library (and variants of its assets)."""

UNSEEN: tuple[str, ...] = ("unseen_office", "unseen_lounge", "unseen_suite")
"""Scene kinds furnished only with models outside the mapping library."""

SPLITS: dict[str, tuple[str, ...]] = {"in_library": IN_LIBRARY, "unseen": UNSEEN}
"""Split name -> its scene kinds."""


def split_of(kind: str) -> str:
    """The split a scene kind belongs to (``"in_library"`` or ``"unseen"``)."""
    for name, kinds in SPLITS.items():
        if kind in kinds:
            return name
    raise ValueError(f"unknown scene kind {kind!r}; known: {', '.join(IN_LIBRARY + UNSEEN)}")


def kinds_of(split: str) -> tuple[str, ...]:
    """Scene kinds of ``split``: ``in_library``, ``unseen`` or ``both``."""
    if split == "both":
        return IN_LIBRARY + UNSEEN
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose in_library, unseen or both")
    return SPLITS[split]
