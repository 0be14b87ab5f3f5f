"""The map evaluation metrics of ``design/METRICS.md``, implemented exactly.

A predicted map and the ground truth are both lists of :class:`EvalObject` (canonical
label, oriented box, heading). :func:`evaluate` computes, per evaluation class, the
greedy one-to-one matching and mIOU / sAcc / rAcc / #obj; the open-set recall and
precision (strict and relaxed) and their F1; the overall mIOU and Objs; and, beyond
the seed paper, centroid and yaw errors and a Scan2CAD-style alignment accuracy.
``docs/evaluation.md`` states every formula and edge-case choice.

Zero denominators: every ratio whose denominator is zero (no GT, no relevant
prediction, ``osR + osP = 0``) is 0.0; means of errors over no matched pair are None.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from assetmap.evaluation.labels import DEFAULT_CLASSES, LabelConfig
from assetmap.geometry.boxes import OrientedBox, iou3d
from assetmap.geometry.se3 import wrap_angle

log = logging.getLogger(__name__)

EVAL_SCHEMA = "assetmap.eval/1"
SYMMETRIES = ("none", "2", "4", "inf")
"""Yaw symmetry of an object: none (360 deg), 2-fold (180), 4-fold (90), round (any yaw)."""


@dataclass
class EvalConfig:
    """Settings of the map evaluation (defaults: the seed paper's)."""

    classes: tuple[str, ...] = DEFAULT_CLASSES
    """Evaluation classes (canonical labels); other labels are ignored by the class metrics."""
    tau: float = 0.01
    """3D IoU a prediction/GT pair needs to be valid (iou >= tau, and iou > 0)."""
    door_padding_m: float = 0.5
    """Added to each horizontal size of both boxes before any test of a padded class."""
    padded_classes: tuple[str, ...] = ("door",)
    """Classes whose boxes are padded (thin objects); shown with a * in the tables."""
    extra_aliases: dict[str, str] = field(default_factory=dict)
    """Label aliases added to the built-in table, e.g. {"pod": "door"}."""
    min_label_similarity: float = 0.5
    """Cosine similarity the optional label-embedding fallback needs."""
    default_symmetry: str = "2"
    """Yaw symmetry of a GT object without params["symmetry"]: '2' compares yaw modulo 180 deg."""
    osp_unique_gt: bool = False
    """If True, a GT can make only one prediction correct in osP (the one matched to it);
    False is METRICS.md's definition (each prediction judged against its best-IoU GT)."""
    scan2cad_centroid_m: float = 0.20
    """Scan2CAD-style accuracy: largest centroid error, metres."""
    scan2cad_yaw_deg: float = 20.0
    """Scan2CAD-style accuracy: largest (symmetry-aware) yaw error, degrees."""
    scan2cad_scale: float = 0.20
    """Scan2CAD-style accuracy: largest per-axis size ratio error |s_pred / s_gt - 1|."""

    def __post_init__(self) -> None:
        self.classes = tuple(str(c) for c in self.classes)
        self.padded_classes = tuple(str(c) for c in self.padded_classes)
        if not self.classes:
            raise ValueError("EvalConfig: at least one evaluation class is needed")
        if len(set(self.classes)) != len(self.classes):
            raise ValueError(f"EvalConfig: duplicate classes in {self.classes}")
        if not 0.0 <= self.tau <= 1.0:
            raise ValueError(f"EvalConfig: tau must be in [0, 1], got {self.tau}")
        if not (math.isfinite(self.door_padding_m) and self.door_padding_m >= 0.0):
            raise ValueError(f"EvalConfig: door_padding_m must be >= 0, got {self.door_padding_m}")
        if self.default_symmetry not in SYMMETRIES:
            raise ValueError(f"EvalConfig: default_symmetry must be one of {SYMMETRIES}, got {self.default_symmetry!r}")

    def label_config(self) -> LabelConfig:
        return LabelConfig(self.classes, dict(self.extra_aliases), self.min_label_similarity)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["classes"] = list(self.classes)
        d["padded_classes"] = list(self.padded_classes)
        return d


@dataclass(frozen=True)
class EvalObject:
    """One object as the evaluation sees it (a prediction or a GT object).

    Attributes:
        id: the object's id in its file.
        label: canonical label.
        raw_label: the label it was given, before canonicalisation.
        box: oriented bounding box, world frame, metres.
        yaw: heading of the object's front (+x of its asset frame), radians.
        symmetry: yaw symmetry ("none", "2", "4", "inf") or None when unknown.
    """

    id: str
    label: str
    raw_label: str
    box: OrientedBox
    yaw: float
    symmetry: str | None = None

    def __post_init__(self) -> None:
        if self.symmetry is not None and self.symmetry not in SYMMETRIES:
            raise ValueError(f"object {self.id}: symmetry must be one of {SYMMETRIES}, got {self.symmetry!r}")
        if not math.isfinite(self.yaw):
            raise ValueError(f"object {self.id}: yaw is not finite")


# ---------------------------------------------------------------------------- pair tests


def centroid_inside(container: OrientedBox, other: OrientedBox) -> bool:
    """True when the centre of ``other`` lies inside ``container`` (oriented, faces included)."""
    return bool(container.contains(other.center[None])[0])


def strict_containment(a: OrientedBox, b: OrientedBox) -> bool:
    """Each box's centroid lies inside the other box."""
    return centroid_inside(a, b) and centroid_inside(b, a)


def relaxed_containment(a: OrientedBox, b: OrientedBox) -> bool:
    """At least one box's centroid lies inside the other box."""
    return centroid_inside(a, b) or centroid_inside(b, a)


@dataclass(frozen=True)
class PairTest:
    """The tests of one prediction/GT pair (boxes padded first for padded classes).

    Attributes:
        iou: exact 3D IoU.
        valid: iou >= tau and iou > 0.
        strict: valid, and each centroid inside the other box.
        relaxed: valid, and at least one centroid inside the other box.
    """

    iou: float
    valid: bool
    strict: bool
    relaxed: bool


def padded_pair(pred: OrientedBox, gt: OrientedBox, label: str, config: EvalConfig) -> tuple[OrientedBox, OrientedBox]:
    """The two boxes as the tests see them: padded horizontally for a padded class."""
    if label in config.padded_classes and config.door_padding_m > 0:
        return pred.padded(config.door_padding_m), gt.padded(config.door_padding_m)
    return pred, gt


def pair_test(pred: OrientedBox, gt: OrientedBox, label: str, config: EvalConfig | None = None) -> PairTest:
    """IoU, validity and centroid containment of one pair of the class ``label``."""
    config = config or EvalConfig()
    p, g = padded_pair(pred, gt, label, config)
    iou = iou3d(p, g)
    valid = iou > 0.0 and iou >= config.tau
    return PairTest(
        iou=iou,
        valid=valid,
        strict=valid and strict_containment(p, g),
        relaxed=valid and relaxed_containment(p, g),
    )


def yaw_error_deg(yaw_pred: float, yaw_gt: float, symmetry: str = "2") -> float:
    """Smallest yaw difference (degrees, in [0, 180]) up to the object's symmetry.

    ``"none"``: modulo 360 deg; ``"2"``: modulo 180; ``"4"``: modulo 90; ``"inf"``: 0.
    """
    if symmetry not in SYMMETRIES:
        raise ValueError(f"yaw_error_deg: symmetry must be one of {SYMMETRIES}, got {symmetry!r}")
    if symmetry == "inf":
        return 0.0
    period = {"none": 360.0, "2": 180.0, "4": 90.0}[symmetry]
    d = abs(math.degrees(wrap_angle(yaw_pred - yaw_gt))) % period
    return float(min(d, period - d))


def scale_ratio_error(pred: OrientedBox, gt: OrientedBox) -> float:
    """Largest per-axis ``|size_pred / size_gt - 1|``, the boxes' horizontal axes paired.

    When the two boxes' x axes are closer to perpendicular than to parallel, the
    predicted x and y sizes are swapped first (the same box described a quarter turn
    apart). A zero GT size gives inf.
    """
    size_p = pred.size.copy()
    d = abs(math.degrees(wrap_angle(pred.yaw - gt.yaw))) % 180.0
    if 45.0 < d < 135.0:
        size_p[[0, 1]] = size_p[[1, 0]]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.abs(size_p / gt.size - 1.0)
    ratio = np.where(np.isnan(ratio), np.inf, ratio)
    return float(ratio.max())


# ---------------------------------------------------------------------------- results


@dataclass
class MatchedPair:
    """A prediction matched one-to-one to a GT object of the same class.

    Attributes:
        label: class of both.
        pred_index / gt_index: positions in the lists given to :func:`evaluate`.
        pred_id / gt_id: the objects' ids.
        iou: 3D IoU (padded boxes for a padded class).
        strict / relaxed: centroid tests (padded boxes).
        centroid_error_m: distance between the box centres, metres.
        yaw_error_deg: symmetry-aware heading error, degrees.
        scale_ratio_error: largest per-axis size ratio error (unpadded boxes).
        scan2cad: all three errors within the Scan2CAD-style thresholds.
    """

    label: str
    pred_index: int
    gt_index: int
    pred_id: str
    gt_id: str
    iou: float
    strict: bool
    relaxed: bool
    centroid_error_m: float
    yaw_error_deg: float
    scale_ratio_error: float
    scan2cad: bool

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        if not math.isfinite(d["scale_ratio_error"]):
            d["scale_ratio_error"] = None
        return d


@dataclass
class ClassMetrics:
    """Per-class metrics (the paper's table "per-class") plus the beyond-the-paper errors.

    Attributes:
        name: the class.
        padded: boxes padded before the tests (reported with a *).
        n_gt / n_pred: GT objects and predictions of the class.
        n_matched / n_strict / n_relaxed: matched pairs, and those strict / relaxed.
        miou: mean IoU of the matched pairs (0 when none).
        sacc / racc: n_strict / n_gt and n_relaxed / n_gt (0 when n_gt = 0).
        centroid_error_m / yaw_error_deg: means over the matched pairs (None when none).
        scan2cad_acc: matched pairs within the Scan2CAD-style thresholds / n_gt.
    """

    name: str
    padded: bool
    n_gt: int
    n_pred: int
    n_matched: int
    n_strict: int
    n_relaxed: int
    miou: float
    sacc: float
    racc: float
    centroid_error_m: float | None
    yaw_error_deg: float | None
    scan2cad_acc: float

    @property
    def obj(self) -> str:
        """``#obj``: predictions / GT of the class, as ``k/n``."""
        return f"{self.n_pred}/{self.n_gt}"

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["obj"] = self.obj
        return d


@dataclass
class PredictionVerdict:
    """How one prediction fared (for debugging and plots).

    Attributes:
        index / id / label: the prediction.
        relevant: its label is one of the tasks (an evaluation class present in the GT).
        best_gt_index: its best-IoU GT of the same class, or None.
        best_iou: that IoU (0 when none).
        correct_strict / correct_relaxed: counted correct in osP.
        matched_gt_index: GT it is matched to one-to-one, or None.
    """

    index: int
    id: str
    label: str
    relevant: bool
    best_gt_index: int | None
    best_iou: float
    correct_strict: bool
    correct_relaxed: bool
    matched_gt_index: int | None


@dataclass
class EvalResult:
    """Everything :func:`evaluate` measures. ``to_dict()`` is the ``metrics.json`` content.

    Attributes:
        config: the settings used.
        tasks: evaluation classes present in the GT (the open-set tasks).
        per_class: class -> metrics, for every evaluation class.
        n_gt: GT objects of the evaluation classes.
        n_pred: predictions of the evaluation classes; n_pred_all: all predictions.
        n_relevant: predictions whose label is a task.
        n_recalled_strict / n_recalled_relaxed: GTs recalled in osR.
        n_correct_strict / n_correct_relaxed: relevant predictions correct in osP.
        osr_* / osp_* / f1_*: open-set recall, precision and F1 (table "consolidated").
        miou: mean IoU over all matched pairs of all classes.
        objs: n_pred / n_gt; objs_all: n_pred_all / n_gt.
        centroid_error_m / yaw_error_deg: means over all matched pairs (None when none).
        scan2cad_acc: matched pairs within the Scan2CAD thresholds / n_gt.
        osp_all_strict / osp_all_relaxed: precision over every prediction of any category
            (storage and monitors too): correct when its best-IoU GT of the same label
            gives a valid strict (relaxed) pair.
        matches: the one-to-one matched pairs of all classes.
        predictions: one verdict per prediction.
        unmatched_gt: indices of GT objects (of evaluation classes) not matched.
        physics: physical-plausibility metrics of the map, when someone measured them.
    """

    config: EvalConfig
    tasks: list[str]
    per_class: dict[str, ClassMetrics]
    n_gt: int
    n_pred: int
    n_pred_all: int
    n_relevant: int
    n_recalled_strict: int
    n_recalled_relaxed: int
    n_correct_strict: int
    n_correct_relaxed: int
    osr_strict: float
    osp_strict: float
    f1_strict: float
    osr_relaxed: float
    osp_relaxed: float
    f1_relaxed: float
    miou: float
    objs: float
    objs_all: float
    centroid_error_m: float | None
    yaw_error_deg: float | None
    scan2cad_acc: float
    osp_all_strict: float = 0.0
    osp_all_relaxed: float = 0.0
    matches: list[MatchedPair] = field(default_factory=list)
    predictions: list[PredictionVerdict] = field(default_factory=list)
    unmatched_gt: list[int] = field(default_factory=list)
    physics: dict[str, Any] | None = None

    @property
    def objs_str(self) -> str:
        return f"{self.n_pred}/{self.n_gt}"

    def to_dict(self) -> dict[str, Any]:
        scalars = {
            k: getattr(self, k)
            for k in (
                "n_gt", "n_pred", "n_pred_all", "n_relevant", "n_recalled_strict", "n_recalled_relaxed",
                "n_correct_strict", "n_correct_relaxed", "osr_strict", "osp_strict", "f1_strict",
                "osr_relaxed", "osp_relaxed", "f1_relaxed", "miou", "objs", "objs_all",
                "centroid_error_m", "yaw_error_deg", "scan2cad_acc", "osp_all_strict", "osp_all_relaxed",
            )
        }
        return {
            "schema": EVAL_SCHEMA,
            "config": self.config.to_dict(),
            "classes": list(self.config.classes),
            "tasks": list(self.tasks),
            **scalars,
            "objs_str": self.objs_str,
            "per_class": {c: m.to_dict() for c, m in self.per_class.items()},
            "physics": self.physics,
            "matches": [m.to_dict() for m in self.matches],
            "predictions": [asdict(p) for p in self.predictions],
            "unmatched_gt": list(self.unmatched_gt),
        }


# ---------------------------------------------------------------------------- evaluation


def _ratio(num: float, den: float) -> float:
    return float(num / den) if den > 0 else 0.0


def _f1(r: float, p: float) -> float:
    return float(2 * r * p / (r + p)) if r + p > 0 else 0.0


def _mean_or_none(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def _pair_tests(preds: list[EvalObject], gts: list[EvalObject], label: str, config: EvalConfig) -> list[list[PairTest | None]]:
    """(len(preds), len(gts)) pair tests; None where the boxes cannot touch (IoU 0)."""
    pad = config.door_padding_m if label in config.padded_classes else 0.0

    def spheres(objs: list[EvalObject]) -> tuple[np.ndarray, np.ndarray]:
        if not objs:
            return np.zeros((0, 3)), np.zeros(0)
        c = np.array([o.box.center for o in objs])
        r = np.array([np.linalg.norm(o.box.size + [pad, pad, 0.0]) / 2 for o in objs])
        return c, r

    cp, rp = spheres(preds)
    cg, rg = spheres(gts)
    near = np.linalg.norm(cp[:, None] - cg[None], axis=2) <= (rp[:, None] + rg[None]) + 1e-9
    tests: list[list[PairTest | None]] = [[None] * len(gts) for _ in preds]
    for i, j in zip(*np.nonzero(near), strict=True):
        tests[i][j] = pair_test(preds[i].box, gts[j].box, label, config)
    return tests


def _precision_all(predictions: list[EvalObject], ground_truth: list[EvalObject],
                   config: EvalConfig) -> tuple[float, float]:
    """Strict and relaxed precision over every prediction, whatever its label: each is
    tested against its best-IoU GT of the same label."""
    if not predictions:
        return 0.0, 0.0
    strict = relaxed = 0
    for label in sorted({p.label for p in predictions}):
        P = [p for p in predictions if p.label == label]
        G = [g for g in ground_truth if g.label == label]
        if not G:
            continue
        for row in _pair_tests(P, G, label, config):
            _, b = _best_gt(row)
            if b >= 0 and row[b].valid:
                strict += row[b].strict
                relaxed += row[b].relaxed
    return strict / len(predictions), relaxed / len(predictions)


def _best_gt(row: list[PairTest | None]) -> tuple[float, int]:
    """(IoU, position) of the best-IoU GT in one prediction's row (ties: lower position)."""
    best = (0.0, -1)
    for b, t in enumerate(row):
        if t is not None and (best[1] < 0 or t.iou > best[0]):
            best = (t.iou, b)
    return best


def _greedy(candidates: list[tuple[float, int, int]]) -> list[tuple[int, int]]:
    """One-to-one assignment by IoU descending (ties: lower pred, then GT position)."""
    used_p: set[int] = set()
    used_g: set[int] = set()
    out = []
    for _, i, j in sorted(candidates, key=lambda t: (-t[0], t[1], t[2])):
        if i in used_p or j in used_g:
            continue
        used_p.add(i)
        used_g.add(j)
        out.append((i, j))
    return out


def evaluate(
    predictions: list[EvalObject],
    ground_truth: list[EvalObject],
    config: EvalConfig | None = None,
    physics: dict[str, Any] | None = None,
) -> EvalResult:
    """Evaluate a predicted map against ground truth (labels already canonical).

    Args:
        predictions: the map's objects.
        ground_truth: the GT objects; those whose label is not an evaluation class are ignored.
        config: settings (defaults: the seed paper's).
        physics: optional physical-plausibility metrics, carried into the result.
    """
    config = config or EvalConfig()
    classes = config.classes
    tasks = [c for c in classes if any(g.label == c for g in ground_truth)]
    per_class: dict[str, ClassMetrics] = {}
    matches: list[MatchedPair] = []
    verdicts = {
        i: PredictionVerdict(i, p.id, p.label, p.label in tasks, None, 0.0, False, False, None)
        for i, p in enumerate(predictions)
    }
    recalled_strict = recalled_relaxed = 0

    for c in classes:
        pi = [i for i, p in enumerate(predictions) if p.label == c]
        gi = [j for j, g in enumerate(ground_truth) if g.label == c]
        P = [predictions[i] for i in pi]
        G = [ground_truth[j] for j in gi]
        tests = _pair_tests(P, G, c, config)
        valid = [(t.iou, a, b) for a, row in enumerate(tests) for b, t in enumerate(row) if t is not None and t.valid]

        # Per class: greedy one-to-one matching among valid pairs.
        class_matches = []
        for a, b in _greedy(valid):
            t = tests[a][b]
            gt = G[b]
            sym = gt.symmetry or config.default_symmetry
            cerr = float(np.linalg.norm(P[a].box.center - gt.box.center))
            yerr = yaw_error_deg(P[a].yaw, gt.yaw, sym)
            serr = scale_ratio_error(P[a].box, gt.box)
            ok = cerr <= config.scan2cad_centroid_m and yerr <= config.scan2cad_yaw_deg and serr <= config.scan2cad_scale
            m = MatchedPair(c, pi[a], gi[b], P[a].id, gt.id, t.iou, t.strict, t.relaxed, cerr, yerr, serr, ok)
            class_matches.append(m)
            verdicts[pi[a]].matched_gt_index = gi[b]
        matches.extend(class_matches)
        n_gt = len(G)
        per_class[c] = ClassMetrics(
            name=c,
            padded=c in config.padded_classes and config.door_padding_m > 0,
            n_gt=n_gt,
            n_pred=len(P),
            n_matched=len(class_matches),
            n_strict=sum(m.strict for m in class_matches),
            n_relaxed=sum(m.relaxed for m in class_matches),
            miou=float(np.mean([m.iou for m in class_matches])) if class_matches else 0.0,
            sacc=_ratio(sum(m.strict for m in class_matches), n_gt),
            racc=_ratio(sum(m.relaxed for m in class_matches), n_gt),
            centroid_error_m=_mean_or_none([m.centroid_error_m for m in class_matches]),
            yaw_error_deg=_mean_or_none([m.yaw_error_deg for m in class_matches]),
            scan2cad_acc=_ratio(sum(m.scan2cad for m in class_matches), n_gt),
        )
        if c not in tasks:
            continue

        # osR: the top n_c predictions by best IoU, assigned greedily to the GTs.
        best = [_best_gt(row) for row in tests]
        ranked = sorted(range(len(P)), key=lambda a: (-best[a][0], a))[:n_gt]
        kept = set(ranked)
        for a, b in _greedy([v for v in valid if v[1] in kept]):
            recalled_strict += tests[a][b].strict
            recalled_relaxed += tests[a][b].relaxed

        # osP: each relevant prediction against its best-IoU GT of the same class.
        matched_pairs = {(m.pred_index, m.gt_index): m for m in class_matches}
        for a in range(len(P)):
            v = verdicts[pi[a]]
            iou, b = best[a]
            if b < 0:
                continue
            v.best_gt_index, v.best_iou = gi[b], iou
            if config.osp_unique_gt:
                m = matched_pairs.get((pi[a], v.matched_gt_index)) if v.matched_gt_index is not None else None
                v.correct_strict = bool(m and m.strict)
                v.correct_relaxed = bool(m and m.relaxed)
            else:
                t = tests[a][b]
                v.correct_strict, v.correct_relaxed = t.strict, t.relaxed

    n_gt_total = sum(per_class[c].n_gt for c in classes)
    n_pred_eval = sum(per_class[c].n_pred for c in classes)
    relevant = [v for v in verdicts.values() if v.relevant]
    n_correct_strict = sum(v.correct_strict for v in relevant)
    n_correct_relaxed = sum(v.correct_relaxed for v in relevant)
    osr_s, osr_r = _ratio(recalled_strict, n_gt_total), _ratio(recalled_relaxed, n_gt_total)
    osp_s, osp_r = _ratio(n_correct_strict, len(relevant)), _ratio(n_correct_relaxed, len(relevant))
    matched_gt = {m.gt_index for m in matches}
    all_strict, all_relaxed = _precision_all(predictions, ground_truth, config)
    result = EvalResult(
        config=config,
        tasks=tasks,
        per_class=per_class,
        n_gt=n_gt_total,
        n_pred=n_pred_eval,
        n_pred_all=len(predictions),
        n_relevant=len(relevant),
        n_recalled_strict=int(recalled_strict),
        n_recalled_relaxed=int(recalled_relaxed),
        n_correct_strict=int(n_correct_strict),
        n_correct_relaxed=int(n_correct_relaxed),
        osr_strict=osr_s,
        osp_strict=osp_s,
        f1_strict=_f1(osr_s, osp_s),
        osr_relaxed=osr_r,
        osp_relaxed=osp_r,
        f1_relaxed=_f1(osr_r, osp_r),
        miou=float(np.mean([m.iou for m in matches])) if matches else 0.0,
        objs=_ratio(n_pred_eval, n_gt_total),
        objs_all=_ratio(len(predictions), n_gt_total),
        centroid_error_m=_mean_or_none([m.centroid_error_m for m in matches]),
        yaw_error_deg=_mean_or_none([m.yaw_error_deg for m in matches]),
        scan2cad_acc=_ratio(sum(m.scan2cad for m in matches), n_gt_total),
        osp_all_strict=all_strict,
        osp_all_relaxed=all_relaxed,
        matches=matches,
        predictions=[verdicts[i] for i in range(len(predictions))],
        unmatched_gt=[j for j, g in enumerate(ground_truth) if g.label in classes and j not in matched_gt],
        physics=physics,
    )
    log.debug(
        "evaluated %d predictions against %d GT: strict F1 %.3f, mIOU %.3f",
        len(predictions), n_gt_total, result.f1_strict, result.miou,
    )
    return result
