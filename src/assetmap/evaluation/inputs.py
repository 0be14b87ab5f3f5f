"""Read the two sides of an evaluation: a predicted map and ground-truth objects.

Predictions come from a :class:`~assetmap.types.SceneMap` (``map.json``, schema
``assetmap.map/1``). Ground truth comes from a sequence's ``gt/objects.json``::

    {"schema": "assetmap.gt/1",
     "objects": [{"id": ..., "category": "chair", "label": "barstool", "family": ...,
                  "asset_id": ... | null, "variant_of": ..., "params": {"symmetry": "4"},
                  "T_world_object": 4x4,
                  "box": {"center": [3], "size": [3], "yaw": float}}]}

A bare list of such objects is accepted too, as is a folder holding
``gt/objects.json`` or ``objects.json``, and ``bbox`` in place of ``box`` (the real
TUM cabinet's ``gt_box.json``). Labels of both sides become canonical: the category
when it is already canonical, otherwise the fine label.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from assetmap.evaluation.labels import Embedder, LabelCanonicalizer
from assetmap.evaluation.metrics import SYMMETRIES, EvalConfig, EvalObject, EvalResult, evaluate
from assetmap.geometry.boxes import OrientedBox
from assetmap.geometry.se3 import check_transform, yaw_of
from assetmap.io.atomic import read_json
from assetmap.types import SceneMap

GT_SCHEMA = "assetmap.gt/1"


def canonical_of(category: str | None, label: str | None, canon: LabelCanonicalizer) -> tuple[str, str]:
    """(canonical label, raw label): the category if it is canonical, else the label."""
    category = (category or "").strip()
    label = (label or "").strip()
    if category and canon.is_canonical(category):
        return canon(category), label or category
    raw = label or category
    # A label that says nothing ("other", "") falls back to the category and vice versa.
    out = canon(raw)
    if out == "other" and category and category != raw:
        out = canon(category)
    return out, raw


def predictions_from_map(scene_map: SceneMap, canon: LabelCanonicalizer | None = None) -> list[EvalObject]:
    """The map's objects as evaluation objects (heading = yaw of ``T_world_object``)."""
    canon = canon or LabelCanonicalizer()
    out = []
    for o in scene_map.objects:
        label, raw = canonical_of(o.category, o.label, canon)
        out.append(EvalObject(str(o.object_id), label, raw, o.box, float(o.yaw)))
    return out


def load_predictions(path: str | Path, canon: LabelCanonicalizer | None = None) -> tuple[SceneMap, list[EvalObject]]:
    """Read ``map.json`` (schema assetmap.map/1); errors name the file."""
    data = read_json(path, "map file")
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a map file must hold a JSON object, got {type(data).__name__}")
    scene_map = SceneMap.from_dict(data, source=str(path))
    return scene_map, predictions_from_map(scene_map, canon)


def resolve_gt_path(path: str | Path) -> Path:
    """The GT file for a path that is a file, a sequence folder or a ``gt`` folder."""
    path = Path(path)
    if path.is_dir():
        for cand in (path / "gt" / "objects.json", path / "objects.json"):
            if cand.is_file():
                return cand
        raise ValueError(f"{path}: no gt/objects.json or objects.json in this folder")
    if not path.exists():
        raise ValueError(f"{path}: ground-truth file not found")
    return path


def load_ground_truth(path: str | Path, canon: LabelCanonicalizer | None = None) -> list[EvalObject]:
    """Read GT objects from a file or sequence folder (see the module docstring)."""
    path = resolve_gt_path(path)
    data = read_json(path, "ground-truth file")
    return parse_ground_truth(data, str(path), canon)


