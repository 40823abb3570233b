"""`clapmpc demo`: the main job."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from clapmpc.cli.app import RobotOption, WorkersOption, app, console


@app.command("demo")
def demo(
    out: Annotated[Path, typer.Option("--out", help="output folder")] = Path("runs/demo"),
    quick: Annotated[bool, typer.Option("--quick", help="a few-minute version of the whole pipeline")] = False,
    robot: RobotOption = "panda",
    workers: WorkersOption = 2,
) -> None:
    """The main job: collect L1 demonstrations, train the coarse planner, evaluate L1–L4, report."""
    from clapmpc.eval.demo import run_demo
    from clapmpc.robot.spec import find_spec

    find_spec(robot)  # an unknown robot fails here, before the output folder is made
    run_demo(out, quick=quick, robot=robot, workers=workers, console=console)
