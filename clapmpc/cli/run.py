"""`clapmpc run` and `clapmpc views`: episodes of one task, a scene's canonical views.

``clapmpc run --instruction "..."`` gives the learned planner any sentence on a task's scene (the
task's own instruction is not used); what it understood is printed, and an instruction it could
not ground ends the episode with the failure ``low_confidence`` and the phrase it could not ground.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from clapmpc.cli.app import (
    CheckpointOption,
    IkOption,
    PlannerOption,
    RefinerCheckpointOption,
    RefinerOption,
    RobotOption,
    SeedOption,
    WorldOption,
    WristEveryOption,
    app,
    console,
    write_json,
)
from clapmpc.errors import ClapmpcError, UsageError

MAX_INSTRUCTION = 400  # [characters]
TEXT_PLANNERS = ("learned",)  # the planners that read the instruction's words


def check_instruction(text: str | None, planner: str) -> str | None:
    """The ``--instruction`` value, checked: printable, not empty, not too long, for a planner that reads it.

    Raises:
        UsageError: an empty or over-long text, a control character, or a planner that ignores words.
    """
    if text is None:
        return None
    if planner not in TEXT_PLANNERS:
        readers = " or ".join(TEXT_PLANNERS)
        raise UsageError(f"--instruction {text!r}: only --planner {readers} reads it, got {planner!r}")
    if not text.strip():
        raise UsageError(f"--instruction {text!r}: expected a sentence, got an empty one")
    if len(text) > MAX_INSTRUCTION:
        raise UsageError(f"--instruction: expected at most {MAX_INSTRUCTION} characters, got {len(text)}")
    if any(not c.isprintable() for c in text):
        raise UsageError(f"--instruction {text!r}: expected printable text, it holds a control character")
    return " ".join(text.split())


class _Told:
    """A planner that reads ``instruction`` instead of the task's own (everything else passes through)."""

    def __init__(self, inner: Any, instruction: str):
        self.inner, self.told = inner, instruction

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def reset(self, instruction: str) -> None:
        self.inner.reset(self.told)

    def plan(self, obs: Any) -> Any:
        obs.instruction = self.told
        return self.inner.plan(obs)

    def replan(self, obs: Any) -> Any:
        obs.instruction = self.told
        return self.inner.replan(obs)


@app.command("run")
def run(
    task: Annotated[str, typer.Option("--task", help="task family (see `clapmpc task list`)")],
    robot: RobotOption = "panda",
    planner: PlannerOption = "oracle",
    checkpoint: CheckpointOption = "",
    refiner: RefinerOption = "qp",
    refiner_checkpoint: RefinerCheckpointOption = "",
    world: WorldOption = None,
    ik: IkOption = "pinocchio",
    wrist_every: WristEveryOption = 0.0,
    episodes: Annotated[int, typer.Option("--episodes", min=1, max=100_000)] = 1,
    level: Annotated[str, typer.Option("--level", help="L1, L2, L3 or L4")] = "L1",
    seed: SeedOption = 0,
    video: Annotated[Path | None, typer.Option("--video", help="MP4 of the first episode")] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the episodes as JSON")] = None,
    instruction: Annotated[
        str | None, typer.Option("--instruction", help="any sentence for the learned planner, on the task's scene")
    ] = None,
    text_encoder: Annotated[
        str | None, typer.Option("--text-encoder", help="refuse a checkpoint of another encoder: pretrained, trainable")
    ] = None,
) -> None:
    """Run episodes of a task with a planner and the fine stage; print success and timings."""
    from clapmpc.eval.episode import run_episode
    from clapmpc.eval.planners import check_world, planner_factory, policy_config, world_for
    from clapmpc.policy.refiners import load_refiner
    from clapmpc.robot.model import RobotModel
    from clapmpc.sim.task_spec import find_family

    check_world(world)
    config = policy_config(ik, wrist_every)
    told = check_instruction(instruction, planner)
    if text_encoder is not None:
        _check_encoder(checkpoint, text_encoder)
    family = find_family(task)
    variations = family.variations_at(level)
    model = RobotModel.from_name(robot)
    factory = planner_factory(planner, checkpoint, model)
    if told is not None:
        factory = _Telling(factory, told)
    fine_refiner = load_refiner(refiner, refiner_checkpoint, model)
    table = Table("episode", "variation", "seed", "success", "failure", "sim s", "wall s", "instruction")
    records = []
    for k in range(episodes):
        var, s = variations[k % len(variations)], seed + k
        res = run_episode(family, model, var, s, factory, video=video if k == 0 else None, refiner=fine_refiner,
                          world=world, config=config)  # fmt: skip
        records.append(res.to_json())
        table.add_row(
            str(k),
            str(var),
            str(s),
            "yes" if res.success else "[red]no[/red]",
            res.failure or "",
            f"{res.sim_seconds:.1f}",
            f"{res.wall_seconds:.1f}",
            told or res.instruction,
        )
        if res.error:
            console.print(f"episode {k}: {res.error}")
    console.print(table)
    if told is not None:
        _print_understanding(factory)
    rate = sum(bool(r["success"]) for r in records) / len(records)
    seen = world_for(factory, world)
    console.print(f"success rate {rate:.0%} over {len(records)} episodes (world: {seen})")
    if video is not None:
        console.print(f"video: {video}")
    if json_path is not None:
        write_json(json_path, {"episodes": records, "success_rate": rate, "world": seen})


def _check_encoder(checkpoint: str, kind: str) -> None:
    from clapmpc.coarse.text import TEXT_KINDS
    from clapmpc.errors import UnknownNameError
    from clapmpc.policy.learned import check_text_encoder

    if kind not in TEXT_KINDS:
        raise UnknownNameError("text encoder", kind, TEXT_KINDS)
    if not checkpoint or not Path(checkpoint).is_dir():
        raise ClapmpcError(f"--text-encoder {kind}: needs --checkpoint DIR of the learned planner, got {checkpoint!r}")
    check_text_encoder(Path(checkpoint), kind)


class _Telling:
    """A planner factory whose planners read ``told``; keeps the last one built (to print what it understood)."""

    def __init__(self, factory: Any, told: str):
        self.factory, self.told = factory, told
        self.last: _Told | None = None

    def __call__(self, env: object) -> _Told:
        self.last = _Told(self.factory(env), self.told)
        return self.last


def _print_understanding(factory: Any) -> None:
    inner = getattr(getattr(factory, "last", None), "inner", None)
    u = getattr(inner, "understanding", None)
    if u is None:
        return
    written = getattr(inner, "_written", None)
    plan = written[1] if written else []
    state = f"[red]low_confidence[/red]: could not ground {u.phrase!r}" if u.low_confidence else "understood"
    console.print(f"{state} (confidence {u.confidence:.2f}); plan: {plan}")
    if u.frame:
        console.print(f"nearest known action: {u.frame!r}" + (f" → {u.canonical!r}" if u.canonical else ""))


@app.command("views")
def views_cmd(
    task: Annotated[str, typer.Option("--task", help="task family")] = "put_on",
    robot: RobotOption = "panda",
    seed: SeedOption = 0,
    level: Annotated[str, typer.Option("--level")] = "L1",
    out: Annotated[Path, typer.Option("--out", help="PNG to write")] = Path("runs/views.png"),
) -> None:
    """Write a PNG of a task scene's three canonical views with the first target's heatmaps."""
    from clapmpc.eval.views_preview import write_views_png

    console.print(f"wrote {write_views_png(task, robot, seed, out, level)}")
