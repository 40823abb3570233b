"""The ``clapmpc`` command. Nothing imports this module.

Every user error is a :class:`ClapmpcError`: it is printed on one line and the command exits
with status 2 (1 means "ran, but a check failed").
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Annotated, Any

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering on a CPU; before mujoco loads

import typer
from rich.console import Console
from rich.table import Table

from clapmpc.errors import ClapmpcError

app = typer.Typer(
    help="Coarse-to-fine, language-aligned robot manipulation.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
robot_app = typer.Typer(help="Robots: list, check, import from URDF.", no_args_is_help=True)
app.add_typer(robot_app, name="robot")
task_app = typer.Typer(help="Task families: list them.", no_args_is_help=True)
app.add_typer(task_app, name="task")
bench_app = typer.Typer(help="Benchmarks: print a table, optionally write JSON.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")
train_app = typer.Typer(help="Training: the learned coarse planner's models.", no_args_is_help=True)
app.add_typer(train_app, name="train")
console = Console(width=None if sys.stdout.isatty() else 140)


def _write_json(path: Path, payload: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2))
    tmp.replace(path)
    console.print(f"wrote {path}")


@robot_app.command("list")
def robot_list() -> None:
    """List the robots found in robots/ (and $CLAPMPC_ROBOTS_PATH)."""
    from clapmpc.robot.spec import available_robots, find_spec

    table = Table("robot", "arm joints", "tcp", "gripper", "description")
    for name in available_robots():
        try:
            spec = find_spec(name)
        except ClapmpcError as exc:
            table.add_row(name, "-", "-", "-", f"[red]invalid: {exc}[/red]")
            continue
        gripper = ", ".join(spec.gripper.joints) if spec.gripper else "none"
        table.add_row(name, str(len(spec.arm.joints)), spec.tcp.frame, gripper, spec.description)
    console.print(table)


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
        _write_json(json_path, results_json(robot, results))
    raise typer.Exit(0 if passed else 1)


@robot_app.command("import")
def robot_import(
    urdf: Annotated[Path, typer.Argument(help="the URDF to import")],
    name: Annotated[str, typer.Option("--name", help="name of the new robot")],
    tcp: Annotated[str | None, typer.Option("--tcp", help="TCP frame (default: proposed)")] = None,
    gripper: Annotated[str, typer.Option("--gripper", help="auto, none, or a gripper URDF to attach")] = "auto",
    out: Annotated[Path | None, typer.Option("--out", help="folder to write NAME/robot.toml in")] = None,
    samples: Annotated[
        int, typer.Option("--samples", min=100, help="random configurations for collision pairs")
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


@app.command("run")
def run(
    task: Annotated[str, typer.Option("--task", help="task family (see `clapmpc task list`)")],
    robot: Annotated[str, typer.Option("--robot", help="robot name or robot.toml")] = "panda",
    planner: Annotated[str, typer.Option("--planner", help="oracle, learned or tokens")] = "oracle",
    checkpoint: Annotated[str, typer.Option("--checkpoint", help="learned planner folder")] = "",
    episodes: Annotated[int, typer.Option("--episodes", min=1)] = 1,
    level: Annotated[str, typer.Option("--level", help="L1, L2, L3 or L4")] = "L1",
    seed: Annotated[int, typer.Option("--seed", help="first seed")] = 0,
    video: Annotated[Path | None, typer.Option("--video", help="MP4 of the first episode")] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the episodes as JSON")] = None,
) -> None:
    """Run episodes of a task with a planner and the fine stage; print success and timings."""
    from clapmpc.eval.planners import planner_factory
    from clapmpc.eval.rollout import run_policy_episode
    from clapmpc.robot.model import RobotModel
    from clapmpc.sim.task_spec import find_family

    family = find_family(task)
    variations = family.variations_at(level)
    model = RobotModel.from_name(robot)
    factory = planner_factory(planner, checkpoint, model)
    table = Table("episode", "variation", "seed", "success", "failure", "sim s", "wall s", "instruction")
    records = []
    for k in range(episodes):
        var, s = variations[k % len(variations)], seed + k
        res = run_policy_episode(family, model, var, s, factory, video=video if k == 0 else None)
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
    console.print(f"success rate {rate:.0%} over {len(records)} episodes")
    if video is not None:
        console.print(f"video: {video}")
    if json_path is not None:
        _write_json(json_path, {"episodes": records, "success_rate": rate})


@app.command("eval")
def eval_cmd(
    out: Annotated[Path, typer.Option("--out", help="run folder (episodes.jsonl, summary.json); resumes")],
    tasks: Annotated[str, typer.Option("--tasks", help="comma-separated families (default: all)")] = "",
    levels: Annotated[str, typer.Option("--levels", help="comma-separated levels")] = "L1,L2,L3,L4",
    planner: Annotated[str, typer.Option("--planner", help="oracle, learned or tokens")] = "oracle",
    checkpoint: Annotated[str, typer.Option("--checkpoint", help="learned planner folder")] = "",
    refiner: Annotated[str, typer.Option("--refiner", help="qp")] = "qp",
    robot: Annotated[str, typer.Option("--robot")] = "panda",
    episodes: Annotated[int, typer.Option("--episodes", min=1, help="per task, level and seed")] = 5,
    seeds: Annotated[int, typer.Option("--seeds", min=1)] = 1,
    workers: Annotated[int, typer.Option("--workers", min=1)] = 2,
    videos: Annotated[int, typer.Option("--videos", min=0, help="episodes filmed per level")] = 1,
) -> None:
    """Evaluate a planner with the fine stage over tasks, levels and seeds, in worker processes."""
    from rich.progress import Progress

    from clapmpc.eval.harness import EvalConfig, run_eval
    from clapmpc.eval.report import success_table_markdown

    config = EvalConfig(
        tuple(t for t in tasks.split(",") if t),
        tuple(lv for lv in levels.split(",") if lv),
        planner,
        checkpoint,
        refiner,
        robot,
        episodes,
        seeds,
        workers,
        videos,
    )
    with Progress(console=console) as bar:
        job = bar.add_task(f"evaluating {planner}", total=None)
        summary = run_eval(config, out, lambda k, n, rec: bar.update(job, completed=k, total=n))
    console.print(success_table_markdown(summary))
    lat = summary["latency"]
    console.print(
        f"coarse {lat['coarse_ms_per_call']:.2f} ms per call, fine {lat['fine_us_per_tick']:.1f} µs per tick, "
        f"real-time factor {summary['realtime_factor']:.2f}; {out / 'summary.json'}"
    )


@app.command("report")
def report_cmd(run_dir: Annotated[Path, typer.Argument(help="an evaluation folder (clapmpc eval --out)")]) -> None:
    """Write report.md and report.html (tables, plots, sample videos) for an evaluation."""
    from clapmpc.eval.report import write_report

    md, page = write_report(run_dir)
    console.print(f"wrote {md} and {page}")


@app.command("collect")
def collect_cmd(
    task: Annotated[str, typer.Option("--task", help="task family")],
    out: Annotated[Path, typer.Option("--out", help="HDF5 file to write (or resume)")],
    level: Annotated[str, typer.Option("--level")] = "L1",
    episodes: Annotated[int, typer.Option("--episodes", min=1)] = 20,
    robot: Annotated[str, typer.Option("--robot")] = "panda",
    workers: Annotated[int, typer.Option("--workers", min=1, help="episodes run in this many processes")] = 1,
) -> None:
    """Record oracle demonstrations: every key frame's RGB-D views with the oracle's intent as label."""
    from rich.progress import Progress

    from clapmpc.data.writer import collect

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
        )
    console.print(
        f"{out}: {stats['written']} new episodes ({stats['successes']} successful), {stats['already']} already there"
    )


@bench_app.command("fine")
def bench_fine(
    json_path: Annotated[Path | None, typer.Option("--json", help="also write the rows as JSON")] = None,
    ticks: Annotated[int, typer.Option("--ticks", min=100, help="control ticks per row")] = 3000,
) -> None:
    """Per-tick time, tracking and collision behaviour of every IK backend and solver (Panda)."""
    from clapmpc.eval.bench_fine import check_targets, rows_json, run_bench

    with console.status("benchmarking") as status:
        rows = run_bench(ticks, progress=lambda msg: status.update(f"benchmarking {msg}"))
    table = Table(
        "scenario",
        "backend",
        "solver",
        "pairs",
        "rows",
        "median µs",
        "p90 µs",
        "× mink ref",
        "track mm",
        "penetration mm",
        "closing mm/s @5mm",
        title="clapmpc bench fine (Panda, 1 kHz)",
    )
    for r in rows:
        ratio = "-" if r.ratio_to_mink_reference is None else f"{r.ratio_to_mink_reference:.2f}"
        pairs = "-" if r.active_pairs < 0 else f"{r.active_pairs:.1f}"
        n_rows = "-" if r.constraint_rows < 0 else f"{r.constraint_rows:.1f}"
        closing = "-" if r.closing_speed_mm_s_at_5mm is None else f"{r.closing_speed_mm_s_at_5mm:.0f}"
        table.add_row(
            r.scenario,
            r.backend,
            r.solver,
            pairs,
            n_rows,
            f"{r.median_us:.1f}",
            f"{r.p90_us:.1f}",
            ratio,
            f"{r.tracking_error_mm:.2f}",
            f"{r.max_penetration_mm:.2f}",
            closing,
        )
    console.print(table)
    met = check_targets(rows)
    for name, ok in met.items():
        console.print(f"{'[green]met[/green]' if ok else '[red]missed[/red]'}  {name}")
    if json_path is not None:
        _write_json(json_path, rows_json(rows))
    raise typer.Exit(0 if all(met.values()) else 1)


@bench_app.command("oracle")
def bench_oracle(
    robot: Annotated[str, typer.Option("--robot", help="robot name")] = "panda",
    seeds: Annotated[int, typer.Option("--seeds", min=1, help="seeds per variation")] = 50,
    tasks: Annotated[str | None, typer.Option("--tasks", help="comma-separated families (default: all)")] = None,
    workers: Annotated[int, typer.Option("--workers", min=1)] = 2,
    json_path: Annotated[Path | None, typer.Option("--json", help="also write rows and episodes as JSON")] = None,
) -> None:
    """Oracle + fine stage success per task family and level (every variation × seeds)."""
    from rich.progress import Progress

    from clapmpc.eval.bench_oracle import run_oracle_bench
    from clapmpc.robot.spec import find_spec

    find_spec(robot)  # fail fast on an unknown robot
    with Progress(console=console) as bar:
        job = bar.add_task("episodes", total=None)
        result = run_oracle_bench(
            robot,
            seeds,
            tasks.split(",") if tasks else None,
            workers,
            progress=lambda done, total: bar.update(job, completed=done, total=total),
        )
    table = Table(
        "task",
        "level",
        "episodes",
        "success",
        "failures",
        "sim s / episode",
        title=f"clapmpc bench oracle ({robot}, {seeds} seeds per variation)",
    )
    for r in result["rows"]:
        fails = ", ".join(f"{k}: {v}" for k, v in r["failures"].items()) or "-"
        table.add_row(
            r["task"], r["level"], str(r["episodes"]), f"{r['success_rate']:.1%}", fails, f"{r['sim_seconds_mean']:.1f}"
        )
    console.print(table)
    if json_path is not None:
        _write_json(json_path, result)


@bench_app.command("perception")
def bench_perception(
    repeats: Annotated[int, typer.Option("--repeats", min=1)] = 50,
    json_path: Annotated[Path | None, typer.Option("--json", help="also write the figures as JSON")] = None,
) -> None:
    """3 cameras of 128×128 RGB-D → fused cloud → three 96×96 canonical views → a lifted point."""
    from clapmpc.eval.bench_perception import run_bench

    run_bench(json_path, repeats)


@app.command("views")
def views_cmd(
    task: Annotated[str, typer.Option("--task", help="task family")] = "put_on",
    robot: Annotated[str, typer.Option("--robot")] = "panda",
    seed: Annotated[int, typer.Option("--seed")] = 0,
    level: Annotated[str, typer.Option("--level")] = "L1",
    out: Annotated[Path, typer.Option("--out", help="PNG to write")] = Path("runs/views.png"),
) -> None:
    """Write a PNG of a task scene's three canonical views with the first target's heatmaps."""
    from clapmpc.eval.views_preview import write_views_png

    console.print(f"wrote {write_views_png(task, robot, seed, out, level)}")


@train_app.command("coarse")
def train_coarse_cmd(
    data: Annotated[str, typer.Option("--data", help="demonstration file(s) or folder(s), comma-separated")],
    model: Annotated[str, typer.Option("--model", help="planner, keypoint, mask or tokens")],
    out: Annotated[Path, typer.Option("--out", help="checkpoint folder (shared by the models); resumes")],
    steps: Annotated[int | None, typer.Option("--steps", min=1, help="default: the model's")] = None,
    batch_size: Annotated[int | None, typer.Option("--batch-size", min=1)] = None,
    lr: Annotated[float | None, typer.Option("--lr")] = None,
    seed: Annotated[int, typer.Option("--seed")] = 0,
) -> None:
    """Train one coarse model on L1 demonstrations (progress, TensorBoard, validation, resume)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from clapmpc.coarse.train import TrainSettings, train_coarse

    settings = TrainSettings(steps=steps, batch_size=batch_size, lr=lr, seed=seed)
    columns = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
               TimeRemainingColumn(), TextColumn("{task.fields[info]}"))  # fmt: skip
    with Progress(*columns, console=console) as bar:
        jobs: dict[str, Any] = {}

        def show(phase: str, done: int, total: int, metrics: dict[str, float]) -> None:
            if phase not in jobs:
                jobs[phase] = bar.add_task(f"{model}: {phase}", total=total, info="")
            keys = [k for k in ("loss", "val/loss") if k in metrics]
            bar.update(jobs[phase], completed=done, info=" ".join(f"{k} {metrics[k]:.3f}" for k in keys))

        result = train_coarse(data, model, out, settings, show)
    shown = {k: round(v, 4) for k, v in result["metrics"].items() if k.startswith("val/")}
    console.print(f"{model}: {result['step']} steps; {shown}; checkpoint in {out}")


