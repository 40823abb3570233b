"""`clapmpc collect`: record oracle demonstrations to HDF5."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from clapmpc.cli.app import AddressOption, BackendOption, RobotOption, WorkersOption, app, console, parallel_backend


@app.command("collect")
def collect_cmd(
    task: Annotated[str, typer.Option("--task", help="task family")],
    out: Annotated[Path, typer.Option("--out", help="HDF5 file to write (or resume)")],
    level: Annotated[str, typer.Option("--level")] = "L1",
    episodes: Annotated[int, typer.Option("--episodes", min=1, max=1_000_000)] = 20,
    robot: RobotOption = "panda",
    workers: WorkersOption = 1,
    backend: BackendOption = "process",
    address: AddressOption = "",
) -> None:
    """Record oracle demonstrations: every key frame's RGB-D views with the oracle's intent as label."""
    from rich.progress import Progress

    from clapmpc.eval.collect import collect

    with Progress(console=console) as bar:
        job = bar.add_task(f"collecting {task}/{level}", total=episodes)
        stats = collect(
            task,
            robot,
            level,
            episodes,
            out,
            progress=lambda done, total, ok: bar.update(job, completed=done),
            workers=workers,
            backend=parallel_backend(backend, address),
        )
    console.print(
        f"{out}: {stats['written']} new episodes ({stats['successes']} successful), {stats['already']} already there"
    )
