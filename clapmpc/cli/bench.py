"""`clapmpc bench`: the fine, oracle, perception, world, scaling and refiner benchmarks (a table, optionally JSON)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from clapmpc.cli.app import (
    AddressOption,
    BackendOption,
    CheckpointOption,
    PlannerOption,
    RefinerCheckpointOption,
    RobotOption,
    WorkersOption,
    WorldOption,
    bench_app,
    console,
    parallel_backend,
    split_list,
    write_json,
)
from clapmpc.errors import ClapmpcError

ALL_REFINERS = "qp,residual,diffusion,diffusion_unfiltered"


@bench_app.command("fine")
def bench_fine(
    json_path: Annotated[Path | None, typer.Option("--json", help="also write the rows as JSON")] = None,
    ticks: Annotated[int, typer.Option("--ticks", min=100, help="control ticks per row")] = 3000,
) -> None:
    """Per-tick time, tracking and collision behaviour of every IK backend and solver (Panda).

    Every row's time is also given as a ratio to mink_reference (mink alone posing the default
    backend's problem) and to placo_direct (placo alone), measured in the same run.
    """
    from rich import box
    from rich.live import Live
    from rich.text import Text

    from clapmpc.eval.bench_fine import check_targets, rows_json, run_bench, target_values

    # no spinner: its refresh thread would take the GIL in the middle of timed ticks
    with Live(Text("benchmarking"), console=console, auto_refresh=False, transient=True) as live:
        rows = run_bench(ticks, progress=lambda msg: live.update(Text(f"benchmarking {msg}"), refresh=True))

    def num(value: float | None, fmt: str) -> str:
        return "-" if value is None else format(value, fmt)

    table = Table(
        "scenario", "backend", "solver", "pairs", "near", "rows", "mean", "median", "p90", "p99", "max", "× ref",
        "× placo", "track", "pen.", "close", "infeas.",
        title="clapmpc bench fine (Panda, 1 kHz)",
        box=box.SIMPLE_HEAD,
        padding=0,
        pad_edge=False,
    )  # fmt: skip
    for r in rows:
        table.add_row(
            r.scenario, r.backend, r.solver, num(r.watched_pairs, "d"), num(r.active_pairs, ".1f"),
            num(r.constraint_rows, ".1f"), f"{r.mean_us:.1f}", f"{r.median_us:.1f}", f"{r.p90_us:.1f}",
            f"{r.p99_us:.1f}", f"{r.max_us:.0f}", num(r.ratio_to_mink_reference, ".3f"),
            num(r.ratio_to_placo_direct, ".3f"), f"{r.tracking_error_mm:.2f}", f"{r.max_penetration_mm:.2f}",
            num(r.closing_speed_mm_s_at_5mm, ".0f"), f"{r.infeasible_ticks}/{r.ticks}",
        )  # fmt: skip
    console.print(table)
    console.print(
        "times: µs per tick, every tick counted; × ref, × placo: median / mink_reference's, placo_direct's (same run)\n"
        "pairs: geometry pairs watched; near: within the influence distance; rows: collision rows in the QP\n"
        "track: median TCP error \\[mm]; pen.: deepest penetration \\[mm]; close: fastest approach at 4–6 mm "
        "\\[mm/s]; infeas.: ticks whose QP had no solution / ticks",
        highlight=False,
    )
    met, values = check_targets(rows), target_values(rows)
    console.print("targets (contact scenario; ratios are row / reference, same run):")
    for name, ok in met.items():
        mark = "[green]met[/green]   " if ok else "[red]missed[/red]"
        value = values[name]
        console.print(f"{mark}  {name}  (measured: {'not measured' if value is None else format(value, '.3g')})")
    if json_path is not None:
        write_json(json_path, rows_json(rows))
    raise typer.Exit(0 if all(met.values()) else 1)


@bench_app.command("oracle")
def bench_oracle(
    robot: RobotOption = "panda",
    seeds: Annotated[int, typer.Option("--seeds", min=1, help="seeds per variation")] = 50,
    tasks: Annotated[str | None, typer.Option("--tasks", help="comma-separated families (default: all)")] = None,
    workers: WorkersOption = 2,
    json_path: Annotated[Path | None, typer.Option("--json", help="also write rows and episodes as JSON")] = None,
    backend: BackendOption = "process",
    address: AddressOption = "",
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
            list(split_list(tasks)) if tasks else None,
            workers,
            progress=lambda done, total: bar.update(job, completed=done, total=total),
            backend=parallel_backend(backend, address),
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
        write_json(json_path, result)


@bench_app.command("perception")
def bench_perception(
    repeats: Annotated[int, typer.Option("--repeats", min=1)] = 50,
    json_path: Annotated[Path | None, typer.Option("--json", help="also write the figures as JSON")] = None,
) -> None:
    """3 cameras of 128×128 RGB-D → fused cloud → three 96×96 canonical views → a lifted point."""
    from clapmpc.eval.bench_perception import run_bench

    run_bench(json_path, repeats)


@bench_app.command("world")
def bench_world(
    families: Annotated[str, typer.Option("--families", help="comma-separated families (default: all)")] = "",
    scenes: Annotated[int, typer.Option("--scenes", min=1, help="scenes per family (its levels in turn)")] = 3,
    configs: Annotated[int, typer.Option("--configs", min=0, help="near-object configurations per scene")] = 30,
    targets: Annotated[int, typer.Option("--targets", min=0, help="REACH runs into objects per scene")] = 2,
    repeats: Annotated[int, typer.Option("--repeats", min=1, help="refreshes timed per scene")] = 3,
    tick_seeds: Annotated[
        int, typer.Option("--tick-seeds", min=0, help="oracle episodes per family for the tick comparison (0: none)")
    ] = 1,
    robot: RobotOption = "panda",
    json_path: Annotated[Path | None, typer.Option("--json", help="also write the figures as JSON")] = None,
) -> None:
    """The perceived collision world: refresh time, distances against the true scene, true penetration.

    Per family and over all: the world's refresh per planning tick (update + first build, one
    torch thread) and its ratio to the cameras' fusion alone (same run); per (link, configuration)
    near an object, whether the perceived distance is at most the true one + 1 voxel; the deepest
    true penetration while the fine stage avoids the perceived world alone. Exits 1 when a target
    is missed.
    """
    from rich import box

    from clapmpc.eval.bench_world import NEAR, TIMEOUT, run_world_bench

    with console.status("measuring") as status:
        result = run_world_bench(split_list(families), scenes, configs, targets, repeats, robot,
                                 progress=lambda msg: status.update(f"measuring {msg}"))  # fmt: skip
        if tick_seeds:
            from clapmpc.eval.bench_world_tick import tick_comparison
            from clapmpc.robot.model import RobotModel

            tick = tick_comparison(RobotModel.from_name(robot), seeds=tick_seeds,
                                   progress=lambda msg: status.update(f"ticks: {msg}"))  # fmt: skip
            result["tick"] = tick
            result["targets"]["fine tick perceived <= 1.5 x privileged (same oracle episodes)"] = tick["target"]
            result["command"] += f" --tick-seeds {tick_seeds}"

    def num(value: float | None, fmt: str) -> str:
        return "-" if value is None else format(value, fmt)

    table = Table(
        "family", "scenes", "update", "build", "refresh", "max", "× fuse", "fuse", "pieces", "samples", "≤ +1 vox",
        "worst", "runs", "pen.", "ended",
        title=f"clapmpc bench world ({robot}; {scenes} scenes per family, {configs} configurations, "
        f"{targets} REACH runs per scene)",
        box=box.SIMPLE_HEAD,
        padding=(0, 1, 0, 0),
        pad_edge=False,
    )  # fmt: skip
    for r in [*result["rows"], result["overall"]]:
        ended = ", ".join(f"{k} {v}" for k, v in r["statuses"].items()) or "-"
        table.add_row(
            r["family"] if r["family"] != "all" else "[bold]all[/bold]", str(r["scenes"]),
            num(r["update_ms_median"], ".1f"), num(r["build_ms_median"], ".1f"), num(r["refresh_ms_median"], ".1f"),
            num(r["refresh_ms_max"], ".1f"), num(r["refresh_ratio_to_fuse"], ".2f"), num(r["fuse_ms_median"], ".1f"),
            f"{num(r['pieces_median'], '.0f')}/{r['pieces_max']}", str(r["samples"]), f"{r['within_fraction']:.1%}",
            num(r["worst_excess_mm"], ".1f"), str(r["runs"]), num(r["max_penetration_mm"], ".2f"), ended,
        )  # fmt: skip
    console.print(table)
    console.print(
        "update, build, refresh (= update + first build; median, max), fuse: ms per planning tick, one torch thread; "
        "× fuse: median refresh / median fusion of the same cameras (same run)\n"
        "pieces: median/max perceived pieces; samples: (link, configuration) with a true distance "
        f"< {NEAR * 1e3:.0f} mm; ≤ +1 vox: share with perceived ≤ true + 1 voxel; worst: largest perceived − true "
        "\\[mm]\n"
        f"pen.: deepest true penetration \\[mm] (table left out) of REACH runs to object centres, the perceived "
        f"world alone, {TIMEOUT:g} s timeout; ended: how the runs ended",
        highlight=False,
    )
    if "tick" in result:
        _print_tick(result["tick"])
    console.print("targets (overall row):")
    _finish(result, json_path, lambda v: num(v, ".3g"))


def _print_tick(t: dict[str, Any]) -> None:
    """The fine tick in the same oracle episodes with the privileged and the perceived world."""
    us = t["fine_us_median"]
    console.print(
        f"fine tick in {t['episodes']} oracle episodes per world: privileged {us['privileged']} µs, perceived "
        f"{us['perceived']} µs (median of the episodes' medians; ratio {t['ratio']}); success "
        f"{t['success']['privileged']}/{t['episodes']} and {t['success']['perceived']}/{t['episodes']}; perceived "
        f"refresh {t['perceived_refresh_ms_mean']} ms per planning tick and intent in those episodes",
        highlight=False,
    )


@bench_app.command("reliability")
def bench_reliability(
    budget: Annotated[
        int, typer.Option("--budget", min=1, help="mutations, damaged files and targets per campaign")
    ] = 200,
    seed: Annotated[int, typer.Option("--seed", min=0)] = 0,
    campaigns: Annotated[str, typer.Option("--campaigns", help="comma-separated: fuzz, corruption, kills, soak")] = (
        "fuzz,corruption,kills,soak"
    ),
    robot: RobotOption = "panda",
    json_path: Annotated[Path | None, typer.Option("--json", help="also write the figures as JSON")] = None,
) -> None:
    """The fault-and-fuzz suite: spec fuzzing, file corruption, killed collections, a soak of every IK backend.

    Exits 1 when a target is missed.
    """
    from clapmpc.errors import UnknownNameError
    from clapmpc.eval.bench_reliability import _CAMPAIGNS, run_reliability

    chosen = split_list(campaigns)
    for name in chosen:
        if name not in _CAMPAIGNS:
            raise UnknownNameError("campaign", name, list(_CAMPAIGNS))
    with console.status("running") as status:
        result = run_reliability(budget, seed, chosen, robot, progress=lambda n: status.update(f"running {n}"))
    result["command"] = f"clapmpc bench reliability --budget {budget} --seed {seed} --campaigns {','.join(chosen)}"
    for name, figures in result["campaigns"].items():
        shown = {k: v for k, v in figures.items() if k not in ("backends", "commands")}
        console.print(f"[bold]{name}[/bold]: {shown}", highlight=False)
        for part, row in (figures.get("backends", {}) | figures.get("commands", {})).items():
            console.print(f"  {part}: {row}", highlight=False)
    _finish(result, json_path, str)


def _finish(result: dict[str, Any], json_path: Path | None, show: Any) -> None:
    """Print each target as met or missed, write the JSON, and exit 1 when one is missed."""
    for name, t in result["targets"].items():
        mark = "[green]met[/green]   " if t["met"] else "[red]missed[/red]"
        console.print(f"{mark}  {name}  (measured: {show(t['measured'])})")
    if json_path is not None:
        write_json(json_path, result)
    raise typer.Exit(0 if all(t["met"] for t in result["targets"].values()) else 1)


@bench_app.command("scaling")
def bench_scaling(
    backends: Annotated[str, typer.Option("--backend", help="comma-separated parallel backends")] = "process,ray",
    workers: Annotated[str, typer.Option("--workers", help="comma-separated worker counts")] = "1,2",
    episodes: Annotated[int, typer.Option("--episodes", min=1, help="oracle episodes per row")] = 16,
    robot: RobotOption = "panda",
    address: AddressOption = "",
    json_path: Annotated[Path | None, typer.Option("--json", help="also write the rows as JSON")] = None,
) -> None:
    """Episodes per second against the number of workers, per backend, on one fixed job list."""
    from clapmpc.eval.bench_scaling import rows_json, run_scaling

    names = split_list(backends)
    for name in names:
        parallel_backend(name, address if name == "ray" else "")
    try:
        counts = [int(w) for w in split_list(workers)]
    except ValueError:
        raise ClapmpcError(f"--workers {workers!r}: expected comma-separated whole numbers, such as 1,2") from None
    with console.status("measuring") as status:
        rows = run_scaling(names, counts, episodes, robot, progress=lambda msg: status.update(f"measuring {msg}"))
    title = f"clapmpc bench scaling ({robot}, oracle episodes; efficiency = rate(W) / (W · rate(1)))"
    table = Table("backend", "workers", "episodes", "episodes / s", "efficiency", "start-up s", "wall s", "successes",
                  title=title)  # fmt: skip
    for r in rows:
        table.add_row(r.backend, str(r.workers), str(r.episodes), f"{r.episodes_per_s:.3f}", f"{r.efficiency:.2f}",
                      f"{r.startup_s:.1f}", f"{r.wall_s:.1f}", str(r.successes))  # fmt: skip
    console.print(table)
    if json_path is not None:
        write_json(json_path, rows_json(rows))


@bench_app.command("tick")
def bench_tick(
    seeds: Annotated[int, typer.Option("--seeds", min=1, help="seeds per task")] = 2,
    robot: RobotOption = "panda",
    json_path: Annotated[Path | None, typer.Option("--json", help="also write the figures as JSON")] = None,
) -> None:
    """Where a control tick goes inside oracle episodes, and the fine tick against bench fine's."""
    from clapmpc.eval.bench_tick import TICK_TASKS, report_json, run_tick_bench

    with console.status("measuring") as status:
        report = run_tick_bench(seeds, robot, progress=lambda msg: status.update(f"measuring {msg}"))
    table = Table("part", "µs per tick", title=f"clapmpc bench tick ({robot}; {', '.join(TICK_TASKS)}; {seeds} seeds)")
    for part, us in report.loop_us_per_tick.items():
        table.add_row(part, f"{us:.1f}")
    table.add_row("[bold]the loop[/bold]", f"{report.tick_us:.1f}")
    console.print(table)
    bench = ", ".join(
        f"{k} {v:.1f} µs at {report.bench_pairs[k]} pairs (× {report.fine_ratio_to_bench[k]:.2f})"
        for k, v in report.bench_fine_us.items()
    )
    console.print(
        f"fine stage in episodes: median {report.fine_us_median:.1f} µs at {report.episode_pairs:.0f} pairs (median); "
        f"bench fine, same backend, same run: {bench}\n"
        f"real-time factor {report.realtime_factor:.2f} over {report.ticks} ticks; "
        f"{report.successes}/{report.episodes} episodes succeeded"
    )
    if json_path is not None:
        write_json(json_path, report_json(report))


