"""``assetmap ask`` (scene questions) and ``assetmap plan`` (checked, ordered waypoints and a path)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import tyro


@dataclass
class Ask:
    """Ask an LLM a question about a mapped scene (the map's objects, structure and free space)."""

    run_dir: Annotated[tyro.conf.Positional[Path], tyro.conf.arg(metavar="RUN_DIR")]
    """A run folder written by `assetmap run` (its map.json; floor_grid.npz adds the free space)."""
    question: Annotated[tyro.conf.Positional[str], tyro.conf.arg(metavar="QUESTION")]
    """The question, e.g. "how many chairs are there?"."""
    llm: Literal["gemini", "openai"] = "gemini"
    """Which API answers (keys from GEMINI_API_KEY / OPENAI_API_KEY only)."""
    model: str | None = None
    """Model name (default gemini-2.5-flash / gpt-4o-mini)."""
    base_url: str | None = None
    """Server URL: any OpenAI-compatible server with --llm openai (vLLM, Ollama: http://localhost:11434/v1)."""
    context: Literal["json", "usda"] = "json"
    """Map text the model reads: a compact JSON, or the run's map.usda."""
    timeout_s: float = 60.0
    """Time-out of one request, seconds (failed requests are retried twice)."""
    out: Path | None = None
    """Also write the answer and the exchange (prompt, reply; no key) as JSON into this folder."""

    def run(self) -> int:
        from assetmap.console import console
        from assetmap.io.atomic import write_json
        from assetmap.planning.llm import LLMConfig, make_llm_client
        from assetmap.planning.plan import answer_question, load_run

        client = make_llm_client(LLMConfig(backend=self.llm, model=self.model, base_url=self.base_url,
                                           timeout_s=self.timeout_s))
        run = load_run(self.run_dir, need_grid=False)
        answer, exchange = answer_question(run, self.question, client, self.context)
        if self.out is not None:
            from dataclasses import asdict

            write_json(self.out / "answer.json", {"question": self.question, "answer": answer,
                                                  "exchange": asdict(exchange)})
        from rich.text import Text

        console.print(Text.assemble((exchange.model, "bold"), ": ", answer))
        return 0


@dataclass
class Plan:
    """Plan waypoints for a task on a mapped scene: an LLM's (checked, repaired, ordered) or the
    LLM-free coverage / object-goal tour; writes waypoints.json, path.json, waypoints_nav2.yaml
    and plan.png into OUT."""

    run_dir: Annotated[tyro.conf.Positional[Path], tyro.conf.arg(metavar="RUN_DIR")]
    """A run folder written by `assetmap run` (map.json, and floor_grid.npz or --sequence)."""
    task: str
    """What to do: "visit every chair", "cover the floor", or anything for an LLM."""
    out: Path
    """Output folder (nothing is written anywhere else)."""
    llm: Literal["none", "gemini", "openai"] = "none"
    """none: the LLM-free baseline (coverage, or object goals when the task names categories)."""
    model: str | None = None
    """Model name (default gemini-2.5-flash / gpt-4o-mini)."""
    base_url: str | None = None
    """Server URL: any OpenAI-compatible server with --llm openai (vLLM, Ollama: http://localhost:11434/v1)."""
    robot_radius: float = 0.3
    """Robot radius: clearance kept from walls, objects and unobserved floor, metres."""
    order: Literal["auto", "keep", "optimise"] = "auto"
    """Waypoint order: auto keeps the given order when the task says it matters ("then", "in order")."""
    start: tuple[float, float] | None = None
    """Start position X Y, metres (default: where the run's camera last was)."""
    context: Literal["json", "usda"] = "json"
    """Map text the LLM reads: a compact JSON, or the run's map.usda."""
    floor_grid: Path | None = None
    """A floor_grid.npz to use instead of RUN_DIR/floor_grid.npz."""
    sequence: Path | None = None
    """Build the floor grid from this sequence when the run has none (saved as OUT/floor_grid.npz)."""
    poses: Literal["recorded", "ground_truth"] = "recorded"
    """Poses to build the floor grid with (as the run used)."""
    stride: int = 1
    """Every N-th frame when building the floor grid."""
    snap_radius: float = 1.0
    """A waypoint that fails the checks moves to the nearest valid cell within this distance, or is dropped, metres."""
    timeout_s: float = 60.0
    """Time-out of one LLM request, seconds (failed requests are retried twice)."""

    def run(self) -> int:
        from rich.table import Table

        from assetmap.console import console
        from assetmap.planning.grid import OccupancyConfig
        from assetmap.planning.llm import LLMConfig, make_llm_client
        from assetmap.planning.plan import PlanConfig, load_run, make_plan, write_plan

        client = make_llm_client(LLMConfig(backend=self.llm, model=self.model, base_url=self.base_url,
                                           timeout_s=self.timeout_s))
        self.out.mkdir(parents=True, exist_ok=True)
        run = load_run(self.run_dir, floor_grid=self.floor_grid, sequence=self.sequence, poses=self.poses,
                       stride=self.stride, save_grid_to=self.out / "floor_grid.npz" if self.sequence else None)
        cfg = PlanConfig(occupancy=OccupancyConfig(robot_radius_m=self.robot_radius), order=self.order,
                         context=self.context, snap_radius_m=self.snap_radius)
        result = make_plan(run, self.task, client, cfg, start_xy=self.start)
        write_plan(result, self.out, cfg, run)

        table = Table(title=f"{result.mode} plan: {self.task}")
        for col in ("#", "x", "y", "yaw", "source", "note"):
            table.add_column(col, justify="right" if col in ("#", "x", "y", "yaw") else "left")
        for i, w in enumerate(result.waypoints[:30]):
            table.add_row(str(i + 1), f"{w.x:.2f}", f"{w.y:.2f}", f"{w.yaw:.2f}", w.source, w.note[:60])
        console.print(table)
        if len(result.waypoints) > 30:
            console.print(f"... and {len(result.waypoints) - 30} more waypoints")
        for r in result.rejected[:20]:
            console.print(f"[yellow]rejected[/] {r.reason}")
        order = "given order kept" if result.order_kept else (
            f"reordered: {result.planned_length_m:.1f} m vs {result.given_order_length_m:.1f} m in the given order")
        console.print(f"path {result.length_m:.1f} m through {len(result.waypoints)} waypoints ({order}); "
                      f"{len(result.rejected)} rejected; planning {result.timings_s['total_without_llm']:.2f} s")
        console.print(f"wrote [bold]{self.out}[/]/waypoints.json, path.json, waypoints_nav2.yaml, plan.png, "
                      "plan_report.json" + (", llm_exchange.json" if result.exchange else ""))
        return 0


COMMANDS = {"ask": Ask, "plan": Plan}
