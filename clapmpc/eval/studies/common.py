"""What the studies share: demonstrations, training the planners, evaluating them, reading the results.

Every step resumes: demonstrations are collected into files that a later call extends
(:func:`~clapmpc.eval.collect.collect` resumes), training resumes from its state, and evaluations
are the harness's run folders (:func:`~clapmpc.eval.harness.run_eval`).
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from clapmpc.coarse.train import TrainSettings, train_coarse
from clapmpc.eval.harness import EvalConfig, read_records, run_eval
from clapmpc.eval.studies.runner import Context
from clapmpc.eval.studies.schema import LevelResult


def demos(ctx: Context, tasks: list[str], per_variation: int) -> Path:
    """A folder of L1 demonstrations of ``tasks``, ``per_variation`` episodes per variation.

    Folders are nested (``data/n<k>``): the one for k demonstrations starts as a copy of the largest
    smaller one and collection adds the rest, so the first k episodes per variation are the same
    in every folder and all of them together cost what the largest one costs.
    """
    from clapmpc.eval.collect import collect
    from clapmpc.sim.task_spec import find_family

    root = ctx.out / "data"
    folder = root / f"n{per_variation}"
    smaller = sorted((int(p.name[1:]) for p in root.glob("n*") if p.name[1:].isdigit()), reverse=True)
    for task in tasks:
        path = folder / f"{task}.h5"
        if not path.exists():
            seed = next((folder.parent / f"n{k}" / f"{task}.h5" for k in smaller if k < per_variation), None)
            if seed is not None and seed.is_file():
                folder.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(seed, path.with_suffix(".h5.tmp"))
                path.with_suffix(".h5.tmp").replace(path)
        episodes = per_variation * len(find_family(task).variations_at("L1"))
        ctx.log(f"collecting {episodes} L1 demonstrations of {task} into {path}")
        collect(task, ctx.robot, "L1", episodes, path, workers=ctx.workers, backend=ctx.backend)
    return folder


def train_settings(ctx: Context, steps: int, seed: int = 0) -> TrainSettings:
    """Training settings of a study cell: its steps and seed, the study's image size and text encoder."""
    s = ctx.settings
    return TrainSettings(steps=steps, seed=seed, image_size=int(s["image_size"]), text_encoder=str(s["text_encoder"]),
                         val_fraction=float(s.get("val_fraction", 0.1)), eval_every=max(1, steps))  # fmt: skip


def train_learned(ctx: Context, data: Path, out: Path, steps: dict[str, int], seed: int = 0) -> Path:
    """The learned coarse planner (``planner``, ``keypoint`` and any other models named in ``steps``) in ``out``."""
    for model, n in steps.items():
        if not (out / f"{model}.json").is_file():
            ctx.log(f"training {model} ({n} steps) into {out}")
            train_coarse(data, model, out, train_settings(ctx, n, seed))
    return out


def train_flat_into(ctx: Context, data: Path, out: Path, steps: int, seed: int = 0) -> Path:
    """The flat policy in ``out`` (trained unless it is there)."""
    from clapmpc.coarse.train_flat import train_flat

    if not (out / "flat.json").is_file():
        ctx.log(f"training flat ({steps} steps) into {out}")
        train_flat(data, out, train_settings(ctx, steps, seed))
    return out


def evaluate(ctx: Context, run: Path, planner: str, checkpoint: Path, tasks: list[str]) -> dict[str, Any]:
    """The harness's evaluation of ``planner`` on the study's levels, episodes and seeds (a run folder)."""
    s = ctx.settings
    config = EvalConfig(tasks=tuple(tasks), levels=tuple(s["levels"]), planner=planner, checkpoint=str(checkpoint),
                        robot=ctx.robot, episodes=int(s["episodes"]), seeds=int(s["eval_seeds"]), workers=ctx.workers,
                        videos=0, backend=ctx.backend)  # fmt: skip
    ctx.log(f"evaluating {planner} from {checkpoint} into {run}")
    return run_eval(config, run)


def levels_of(summary: dict[str, Any]) -> dict[str, LevelResult]:
    """Success per level of a harness summary, as the schema's :class:`LevelResult`."""
    return {
        lv: LevelResult(
            success_mean=v["success_mean"],
            success_std=v["success_std"],
            episodes=v["episodes"],
            failures=dict(v.get("failures", {})),
        )
        for lv, v in summary["levels"].items()
    }


def coarse_load(run: Path) -> dict[str, float]:
    """Planner calls and compute of a run's episodes: per episode, per control step [ms], per call [ms]."""
    records = read_records(run)
    calls = sum(int(r["coarse_calls"]) for r in records)
    ticks = sum(int(r["ticks"]) for r in records)
    ms = sum(float(r["coarse_ms_per_call"]) * int(r["coarse_calls"]) for r in records)
    return {
        "coarse_calls_per_episode": round(calls / max(len(records), 1), 3),
        "coarse_calls_per_1k_steps": round(1000.0 * calls / max(ticks, 1), 4),
        "coarse_ms_per_step": round(ms / max(ticks, 1), 5),
        "coarse_ms_per_call": round(ms / max(calls, 1), 3),
    }


def grasp_rates(run: Path, level: str) -> dict[str, float]:
    """Per level, the share of a run's episodes that grasped, that missed and that took the wrong object.

    An episode *grasped* when one of its grasp steps was reached and the harness judged it neither
    ``grasp_miss`` nor ``wrong_object``; a blocked or unreachable grasp counts as no grasp.
    """
    records = [r for r in read_records(run) if r["level"] == level]
    if not records:
        return {}
    n = float(len(records))
    wrong = sum(r["failure"] == "wrong_object" for r in records) / n
    miss = sum(r["failure"] == "grasp_miss" for r in records) / n
    grasped = sum(
        r["failure"] not in ("wrong_object", "grasp_miss")
        and any(s["primitive"] == "grasp" and s["status"] == "reached" for s in r.get("steps", []))
        for r in records
    )
    return {f"{level}_wrong_object": round(wrong, 4), f"{level}_grasp_miss": round(miss, 4),
            f"{level}_grasp_success": round(grasped / n, 4)}  # fmt: skip


def seed_rows(cells: list[Any], by: tuple[str, ...], levels: list[str]) -> list[dict[str, int | float | str]]:
    """One row per distinct ``by`` parameters and level: success mean ± std over the cells (the seeds) in it.

    ``cells`` are :class:`~clapmpc.eval.studies.schema.CellResult`; ``episodes`` counts them all.
    """
    from clapmpc.eval.studies.report import mean_std

    groups: dict[tuple[Any, ...], list[Any]] = {}
    for cell in cells:
        groups.setdefault(tuple(cell.params[k] for k in by), []).append(cell)
    rows: list[dict[str, int | float | str]] = []
    for values, members in groups.items():
        for lv in levels:
            found = [c.levels[lv] for c in members if lv in c.levels]
            if not found:
                continue
            mean, std = mean_std([r.success_mean for r in found])
            row: dict[str, int | float | str] = dict(zip(by, values, strict=True))
            row |= {"level": lv, "success_mean": mean, "success_std": std, "seeds": len(found),
                    "episodes": sum(r.episodes for r in found)}  # fmt: skip
            rows.append(row)
    return rows
