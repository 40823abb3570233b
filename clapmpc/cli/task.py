"""`clapmpc task list`: the task families with their levels and variations."""

from __future__ import annotations

from rich.table import Table

from clapmpc.cli.app import console, task_app
from clapmpc.errors import ClapmpcError


@task_app.command("list")
def task_list() -> None:
    """List the task families in tasks/ with their levels and variations."""
    from clapmpc.sim.task_spec import available_families, load_family

    table = Table("task", "levels", "variations", "steps", "example instruction")
    for name, path in available_families().items():
        try:
            fam = load_family(path)
        except ClapmpcError as exc:
            table.add_row(name, "-", "-", "-", f"[red]invalid: {exc}[/red]")
            continue
        per_level = ", ".join(f"{lvl}: {len(fam.variations_of(lvl))}" for lvl in fam.levels())
        table.add_row(name, " ".join(fam.levels()), per_level, str(len(fam.plan)), fam.instructions[0])
    console.print(table)
