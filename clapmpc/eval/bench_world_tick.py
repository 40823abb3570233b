"""The fine stage's tick inside episodes with the perceived world against the privileged one.

The same oracle episodes (every family given, variation 0, seeds 0…N−1) run twice back to back in
this process: the fine stage given the simulator's scene (``privileged``), then the world built
from the cameras (``perceived``; contacts allowed by geometry). Each episode's median fine-stage
tick [µs] is kept; the ratio of the medians over the episodes is the figure (target ≤
:data:`TICK_RATIO_TARGET`), with the episodes' success in both worlds as context.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from clapmpc.eval.episode import run_episode
from clapmpc.robot.model import RobotModel

TICK_RATIO_TARGET = 1.5  # perceived / privileged median fine tick in episodes
TICK_FAMILIES = ("press_button", "put_in_bin", "put_on", "open_drawer")
WORLDS_COMPARED = ("privileged", "perceived")


def tick_comparison(
    robot: RobotModel,
    families: Sequence[str] = TICK_FAMILIES,
    seeds: int = 1,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Median fine tick [µs] and success per world over the same oracle episodes, and their ratio."""
    from clapmpc.sim.oracle import OraclePlanner
    from clapmpc.sim.task_spec import find_family

    ticks: dict[str, list[float]] = {w: [] for w in WORLDS_COMPARED}
    wins: dict[str, int] = dict.fromkeys(WORLDS_COMPARED, 0)
    refresh: list[float] = []
    for name in families:
        family = find_family(name)
        for seed in range(seeds):
            for world in WORLDS_COMPARED:
                if progress is not None:
                    progress(f"{name} seed {seed}, {world} world")
                rec = run_episode(family, robot, 0, seed, OraclePlanner, world=world)
                ticks[world].append(rec.fine_us_per_tick)
                wins[world] += int(rec.success)
                if world == "perceived":
                    refresh.append(rec.world_ms_per_update)
    median = {w: float(np.median(v)) if v else None for w, v in ticks.items()}
    ratio = None
    if median["privileged"] and median["perceived"] is not None:
        ratio = round(median["perceived"] / median["privileged"], 3)
    return {
        "episodes": len(ticks["perceived"]),
        "fine_us_median": {w: None if m is None else round(m, 1) for w, m in median.items()},
        "success": wins,
        "perceived_refresh_ms_mean": round(float(np.mean(refresh)), 2) if refresh else None,
        "ratio": ratio,
        "target": {
            "met": ratio is not None and ratio <= TICK_RATIO_TARGET,
            "measured": ratio,
            "bound": TICK_RATIO_TARGET,
        },
    }
