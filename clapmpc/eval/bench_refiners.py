"""``clapmpc bench refiners``: the fine stage's refiners side by side, on the very same episodes.

One planner (the oracle, the learned planner or the token planner) and one evaluation per refiner
(``qp``, ``residual``, ``diffusion``, ``diffusion_unfiltered``): the harness's job list is fixed by
the tasks, levels, seeds and episodes, so every refiner runs the same scenes. Each evaluation goes
to ``OUT/<refiner>/`` and resumes as ``clapmpc eval`` does. Then one more episode per refiner (the
first job of the list, the same scene for all) is run here to keep its TCP path for an overlay.

Files (each written atomically):

* ``OUT/refiners.json``: a row per (refiner, level): success (mean ± std over seeds), episodes,
  failures, and the per-episode means of the refiner's latency [ms per call], the fine stage's
  [µs per tick, the episodes' medians] and the TCP's RMS jerk [m/s³]; the smallest clearance seen
  [mm] and the penetrations deeper than 1 mm (summed). ``world`` says what the fine stage's
  collision rows are built from (:data:`WORLD_TEXT`): ``--world``, else the planner's default
  (:func:`clapmpc.eval.planners.world_for`).
* ``OUT/overlay.json``: the overlay episode's TCP path per refiner (50 Hz) [m] and its outcome;
* ``OUT/refiners.md``, ``OUT/refiners.html`` and their plots (:mod:`clapmpc.eval.report_refiners`).
"""

from __future__ import annotations

import json
import shlex
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from clapmpc.errors import CheckpointError, ClapmpcError
from clapmpc.eval.harness import (
    LEVELS,
    SEED_STRIDE,
    EvalConfig,
    Job,
    plan_jobs,
    read_records,
    run_eval,
    write_json_atomic,
)
from clapmpc.eval.planners import planner_factory, world_for
from clapmpc.fine.refiner import Refiner
from clapmpc.policy.planner import PlannerFactory
from clapmpc.policy.refiners import REFINERS, load_refiner
from clapmpc.robot.model import RobotModel

REFINER_NAMES = ("qp", "residual", "diffusion", "diffusion_unfiltered")
REFINERS_FILE = "refiners.json"
OVERLAY_FILE = "overlay.json"
WORLD_TEXT = {
    "privileged": "the simulator's obstacles",
    "perceived": "the calibrated fixtures and a world built from the fixed cameras",
    "table": "the calibrated fixtures only",
}  # what the fine stage's collision rows come from, by world
Progress = Callable[[str, int, int], None]  # (refiner, episodes done, episodes in all)


def bench_refiners(
    checkpoint: str,
    refiner_checkpoint: str,
    tasks: Sequence[str],
    levels: Sequence[str],
    episodes: int,
    seeds: int,
    out: str | Path,
    workers: int,
    backend: str,
    planner: str = "learned",
    robot: str = "panda",
    progress: Progress | None = None,
    refiners: Sequence[str] = REFINER_NAMES,
    world: str | None = None,
) -> dict[str, Any]:
    """Evaluate ``planner`` with each refiner on the same episodes; returns what ``refiners.json`` holds.

    Args:
        checkpoint: the planner's folder ("" for the oracle).
        refiner_checkpoint: the learned refiners' folder (``clapmpc train refiner --out``).
        tasks: task families (empty: every family).
        levels: levels to run (a family's missing levels are skipped).
        episodes: episodes per (task, level, seed).
        seeds: evaluation seeds.
        out: the bench's folder (one evaluation folder per refiner inside).
        workers: episodes run in this many workers.
        backend: the parallel backend (``process`` or ``ray``).
        planner: a registered planner (``oracle``, ``learned``, ``tokens``).
        robot: the robot's name.
        progress: called as ``progress(refiner, done, total)`` after every episode.
        refiners: the refiners compared (default: every registered one, ``qp`` first).
        world: what the fine stage avoids in every episode (:data:`WORLD_TEXT`; None: the planner's default).

    Raises:
        ClapmpcError: an unknown name, a planner or a learned refiner without its checkpoint, no
            episodes to run; CheckpointError: a checkpoint that is missing or does not load. All of
            them before any episode runs.
    """
    out = Path(out)
    if not refiners:
        raise ClapmpcError("no refiners to compare; name at least one of " + ", ".join(REFINER_NAMES))
    configs = {
        name: EvalConfig(tasks=tuple(tasks), levels=tuple(levels), planner=planner, checkpoint=checkpoint,
                         refiner=name, refiner_checkpoint=refiner_checkpoint if _learned(name) else "", robot=robot,
                         episodes=episodes, seeds=seeds, workers=workers, videos=0, backend=backend, world=world)
        for name in refiners
    }  # fmt: skip
    jobs = plan_jobs(configs[refiners[0]], out)  # an unknown task fails here
    _check_folder(refiners, refiner_checkpoint)
    model = RobotModel.from_name(robot)
    loaded = {name: load_refiner(name, refiner_checkpoint if _learned(name) else "", model) for name in refiners}
    factory = planner_factory(planner, checkpoint, model)  # a bad planner checkpoint fails here too
    out.mkdir(parents=True, exist_ok=True)
    rows, overall = _evaluate(configs, out, progress)
    overlay = run_overlay(out, jobs[0], model, factory, loaded, planner, checkpoint, refiner_checkpoint, progress,
                          world)  # fmt: skip
    command = bench_command(checkpoint, refiner_checkpoint, tasks, levels, episodes, seeds, out, workers, backend,
                            planner, robot, refiners, world)  # fmt: skip
    per_level = {lv: sum(j.level == lv for j in jobs) for lv in LEVELS if any(j.level == lv for j in jobs)}
    result = {
        "rows": rows,
        "overall": overall,
        "planner": planner,
        "checkpoint": checkpoint,
        "refiner_checkpoint": refiner_checkpoint,
        "world": overlay["world"],  # --world, else the planner's default
        "robot": robot,
        "tasks": sorted({j.task for j in jobs}),
        "levels": list(per_level),
        "episodes_per_level": per_level,
        "seeds": seeds,
        "overlay_episode": overlay["episode"],
        "command": command,
    }
    write_json_atomic(out / REFINERS_FILE, result)
    from clapmpc.eval.report_refiners import write_refiner_report

    write_refiner_report(out)
    return result


