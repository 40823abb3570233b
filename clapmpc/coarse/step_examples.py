"""The step planner's examples: one supervised decision each, read from demonstration files.

A demonstration's plan is the step texts of its key frames in order; retract key frames
("move back", inserted by the runtime) are not plan steps. Every step gives
(instruction, memory of completed steps) → step text; a successful demonstration also gives
(instruction, whole plan) → done.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from clapmpc.coarse.text import normalize
from clapmpc.errors import DatasetError
from clapmpc.schema import demo as S

RETRACT_TEXT = "move back"


@dataclass(frozen=True)
class StepExample:
    """One supervised decision of the planner.

    Attributes:
        instruction: the task instruction.
        memory: completed plan steps, oldest first (retracts excluded).
        target: the next step text, or None when the task is done.
        task: task family of the demonstration ("" when unknown).
        level: level of the demonstration ("L1" …).
        demo: ``"<file>:<demo>"`` it came from.
        plan: the demonstration's whole plan (used by the training augmentations).
    """

    instruction: str
    memory: tuple[str, ...]
    target: str | None
    task: str = ""
    level: str = ""
    demo: str = ""
    plan: tuple[str, ...] = ()


def is_retract(step_text: str, referred: str) -> bool:
    """Whether a key frame is a retract inserted by the runtime rather than a plan step."""
    return normalize(step_text) == RETRACT_TEXT or referred == ""


def step_examples(paths: Iterable[str | Path], successes_only: bool = True) -> list[StepExample]:
    """Planner examples of demonstration files, read from attributes only (no images).

    Every plan step gives (instruction, memory) → step text (consecutive key frames of one step, as
    the arcs of a door pull, count once); each successful demonstration also gives
    (instruction, full plan) → done.

    Raises:
        DatasetError: a file is missing, not of the schema, or a key frame lacks intent attributes.
    """
    from clapmpc.data.reader import demo_names, open_demos  # HDF5: only where demonstrations are read

    out: list[StepExample] = []
    for path in paths:
        with open_demos(path) as f:
            for name in demo_names(f):
                demo = f[S.DATA][name]
                success = bool(demo.attrs.get("success", False))
                if successes_only and not success:
                    continue
                try:
                    instruction = str(demo.attrs["instruction"])
                    task, level = str(demo.attrs.get("task", "")), str(demo.attrs.get("level", ""))
                    steps = _plan_steps(demo)
                except (KeyError, ValueError) as exc:
                    raise DatasetError(f"{path}: {name} lacks planner attributes ({exc})") from None
                plan = (*steps[-1][0], steps[-1][1]) if steps else ()
                where = f"{path}:{name}"
                out.extend(StepExample(instruction, m, t, task, level, where, plan) for m, t in steps)
                if success:
                    out.append(StepExample(instruction, plan, None, task, level, where, plan))
    return out


def _plan_steps(demo: Any) -> list[tuple[tuple[str, ...], str]]:
    """(memory, step text) of each plan step of one demonstration group, retracts left out."""
    keyframes = demo[S.KEYFRAMES]
    steps: list[tuple[tuple[str, ...], str]] = []
    for k in sorted(keyframes, key=int):
        attrs = keyframes[k][S.INTENT].attrs
        text, referred = str(attrs["step_text"]), str(attrs["referred"])
        if is_retract(text, referred):
            continue
        memory = tuple(m for m in json.loads(attrs["memory"]) if normalize(m) != RETRACT_TEXT)
        if not steps or steps[-1] != (memory, text):  # one step may span several key frames
            steps.append((memory, text))
    return steps


def demo_plans(examples: Iterable[StepExample]) -> list[tuple[StepExample, tuple[str, ...]]]:
    """The whole plan of each demonstration: its done example and the plan (= its memory)."""
    return [(e, e.memory) for e in examples if e.target is None]
