"""``clapmpc bench oracle``: oracle + fine stage success per task family and level.

Every variation of every level runs with seeds ``0 … seeds−1`` through the one episode loop, on
the parallel seam; the table and the JSON give the success rate per (task, level) and the
failures seen (an error inside an episode is a failed episode, named ``error: <type>``).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from clapmpc.eval.parallel import run_jobs
from clapmpc.eval.planners import init_worker, worker
from clapmpc.sim.task_spec import available_families, find_family

BENCH_PLANNER = "oracle"


@dataclass(frozen=True)
class OracleJob:
    task: str
    variation: int
    seed: int


def oracle_episode(job: OracleJob) -> dict[str, Any]:
    """One oracle episode of the bench, as its JSON record (run in a worker that ran ``init_worker``)."""
    rec = worker().episode(find_family(job.task), job.variation, job.seed)
    out = rec.to_json()
    if rec.error:  # the table names the error's type
        out["failure"] = f"error: {rec.error.split(':', 1)[0]}"
    return out


def run_oracle_bench(
    robot: str,
    seeds: int,
    tasks: list[str] | None = None,
    workers: int = 2,
    progress: Callable[[int, int], None] | None = None,
    backend: str = "process",
) -> dict[str, Any]:
    """Success rates of the oracle on every (task, level); the episodes are in ``records``."""
    names = tasks or sorted(available_families())
    jobs = []
    for task in names:
        family = find_family(task)
        for level in family.levels():
            for variation in family.variations_of(level):
                jobs += [OracleJob(task, variation, seed) for seed in range(seeds)]
    records: list[dict[str, Any]] = []
    for _, record in run_jobs(oracle_episode, jobs, init_worker, (robot, BENCH_PLANNER), workers, backend):
        records.append(record)
        if progress:
            progress(len(records), len(jobs))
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
