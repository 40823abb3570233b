"""`clapmpc run` and `clapmpc views`: episodes of one task, a scene's canonical views."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from clapmpc.cli.app import (
    CheckpointOption,
    PlannerOption,
    RefinerCheckpointOption,
    RefinerOption,
    RobotOption,
    SeedOption,
    WorldOption,
    app,
    console,
    write_json,
)


@app.command("run")
def run(
    task: Annotated[str, typer.Option("--task", help="task family (see `clapmpc task list`)")],
    robot: RobotOption = "panda",
    planner: PlannerOption = "oracle",
    checkpoint: CheckpointOption = "",
    refiner: RefinerOption = "qp",
    refiner_checkpoint: RefinerCheckpointOption = "",
    world: WorldOption = None,
    episodes: Annotated[int, typer.Option("--episodes", min=1, max=100_000)] = 1,
    level: Annotated[str, typer.Option("--level", help="L1, L2, L3 or L4")] = "L1",
    seed: SeedOption = 0,
    video: Annotated[Path | None, typer.Option("--video", help="MP4 of the first episode")] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the episodes as JSON")] = None,
) -> None:
    """Run episodes of a task with a planner and the fine stage; print success and timings."""
    from clapmpc.eval.episode import run_episode
    from clapmpc.eval.planners import check_world, planner_factory, world_for
    from clapmpc.policy.refiners import load_refiner
    from clapmpc.robot.model import RobotModel
    from clapmpc.sim.task_spec import find_family

    check_world(world)
    family = find_family(task)
    variations = family.variations_at(level)
    model = RobotModel.from_name(robot)
    factory = planner_factory(planner, checkpoint, model)
    fine_refiner = load_refiner(refiner, refiner_checkpoint, model)
    table = Table("episode", "variation", "seed", "success", "failure", "sim s", "wall s", "instruction")
    records = []
    for k in range(episodes):
        var, s = variations[k % len(variations)], seed + k
        res = run_episode(family, model, var, s, factory, video=video if k == 0 else None, refiner=fine_refiner,
                          world=world)  # fmt: skip
        records.append(res.to_json())
        table.add_row(
            str(k),
            str(var),
            str(s),
            "yes" if res.success else "[red]no[/red]",
            res.failure or "",
            f"{res.sim_seconds:.1f}",
            f"{res.wall_seconds:.1f}",
            res.instruction,
        )
    console.print(table)
    rate = sum(bool(r["success"]) for r in records) / len(records)
    seen = world_for(factory, world)
    console.print(f"success rate {rate:.0%} over {len(records)} episodes (world: {seen})")
    if video is not None:
        console.print(f"video: {video}")
    if json_path is not None:
        write_json(json_path, {"episodes": records, "success_rate": rate, "world": seen})


@app.command("views")
def views_cmd(
    task: Annotated[str, typer.Option("--task", help="task family")] = "put_on",
    robot: RobotOption = "panda",
    seed: SeedOption = 0,
    level: Annotated[str, typer.Option("--level")] = "L1",
    out: Annotated[Path, typer.Option("--out", help="PNG to write")] = Path("runs/views.png"),
) -> None:
    """Write a PNG of a task scene's three canonical views with the first target's heatmaps."""
    from clapmpc.eval.views_preview import write_views_png

    console.print(f"wrote {write_views_png(task, robot, seed, out, level)}")
