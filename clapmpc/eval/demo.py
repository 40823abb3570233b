"""The main job (``clapmpc demo``, ``make demo``): collect → train → evaluate → report.

1. record L1 oracle demonstrations of a few task families (resumable, one process per family);
2. train the learned coarse planner on them (step planner, keypoint model, mask + grasp model);
3. evaluate it with the QP fine stage on L1–L4 (the trained families' unseen colours, shapes,
   articulated objects, and a long-horizon composition of their steps), and the oracle on the
   very same episodes as the reference;
4. write ``summary.json``, the report (Markdown + HTML, plots, videos) and print where they are.

``quick`` is a small version (one family, a few demonstrations and training steps) that checks
the whole pipeline in a few minutes; its numbers mean little.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from clapmpc.coarse.train import TrainSettings, train_coarse
from clapmpc.eval.harness import LEVELS, EvalConfig, run_eval
from clapmpc.eval.parallel import run_jobs
from clapmpc.eval.report import success_table_markdown, write_report


@dataclass(frozen=True)
class DemoPlan:
    """What the main job runs."""

    train_tasks: tuple[str, ...]
    eval_tasks: tuple[str, ...]
    demos_per_variation: int
    steps: dict[str, int]
    episodes: int
    image_size: int = 96


FULL = DemoPlan(
    train_tasks=("press_button", "put_in_bin", "put_on", "open_drawer"),
    eval_tasks=("press_button", "put_in_bin", "put_on", "open_drawer", "two_in_bin"),
    demos_per_variation=8,
    steps={"planner": 300, "keypoint": 1000, "keypoint_zoom": 600, "mask": 300},
    episodes=4,
)
QUICK = DemoPlan(
    train_tasks=("press_button",),
    eval_tasks=("press_button",),
    demos_per_variation=2,
    steps={"planner": 60, "keypoint": 40, "mask": 20},
    episodes=1,
    image_size=48,
)


def _collect(job: tuple[str, str, int, str]) -> dict[str, int]:
    """One family's L1 demonstrations into its own file (a job of the parallel seam)."""
    from clapmpc.eval.collect import collect

    task, robot, episodes, path = job
    return collect(task, robot, "L1", episodes, path)


def run_demo(
    out: Path, quick: bool = False, robot: str = "panda", workers: int = 2, console: Console | None = None
) -> dict[str, Any]:
    """Run the main job into ``out`` (every stage resumes what an interrupted run left)."""
    from clapmpc.sim.task_spec import find_family

    console = console or Console()
    plan = QUICK if quick else FULL
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    data = out / "data"
    data.mkdir(exist_ok=True)
    jobs = {t: plan.demos_per_variation * len(find_family(t).variations_of("L1")) for t in plan.train_tasks}
    console.print(f"[bold]1/4 collecting[/bold] L1 demonstrations: {jobs}")
    families = [(t, robot, n, str(data / f"{t}.h5")) for t, n in jobs.items()]
    stats = {job[0]: result for job, result in run_jobs(_collect, families, workers=workers)}
    stats = {t: stats[t] for t in jobs}  # in the plan's order
    timings["collect_s"] = time.perf_counter() - t0
    console.print(f"   {stats} ({timings['collect_s']:.0f} s)")

    t0 = time.perf_counter()
    checkpoint = out / "checkpoint"
    for model, steps in plan.steps.items():
        console.print(f"[bold]2/4 training[/bold] {model}: {steps} steps")
        settings = TrainSettings(steps=steps, image_size=plan.image_size, eval_every=max(steps // 4, 1))
        result = train_coarse(data, model, checkpoint, settings)
        shown = {k: round(v, 3) for k, v in result["metrics"].items() if k.startswith("val/")}
        console.print(f"   {shown}")
    timings["train_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    console.print(f"[bold]3/4 evaluating[/bold] learned and oracle planners on {', '.join(plan.eval_tasks)}, L1–L4")
    common = dict(tasks=plan.eval_tasks, levels=LEVELS, robot=robot, episodes=plan.episodes, workers=workers)
    learned = run_eval(EvalConfig(planner="learned", checkpoint=str(checkpoint), **common), out)  # type: ignore[arg-type]
    oracle = run_eval(EvalConfig(planner="oracle", videos=0, **common), out / "oracle")  # type: ignore[arg-type]
    timings["eval_s"] = time.perf_counter() - t0

    console.print("[bold]4/4 report[/bold]")
    md, page = write_report(out)
    summary = json.loads((out / "summary.json").read_text())
    summary["oracle_levels"] = oracle["levels"]
    summary["timings"] = {k: round(v, 1) for k, v in timings.items()}
    summary["demonstrations"] = stats
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    table = Table("level", "learned success", "oracle success", "episodes", title="clapmpc demo: learned vs oracle")
    for level, cell in learned["levels"].items():
        ref = oracle["levels"].get(level, {})
        table.add_row(level, f"{100 * cell['success_mean']:.0f} %", f"{100 * ref.get('success_mean', 0):.0f} %",
                      str(cell["episodes"]))  # fmt: skip
    console.print(table)
    console.print(success_table_markdown(learned))
    videos = summary.get("videos", [])
    console.print(f"report: {md}\n        {page}\nvideos: {', '.join(videos) or '-'}\nsummary: {out / 'summary.json'}")
    return summary