def parse_ground_truth(data: Any, source: str = "ground truth", canon: LabelCanonicalizer | None = None) -> list[EvalObject]:
    """GT objects from the parsed JSON ``data``; ``source`` names the file in errors."""
    canon = canon or LabelCanonicalizer()
    if isinstance(data, dict):
        schema = data.get("schema")
        if schema is not None and schema != GT_SCHEMA:
            raise ValueError(f"{source}: expected schema {GT_SCHEMA!r}, got {schema!r}")
        if "objects" not in data:
            raise ValueError(f"{source}: no 'objects' list")
        entries = data["objects"]
    else:
        entries = data
    if not isinstance(entries, list):
        raise ValueError(f"{source}: 'objects' must be a list, got {type(entries).__name__}")
    out = []
    seen: set[str] = set()
    for k, entry in enumerate(entries):
        where = f"{source}: object {k}"
        if not isinstance(entry, dict):
            raise ValueError(f"{where}: expected an object, got {type(entry).__name__}")
        obj = _parse_gt_object(entry, k, where, canon)
        if obj.id in seen:
            raise ValueError(f"{where}: duplicate id {obj.id!r}")
        seen.add(obj.id)
        out.append(obj)
    return out


def _parse_gt_object(entry: dict, k: int, where: str, canon: LabelCanonicalizer) -> EvalObject:
    box_d = entry.get("box", entry.get("bbox"))
    if not isinstance(box_d, dict):
        raise ValueError(f"{where}: missing 'box' {{center, size, yaw}}")
    try:
        box = OrientedBox.from_dict(box_d)
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{where}: malformed box ({e})") from None
    category, label = entry.get("category"), entry.get("label")
    if not (isinstance(category, str) and category) and not (isinstance(label, str) and label):
        raise ValueError(f"{where}: needs a 'category' or 'label' string")
    canonical, raw = canonical_of(
        category if isinstance(category, str) else None, label if isinstance(label, str) else None, canon
    )
    yaw = box.yaw
    if entry.get("T_world_object") is not None:
        try:
            T = np.asarray(entry["T_world_object"], dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: T_world_object must be a 4x4 matrix of numbers") from None
        T = check_transform(T, f"{where}: T_world_object")
        yaw = yaw_of(T[:3, :3])
    params = entry.get("params") or {}
    if not isinstance(params, dict):
        raise ValueError(f"{where}: 'params' must be an object")
    symmetry = params.get("symmetry")
    if symmetry is not None:
        symmetry = str(symmetry)
        if symmetry not in SYMMETRIES:
            raise ValueError(f"{where}: params.symmetry must be one of {SYMMETRIES}, got {symmetry!r}")
    obj_id = entry.get("id", k)
    return EvalObject(str(obj_id), canonical, raw, box, float(yaw), symmetry)


def evaluate_files(
    map_path: str | Path,
    gt_path: str | Path,
    config: EvalConfig | None = None,
    embed: Embedder | None = None,
    physics: dict[str, Any] | None = None,
) -> tuple[EvalResult, list[EvalObject], list[EvalObject]]:
    """Evaluate ``map.json`` against a GT file or sequence folder.

    ``physics`` defaults to the map's ``metadata["physics"]`` when that is a dict.
    Returns the result and the prediction and GT lists it refers to (for plots).
    """
    config = config or EvalConfig()
    canon = LabelCanonicalizer(config.label_config(), embed)
    scene_map, _ = load_predictions(map_path, canon)
    gts = load_ground_truth(gt_path, canon)
    return evaluate_map(scene_map, gts, config, embed, physics)


def evaluate_map(
    scene_map: SceneMap,
    ground_truth: str | Path | dict | list,
    config: EvalConfig | None = None,
    embed: Embedder | None = None,
    physics: dict[str, Any] | None = None,
) -> tuple[EvalResult, list[EvalObject], list[EvalObject]]:
    """Evaluate an in-memory map against GT given as a path, a parsed ``gt/objects.json``
    dict, a list of its object dicts (e.g. ``Scene.gt_objects()``) or of :class:`EvalObject`.

    Returns the result and the prediction and GT lists it refers to (for plots).
    """
    config = config or EvalConfig()
    canon = LabelCanonicalizer(config.label_config(), embed)
    preds = predictions_from_map(scene_map, canon)
    if isinstance(ground_truth, (str, Path)):
        gts = load_ground_truth(ground_truth, canon)
    elif isinstance(ground_truth, list) and all(isinstance(g, EvalObject) for g in ground_truth):
        gts = list(ground_truth)
    else:
        gts = parse_ground_truth(ground_truth, "ground truth", canon)
    if physics is None and isinstance(scene_map.metadata.get("physics"), dict):
        physics = scene_map.metadata["physics"]
    return evaluate(preds, gts, config, physics), preds, gts
