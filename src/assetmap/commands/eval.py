"""``assetmap eval MAP_JSON GT --out DIR``: the seed paper's metrics, tables and top-down figure."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro


@dataclass
class Eval:
    """Evaluate a map against ground truth: writes metrics.json, tables.md and topdown.png."""

    map_json: Annotated[tyro.conf.Positional[Path], tyro.conf.arg(metavar="MAP_JSON")]
    """The predicted map (map.json, schema assetmap.map/1)."""
    gt: Annotated[tyro.conf.Positional[Path], tyro.conf.arg(metavar="GT_DIR_OR_JSON")]
    """Ground truth: gt/objects.json, or a sequence folder holding it."""
    out: Path = Path("eval")
    """Folder for metrics.json, tables.md and topdown.png."""
    tau: float = 0.01
    """3D IoU a prediction/GT pair needs to be valid."""
    classes: tuple[str, ...] = ("chair", "table", "door")
    """Evaluation classes (canonical labels)."""
    door_padding_m: float = 0.5
    """Horizontal padding of door boxes before the tests, metres."""
    physics: Path | None = None
    """Optional JSON of physical-plausibility metrics to report (default: the map's metadata.physics)."""
    scene: str = ""
    """Scene name for the tables (default: the GT folder's name)."""
    method: str = "assetmap"
    """Method name for the tables."""

    def run(self) -> int:
        from assetmap.console import console
        from assetmap.evaluation.inputs import evaluate_files
        from assetmap.evaluation.metrics import EvalConfig
        from assetmap.evaluation.plot import plot_topdown
        from assetmap.evaluation.tables import markdown_report
        from assetmap.io.atomic import atomic_write_text, read_json, write_json

        config = EvalConfig(classes=tuple(self.classes), tau=self.tau, door_padding_m=self.door_padding_m)
        physics = None
        if self.physics is not None:
            physics = read_json(self.physics, "physics metrics file")
            if not isinstance(physics, dict):
                raise ValueError(f"{self.physics}: physics metrics must be a JSON object")
        result, preds, gts = evaluate_files(self.map_json, self.gt, config, physics=physics)
        scene = self.scene or _scene_name(self.gt)
        metrics = result.to_dict()
        metrics["inputs"] = {"map": str(self.map_json), "gt": str(self.gt), "scene": scene, "method": self.method}
        write_json(self.out / "metrics.json", metrics)
        report = markdown_report([(scene, self.method, result)], title=f"Evaluation: {scene}")
        atomic_write_text(self.out / "tables.md", report)
        plot_topdown(preds, gts, result, self.out / "topdown.png", title=f"{scene} / {self.method}")
        _print_summary(console, result, f"{scene} / {self.method}")
        console.print(f"wrote [bold]{self.out}[/]/metrics.json, tables.md (the paper's layout), topdown.png")
        return 0


def _print_summary(console, result, title: str) -> None:
    """A terminal-width view: one row per class, then the consolidated numbers."""
    from rich.table import Table

    def f(v: float | None, digits: int = 3) -> str:
        return "–" if v is None else f"{v:.{digits}f}"

    per_class = Table(title=f"{title}: per class")
    for col in ("class", "mIOU", "sAcc", "rAcc", "#obj", "Scan2CAD", "centroid m", "yaw deg"):
        per_class.add_column(col, justify="left" if col == "class" else "right")
    for c, m in result.per_class.items():
        undefined = m.n_gt == 0
        per_class.add_row(
            c + ("*" if m.padded else ""),
            "–" if undefined else f(m.miou), "–" if undefined else f(m.sacc),
            "–" if undefined else f(m.racc), m.obj, "–" if undefined else f(m.scan2cad_acc),
            f(m.centroid_error_m), f(m.yaw_error_deg, 1),
        )
    console.print(per_class)
    overall = Table(title=f"{title}: consolidated")
    for col in ("", "osR", "osP", "F1"):
        overall.add_column(col, justify="right")
    overall.add_row("strict", f(result.osr_strict), f(result.osp_strict), f(result.f1_strict))
    overall.add_row("relaxed", f(result.osr_relaxed), f(result.osp_relaxed), f(result.f1_relaxed))
    console.print(overall)
    console.print(
        f"mIOU {result.miou:.3f}   Objs {result.objs_str} ({result.objs:.3f})   "
        f"centroid err {f(result.centroid_error_m)} m   yaw err {f(result.yaw_error_deg, 1)} deg   "
        f"Scan2CAD acc {result.scan2cad_acc:.3f}\n"
        f"precision over all categories (storage, monitors too): strict {result.osp_all_strict:.3f}, "
        f"relaxed {result.osp_all_relaxed:.3f}"
    )
    if any(m.padded for m in result.per_class.values()):
        console.print(f"* padded by {result.config.door_padding_m:g} m before the tests")
    if result.physics:
        phys = Table(title=f"{title}: physical plausibility")
        phys.add_column("metric")
        phys.add_column("value", justify="right")
        from assetmap.evaluation.tables import flatten_numbers

        for k, v in flatten_numbers(result.physics).items():
            phys.add_row(k, f"{v:.4g}")
        console.print(phys)


def _scene_name(gt: Path) -> str:
    gt = Path(gt)
    if gt.is_dir():
        return gt.resolve().name
    parent = gt.resolve().parent
    return parent.parent.name if parent.name == "gt" else parent.name


COMMANDS = {"eval": Eval}
