"""The main job (``clapmpc demo``, ``make demo``): everything the project can do, end to end."""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from clapmpc.eval.robot_demo import run_motion, waypoints_around_home
from clapmpc.robot.check import results_json, run_checks
from clapmpc.robot.model import RobotModel


def run_demo(out: Path, robots: list[str], video: bool = True, console: Console | None = None) -> dict[str, Any]:
    """Check each robot and drive it through a jerk-limited motion; write ``summary.json``."""
    console = console or Console()
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {"robots": {}, "passed": True}
    table = Table(
        "robot", "checks", "motion [s]", "max tracking [rad]", "final error [rad]", "video", title="clapmpc demo"
    )
    for name in robots:
        t0 = time.perf_counter()
        robot = RobotModel.from_name(name)
        results = run_checks(robot)
        motion = run_motion(robot, waypoints_around_home(robot, 3), out / f"{name}.mp4" if video else None)
        passed = all(r.passed for r in results) and motion.within_limits
        summary["robots"][name] = {
            "checks": results_json(robot, results),
            "motion": asdict(motion),
            "wall_seconds": time.perf_counter() - t0,
        }
        summary["passed"] &= passed
        n_ok = sum(r.passed for r in results)
        table.add_row(
            name,
            f"{n_ok}/{len(results)}",
            f"{motion.sim_seconds:.2f}",
            f"{motion.max_tracking_error:.4f}",
            f"{motion.final_error:.5f}",
            motion.video or "-",
        )
    console.print(table)
    path = out / "summary.json"
    path.write_text(json.dumps(summary, indent=2))
    console.print(f"summary: {path}")
    return summary
