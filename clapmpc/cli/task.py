"""`clapmpc task list` and `clapmpc task check`: the task families, and whether each one builds."""

from __future__ import annotations

from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from clapmpc.cli.app import RobotOption, console, one_line, task_app
from clapmpc.errors import ClapmpcError


@task_app.command("list")
def task_list() -> None:
    """List the task families in tasks/ with their levels and variations; an invalid file is one line below."""
    from clapmpc.sim.task_spec import available_families, load_family

    table = Table("task", "levels", "variations", "steps", "example instruction")
    invalid = []
    for name, path in available_families().items():
        try:
            fam = load_family(path)
        except Exception as exc:  # one bad file, whatever its fault, never hides the others
            table.add_row(escape(name), "-", "-", "-", "[red]invalid (below)[/red]")
            invalid.append(one_line(exc) if isinstance(exc, ClapmpcError) else f"{path}: {one_line(exc)}")
            continue
        per_level = ", ".join(f"{lvl}: {len(fam.variations_of(lvl))}" for lvl in fam.levels())
        table.add_row(escape(name), " ".join(fam.levels()), per_level, str(len(fam.plan)), escape(fam.instructions[0]))
    console.print(table)
    for line in invalid:
        console.print(f"invalid: {line}", markup=False, highlight=False, soft_wrap=True)


@task_app.command("check")
def task_check(
    names: Annotated[list[str] | None, typer.Argument(help="families to check (default: all)")] = None,
    robot: RobotOption = "panda",
    seeds: Annotated[int, typer.Option("--seeds", min=1, max=100, help="scenes built per variation")] = 2,
) -> None:
    """Build every variation's scene with a few seeds: it must place, compile, and not be solved at reset.

    Reading a file already checks its meaning (references, ranges, texts, the success condition at
    reset, judged from the spec); this builds the scenes too. Exits 1 if a family fails.
    """
    from clapmpc.robot.model import RobotModel
    from clapmpc.sim.task_spec import available_families, find_family, load_family

    families = available_families()
    chosen = names or sorted(families)
    for name in chosen:
        if name not in families:
            find_family(name)  # raises, listing the available ones
    model = RobotModel.from_name(robot)
    table = Table("task", "scenes", "result")
    failed = []
    for name in chosen:
        built: list[int] = []
        try:
            _build_every_variation(load_family(families[name]), model, seeds, built)
        except Exception as exc:  # one bad family never hides the others
            table.add_row(escape(name), str(len(built)), "[red]FAIL[/red]")
            failed.append(one_line(exc))
            continue
        table.add_row(escape(name), str(len(built)), "[green]pass[/green]")
    console.print(table)
    for line in failed:
        console.print(f"failed: {line}", markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(1 if failed else 0)


def _build_every_variation(family: Any, model: Any, seeds: int, built: list[int]) -> None:
    """Build each variation's scene for seeds 0 … ``seeds``−1 (``TaskEnv`` refuses one solved at reset)."""
    from clapmpc.sim.env import TaskEnv

    for variation in range(len(family.variations)):
        for seed in range(seeds):
            task = TaskEnv(family, model, variation, seed).task
            if any("{" in text for text in (task.instruction, *task.step_texts)):
                raise ClapmpcError(f"variation {variation}: a reference is left unrendered in {task.instruction!r}")
            built.append(variation)
