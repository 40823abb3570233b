"""``clapmpc eval``: a planner + the fine stage on many tasks, levels and seeds, on the parallel seam.

Every episode is a job ``(task, level, seed, index)``: variation ``index mod V`` of the level,
simulation seed ``1000·(seed + 1) + index``. Demonstrations use seeds from 0 up (``clapmpc
collect``: episode i has seed i div V), so evaluation scenes are never training scenes. Records
stream into ``RUN_DIR/episodes.jsonl`` as jobs finish, so an interrupted run resumes where it
stopped; ``RUN_DIR/summary.json`` aggregates them. Success per level is the mean over seeds of each
seed's success rate (``success_std``: their standard deviation), so two configurations compare on
the very same episodes.
"""

from __future__ import annotations

import json
import os
from collections import defaultdict
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from clapmpc.errors import ClapmpcError, UnknownNameError
from clapmpc.eval.parallel import check_backend, run_jobs
from clapmpc.eval.planners import check_planner, check_world, init_worker, worker, world_for
from clapmpc.policy.refiners import check_refiner

EPISODES_FILE = "episodes.jsonl"
SUMMARY_FILE = "summary.json"
LEVELS = ("L1", "L2", "L3", "L4")
UNCOMPARED = ("workers", "videos", "backend")  # settings a run may resume with other values of
SEED_STRIDE = 1000


@dataclass(frozen=True)
class EvalConfig:
    """What to evaluate. ``tasks`` empty: every family; levels a family lacks are skipped."""

    tasks: tuple[str, ...] = ()
    levels: tuple[str, ...] = LEVELS
    planner: str = "oracle"
    checkpoint: str = ""
    refiner: str = "qp"
    refiner_checkpoint: str = ""
    world: str | None = None  # what the fine stage avoids (clapmpc.eval.planners.WORLDS); None: the planner's default
    robot: str = "panda"
    episodes: int = 5  # per (task, level, seed)
    seeds: int = 1
    workers: int = 2
    videos: int = 1  # episodes filmed per level (the first of seed 0)
    backend: str = "process"  # the parallel seam's backend (see clapmpc.eval.parallel)

    def __post_init__(self) -> None:
        check_planner(self.planner, self.checkpoint)
        check_backend(self.backend)
        check_refiner(self.refiner, self.refiner_checkpoint)
        check_world(self.world)
        for level in self.levels:
            if level not in LEVELS:
                raise UnknownNameError("level", level, list(LEVELS))
        if self.episodes < 1 or self.seeds < 1 or self.workers < 1:
            raise ClapmpcError("episodes, seeds and workers must each be at least 1")


@dataclass(frozen=True)
class Job:
    task: str
    level: str
    seed: int
    index: int
    variation: int
    video: str | None = None

    @property
    def key(self) -> tuple[str, str, int, int]:
        return (self.task, self.level, self.seed, self.index)


def plan_jobs(config: EvalConfig, out: Path) -> list[Job]:
    """Every episode of the evaluation, in a fixed order."""
    from clapmpc.sim.task_spec import available_families, find_family

    tasks = list(config.tasks) or sorted(available_families())
    jobs: list[Job] = []
    filmed: dict[str, int] = defaultdict(int)
    for task in tasks:
        family = find_family(task)  # an unknown task raises, listing the available ones
        for level in config.levels:
            if level not in family.levels():
                continue
            variations = family.variations_of(level)
            for seed in range(config.seeds):
                for i in range(config.episodes):
                    video = None
                    if seed == 0 and i == 0 and filmed[level] < config.videos:
                        filmed[level] += 1
                        video = str(out / "videos" / f"{task}_{level}.mp4")
                    jobs.append(Job(task, level, seed, i, variations[i % len(variations)], video))
    if not jobs:
        raise ClapmpcError(f"no episodes to run: none of the tasks {tasks} has the levels {list(config.levels)}")
    return jobs