@train_app.command("score")
def train_score_cmd(
    checkpoint: Annotated[Path, typer.Option("--checkpoint", help="learned planner folder")],
    data: Annotated[str, typer.Option("--data", help="demonstration file(s) or folder(s), any levels")],
    json_path: Annotated[Path | None, typer.Option("--json", help="also write the metrics as JSON")] = None,
) -> None:
    """Offline metrics per level: step/plan accuracy, keypoint error [cm], mask IoU, token accuracy."""
    from clapmpc.coarse.metrics import score_checkpoint
    from clapmpc.coarse.train import demo_files

    metrics = score_checkpoint(checkpoint, demo_files(data), checkpoint / "cache")
    columns = ["step_acc", "plan_acc", "ordered_plan_acc", "keypoint_cm_mean", "keypoint_cm_median", "mask_iou",
               "token_acc"]  # fmt: skip
    shown = [c for c in columns if any(c in m for m in metrics.values())]
    table = Table("level", *shown, title=f"coarse metrics of {checkpoint}")
    for level, m in sorted(metrics.items()):
        table.add_row(level, *(f"{m[c]:.3f}" if c in m else "-" for c in shown))
    console.print(table)
    if json_path is not None:
        _write_json(json_path, metrics)


@app.command("demo")
def demo(
    out: Annotated[Path, typer.Option("--out", help="output folder")] = Path("runs/demo"),
    quick: Annotated[bool, typer.Option("--quick", help="a few-minute version of the whole pipeline")] = False,
    robot: Annotated[str, typer.Option("--robot")] = "panda",
    workers: Annotated[int, typer.Option("--workers", min=1)] = 2,
) -> None:
    """The main job: collect L1 demonstrations, train the coarse planner, evaluate L1–L4, report."""
    from clapmpc.eval.demo import run_demo

    run_demo(out, quick=quick, robot=robot, workers=workers, console=console)


@robot_app.command("demo")
def robot_demo(
    out: Annotated[Path, typer.Option("--out", help="output folder")] = Path("runs/robots"),
    robots: Annotated[str, typer.Option("--robots", help="comma-separated robots")] = "panda,ur5",
    video: Annotated[bool, typer.Option("--video/--no-video", help="render a video of each motion")] = True,
) -> None:
    """Check every robot, drive each through a joint tour and a pick-and-place, one oracle episode per task."""
    from clapmpc.eval.robot_demo import run_robot_demo

    summary = run_robot_demo(out, [r for r in robots.split(",") if r], video=video, console=console)
    raise typer.Exit(0 if summary["passed"] else 1)


def main() -> None:
    """Entry point of the console script."""
    try:
        app(prog_name="clapmpc")
    except ClapmpcError as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)  # one line, whatever a library said
        sys.exit(2)
    except OSError as exc:  # an unwritable --out or --json, a full disk…
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
