"""``clapmpc bench tick``: where a control tick goes inside episodes, against ``bench fine`` in the same run.

Runs a fixed list of oracle episodes (no video) in this process and reports, per tick, the time of
each part of the episode loop (:data:`~clapmpc.eval.episode.LOOP_PARTS`), the fine stage's median
tick as the policy measures it, and the real-time factor; then the default backend's ``bench
fine`` rows (free space and contact) on the same machine, so the in-episode tick is stated as a
ratio to them. A third row, ``contact_matched``, is the contact scenario with as many collision
pairs as the episodes' median: boxes out of reach are added (their pairs are checked in turn by the
broad phase and dropped, as most of an episode's are), so the ratio to it compares the same
backend at the same pair count.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from clapmpc.eval.episode import LOOP_PARTS, run_episode
from clapmpc.eval.planners import planner_factory
from clapmpc.robot.model import RobotModel

TICK_TASKS = ("press_button", "pick_and_lift", "put_on", "put_in_bin", "open_drawer", "stack_three")


@dataclass(frozen=True)
class TickReport:
    """The figures of one ``bench tick`` run."""

    episodes: int
    successes: int
    ticks: int
    loop_us_per_tick: dict[str, float]  # mean over every tick of every episode [µs]
    tick_us: float  # the whole loop, per tick [µs]
    fine_us_median: float  # the fine stage's median tick, over the episodes' medians [µs]
    realtime_factor: float  # simulated / wall seconds, the loop alone
    bench_fine_us: dict[str, float]  # the default backend's bench fine median per scenario [µs]
    fine_ratio_to_bench: dict[str, float]  # fine_us_median / bench_fine_us per scenario
    episode_pairs: float  # the episodes' collision pairs at their start (median)
    bench_pairs: dict[str, int]  # the collision pairs of each bench fine row


def run_tick_bench(
    seeds: int = 2, robot: str = "panda", bench_ticks: int = 2000, progress: Callable[[str], None] | None = None
) -> TickReport:
    """Measure the fixed episodes (every task of :data:`TICK_TASKS`, its first level's first variation, seeds 0…)."""
    from clapmpc.eval.bench_fine_loop import _backend_row, far_obstacles, obstacles, start_configuration
    from clapmpc.sim.task_spec import find_family

    model = RobotModel.from_name(robot)
    oracle = planner_factory("oracle", "", model)
    first = find_family(TICK_TASKS[0])
    run_episode(first, model, first.variations_of(first.levels()[0])[0], 0, oracle)  # compiles the kernels first
    records = []
    for task in TICK_TASKS:
        family = find_family(task)
        for seed in range(seeds):
            if progress:
                progress(f"{task}, seed {seed}")
            records.append(run_episode(family, model, family.variations_of(family.levels()[0])[0], seed, oracle))
    ticks = sum(r.ticks for r in records)
    parts = {k: sum(r.loop_us_per_tick[k] * r.ticks for r in records) / ticks for k in LOOP_PARTS}
    loop_s = sum(parts.values()) * ticks / 1e6
    fine = float(np.median([r.fine_us_per_tick for r in records]))
    pairs = float(np.median([_episode_pairs(model, find_family(t), s) for t in TICK_TASKS for s in range(seeds)]))
    per_obstacle = _pairs(model, far_obstacles(1)) - _pairs(model, [])
    far = max(0, round((pairs - _pairs(model, obstacles("contact"))) / per_obstacle))  # boxes to match them
    bench: dict[str, float] = {}
    counts: dict[str, int] = {}
    for name, scenario, extra in (("free", "free", 0), ("contact", "contact", 0), ("contact_matched", "contact", far)):
        if progress:
            progress(f"bench fine: {name}")
        q0 = start_configuration(model, scenario)
        row = _backend_row(model, "pinocchio", "daqp", scenario, q0, bench_ticks, extra)
        bench[name], counts[name] = round(row.median_us, 2), int(row.watched_pairs or 0)
    return TickReport(
        episodes=len(records),
        successes=sum(r.success for r in records),
        ticks=ticks,
        loop_us_per_tick={k: round(v, 2) for k, v in parts.items()},
        tick_us=round(sum(parts.values()), 2),
        fine_us_median=round(fine, 2),
        realtime_factor=round(sum(r.sim_seconds for r in records) / loop_s, 3),
        bench_fine_us=bench,
        fine_ratio_to_bench={k: round(fine / v, 3) for k, v in bench.items()},
        episode_pairs=pairs,
        bench_pairs=counts,
    )


def _episode_pairs(model: RobotModel, family: Any, seed: int) -> int:
    """The collision pairs the fine stage watches at the start of a bench episode (the scene's obstacles)."""
    from clapmpc.sim.env import TaskEnv

    env = TaskEnv(family, model, family.variations_of(family.levels()[0])[0], seed)
    return _pairs(model, env.obstacles())


def _pairs(model: RobotModel, scene: list[Any]) -> int:
    """The collision pairs the fine stage watches among the obstacles of ``scene`` (every link against each,
    and the self pairs)."""
    from clapmpc.fine.collision import CollisionModel

    return CollisionModel(model, scene).n_pairs


def report_json(report: TickReport) -> dict[str, Any]:
    return asdict(report)
