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
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from clapmpc.errors import ClapmpcError, UnknownNameError
from clapmpc.eval.parallel import check_backend, run_jobs
from clapmpc.eval.planners import check_planner, check_world, init_worker, policy_config, worker, world_for
from clapmpc.policy.refiners import check_refiner

EPISODES_FILE = "episodes.jsonl"
SUMMARY_FILE = "summary.json"
CONFIG_FILE = "config.json"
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
    phrasing: str = "train"  # the instructions: the task files' (train) or the held-out ones (clapmpc.sim.phrasing)
    robot: str = "panda"
    episodes: int = 5  # per (task, level, seed)
    seeds: int = 1
    workers: int = 2
    videos: int = 1  # episodes filmed per level (the first of seed 0)
    backend: str = "process"  # the parallel seam's backend (see clapmpc.eval.parallel)
    ik: str = "pinocchio"  # the fine stage's IK backend (clapmpc.fine.backends.BACKENDS)
    wrist_every: float = 0.0  # [s] a perceived world's refresh from the wrist camera between planning ticks (0: never)

    def __post_init__(self) -> None:
        check_planner(self.planner, self.checkpoint)
        check_backend(self.backend)
        check_refiner(self.refiner, self.refiner_checkpoint)
        check_world(self.world)
        policy_config(self.ik, self.wrist_every)
        from clapmpc.sim.phrasing import check_phrasing

        check_phrasing(self.phrasing)
        for level in self.levels:
            if level not in LEVELS:
                raise UnknownNameError("level", level, list(LEVELS))
        for name, lowest in (("episodes", 1), ("seeds", 1), ("workers", 1), ("videos", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < lowest:
                raise ClapmpcError(f"--{name} must be a whole number ≥ {lowest}, got {value!r}")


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
                config.world, config.ik, config.wrist_every)  # fmt: skip
    _config[:] = [config]


def _run_job(job: Job) -> dict[str, Any]:
    from clapmpc.sim.task_spec import find_family

    if job.video:
        Path(job.video).parent.mkdir(parents=True, exist_ok=True)
    seed = SEED_STRIDE * (job.seed + 1) + job.index
    family = find_family(job.task)
    phrasing = _config[0].phrasing if _config else "train"
    out = worker().episode(family, job.variation, seed, video=job.video, phrasing=phrasing).to_json()
    out.update(level=job.level, eval_seed=job.seed, index=job.index, ik=_config[0].ik if _config else "pinocchio")
    return out


# -- driver -----------------------------------------------------------------------------------
FIX = "delete the folder or pass another --out"
RECORD_FIELDS: dict[str, type | tuple[type, ...]] = {  # what every record holds, and what summaries read
    "task": str, "level": str, "eval_seed": int, "index": int, "success": bool, "coarse_calls": int,
    "coarse_ms_per_call": (int, float), "fine_us_per_tick": (int, float), "ticks": int,
    "wall_seconds": (int, float), "sim_seconds": (int, float),
}  # fmt: skip
OPTIONAL_NUMBERS = ("refiner_calls", "refiner_ms_per_call", "world_updates", "world_ms_per_update", "wrist_refreshes",
                    "wrist_ms_per_refresh", "resyncs", "unintended_contacts", "deepest_penetration_mm",
                    "largest_contact_force_n")  # fmt: skip


def record_problem(record: Any) -> str | None:
    """What makes ``record`` no episode record of this harness, or None if it is one."""
    if not isinstance(record, dict):
        return f"a JSON {type(record).__name__}, not an object"
    for key, kind in RECORD_FIELDS.items():
        value = record.get(key)
        if key not in record or not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
            return f"{key!r} is missing or not a {kind.__name__ if isinstance(kind, type) else 'number'}"
    for key in OPTIONAL_NUMBERS:
        if key in record and (isinstance(record[key], bool) or not isinstance(record[key], int | float)):
            return f"{key!r} is not a number"
    if record["level"] not in LEVELS or record["eval_seed"] < 0 or record["index"] < 0:
        return "its level, eval_seed or index is out of range"
    return None


def read_records(out: Path) -> list[dict[str, Any]]:
    """The episodes already in ``RUN_DIR/episodes.jsonl`` (a torn last line is dropped).

    Raises:
        ClapmpcError: any other line is no episode record (one line, naming the file, the line and the fix).
    """
    path = out / EPISODES_FILE
    if not path.is_file():
        return []
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ClapmpcError(f"{path}: unreadable ({exc}); {FIX}") from None
    records = []
    last = max((k for k, line in enumerate(lines) if line.strip()), default=-1)
    for k, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except (json.JSONDecodeError, RecursionError):
            if k == last:
                continue  # the line a killed run was writing
            raise ClapmpcError(f"{path}:{k + 1}: not JSON, so no episode record; {FIX}") from None
        problem = record_problem(record)
        if problem is not None:
            raise ClapmpcError(f"{path}:{k + 1}: no episode record ({problem}); {FIX}")
        records.append(record)
    return records


def run_eval(
    config: EvalConfig, out: Path, progress: Callable[[int, int, dict[str, Any]], None] | None = None
) -> dict[str, Any]:
    """Run (or resume) an evaluation into ``out``; returns the summary (also written as JSON).

    Everything that can be checked is checked before anything is written: the tasks and levels,
    the robot, the checkpoint folders, and a folder's earlier configuration and episodes.
    """
    jobs = plan_jobs(config, out)  # an unknown task fails here
    _check_runnable(config)
    _check_same_config(config, out)  # so does a folder of another configuration, or a damaged one
    done = {(r["task"], r["level"], r["eval_seed"], r["index"]) for r in read_records(out)}
    todo = [j for j in jobs if j.key not in done]
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / CONFIG_FILE, asdict(config))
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


