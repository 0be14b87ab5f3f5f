"""Markdown tables laid out like the seed paper's, for one run or the mean +- std of several.

A row is ``(scene, method, result)`` where ``result`` is an :class:`EvalResult`, its
``to_dict()`` (a loaded ``metrics.json``), or a :class:`RunSummary` from
:func:`aggregate` (several seeds of one scene and method). The tables:

- :func:`per_class_table`: for each class mIOU, sAcc, rAcc, #obj (padded classes marked
  ``*``), then the overall Objs, like the paper's table "per-class";
- :func:`consolidated_table`: osR / osP / F1 strict and relaxed, mIOU, Objs, like the
  paper's table "consolidated";
- :func:`beyond_table`: centroid and yaw errors, Scan2CAD-style accuracy;
- :func:`physics_table`: physical plausibility, only when some row carries it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Union

import numpy as np

from assetmap.evaluation.metrics import EvalResult

_CLASS_KEYS = ("miou", "sacc", "racc", "centroid_error_m", "yaw_error_deg", "scan2cad_acc", "n_matched")
_OVERALL_KEYS = (
    "osr_strict", "osp_strict", "f1_strict", "osr_relaxed", "osp_relaxed", "f1_relaxed",
    "miou", "objs", "objs_all", "n_pred", "n_pred_all", "n_gt", "centroid_error_m",
    "yaw_error_deg", "scan2cad_acc", "osp_all_strict",
)


@dataclass(frozen=True)
class Stat:
    """A value over runs: mean, sample standard deviation (None for one run) and run count."""

    mean: float | None
    std: float | None = None
    n: int = 1

    def fmt(self, digits: int = 3) -> str:
        if self.mean is None:
            return "–"
        text = f"{self.mean:.{digits}f}"
        if self.std is not None:
            text += f" ± {self.std:.{digits}f}"
        return text

    def to_dict(self) -> dict[str, Any]:
        return {"mean": self.mean, "std": self.std, "n": self.n}


@dataclass
class RunSummary:
    """Flat statistics of one or several runs (keys like ``osr_strict``, ``chair/miou``).

    Attributes:
        classes: evaluation classes, in table order.
        padded: classes whose boxes were padded (marked ``*``).
        padding_m: the padding, metres.
        stats: key -> Stat.
        n_runs: how many runs went in.
    """

    classes: list[str]
    padded: list[str]
    padding_m: float
    stats: dict[str, Stat] = field(default_factory=dict)
    n_runs: int = 1

    def get(self, key: str) -> Stat:
        return self.stats.get(key, Stat(None, None, 0))

    def to_dict(self) -> dict[str, Any]:
        return {
            "classes": list(self.classes),
            "padded": list(self.padded),
            "padding_m": self.padding_m,
            "n_runs": self.n_runs,
            "stats": {k: s.to_dict() for k, s in self.stats.items()},
        }


Result = Union[EvalResult, dict, RunSummary]  # noqa: UP007 - runtime alias
Row = tuple[str, str, Result]


def _as_dict(result: EvalResult | dict) -> dict[str, Any]:
    return result.to_dict() if isinstance(result, EvalResult) else result


def _flatten(d: dict[str, Any]) -> dict[str, float | None]:
    """The numbers of one ``metrics.json``; per-class values of a class without GT are None."""
    out: dict[str, float | None] = {k: d.get(k) for k in _OVERALL_KEYS}
    out["n_matched"] = float(len(d.get("matches", [])))
    for c, m in d.get("per_class", {}).items():
        out[f"{c}/n_pred"] = m["n_pred"]
        out[f"{c}/n_gt"] = m["n_gt"]
        for k in _CLASS_KEYS:
            out[f"{c}/{k}"] = m.get(k) if m["n_gt"] > 0 else None
    out.update(flatten_numbers(d.get("physics") or {}, "physics/"))
    return out


def flatten_numbers(d: dict[str, Any], prefix: str = "") -> dict[str, float]:
    """Numbers of a nested dict under dotted keys (lists and booleans skipped)."""
    out: dict[str, float] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten_numbers(v, f"{prefix}{k}."))
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out[f"{prefix}{k}"] = float(v)
    return out


# The plausibility numbers METRICS.md asks for, by the keys of assetmap.physics.plausibility
# (flat, or nested as settle_report's "before" / "after" / "settle").
_PHYSICS_COLUMNS = [
    ("interpenetrating pairs", ("after.n_interpenetrating_pairs", "n_interpenetrating_pairs")),
    ("max penetration (m)", ("after.max_penetration_m", "max_penetration_m")),
    ("floating", ("after.n_floating", "n_floating")),
    ("max support gap (m)", ("after.max_support_gap_m", "max_support_gap_m")),
    ("pairs before settling", ("before.n_interpenetrating_pairs",)),
    ("floating before settling", ("before.n_floating",)),
    ("mean settle displacement (m)", ("settle.mean_displacement_m", "mean_displacement_m")),
]


def summarize(result: EvalResult | dict) -> RunSummary:
    """A :class:`RunSummary` of a single run."""
    return aggregate([result])


def aggregate(results: Sequence[EvalResult | dict]) -> RunSummary:
    """Mean and sample std (ddof=1) of every metric over runs (e.g. seeds of one scene).

    A value that is None in a run (a class without GT, an error without matched pairs)
    is left out of that key's statistics; a key None in every run has mean None.
    """
    if not results:
        raise ValueError("aggregate: no results given")
    dicts = [_as_dict(r) for r in results]
    cfg = dicts[0].get("config", {})
    classes = list(dicts[0].get("classes", cfg.get("classes", [])))
    for d in dicts[1:]:
        if list(d.get("classes", [])) != classes:
            raise ValueError(f"aggregate: runs evaluate different classes ({classes} vs {d.get('classes')})")
    flats = [_flatten(d) for d in dicts]
    keys: list[str] = []
    for f in flats:
        keys.extend(k for k in f if k not in keys)
    stats = {}
    for k in keys:
        vals = [float(f[k]) for f in flats if f.get(k) is not None and math.isfinite(float(f[k]))]
        if not vals:
            stats[k] = Stat(None, None, 0)
        elif len(results) == 1:
            stats[k] = Stat(vals[0], None, 1)
        else:
            std = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
            stats[k] = Stat(float(np.mean(vals)), std, len(vals))
    padded = [c for c in classes if dicts[0].get("per_class", {}).get(c, {}).get("padded")]
    return RunSummary(classes, padded, float(cfg.get("door_padding_m", 0.0)), stats, len(results))


def _summary(result: Result) -> RunSummary:
    return result if isinstance(result, RunSummary) else summarize(result)


def _count_ratio(k: Stat, n: Stat) -> str:
    """``k/n`` for one run; ``k_mean ± std/n`` (or ``k_mean/n_mean``) over runs."""
    if k.mean is None or n.mean is None:
        return "–"
    if k.std is None:
        return f"{k.mean:.0f}/{n.mean:.0f}"
    if n.std == 0:
        return f"{k.mean:.1f} ± {k.std:.1f}/{n.mean:.0f}"
    return f"{k.mean:.1f}/{n.mean:.1f}"


def _markdown(header: list[str], rows: Iterable[list[str]], align_left: int = 2) -> str:
    lines = ["| " + " | ".join(header) + " |"]
    lines.append("|" + "|".join(":---" if i < align_left else "---:" for i in range(len(header))) + "|")
    lines.extend("| " + " | ".join(r) + " |" for r in rows)
    return "\n".join(lines)


def _star(s: RunSummary, c: str) -> str:
    return "*" if c in s.padded else ""


def _footnote(summaries: list[RunSummary]) -> str:
    padded = sorted({c for s in summaries for c in s.padded})
    if not padded:
        return ""
    pad = summaries[0].padding_m
    return f"\n\n\\* {', '.join(padded)}: both boxes' horizontal sizes grown by {pad:g} m before the IoU and containment tests."


def per_class_table(rows: Sequence[Row]) -> str:
    """The paper's per-class table: mIOU, sAcc, rAcc, #obj per class, then Objs."""
    sums = [(scene, method, _summary(r)) for scene, method, r in rows]
    classes = sums[0][2].classes if sums else []
    header = ["Scene", "Method"]
    for c in classes:
        star = _star(sums[0][2], c)
        header += [f"{c} mIOU{star}", f"{c} sAcc{star}", f"{c} rAcc{star}", f"{c} #obj"]
    header.append("Objs")
    body = []
    for scene, method, s in sums:
        row = [scene, method]
        for c in classes:
            row += [s.get(f"{c}/miou").fmt(), s.get(f"{c}/sacc").fmt(), s.get(f"{c}/racc").fmt(),
                    _count_ratio(s.get(f"{c}/n_pred"), s.get(f"{c}/n_gt"))]
        row.append(_count_ratio(s.get("n_pred"), s.get("n_gt")))
        body.append(row)
    return _markdown(header, body) + _footnote([s for _, _, s in sums])