# -- worker side ----------------------------------------------------------------------------
_config: list[EvalConfig] = []  # this worker's evaluation settings


def _init_worker(config: EvalConfig) -> None:
    init_worker(config.robot, config.planner, config.checkpoint, config.refiner, config.refiner_checkpoint,
                config.world)  # fmt: skip
    _config[:] = [config]


def _run_job(job: Job) -> dict[str, Any]:
    from clapmpc.sim.task_spec import find_family

    if job.video:
        Path(job.video).parent.mkdir(parents=True, exist_ok=True)
    seed = SEED_STRIDE * (job.seed + 1) + job.index
    family = find_family(job.task)
    out = worker().episode(family, job.variation, seed, video=job.video).to_json()
    out.update(level=job.level, eval_seed=job.seed, index=job.index)
    return out


# -- driver -----------------------------------------------------------------------------------
def read_records(out: Path) -> list[dict[str, Any]]:
    """The episodes already in ``RUN_DIR/episodes.jsonl`` (a torn last line is dropped)."""
    path = out / EPISODES_FILE
    if not path.is_file():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # the line a killed run was writing
    return records


def run_eval(
    config: EvalConfig, out: Path, progress: Callable[[int, int, dict[str, Any]], None] | None = None
) -> dict[str, Any]:
    """Run (or resume) an evaluation into ``out``; returns the summary (also written as JSON)."""
    jobs = plan_jobs(config, out)  # an unknown task fails here, before anything is written
    out.mkdir(parents=True, exist_ok=True)
    _check_same_config(config, out)
    done = {(r["task"], r["level"], r["eval_seed"], r["index"]) for r in read_records(out)}
    todo = [j for j in jobs if j.key not in done]
    _rewrite_clean(out)
    with (out / EPISODES_FILE).open("a") as sink:
        results = run_jobs(_run_job, todo, _init_worker, (config,), config.workers, config.backend)
        for k, (_, record) in enumerate(results):
            _emit(sink, record, progress, len(jobs) - len(todo) + k + 1, len(jobs))
    records = [
        r for r in read_records(out) if (r["task"], r["level"], r["eval_seed"], r["index"]) in {j.key for j in jobs}
    ]
    summary = summarize(records, config)
    write_json_atomic(out / SUMMARY_FILE, summary)
    return summary


