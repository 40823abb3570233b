"""The main job (``clapmpc demo``, ``make demo``): everything the project can do, end to end."""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from clapmpc.eval.robot_demo import run_motion, run_pick_and_place, waypoints_around_home
from clapmpc.robot.check import results_json, run_checks
from clapmpc.robot.model import RobotModel


def _oracle_tasks(out: Path, robots: list[str], video: bool, console: Console) -> dict[str, Any]:
    """One oracle episode of every task family, per robot (a video of the first family)."""
    from clapmpc.sim.episode import run_episode
    from clapmpc.sim.task_spec import available_families, find_family

    table = Table("task", "level", *robots, title="oracle + fine stage, one episode per family and robot")
    results: dict[str, Any] = {}
    models = {name: RobotModel.from_name(name) for name in robots}
    for k, task in enumerate(sorted(available_families())):
        family = find_family(task)
        level = family.levels()[0]
        cells = []
        for name, model in models.items():
            clip = out / f"{name}_{task}.mp4" if video and k == 0 else None
            res = run_episode(family, model, family.variations_of(level)[0], 0, video=clip)
            results.setdefault(task, {})[name] = res.record()
            cells.append("success" if res.success else f"[red]{res.failure}[/red]")
        table.add_row(task, level, *cells)
    console.print(table)
    return results


def run_demo(out: Path, robots: list[str], video: bool = True, console: Console | None = None) -> dict[str, Any]:
    """For each robot: the checks, a joint-space tour, and a fine-stage pick-and-place over a wall.

    Writes ``summary.json`` (and one video per robot and motion) in ``out``.
    """
    console = console or Console()
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {"robots": {}, "passed": True}
    table = Table(
        "robot",
        "checks",
        "tour: max tracking [rad]",
        "pick-place",
        "cube error [mm]",
        "closest to wall [mm]",
        "videos",
        title="clapmpc demo",
    )
    for name in robots:
        t0 = time.perf_counter()
        robot = RobotModel.from_name(name)
        results = run_checks(robot)
        motion = run_motion(robot, waypoints_around_home(robot, 3), out / f"{name}_tour.mp4" if video else None)
        pick = run_pick_and_place(robot, out / f"{name}_pick_place.mp4" if video else None)
        passed = all(r.passed for r in results) and motion.within_limits and pick.success
        summary["robots"][name] = {
            "checks": results_json(robot, results),
            "tour": asdict(motion),
            "pick_and_place": asdict(pick),
            "wall_seconds": time.perf_counter() - t0,
        }
        summary["passed"] &= passed
        n_ok = sum(r.passed for r in results)
        videos = ", ".join(v for v in (motion.video, pick.video) if v) or "-"
        table.add_row(
            name,
            f"{n_ok}/{len(results)}",
            f"{motion.max_tracking_error:.4f}",
            "success" if pick.success else f"failed ({', '.join(pick.statuses)})",
            f"{pick.cube_error * 1e3:.1f}",
            f"{pick.min_wall_distance * 1e3:.1f}",
            videos,
        )
    console.print(table)
    summary["tasks"] = _oracle_tasks(out, robots, video, console)
    path = out / "summary.json"
    path.write_text(json.dumps(summary, indent=2))
    console.print(f"summary: {path}")
    return summary
