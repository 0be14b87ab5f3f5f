"""The real fixture: 58 TUM RGB-D keyframes of a drawer cabinet (freiburg3 cabinet).

Read from ../shared/data (never copied into the repository); skipped with the reason
when the folder is absent.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from assetmap.config import MapperConfig
from assetmap.evaluation.labels import LabelCanonicalizer
from assetmap.geometry.boxes import OrientedBox, iou3d
from assetmap.io.tum import TumSource
from assetmap.pipeline import run_sequence
from conftest import SHARED

FIXTURE = SHARED / "data" / "tum_fr3_cabinet"
pytestmark = pytest.mark.skipif(not (FIXTURE / "rgb.txt").is_file(),
                                reason=f"TUM cabinet fixture not found at {FIXTURE}")


def test_reader_loads_the_fixture():
    src = TumSource(FIXTURE)
    assert len(src) == 58
    frame = next(iter(src))
    assert frame.rgb.shape == (480, 640, 3) and frame.depth_m.shape == (480, 640)
    assert 0.8 < np.median(frame.depth_m[frame.depth_m > 0]) < 3.0
    assert 0.8 < frame.T_world_cam[2, 3] < 1.4  # hand-held at about a metre


@pytest.mark.slow
def test_the_cabinet_is_mapped_with_the_default_library(library, tmp_path):
    """The default procedural library (``assetmap assets build``), not one picked for the
    fixture: none of its storage assets is this cabinet (0.85 m wide; the library's drawer
    units are 0.6 m), so the fitted per-axis scale matters. Measured: IoU 0.75."""
    gt = json.loads((FIXTURE / "gt_box.json").read_text())["objects"][0]["bbox"]
    gt_box = OrientedBox.from_yaw(gt["center"], gt["size"], gt["yaw"])
    result = run_sequence(TumSource(FIXTURE), library, MapperConfig(), tmp_path)
    canon = LabelCanonicalizer()
    storage = [o for o in result.scene.objects if o.category == "storage"]
    evaluated = [o for o in result.scene.objects if canon(o.label) in ("chair", "table", "door")]
    ious = [iou3d(o.box, gt_box) for o in storage]
    on_cabinet = [i for i in ious if i > 0]
    found = [(o.asset_id, round(i, 2), o.box.center.round(2).tolist()) for o, i in zip(storage, ious, strict=True)]
    # Exactly one storage object on the cabinet, and it fits it well (issue 10's first bar
    # 0.5; its target 0.7). The room holds other furniture further off, which the
    # fixture's box does not cover; none of it may be a chair, table or door.
    assert len(on_cabinet) == 1, f"storage objects on the cabinet: {found}"
    assert on_cabinet[0] >= 0.5, f"storage objects: {found}"
    assert evaluated == [], f"spurious: {[(o.label, o.box.center.round(2).tolist()) for o in evaluated]}"
