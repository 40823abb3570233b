"""``clapmpc bench scaling``: episodes per second against the number of workers, per parallel backend.

Every row runs the same fixed list of oracle episodes (the first variations of a few families,
seeds 0…) on the parallel seam. Throughput is measured over the episodes themselves: from the
first episode's start to the last one's end, as the workers clock them, so the one-off start of
the workers (spawning, importing, loading the robot; a Ray cluster's start) is left out and
reported on its own as ``startup_s``. Efficiency is the throughput at W workers over W times the
throughput at 1 worker of the same backend, measured in the same run.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

from clapmpc.errors import ClapmpcError
from clapmpc.eval.bench_oracle import OracleJob, oracle_episode
from clapmpc.eval.parallel import check_backend, run_jobs
from clapmpc.eval.planners import init_worker

SCALING_TASKS = ("press_button", "pick_and_lift", "put_on", "put_in_bin")


@dataclass(frozen=True)
class ScalingRow:
    """One (backend, workers) measurement."""

    backend: str
    workers: int
    episodes: int
    episodes_per_s: float
    efficiency: float
    startup_s: float  # from the call to the first episode's start [s]
    wall_s: float  # the whole call, start-up included [s]
    successes: int


def _timed(job: OracleJob) -> tuple[float, float, bool]:
    """One oracle episode, with the worker's clock at its start and end (``time.time``, one machine)."""
    t0 = time.time()
    record = oracle_episode(job)
    return t0, time.time(), bool(record["success"])


def scaling_jobs(episodes: int) -> list[OracleJob]:
    """The fixed job list: the families' first L1 variations, round robin, seeds 0, 1, …"""
    from clapmpc.sim.task_spec import find_family

    firsts = [(t, find_family(t).variations_of("L1")[0]) for t in SCALING_TASKS]
    return [
        OracleJob(firsts[k % len(firsts)][0], firsts[k % len(firsts)][1], k // len(firsts)) for k in range(episodes)
    ]


def run_scaling(
    backends: Sequence[str],
    workers: Sequence[int],
    episodes: int = 16,
    robot: str = "panda",
    progress: Callable[[str], None] | None = None,
) -> list[ScalingRow]:
    """Measure every (backend, workers) pair on the same job list; rows in that order."""
    for backend in backends:
        check_backend(backend)
    if not workers or min(workers) < 1 or episodes < 1:
        raise ClapmpcError(f"workers must each be at least 1 and episodes at least 1, got {list(workers)}, {episodes}")
    jobs = scaling_jobs(episodes)
    rows: list[ScalingRow] = []
    for backend in backends:
        single: float | None = None
        for w in sorted(set(workers)):
            if progress:
                progress(f"{backend}, {w} worker(s)")
            t0 = time.time()
            # one worker would run in this process: force the backend, so every row pays the same costs
            clocks = [out for _, out in run_jobs(_timed, jobs, init_worker, (robot, "oracle"), w, backend,
                                                 inline=False)]  # fmt: skip
            wall = time.time() - t0
            begin, end = min(c[0] for c in clocks), max(c[1] for c in clocks)
            rate = len(jobs) / (end - begin)
            single = rate if w == 1 else single
            efficiency = rate / (w * single) if single else float("nan")
            rows.append(ScalingRow(backend, w, len(jobs), round(rate, 4), round(efficiency, 3), round(begin - t0, 2),
                                   round(wall, 2), sum(c[2] for c in clocks)))  # fmt: skip
    return rows


def rows_json(rows: Sequence[ScalingRow]) -> dict[str, Any]:
    """The JSON of ``clapmpc bench scaling --json``: the machine and one object per row."""
    import os
    import platform

    machine = {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
               "python": platform.python_version()}  # fmt: skip
    return {"machine": machine, "rows": [asdict(r) for r in rows]}
