"""`clapmpc study NAME`: the papers' claims measured on our suite (resumable; study.json, table, plot)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from clapmpc.cli.app import BackendOption, WorkersOption, app, console


@app.command("study")
def study_cmd(
    name: Annotated[str, typer.Argument(help="efficiency, bins, async or grasp")],
    out: Annotated[Path, typer.Option("--out", help="study folder; a killed study resumes from it")],
    backend: BackendOption = "process",
    workers: WorkersOption = 2,
    quick: Annotated[
        bool, typer.Option("--quick", help="tiny data and training, 1 episode per cell: no evidence")
    ] = False,
) -> None:
    """Run (or resume) one study: each finished cell is stored at once; then study.json, study.md, study.png."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from clapmpc.eval.studies.report import markdown_table
    from clapmpc.eval.studies.runner import load_study_class, run_study

    study = load_study_class(name)  # an unknown name fails here, listing the studies
    columns = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total} cells"),
               TimeElapsedColumn())  # fmt: skip
    with Progress(*columns, console=console) as bar:
        job = bar.add_task(f"study {name}", total=None)

        def progress(cell: str, done: int, total: int) -> None:
            bar.update(job, completed=done, total=total, description=f"study {name}: {cell}")

        report = run_study(name, out, quick, backend, workers, progress, lambda m: bar.console.print(m), study)
    console.print(markdown_table(report.rows))
    console.print(f"wrote {out / 'study.json'}, {out / 'study.md'} and {out / 'study.png'}")