def _learned(name: str) -> bool:
    """Does the refiner ``name`` load a checkpoint? (UnknownNameError for an unregistered name.)"""
    return hasattr(REFINERS.load(name), "load")


def _check_folder(refiners: Sequence[str], checkpoint: str) -> None:
    """A learned refiner's checkpoint folder must exist (before the robot and the models load)."""
    learned = [name for name in refiners if _learned(name)]
    if learned and not Path(checkpoint).is_dir():
        raise CheckpointError(
            f"--refiner-checkpoint {checkpoint}: no such folder ({', '.join(learned)} load their weights from one "
            "written by `clapmpc train refiner`)"
        )


def _evaluate(
    configs: dict[str, EvalConfig], out: Path, progress: Progress | None
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Run (or resume) each refiner's evaluation into ``out/<refiner>``; its rows per level and over all."""
    rows: list[dict[str, Any]] = []
    overall: list[dict[str, Any]] = []
    for name, config in configs.items():
        report = None if progress is None else (lambda k, n, _rec, name=name: progress(name, k, n))
        summary = run_eval(config, out / name, report)
        keys = {j.key for j in plan_jobs(config, out / name)}
        records = [r for r in read_records(out / name) if _key(r) in keys]
        rows += [refiner_row(name, lv, [r for r in records if r["level"] == lv]) for lv in summary["levels"]]
        overall.append(refiner_row(name, "all", records))
    return rows, overall


def _key(record: dict[str, Any]) -> tuple[str, str, int, int]:
    return (str(record["task"]), str(record["level"]), int(record["eval_seed"]), int(record["index"]))


def refiner_row(refiner: str, level: str, records: list[dict[str, Any]]) -> dict[str, Any]:
    """One row of ``refiners.json``: what the episodes ``records`` of one refiner and level give.

    Success is the mean (and standard deviation) over seeds of each seed's rate; the latencies and
    the jerk are means over the episodes that measured them (a refiner never called measures none).
    """
    by_seed: dict[int, list[bool]] = defaultdict(list)
    failures: dict[str, int] = defaultdict(int)
    for r in records:
        by_seed[int(r["eval_seed"])].append(bool(r["success"]))
        if not r["success"]:
            failures[str(r["failure"])] += 1
    rates = [float(np.mean(v)) for _, v in sorted(by_seed.items())] or [0.0]
    ticked = [r for r in records if r.get("ticks")]
    called = [r for r in records if r.get("refiner_calls")]
    clearances = [float(r["min_clearance_mm"]) for r in records if r.get("min_clearance_mm") is not None]
    return {
        "refiner": refiner,
        "level": level,
        "success_mean": round(float(np.mean(rates)), 4),
        "success_std": round(float(np.std(rates)), 4),
        "episodes": len(records),
        "failures": dict(sorted(failures.items())),
        "refiner_ms_per_call": _mean(called, "refiner_ms_per_call", 3),
        "refiner_calls": sum(int(r.get("refiner_calls", 0)) for r in records),
        "fine_us_per_tick": _mean(ticked, "fine_us_per_tick", 2),
        "jerk_rms": _mean(ticked, "jerk_rms", 3),
        "min_clearance_mm": round(min(clearances), 2) if clearances else None,
        "penetrations_over_1mm": sum(int(r.get("penetrations_over_1mm", 0)) for r in records),
    }


def _mean(records: list[dict[str, Any]], key: str, digits: int) -> float:
    values = [float(r[key]) for r in records if r.get(key) is not None]
    return round(float(np.mean(values)), digits) if values else 0.0


def run_overlay(
    out: Path,
    job: Job,
    robot: RobotModel,
    planner: PlannerFactory,
    refiners: dict[str, Refiner],
    planner_name: str,
    checkpoint: str,
    refiner_checkpoint: str,
    progress: Progress | None = None,
    world: str | None = None,
) -> dict[str, Any]:
    """The episode ``job`` once per refiner, here, keeping each TCP path; writes ``OUT/overlay.json``.

    ``world``: what the fine stage avoids (None: the planner's default). A path already in
    ``overlay.json`` for the same episode, planner, checkpoints and world is kept.
    """
    from clapmpc.eval.episode import run_guarded
    from clapmpc.sim.task_spec import find_family

    seed = SEED_STRIDE * (job.seed + 1) + job.index  # the harness's seed of this job
    episode = {"task": job.task, "level": job.level, "variation": job.variation, "seed": seed}
    setup = {"episode": episode, "planner": planner_name, "checkpoint": checkpoint,
             "refiner_checkpoint": refiner_checkpoint, "world": world_for(planner, world)}  # fmt: skip
    path = out / OVERLAY_FILE
    kept: dict[str, Any] = {}
    if path.is_file():
        try:
            old = json.loads(path.read_text())
            if {k: old.get(k) for k in setup} == setup:
                kept = old.get("refiners", {})
        except json.JSONDecodeError:
            kept = {}
    family = find_family(job.task)
    entries: dict[str, Any] = {}
    for k, (name, refiner) in enumerate(refiners.items()):
        if name not in kept:
            rec = run_guarded(family, robot, job.variation, seed, planner, planner_name, refiner=refiner, world=world)
            tcp = np.zeros((0, 3)) if rec.tcp_path is None else rec.tcp_path
            kept[name] = {"success": rec.success, "failure": rec.failure, "error": rec.error,
                          "refiner_ms_per_call": rec.refiner_ms_per_call, "refiner_calls": rec.refiner_calls,
                          "fine_us_per_tick": rec.fine_us_per_tick, "jerk_rms": rec.jerk_rms,
                          "tcp_path": np.round(tcp, 5).tolist()}  # fmt: skip
        entries[name] = kept[name]
        if progress is not None:
            progress("overlay", k + 1, len(refiners))
    payload = {**setup, "sample_hz": 50.0, "refiners": entries}
    write_json_atomic(path, payload)
    return payload


def bench_command(
    checkpoint: str,
    refiner_checkpoint: str,
    tasks: Sequence[str],
    levels: Sequence[str],
    episodes: int,
    seeds: int,
    out: Path,
    workers: int,
    backend: str,
    planner: str,
    robot: str,
    refiners: Sequence[str] = REFINER_NAMES,
    world: str | None = None,
) -> str:
    """The ``clapmpc bench refiners`` command line that runs (or resumes) this bench."""
    args = ["clapmpc", "bench", "refiners", "--planner", planner]
    if checkpoint:
        args += ["--checkpoint", checkpoint]
    if refiner_checkpoint:
        args += ["--refiner-checkpoint", refiner_checkpoint]
    if tasks:
        args += ["--tasks", ",".join(tasks)]
    args += ["--levels", ",".join(levels), "--episodes", str(episodes), "--seeds", str(seeds)]
    if tuple(refiners) != REFINER_NAMES:
        args += ["--refiners", ",".join(refiners)]
    if world is not None:
        args += ["--world", world]
    args += ["--robot", robot, "--workers", str(workers), "--backend", backend, "--out", str(out)]
    return shlex.join(args)
