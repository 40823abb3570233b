"""``clapmpc bench oracle``: oracle + fine stage success per task family and level.

Every variation of every level runs with seeds ``0 … seeds−1`` in worker processes; the table
and the JSON give the success rate per (task, level) and the failures seen.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from clapmpc.errors import ClapmpcError
from clapmpc.robot.model import RobotModel
from clapmpc.sim.episode import run_episode
from clapmpc.sim.task_spec import available_families, find_family

_robots: dict[str, RobotModel] = {}


def _episode(robot: str, task: str, variation: int, seed: int) -> dict[str, Any]:
    """One episode's record; an exception inside it (a solver failing, say) is a failed episode, not a dead bench."""
    if robot not in _robots:
        _robots[robot] = RobotModel.from_name(robot)
    family = find_family(task)
    try:
        return run_episode(family, _robots[robot], variation, seed).record()
    except ClapmpcError:
        raise  # a bad spec or robot: every episode would fail the same way
    except Exception as exc:  # reported in the table, with its type
        return {
            "task": task,
            "variation": variation,
            "level": family.variations[variation].level,
            "seed": seed,
            "success": False,
            "sim_seconds": 0.0,
            "wall_seconds": 0.0,
            "instruction": "",
            "failure": f"error: {type(exc).__name__}",
            "steps": [],
        }


def run_oracle_bench(
    robot: str,
    seeds: int,
    tasks: list[str] | None = None,
    workers: int = 2,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Success rates of the oracle on every (task, level); the episodes are in ``records``."""
    names = tasks or sorted(available_families())
    jobs = []
    for task in names:
        family = find_family(task)
        for level in family.levels():
            for variation in family.variations_of(level):
                jobs += [(robot, task, variation, seed) for seed in range(seeds)]
    records: list[dict[str, Any]] = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(_episode, *job) for job in jobs]
        for k, future in enumerate(as_completed(futures)):
            records.append(future.result())
            if progress:
                progress(k + 1, len(jobs))
    table: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for r in records:
        table[(str(r["task"]), str(r["level"]))].append(r)
    rows = []
    for (task, level), eps in sorted(table.items()):
        failures: dict[str, int] = defaultdict(int)
        for e in eps:
            if not e["success"]:
                failures[str(e["failure"])] += 1
        rows.append(
            {
                "task": task,
                "level": level,
                "episodes": len(eps),
                "success_rate": sum(bool(e["success"]) for e in eps) / len(eps),
                "failures": dict(failures),
                "sim_seconds_mean": sum(float(e["sim_seconds"]) for e in eps) / len(eps),
            }
        )
    return {"robot": robot, "seeds": seeds, "rows": rows, "records": records}
