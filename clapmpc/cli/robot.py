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
        gripper = (
            ", ".join(spec.gripper.joints)
            if spec.gripper
            else spec.tool_kind.replace("_", "-").replace("flange", "none")
        )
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
    scene: Annotated[
        bool, typer.Option("--scene", help="also check it in the task scene: table, reach, families, gripper")
    ] = False,
    json_path: Annotated[Path | None, typer.Option("--json", help="also write the results as JSON")] = None,
) -> None:
    """Check a robot: FK Pinocchio vs MuJoCo, limits, home hold, gripper, self-collision (and with --scene,
    the task scene: no contact at home, the task area reached with the tool down, what stops each family)."""
    from clapmpc.robot.check import results_json, run_checks
    from clapmpc.robot.model import RobotModel

    robot = RobotModel.from_name(name)
    results = run_checks(robot)
    limits: list[str] = []
    if scene:
        from clapmpc.sim.robot_fit import scene_checks

        rows, limits = scene_checks(robot)
        results += rows
    passed = _print_checks(robot.name, results)
    for line in limits:
        console.print(f"cannot: {line}", markup=False, highlight=False, soft_wrap=True)
    if json_path is not None:
        write_json(json_path, {**results_json(robot, results), "limits": limits})
    raise typer.Exit(0 if passed else 1)


@robot_app.command("place")
def robot_place(
    name: Annotated[str, typer.Argument(help="robot name, or a path to a robot.toml")],
    tasks: Annotated[
        str, typer.Option("--tasks", help="comma-separated families whose area to reach (default: all)")
    ] = "",
) -> None:
    """Propose a base pose from which the arm reaches the task area, and write it (and a ready home) into its spec.

    A small arm may not reach every family's area from one base; ``--tasks`` places it for some.
    """
    from clapmpc.robot.import_spec import place_robot
    from clapmpc.robot.spec import find_spec
    from clapmpc.sim.robot_fit import task_area
    from clapmpc.sim.task_spec import find_family

    spec = find_spec(name)
    assert spec.spec_path is not None
    chosen = [find_family(t.strip()) for t in tasks.split(",") if t.strip()]  # an unknown family fails here
    area = task_area(chosen or None)
    xyz, fraction, home = place_robot(spec.spec_path, area)
    console.print(f"base: xyz {list(xyz)} rpy [0.0, 0.0, 0.0]; reaches {fraction:.0%} of the task area's points "
                  f"(x {list(area.x)}, y {list(area.y)}, z {list(area.z)} m) with the tool down")  # fmt: skip
    console.print(f"home: {home}" if home is not None else "home: kept (no ready pose over the task area from there)")
    console.print(f"wrote {spec.spec_path}")
    raise typer.Exit(0 if fraction == 1.0 else 1)


def _floats(text: str | None, option: str) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        return tuple(float(v) for v in text.replace(",", " ").split())
    except ValueError:
        raise ClapmpcError(
            f"{option}: expected numbers such as '0 0 0.1' (x y z [roll pitch yaw]), got {text!r}"
        ) from None


@robot_app.command("import")
def robot_import(
    urdf: Annotated[Path, typer.Argument(help="the URDF to import")],
    name: Annotated[str, typer.Option("--name", help="name of the new robot")],
    tcp: Annotated[str | None, typer.Option("--tcp", help="TCP frame (default: proposed)")] = None,
    tcp_offset: Annotated[
        str | None, typer.Option("--tcp-offset", help="'x y z [roll pitch yaw]' of the TCP in its frame [m, rad]")
    ] = None,
    gripper: Annotated[str, typer.Option("--gripper", help="auto, none, or a gripper URDF to attach")] = "auto",
    package_path: Annotated[
        list[Path] | None,
        typer.Option(
            "--package-path",
            help="a folder holding package:// packages (repeatable; also "
            "$CLAPMPC_PACKAGE_PATH); their meshes are copied into the robot's folder",
        ),
    ] = None,
    out: Annotated[Path | None, typer.Option("--out", help="folder to write NAME/robot.toml in")] = None,
    samples: Annotated[
        int, typer.Option("--samples", min=100, max=1_000_000, help="random configurations for collision pairs")
    ] = 1000,
) -> None:
    """Import a URDF as a new robot, then run `robot check` on it. Nothing is written unless both models build."""
    from clapmpc.robot.check import run_checks
    from clapmpc.robot.import_spec import write_spec
    from clapmpc.robot.importer import plan_import
    from clapmpc.robot.model import RobotModel
    from clapmpc.robot.spec import load_spec, robots_dirs
    from clapmpc.robot.urdf import package_paths
    from clapmpc.sim.robot_fit import task_area

    offset = _floats(tcp_offset, "--tcp-offset")
    out_dir = out if out is not None else (robots_dirs()[-1] if robots_dirs() else Path("robots"))
    for d in package_path or []:
        if not d.is_dir():
            raise ClapmpcError(f"--package-path: {d} is not a folder")
    with package_paths(package_path or []):
        try:
            plan = plan_import(urdf, name, tcp=tcp, gripper=gripper, samples=samples, tcp_offset=offset)
            path = write_spec(plan, out_dir, area=task_area())
        except ClapmpcError:
            raise
        except Exception as exc:  # a library's own error on a URDF it cannot take: one line, nothing written
            raise ClapmpcError(f"{urdf}: cannot import: {type(exc).__name__}: {one_line(exc)}") from None
    console.print(f"arm: {', '.join(plan.arm_joints)}")
    tool = (
        ", ".join(plan.gripper_joints) if plan.gripper_joints else plan.tool.replace("_", "-").replace("flange", "none")
    )
    console.print(f"tcp: {plan.tcp_frame}   gripper: {tool}")
    console.print(f"disabled collision pairs: {len(plan.disabled_pairs)}")
    for note in plan.notes:
        console.print(f"note: {note}", markup=False, highlight=False, soft_wrap=True)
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
