"""The main job (``clapmpc demo``, ``make demo``): collect → train → evaluate → compare refiners → report.

1. record L1 oracle demonstrations of a few task families (resumable, one process per family);
2. train the learned coarse planner on them (step planner, keypoint model, mask + grasp model);
3. train the learned refiners (residual and diffusion) on the same demonstrations, on the errors
   of the trained coarse planner's targets;
4. evaluate the planner with the QP fine stage on L1–L4 (the trained families' unseen colours,
   shapes, articulated objects, and a long-horizon composition of their steps), and the oracle on
   the very same episodes as the reference;
5. run the learned planner with each refiner (``qp``, ``residual``, ``diffusion``) on the same,
   smaller set of episodes (:mod:`clapmpc.eval.bench_refiners`; ``clapmpc bench refiners`` adds the
   ``diffusion_unfiltered`` ablation);
6. write ``summary.json``, the report (Markdown + HTML, plots, videos, the refiner table) and
   print where they are.

``quick`` is a small version (one family, a few demonstrations and training steps) that checks
the whole pipeline in a few minutes; its numbers mean little.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from clapmpc.coarse.train import TrainSettings, train_coarse
from clapmpc.eval.bench_refiners import bench_refiners
from clapmpc.eval.harness import LEVELS, EvalConfig, run_eval
from clapmpc.eval.parallel import run_jobs
from clapmpc.eval.report import success_table_markdown, write_report
from clapmpc.eval.report_refiners import rich_table


@dataclass(frozen=True)
class DemoPlan:
    """What the main job runs."""

    train_tasks: tuple[str, ...]
    eval_tasks: tuple[str, ...]
    demos_per_variation: int
    steps: dict[str, int]
    episodes: int
    refiner_steps: dict[str, int]
    refiner_episodes: int  # per (task, level) and refiner in the refiner bench
    image_size: int = 96
    refiners: tuple[str, ...] = ("qp", "residual", "diffusion")


FULL = DemoPlan(
    train_tasks=("press_button", "put_in_bin", "put_on", "open_drawer"),
    eval_tasks=("press_button", "put_in_bin", "put_on", "open_drawer", "two_in_bin"),
    demos_per_variation=8,
    # the validation errors level off by these step counts (keypoint pixel error 1.85 at 750 and
    # 1.93 at 1000; the zoom model 5.25 at 450 and 5.44 at 600; the planner is exact from 75)
    steps={"planner": 300, "keypoint": 750, "keypoint_zoom": 400, "mask": 300},
    episodes=4,
    refiner_steps={"residual": 300, "diffusion": 1200},  # at 300 steps the diffusion chunks err by 4–5 cm
    refiner_episodes=1,
)
QUICK = DemoPlan(
    train_tasks=("press_button",),
    eval_tasks=("press_button",),
    demos_per_variation=2,
    steps={"planner": 60, "keypoint": 40, "mask": 20},
    episodes=1,
    refiner_steps={"residual": 10, "diffusion": 10},
    refiner_episodes=1,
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
    console = console or Console()
    plan = QUICK if quick else FULL
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}

    with _timed(timings, "collect_s"):
        data, stats = _collect_all(plan, out, robot, workers, console)
    with _timed(timings, "train_s"):
        checkpoint = _train_coarse_all(plan, data, out, console)
    with _timed(timings, "refiner_train_s"):
        refiner_checkpoint = _train_refiners(plan, data, checkpoint, out, console)

    with _timed(timings, "eval_s"):
        console.print(f"[bold]4/6 evaluating[/bold] learned and oracle planners on {', '.join(plan.eval_tasks)}, L1–L4")
        common = dict(tasks=plan.eval_tasks, levels=LEVELS, robot=robot, episodes=plan.episodes, workers=workers)
        learned = run_eval(EvalConfig(planner="learned", checkpoint=str(checkpoint), **common), out)  # type: ignore[arg-type]
        oracle = run_eval(EvalConfig(planner="oracle", videos=0, **common), out / "oracle")  # type: ignore[arg-type]

    with _timed(timings, "refiner_bench_s"):
        console.print(f"[bold]5/6 comparing refiners[/bold] with the learned planner: {plan.refiner_episodes} "
                      "episode(s) per task, level and refiner")  # fmt: skip
        bench = bench_refiners(str(checkpoint), str(refiner_checkpoint), plan.eval_tasks, LEVELS,
                               plan.refiner_episodes, 1, out, workers, "process", "learned", robot,
                               refiners=plan.refiners)  # fmt: skip

    with _timed(timings, "report_s"):
        console.print("[bold]6/6 report[/bold]")
        md, page = write_report(out)
    summary = json.loads((out / "summary.json").read_text())
    summary["oracle_levels"] = oracle["levels"]
    summary["refiners"] = bench["rows"]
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
    console.print(rich_table(bench))
    console.print("timings \\[s]: " + ", ".join(f"{k.removesuffix('_s')} {v:.0f}" for k, v in timings.items()))
    videos = summary.get("videos", [])
    console.print(f"report: {md}\n        {page}\nvideos: {', '.join(videos) or '-'}\nsummary: {out / 'summary.json'}")
    return summary


@contextmanager
def _timed(timings: dict[str, float], name: str) -> Iterator[None]:
    """Adds the block's wall time [s] to ``timings[name]``."""
    t0 = time.perf_counter()
    try:
        yield
    finally:
        timings[name] = timings.get(name, 0.0) + time.perf_counter() - t0


