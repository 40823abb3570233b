"""``clapmpc bench coarse``: the learned planner's coarse-call time for several checkpoints, in one run.

For each family's first-level scene (seeds ``0 .. scenes-1``) and each checkpoint in turn, the
planner is reset with the scene's instruction and ``plan(obs)`` is timed: the step planner writes
the whole plan, then the view models predict the first step's intent. The first pass over the
scenes meets each instruction for the first time (a pretrained encoder runs its transformer on
it); the later passes find its frozen outputs in the per-string cache. The checkpoints alternate
call by call, so a change in the machine's speed reaches them alike. The ratio of each checkpoint
to the first is the figure to compare (absolute times vary with the machine's load).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

TASKS = ("press_button", "put_in_bin", "put_on", "open_drawer", "two_in_bin")


def bench_coarse(
    checkpoints: Sequence[str], tasks: Sequence[str] = TASKS, scenes: int = 3, repeats: int = 3,
    robot: str = "panda", progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Coarse-call times of each checkpoint (see the module docstring).

    Returns:
        ``rows``: per checkpoint its encoder, the first pass's and the repeats' median [ms], the
        repeats' mean [ms], the calls timed and those the planner refused (``low_confidence``);
        ``ratios``: per checkpoint, its medians over the first checkpoint's; and the settings.
    """
    import torch

    from clapmpc.errors import LowConfidenceError, UsageError
    from clapmpc.policy.learned import LearnedPlanner
    from clapmpc.robot.model import RobotModel
    from clapmpc.sim.env import TaskEnv
    from clapmpc.sim.task_spec import find_family

    if not checkpoints:
        raise UsageError("bench coarse: name at least one checkpoint folder")
    torch.set_num_threads(1)
    model = RobotModel.from_name(robot)
    planners = {c: LearnedPlanner.load(c, model) for c in checkpoints}
    observed = []
    for task in tasks:
        family = find_family(task)
        first = family.variations_of(family.levels()[0])[0]  # a variation index
        for seed in range(scenes):
            env = TaskEnv(family, model, first, seed)
            observed.append((env.task.instruction, env.observe(cameras=True)))
    times: dict[str, list[list[float]]] = {c: [[] for _ in range(repeats)] for c in checkpoints}
    refused = dict.fromkeys(checkpoints, 0)
    total, done = repeats * len(observed) * len(planners), 0
    for r in range(repeats):
        for instruction, obs in observed:
            for c, planner in planners.items():
                planner.reset(instruction)
                t0 = time.perf_counter()
                try:
                    planner.plan(obs)
                except LowConfidenceError:
                    refused[c] += 1
                times[c][r].append(1e3 * (time.perf_counter() - t0))
                done += 1
                if progress is not None:
                    progress(done, total)
    rows = {c: _row(planners[c].text_encoder, times[c], refused[c]) for c in checkpoints}
    base = rows[checkpoints[0]]
    ratios = {c: {k: round(r[k] / base[k], 3) for k in ("first_pass_median_ms", "repeat_median_ms") if r[k] and base[k]}
              for c, r in rows.items()}  # fmt: skip
    return {"rows": rows, "ratios": ratios, "reference": checkpoints[0], "tasks": list(tasks), "scenes": scenes,
            "repeats": repeats, "robot": robot}  # fmt: skip


def _row(encoder: str, passes: list[list[float]], refused: int) -> dict[str, Any]:
    later = [t for p in passes[1:] for t in p]
    return {
        "encoder": encoder,
        "first_pass_median_ms": round(statistics.median(passes[0]), 2),
        "repeat_median_ms": round(statistics.median(later), 2) if later else 0.0,
        "repeat_mean_ms": round(statistics.mean(later), 2) if later else 0.0,
        "calls": sum(len(p) for p in passes),
        "low_confidence": refused,
    }