def consolidated_table(rows: Sequence[Row]) -> str:
    """The paper's consolidated table: osR, osP, F1 strict and relaxed, mIOU, Objs."""
    header = ["Scene", "Method", "strict osR", "strict osP", "strict F1",
              "relaxed osR", "relaxed osP", "relaxed F1", "mIOU", "Objs"]
    body = []
    sums = []
    for scene, method, r in rows:
        s = _summary(r)
        sums.append(s)
        body.append([scene, method] + [s.get(k).fmt() for k in (
            "osr_strict", "osp_strict", "f1_strict", "osr_relaxed", "osp_relaxed", "f1_relaxed", "miou", "objs")])
    return _markdown(header, body) + _footnote(sums)


def beyond_table(rows: Sequence[Row]) -> str:
    """Beyond the paper: centroid error, yaw error, Scan2CAD-style accuracy, matched pairs,
    and the strict precision over every prediction of any category (storage and monitors
    too, which the paper's classes leave out)."""
    sums = [(scene, method, _summary(r)) for scene, method, r in rows]
    classes = sums[0][2].classes if sums else []
    header = ["Scene", "Method", "centroid err (m)", "yaw err (deg)", "Scan2CAD acc"]
    header += [f"{c} Scan2CAD" for c in classes]
    header += ["matched", "strict osP, all categories"]
    body = []
    for scene, method, s in sums:
        row = [scene, method, s.get("centroid_error_m").fmt(3), s.get("yaw_error_deg").fmt(1),
               s.get("scan2cad_acc").fmt()]
        row += [s.get(f"{c}/scan2cad_acc").fmt() for c in classes]
        row.append(_count_ratio(s.get("n_matched"), s.get("n_gt")))
        row.append(s.get("osp_all_strict").fmt())
        body.append(row)
    return _markdown(header, body)