def write_json_atomic(path: Path, payload: Any) -> None:
    """``payload`` as JSON at ``path``, through a temporary file renamed over it."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2))
    tmp.replace(path)


def _emit(sink: Any, record: dict[str, Any], progress: Callable[..., None] | None, k: int, n: int) -> None:
    sink.write(json.dumps(record) + "\n")
    sink.flush()
    os.fsync(sink.fileno())
    if progress:
        progress(k, n, record)


def _rewrite_clean(out: Path) -> None:
    """Drop a torn last line before appending, so the file stays one JSON object per line."""
    path = out / EPISODES_FILE
    if path.is_file():
        records = read_records(out)
        tmp = path.with_suffix(".tmp")
        tmp.write_text("".join(json.dumps(r) + "\n" for r in records))
        tmp.replace(path)


def _check_same_config(config: EvalConfig, out: Path) -> None:
    """A run folder holds one configuration: resuming with another would mix their episodes."""
    path = out / "config.json"
    mine = asdict(config)
    compared = {k: v for k, v in mine.items() if k not in UNCOMPARED}
    if path.is_file():
        theirs = {k: v for k, v in json.loads(path.read_text()).items() if k not in UNCOMPARED}
        theirs = {k: list(v) if isinstance(v, list | tuple) else v for k, v in theirs.items()}
        ours = {k: list(v) if isinstance(v, list | tuple) else v for k, v in compared.items()}
        if theirs != ours:
            diff = sorted(k for k in ours if ours.get(k) != theirs.get(k))
            raise ClapmpcError(f"{out} holds an evaluation with other settings ({', '.join(diff)}); use another --out")
    path.write_text(json.dumps(mine, indent=2))


def _rate(records: list[dict[str, Any]]) -> dict[str, Any]:
    by_seed: dict[int, list[bool]] = defaultdict(list)
    for r in records:
        by_seed[int(r["eval_seed"])].append(bool(r["success"]))
    rates = [float(np.mean(v)) for _, v in sorted(by_seed.items())]
    failures: dict[str, int] = defaultdict(int)
    for r in records:
        if not r["success"]:
            failures[str(r["failure"])] += 1
    return {
        "success_mean": round(float(np.mean(rates)), 4),
        "success_std": round(float(np.std(rates)), 4),
        "episodes": len(records),
        "failures": dict(failures),
    }


def _contacts(records: list[dict[str, Any]]) -> dict[str, Any]:
    """The unintended contacts (see :mod:`clapmpc.eval.motion`): per episode on average, in all, the worst."""
    counts = [int(r.get("unintended_contacts", 0)) for r in records]
    return {
        "unintended_contacts_mean": round(float(np.mean(counts)), 3) if counts else 0.0,
        "unintended_contacts_total": sum(counts),
        "deepest_penetration_mm_max": max((float(r.get("deepest_penetration_mm", 0.0)) for r in records), default=0.0),
        "largest_contact_force_n_max": max(
            (float(r.get("largest_contact_force_n", 0.0)) for r in records), default=0.0
        ),
    }


def summarize(records: list[dict[str, Any]], config: EvalConfig) -> dict[str, Any]:
    """Success and unintended contacts per level, success per task and level, latencies, the real-time factor."""
    levels = {}
    for lv in LEVELS:
        subset = [r for r in records if r["level"] == lv]
        if subset:
            levels[lv] = {**_rate(subset), **_contacts(subset)}
    tasks: dict[str, dict[str, Any]] = defaultdict(dict)
    for task in sorted({r["task"] for r in records}):
        for lv in LEVELS:
            subset = [r for r in records if r["task"] == task and r["level"] == lv]
            if subset:
                tasks[task][lv] = _rate(subset)
    calls = sum(int(r["coarse_calls"]) for r in records)
    coarse_ms = sum(float(r["coarse_ms_per_call"]) * int(r["coarse_calls"]) for r in records) / max(calls, 1)
    fine = [float(r["fine_us_per_tick"]) for r in records if r["ticks"]]
    refiner_calls = sum(int(r.get("refiner_calls", 0)) for r in records)
    refiner_ms = sum(float(r.get("refiner_ms_per_call", 0.0)) * int(r.get("refiner_calls", 0)) for r in records)
    wall = sum(float(r["wall_seconds"]) for r in records)
    updates = sum(int(r.get("world_updates", 0)) for r in records)
    world_ms = sum(float(r.get("world_ms_per_update", 0.0)) * int(r.get("world_updates", 0)) for r in records)
    worlds = sorted({str(r.get("world", "privileged")) for r in records})
    return {
        "config": asdict(config),
        "world": ",".join(worlds) or world_for(check_planner(config.planner, config.checkpoint), config.world),
        "levels": levels,
        "tasks": dict(tasks),
        "latency": {
            "coarse_ms_per_call": round(coarse_ms, 3),
            "fine_us_per_tick": round(float(np.median(fine)), 2) if fine else 0.0,
            "refiner": config.refiner,
            "refiner_ms_per_call": round(refiner_ms / max(refiner_calls, 1), 3),
            "refiner_calls": refiner_calls,
            "world_ms_per_update": round(world_ms / max(updates, 1), 3),
            "world_updates": updates,
            "resyncs": sum(int(r.get("resyncs", 0)) for r in records),
        },
        "realtime_factor": round(sum(float(r["sim_seconds"]) for r in records) / wall, 3) if wall else 0.0,
        "episodes": len(records),
        "videos": sorted(r["video"] for r in records if r.get("video")),
    }
