"""`clapmpc robot`: list, check, import and demonstrate robots."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from clapmpc.cli.app import console, one_line, robot_app, split_list, write_json
from clapmpc.errors import ClapmpcError


@robot_app.command("list")
def robot_list() -> None:
    """List the robots found in robots/ (and $CLAPMPC_ROBOTS_PATH); an invalid file is one line below the table."""
    from clapmpc.robot.spec import load_spec, robot_spec_files

    table = Table("robot", "arm joints", "tcp", "gripper", "description")
    invalid = []
    for name, path in robot_spec_files().items():
        try:
            spec = load_spec(path)
        except Exception as exc:  # one bad file, whatever its fault, never hides the others
            table.add_row(escape(name), "-", "-", "-", "[red]invalid (below)[/red]")
            invalid.append(one_line(exc) if isinstance(exc, ClapmpcError) else f"{path}: {one_line(exc)}")
            continue
        gripper = ", ".join(spec.gripper.joints) if spec.gripper else "none"
        table.add_row(escape(name), str(len(spec.arm.joints)), escape(spec.tcp.frame), escape(gripper),
                      escape(spec.description))  # fmt: skip
    console.print(table)
    for line in invalid:
        console.print(f"invalid: {line}", markup=False, highlight=False, soft_wrap=True)


def _print_checks(robot_name: str, results: list[Any]) -> bool:
    table = Table("check", "value", "threshold", "unit", "result", "detail", title=f"robot check: {robot_name}")
    for r in results:
        mark = "[green]pass[/green]" if r.passed else "[red]FAIL[/red]"
        table.add_row(r.name, f"{r.value:.3g}", f"{r.threshold:.3g}", r.unit, mark, r.detail)
    console.print(table)
    return all(r.passed for r in results)


@robot_app.command("check")
def robot_check(
    name: Annotated[str, typer.Argument(help="robot name, or a path to a robot.toml")],
    json_path: Annotated[Path | None, typer.Option("--json", help="also write the results as JSON")] = None,
) -> None:
    """Check a robot: FK Pinocchio vs MuJoCo, limits, home hold, gripper, self-collision."""
    from clapmpc.robot.check import results_json, run_checks
    from clapmpc.robot.model import RobotModel

    robot = RobotModel.from_name(name)
    results = run_checks(robot)
    passed = _print_checks(robot.name, results)
    if json_path is not None:
        write_json(json_path, results_json(robot, results))
    raise typer.Exit(0 if passed else 1)


@robot_app.command("import")
def robot_import(
    urdf: Annotated[Path, typer.Argument(help="the URDF to import")],
    name: Annotated[str, typer.Option("--name", help="name of the new robot")],
    tcp: Annotated[str | None, typer.Option("--tcp", help="TCP frame (default: proposed)")] = None,
    gripper: Annotated[str, typer.Option("--gripper", help="auto, none, or a gripper URDF to attach")] = "auto",
    out: Annotated[Path | None, typer.Option("--out", help="folder to write NAME/robot.toml in")] = None,
    samples: Annotated[
        int, typer.Option("--samples", min=100, max=1_000_000, help="random configurations for collision pairs")
    ] = 1000,
) -> None:
    """Import a URDF as a new robot, then run `robot check` on it."""
    from clapmpc.robot.check import run_checks
    from clapmpc.robot.importer import plan_import, write_spec
    from clapmpc.robot.model import RobotModel
    from clapmpc.robot.spec import load_spec, robots_dirs

    out_dir = out if out is not None else (robots_dirs()[-1] if robots_dirs() else Path("robots"))
    plan = plan_import(urdf, name, tcp=tcp, gripper=gripper, samples=samples)
    path = write_spec(plan, out_dir)
    console.print(f"arm: {', '.join(plan.arm_joints)}")
    console.print(f"tcp: {plan.tcp_frame}   gripper: {', '.join(plan.gripper_joints) or 'none'}")
    console.print(f"disabled collision pairs: {len(plan.disabled_pairs)}")
    for note in plan.notes:
        console.print(f"note: {note}")
    console.print(f"wrote {path}")
    passed = _print_checks(name, run_checks(RobotModel.from_spec(load_spec(path))))
    raise typer.Exit(0 if passed else 1)


@robot_app.command("demo")
def robot_demo(
    out: Annotated[Path, typer.Option("--out", help="output folder")] = Path("runs/robots"),
    robots: Annotated[str, typer.Option("--robots", help="comma-separated robots")] = "panda,ur5",
    video: Annotated[bool, typer.Option("--video/--no-video", help="render a video of each motion")] = True,
) -> None:
    """Check every robot, drive each through a joint tour and a pick-and-place, one oracle episode per task."""
    from clapmpc.eval.robot_demo import run_robot_demo

    summary = run_robot_demo(out, list(split_list(robots)), video=video, console=console)
    raise typer.Exit(0 if summary["passed"] else 1)
