"""`clapmpc eval` and `clapmpc report`: evaluate a planner over tasks, levels and seeds; report a run."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from clapmpc.cli.app import (
    AddressOption,
    BackendOption,
    CheckpointOption,
    IkOption,
    PlannerOption,
    RefinerCheckpointOption,
    RefinerOption,
    RobotOption,
    WorkersOption,
    WorldOption,
    WristEveryOption,
    app,
    console,
    parallel_backend,
    split_list,
)


@app.command("eval")
def eval_cmd(
    out: Annotated[Path, typer.Option("--out", help="run folder (episodes.jsonl, summary.json); resumes")],
    tasks: Annotated[str, typer.Option("--tasks", help="comma-separated families (default: all)")] = "",
    levels: Annotated[str, typer.Option("--levels", help="comma-separated levels")] = "L1,L2,L3,L4",
    planner: PlannerOption = "oracle",
    checkpoint: CheckpointOption = "",
    refiner: RefinerOption = "qp",
    refiner_checkpoint: RefinerCheckpointOption = "",
    world: WorldOption = None,
    ik: IkOption = "pinocchio",
    wrist_every: WristEveryOption = 0.0,
    phrasing: Annotated[
        str, typer.Option("--phrasing", help="the instructions: train (the task files') or held_out (evaluation only)")
    ] = "train",
    robot: RobotOption = "panda",
    episodes: Annotated[int, typer.Option("--episodes", min=1, max=100_000, help="per task, level and seed")] = 5,
    seeds: Annotated[int, typer.Option("--seeds", min=1, max=1000)] = 1,
    workers: WorkersOption = 2,
    videos: Annotated[int, typer.Option("--videos", min=0, max=1000, help="episodes filmed per level")] = 1,
    backend: BackendOption = "process",
    address: AddressOption = "",
) -> None:
    """Evaluate a planner with the fine stage over tasks, levels and seeds, in worker processes."""
    from rich.progress import Progress

    from clapmpc.eval.harness import EvalConfig, run_eval
    from clapmpc.eval.report import success_table_markdown

    config = EvalConfig(
        tasks=split_list(tasks),
        levels=split_list(levels),
        planner=planner,
        checkpoint=checkpoint,
        refiner=refiner,
        refiner_checkpoint=refiner_checkpoint,
        world=world,
        phrasing=phrasing,
        robot=robot,
        episodes=episodes,
        seeds=seeds,
        workers=workers,
        videos=videos,
        backend=parallel_backend(backend, address),
        ik=ik,
        wrist_every=wrist_every,
    )
    with Progress(console=console) as bar:
        job = bar.add_task(f"evaluating {planner}", total=None)
        summary = run_eval(config, out, lambda k, n, rec: bar.update(job, completed=k, total=n))
    console.print(success_table_markdown(summary))
    lat = summary["latency"]
    console.print(
        f"coarse {lat['coarse_ms_per_call']:.2f} ms per call, fine ({ik}) {lat['fine_us_per_tick']:.1f} µs per tick, "
        f"refiner {lat['refiner']} {lat['refiner_ms_per_call']:.2f} ms per call ({lat['refiner_calls']} calls), "
        f"world {summary['world']} ({lat['world_ms_per_update']:.1f} ms per refresh; "
        f"{lat.get('wrist_refreshes', 0)} wrist refreshes, {lat.get('wrist_ms_per_refresh', 0.0):.1f} ms each), "
        f"real-time factor {summary['realtime_factor']:.2f}; {out / 'summary.json'}"
    )


@app.command("report")
def report_cmd(run_dir: Annotated[Path, typer.Argument(help="an evaluation folder (clapmpc eval --out)")]) -> None:
    """Write report.md and report.html (tables, plots, sample videos) for an evaluation."""
    from clapmpc.eval.report import write_report

    md, page = write_report(run_dir)
    console.print(f"wrote {md} and {page}")
