"""``clapmpc eval``: a planner + the fine stage on many tasks, levels and seeds, in worker processes.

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
import multiprocessing
import os
from collections import defaultdict
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from clapmpc.errors import ClapmpcError, UnknownNameError

EPISODES_FILE = "episodes.jsonl"
SUMMARY_FILE = "summary.json"
LEVELS = ("L1", "L2", "L3", "L4")
PLANNERS = ("oracle", "learned", "tokens")
REFINERS = ("qp",)
SEED_STRIDE = 1000


@dataclass(frozen=True)
class EvalConfig:
    """What to evaluate. ``tasks`` empty: every family; levels a family lacks are skipped."""

    tasks: tuple[str, ...] = ()
    levels: tuple[str, ...] = LEVELS
    planner: str = "oracle"
    checkpoint: str = ""
    refiner: str = "qp"
    robot: str = "panda"
    episodes: int = 5  # per (task, level, seed)
    seeds: int = 1
    workers: int = 2
    videos: int = 1  # episodes filmed per level (the first of seed 0)

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise UnknownNameError("planner", self.planner, list(PLANNERS))
        if self.refiner not in REFINERS:
            raise UnknownNameError("refiner", self.refiner, list(REFINERS))
        for level in self.levels:
            if level not in LEVELS:
                raise UnknownNameError("level", level, list(LEVELS))
        if self.planner != "oracle" and not self.checkpoint:
            raise ClapmpcError(f"--planner {self.planner} needs --checkpoint DIR (written by `clapmpc train coarse`)")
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
_worker: dict[str, Any] = {}


def _init_worker(config: EvalConfig) -> None:
    import torch

    from clapmpc.eval.planners import planner_factory
    from clapmpc.robot.model import RobotModel

    torch.set_num_threads(1)  # one episode per process: threads would only fight each other
    robot = RobotModel.from_name(config.robot)
    _worker.update(config=config, robot=robot, factory=planner_factory(config.planner, config.checkpoint, robot))


def _run_job(job: Job) -> dict[str, Any]:
    from clapmpc.eval.rollout import EpisodeRecord, run_policy_episode
    from clapmpc.sim.task_spec import find_family

    config: EvalConfig = _worker["config"]
    if job.video:
        Path(job.video).parent.mkdir(parents=True, exist_ok=True)
    seed = SEED_STRIDE * (job.seed + 1) + job.index
    family = find_family(job.task)
    try:
        rec = run_policy_episode(family, _worker["robot"], job.variation, seed, _worker["factory"], video=job.video)
    except Exception as exc:  # a planner or solver error ends this episode, not the evaluation
        message = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
        rec = EpisodeRecord(job.task, job.variation, job.level, seed, config.robot, config.planner, "",
                            failure="error", error=message)  # fmt: skip
    out = rec.to_json()
    out.update(level=job.level, eval_seed=job.seed, index=job.index, refiner=config.refiner)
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
    out.mkdir(parents=True, exist_ok=True)
    _check_same_config(config, out)
    jobs = plan_jobs(config, out)
    done = {(r["task"], r["level"], r["eval_seed"], r["index"]) for r in read_records(out)}
    todo = [j for j in jobs if j.key not in done]
    _rewrite_clean(out)
    with (out / EPISODES_FILE).open("a") as sink:
        if config.workers == 1 or len(todo) <= 1:
            _init_worker(config)
            for k, job in enumerate(todo):
                _emit(sink, _run_job(job), progress, len(jobs) - len(todo) + k + 1, len(jobs))
        elif todo:
            # spawned, not forked: a fork of a process that has rendered (EGL) crashes in the GL driver
            spawn = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(config.workers, spawn, initializer=_init_worker, initargs=(config,)) as pool:
                futures = [pool.submit(_run_job, job) for job in todo]
                for k, future in enumerate(as_completed(futures)):
                    _emit(sink, future.result(), progress, len(jobs) - len(todo) + k + 1, len(jobs))
    records = [
        r for r in read_records(out) if (r["task"], r["level"], r["eval_seed"], r["index"]) in {j.key for j in jobs}
    ]
    summary = summarize(records, config)
    tmp = out / (SUMMARY_FILE + ".tmp")
    tmp.write_text(json.dumps(summary, indent=2))
    tmp.replace(out / SUMMARY_FILE)
    return summary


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
    compared = {k: v for k, v in mine.items() if k not in ("workers", "videos")}
    if path.is_file():
        theirs = {k: v for k, v in json.loads(path.read_text()).items() if k not in ("workers", "videos")}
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


def summarize(records: list[dict[str, Any]], config: EvalConfig) -> dict[str, Any]:
    """Success per level and per task and level, latencies, and the real-time factor."""
    levels = {
        lv: _rate([r for r in records if r["level"] == lv]) for lv in LEVELS if any(r["level"] == lv for r in records)
    }
    tasks: dict[str, dict[str, Any]] = defaultdict(dict)
    for task in sorted({r["task"] for r in records}):
        for lv in LEVELS:
            subset = [r for r in records if r["task"] == task and r["level"] == lv]
            if subset:
                tasks[task][lv] = _rate(subset)
    calls = sum(int(r["coarse_calls"]) for r in records)
    coarse_ms = sum(float(r["coarse_ms_per_call"]) * int(r["coarse_calls"]) for r in records) / max(calls, 1)
    fine = [float(r["fine_us_per_tick"]) for r in records if r["ticks"]]
    wall = sum(float(r["wall_seconds"]) for r in records)
    return {
        "config": asdict(config),
        "levels": levels,
        "tasks": dict(tasks),
        "latency": {
            "coarse_ms_per_call": round(coarse_ms, 3),
            "fine_us_per_tick": round(float(np.median(fine)), 2) if fine else 0.0,
        },
        "realtime_factor": round(sum(float(r["sim_seconds"]) for r in records) / wall, 3) if wall else 0.0,
        "episodes": len(records),
        "videos": sorted(r["video"] for r in records if r.get("video")),
    }
