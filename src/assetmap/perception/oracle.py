"""An oracle segmenter for ablations: ground-truth instance masks of a synthetic sequence.

Not a backend for real use: it reads ``gt/instances/`` and ``gt/objects.json``, which
only synthetic sequences have. It shows how much of the error is the segmenter's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from assetmap.backends import Availability
from assetmap.io.atomic import read_json
from assetmap.io.folder import read_uint16_png
from assetmap.perception.protocol import FrameContext
from assetmap.types import Detection, Frame


@dataclass
class OracleConfig:
    """The ground-truth oracle (synthetic sequences only)."""

    sequence: Path | None = None
    """Sequence folder whose gt/ to read (default: the sequence being mapped)."""
    min_pixels: int = 400
    """Instances smaller than this many pixels in a frame are not reported."""


class OracleSegmenter:
    """Ground-truth masks and fine labels of a synthetic sequence (an ablation oracle)."""

    name = "oracle (ground-truth masks)"

    def __init__(self, sequence_dir: str | Path, min_pixels: int = 400):
        self.root = Path(sequence_dir)
        seq = read_json(self.root / "sequence.json", "sequence")
        self._instances = {int(f["index"]): f.get("instances") for f in seq["frames"]}
        gt = read_json(self.root / "gt" / "objects.json", "ground truth")
        self._labels = {int(o["id"]): str(o.get("label", o["category"])) for o in gt["objects"]}
        self.min_pixels = min_pixels

    @classmethod
    def availability(cls, config) -> Availability:
        return Availability(True)

    @classmethod
    def from_config(cls, config, context) -> OracleSegmenter:
        cfg = config.segmenter.oracle
        root = cfg.sequence or context.sequence_dir
        if root is None or not (Path(root) / "gt" / "objects.json").exists():
            raise ValueError(f"segmenter 'oracle' needs a synthetic sequence folder with gt/objects.json "
                             f"(got {root}); it is an ablation for the synthetic worlds only")
        return cls(root, cfg.min_pixels)

    def segment(self, frame: Frame, context: FrameContext | None = None) -> list[Detection]:
        rel = self._instances.get(frame.index)
        if rel is None:
            raise ValueError(f"{self.root}: frame {frame.index} has no ground-truth instance mask")
        inst = read_uint16_png(self.root / rel, "instance mask")
        ids, counts = np.unique(inst[inst > 0], return_counts=True)
        return [
            Detection(mask=inst == i, score=1.0, label=self._labels.get(int(i)), track_id=int(i))
            for i, c in zip(ids.tolist(), counts.tolist(), strict=True)
            if c >= self.min_pixels and int(i) in self._labels
        ]
