"""`clapmpc bench coarse`: the learned planner's coarse-call time, checkpoint against checkpoint."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from clapmpc.cli.app import RobotOption, bench_app, console, split_list, write_json
from clapmpc.errors import ClapmpcError


@bench_app.command("coarse")
def bench_coarse_cmd(
    checkpoints: Annotated[
        str, typer.Option("--checkpoints", help="comma-separated learned planner folders; the first is the reference")
    ],
    tasks: Annotated[str, typer.Option("--tasks", help="comma-separated families")] = (
        "press_button,put_in_bin,put_on,open_drawer,two_in_bin"
    ),
    scenes: Annotated[int, typer.Option("--scenes", min=1, max=100, help="seeds per family")] = 3,
    repeats: Annotated[int, typer.Option("--repeats", min=2, max=100, help="passes over the scenes")] = 3,
    robot: RobotOption = "panda",
    json_path: Annotated[Path | None, typer.Option("--json", help="also write the figures as JSON")] = None,
) -> None:
    """Time `plan(obs)` of each checkpoint on the same scenes, alternating; print the ratios to the first."""
    from clapmpc.eval.bench_coarse import bench_coarse

    folders = split_list(checkpoints)
    for folder in folders:
        if not Path(folder).is_dir():
            raise ClapmpcError(f"--checkpoints {folder}: no such folder")
    with console.status("timing") as status:
        result = bench_coarse(folders, split_list(tasks), scenes, repeats, robot,
                              lambda done, total: status.update(f"call {done}/{total}"))  # fmt: skip
    table = Table("checkpoint", "encoder", "first pass median ms", "repeat median ms", "ratio first", "ratio repeat",
                  "low_confidence")  # fmt: skip
    for folder, row in result["rows"].items():
        ratio = result["ratios"][folder]
        table.add_row(folder, row["encoder"], f"{row['first_pass_median_ms']:.1f}", f"{row['repeat_median_ms']:.1f}",
                      f"{ratio.get('first_pass_median_ms', 0):.2f}", f"{ratio.get('repeat_median_ms', 0):.2f}",
                      str(row["low_confidence"]))  # fmt: skip
    console.print(table)
    result["command"] = (f"clapmpc bench coarse --checkpoints {','.join(folders)} --tasks {tasks} --scenes {scenes} "
                         f"--repeats {repeats} --robot {robot}")  # fmt: skip
    if json_path is not None:
        write_json(json_path, result)