def _collect_all(plan: DemoPlan, out: Path, robot: str, workers: int, console: Console) -> tuple[Path, dict[str, Any]]:
    """Stage 1: every training family's L1 demonstrations, one file per family."""
    from clapmpc.sim.task_spec import find_family

    data = out / "data"
    data.mkdir(exist_ok=True)
    jobs = {t: plan.demos_per_variation * len(find_family(t).variations_of("L1")) for t in plan.train_tasks}
    console.print(f"[bold]1/6 collecting[/bold] L1 demonstrations: {jobs}")
    t0 = time.perf_counter()
    families = [(t, robot, n, str(data / f"{t}.h5")) for t, n in jobs.items()]
    stats = {job[0]: result for job, result in run_jobs(_collect, families, workers=workers)}
    console.print(f"   {stats} ({time.perf_counter() - t0:.0f} s)")
    return data, {t: stats[t] for t in jobs}  # in the plan's order


def _train_coarse_all(plan: DemoPlan, data: Path, out: Path, console: Console) -> Path:
    """Stage 2: the coarse planner's models into ``out/checkpoint``."""
    checkpoint = out / "checkpoint"
    for model, steps in plan.steps.items():
        console.print(f"[bold]2/6 training[/bold] {model}: {steps} steps")
        settings = TrainSettings(steps=steps, image_size=plan.image_size, eval_every=max(steps // 4, 1))
        result = train_coarse(data, model, checkpoint, settings)
        shown = {k: round(v, 3) for k, v in result["metrics"].items() if k.startswith("val/")}
        console.print(f"   {shown}")
    return checkpoint


def _train_refiners(plan: DemoPlan, data: Path, checkpoint: Path, out: Path, console: Console) -> Path:
    """Stage 3: the residual and diffusion refiners into ``out/refiner``, on the coarse planner's errors."""
    from clapmpc.policy.refiner_training import train_refiner

    folder = out / "refiner"
    for kind, steps in plan.refiner_steps.items():
        console.print(f"[bold]3/6 training[/bold] the {kind} refiner: {steps} steps")
        settings = TrainSettings(steps=steps, eval_every=max(steps // 4, 1))
        result = train_refiner(data, kind, checkpoint, folder, settings)
        shown = {k: round(v, 3) for k, v in result["metrics"].items() if k.startswith("val/")}
        console.print(f"   {shown}")
    return folder