@bench_app.command("refiners")
def bench_refiners_cmd(
    out: Annotated[Path, typer.Option("--out", help="bench folder (one evaluation per refiner inside); resumes")],
    checkpoint: CheckpointOption = "",
    refiner_checkpoint: RefinerCheckpointOption = "",
    planner: PlannerOption = "learned",
    tasks: Annotated[str, typer.Option("--tasks", help="comma-separated families (default: all)")] = "",
    levels: Annotated[str, typer.Option("--levels", help="comma-separated levels")] = "L1,L2,L3,L4",
    episodes: Annotated[int, typer.Option("--episodes", min=1, help="per task, level and seed")] = 5,
    seeds: Annotated[int, typer.Option("--seeds", min=1)] = 1,
    refiners: Annotated[str, typer.Option("--refiners", help="comma-separated refiners")] = ALL_REFINERS,
    robot: RobotOption = "panda",
    workers: WorkersOption = 2,
    backend: BackendOption = "process",
    address: AddressOption = "",
    world: WorldOption = None,
) -> None:
    """Every refiner (qp, residual, diffusion, diffusion_unfiltered) with one planner, on the same episodes."""
    from rich.progress import Progress

    from clapmpc.eval.bench_refiners import WORLD_TEXT, bench_refiners
    from clapmpc.eval.report_refiners import rich_table

    backend = parallel_backend(backend, address)
    with Progress(console=console) as bar:
        jobs: dict[str, Any] = {}

        def show(name: str, done: int, total: int) -> None:
            if name not in jobs:
                jobs[name] = bar.add_task(name, total=total)
            bar.update(jobs[name], completed=done, total=total)

        result = bench_refiners(checkpoint, refiner_checkpoint, split_list(tasks), split_list(levels), episodes,
                                seeds, out, workers, backend, planner, robot, show, split_list(refiners),
                                world)  # fmt: skip
    console.print(rich_table(result))
    console.print(
        f"world: {result['world']} (the fine stage's collision rows from {WORLD_TEXT[result['world']]})\n"
        f"wrote {out / 'refiners.json'}, {out / 'overlay.json'}, {out / 'refiners.md'}, {out / 'refiners.html'}; "
        f"episodes in {out}/<refiner>/episodes.jsonl",
        highlight=False,
    )