def physics_table(rows: Sequence[Row]) -> str:
    """Physical plausibility (from ``physics``), or '' when no row has any.

    Shows the METRICS.md numbers when the dict has assetmap.physics.plausibility's keys
    (after settling when both states are given), else every number in it.
    """
    sums = [(scene, method, _summary(r)) for scene, method, r in rows]
    present = {k for _, _, s in sums for k in s.stats if k.startswith("physics/")}
    if not present:
        return ""
    columns = []
    for title, candidates in _PHYSICS_COLUMNS:
        key = next((f"physics/{c}" for c in candidates if f"physics/{c}" in present), None)
        if key is not None:
            columns.append((title, key))
    if not columns:
        ordered: list[str] = []
        for _, _, s in sums:
            ordered.extend(k for k in s.stats if k.startswith("physics/") and k not in ordered)
        columns = [(k.removeprefix("physics/"), k) for k in ordered]
    header = ["Scene", "Method"] + [title for title, _ in columns]
    body = [[scene, method] + [s.get(k).fmt() for _, k in columns] for scene, method, s in sums]
    return _markdown(header, body)


def markdown_report(rows: Sequence[Row], title: str | None = None) -> str:
    """All tables, with headings, as one markdown document."""
    parts = [f"# {title}"] if title else []
    parts += ["## Per-class metrics", per_class_table(rows),
              "## Consolidated results", consolidated_table(rows),
              "## Beyond the paper", beyond_table(rows)]
    physics = physics_table(rows)
    if physics:
        parts += ["## Physical plausibility", physics]
    return "\n\n".join(parts) + "\n"