def _check_runnable(config: EvalConfig) -> None:
    """The robot builds and the checkpoint folders exist: what the workers would otherwise find out too late."""
    from clapmpc.robot.model import RobotModel
    from clapmpc.sim.robot_fit import check_can_run
    from clapmpc.sim.task_spec import available_families, find_family

    robot = RobotModel.from_name(config.robot)
    check_can_run([find_family(t) for t in config.tasks or sorted(available_families())], robot)
    for option, folder in (("--checkpoint", config.checkpoint), ("--refiner-checkpoint", config.refiner_checkpoint)):
        if folder and not Path(folder).is_dir():
            raise ClapmpcError(f"{option} {folder}: no such folder")


def read_config(out: Path) -> dict[str, Any] | None:
    """The configuration a run folder holds (None: a new folder).

    Raises:
        ClapmpcError: ``config.json`` is damaged (one line, with the fix).
    """
    path = out / CONFIG_FILE
    if not path.exists():
        return None
    try:
        theirs = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        why = " ".join(str(exc).split())
        raise ClapmpcError(f"{path}: damaged, not the JSON a run writes ({why}); {FIX}") from None
    if not isinstance(theirs, dict):
        raise ClapmpcError(f"{path}: damaged, a JSON {type(theirs).__name__} and not the settings of a run; {FIX}")
    return theirs


def _check_same_config(config: EvalConfig, out: Path) -> None:
    """A run folder holds one configuration: resuming with another would mix their episodes."""
    theirs = read_config(out)
    if theirs is None:
        return
    compared = {k: v for k, v in asdict(config).items() if k not in UNCOMPARED}
    defaults = {f.name: f.default for f in fields(EvalConfig) if f.name not in theirs}  # a field added since
    theirs = {**defaults, **theirs}
    theirs = {k: list(v) if isinstance(v, list | tuple) else v for k, v in theirs.items() if k not in UNCOMPARED}
    ours = {k: list(v) if isinstance(v, list | tuple) else v for k, v in compared.items()}
    if theirs != ours:
        diff = sorted(k for k in ours if ours.get(k) != theirs.get(k))
        raise ClapmpcError(f"{out} holds an evaluation with other settings ({', '.join(diff)}); use another --out")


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
    wrist = sum(int(r.get("wrist_refreshes", 0)) for r in records)
    wrist_ms = sum(float(r.get("wrist_ms_per_refresh", 0.0)) * int(r.get("wrist_refreshes", 0)) for r in records)
    worlds = sorted({str(r.get("world", "privileged")) for r in records})
    return {
        "config": asdict(config),
        "world": ",".join(worlds) or world_for(check_planner(config.planner, config.checkpoint), config.world),
        "phrasing": config.phrasing,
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
            "wrist_ms_per_refresh": round(wrist_ms / max(wrist, 1), 3),
            "wrist_refreshes": wrist,
            "resyncs": sum(int(r.get("resyncs", 0)) for r in records),
        },
        "realtime_factor": round(sum(float(r["sim_seconds"]) for r in records) / wall, 3) if wall else 0.0,
        "episodes": len(records),
        "videos": sorted(r["video"] for r in records if r.get("video")),
    }
