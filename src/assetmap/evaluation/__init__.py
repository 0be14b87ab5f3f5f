"""Map evaluation: the seed paper's metric suite (``design/METRICS.md``), tables and plots.

``evaluate(predictions, ground_truth, config)`` on :class:`EvalObject` lists;
``load_predictions`` / ``load_ground_truth`` read ``map.json`` and ``gt/objects.json``;
``tables`` renders markdown like the paper's tables and aggregates seeds; ``plot``
draws the top-down figure (imported on demand: it needs PIL).
"""

from assetmap.evaluation.inputs import (
    evaluate_files,
    evaluate_map,
    load_ground_truth,
    load_predictions,
    parse_ground_truth,
    predictions_from_map,
)
from assetmap.evaluation.labels import (
    DEFAULT_CLASSES,
    LabelCanonicalizer,
    LabelConfig,
    canonical_label,
    normalize_label,
)
from assetmap.evaluation.metrics import (
    ClassMetrics,
    EvalConfig,
    EvalObject,
    EvalResult,
    MatchedPair,
    PairTest,
    evaluate,
    pair_test,
    relaxed_containment,
    strict_containment,
    yaw_error_deg,
)
from assetmap.evaluation.tables import RunSummary, Stat, aggregate, markdown_report, summarize

__all__ = [
    "DEFAULT_CLASSES",
    "ClassMetrics",
    "EvalConfig",
    "EvalObject",
    "EvalResult",
    "LabelCanonicalizer",
    "LabelConfig",
    "MatchedPair",
    "PairTest",
    "RunSummary",
    "Stat",
    "aggregate",
    "canonical_label",
    "evaluate",
    "evaluate_files",
    "evaluate_map",
    "load_ground_truth",
    "load_predictions",
    "markdown_report",
    "normalize_label",
    "pair_test",
    "parse_ground_truth",
    "predictions_from_map",
    "relaxed_containment",
    "strict_containment",
    "summarize",
    "yaw_error_deg",
]
