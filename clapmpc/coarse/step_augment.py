"""Step-planner examples made from others for training (the task operations: :mod:`clapmpc.coarse.plan_augment`)."""

from __future__ import annotations

import random
from collections.abc import Collection, Sequence

from clapmpc.coarse.plan_augment import Task, pseudo_word, replace_phrase
from clapmpc.coarse.step_examples import StepExample

CONJUNCTION = " and "


def decision(task: Task, k: int, like: StepExample) -> StepExample:
    """The ``k``-th decision of a task (instruction, plan): memory ``plan[:k]``, target ``plan[k]`` or done."""
    instruction, plan = task
    return StepExample(instruction, plan[:k], plan[k] if k < len(plan) else None, like.task, like.level, "", plan)


def compose(a: StepExample, b: StepExample, k: int) -> StepExample:
    """Two demonstrations as one task (``"<a> and <b>"``, plan of a then plan of b); its ``k``-th decision."""
    both = StepExample("", (), None, f"{a.task}+{b.task}", a.level)
    return decision((f"{a.instruction}{CONJUNCTION}{b.instruction}", (*a.plan, *b.plan)), k, both)


def new_word(rng: random.Random, vocabulary: Sequence[str] = (), avoid: Collection[str] = ()) -> str:
    """A word to swap in for an object's: a letter string or, half the time when a ``vocabulary``
    is given (a pretrained encoder's words), a real word of it not in ``avoid``. A frozen encoder's
    features of real words it never saw next to these objects are what the reader must read past."""
    if vocabulary and rng.random() < 0.5:
        word = rng.choice(vocabulary)
        if word not in avoid:
            return str(word)
    return pseudo_word(rng)


def substitute(e: StepExample, word: str, new: str) -> StepExample:
    """The example with every occurrence of the word ``word`` replaced by ``new`` (texts normalized)."""

    def sub(text: str) -> str:
        return replace_phrase(text, [word], [new])

    return StepExample(
        sub(e.instruction),
        tuple(sub(m) for m in e.memory),
        None if e.target is None else sub(e.target),
        e.task,
        e.level,
        e.demo,
        tuple(sub(m) for m in e.plan),
    )
