"""Support order: a written plan is carried out so that nothing is put on an object moved later.

"Stack the red block on the green block and the green block on the blue block" is said top
down, but a tower is built bottom up: the step planner writes the steps in the order they are
spoken, and picking up the green block with the red one on it would topple the tower. This
module reorders a plan's pick-and-place units so that every object is moved before anything is
put on it. It reads only the step texts and their primitives, so it holds for any objects.

A *unit* is a grasp step with the place step that follows it ("grasp the green block", "stack
it on the blue block"), or any other step on its own. The object a unit moves is the grasp's
phrase; the support it puts it on is the place's phrase after "on" / "onto".
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

ON = ("on", "onto")


@dataclass
class _Unit:
    steps: list[str] = field(default_factory=list)
    moves: str | None = None  # the phrase of the object it picks up
    onto: str | None = None  # the phrase of what it puts that object on


def support_first(steps: list[str], primitive_of: Callable[[str], str | None]) -> list[str]:
    """The steps, with each unit that moves an object put before the units that stack onto it.

    Args:
        steps: the plan's step texts, in the order written.
        primitive_of: the primitive of a step text ("grasp", "place", …; None if unknown).

    Returns:
        The same steps, reordered only where a unit moves what an earlier unit stacked onto
        (the later unit then goes just before it; repeated, so a tower is built from its
        bottom). A cycle ("A on B and B on A") is left in the order written.
    """
    units: list[_Unit] = []
    for step in steps:
        primitive = primitive_of(step)
        last = units[-1] if units else None
        if primitive == "place" and last is not None and last.moves is not None and last.onto is None:
            last.steps.append(step)
            last.onto = _after(step, ON)
            continue
        units.append(_Unit([step], _object(step) if primitive == "grasp" else None))
    for _ in range(len(units) ** 2):
        move = _first_violation(units)
        if move is None:
            break
        i, j = move
        units.insert(i, units.pop(j))
    else:
        return steps
    return [s for u in units for s in u.steps]


def _first_violation(units: list[_Unit]) -> tuple[int, int] | None:
    """(i, j), i < j: unit j moves what unit i put something on; the first such j."""
    for j, later in enumerate(units):
        if later.moves is None:
            continue
        for i in range(j):
            if units[i].onto == later.moves:
                return i, j
    return None


def _object(step: str) -> str | None:
    """The noun phrase of a step: its words from the first article (``grasp the red block`` → ``the red block``)."""
    words = step.split()
    for k, w in enumerate(words):
        if w in ("the", "a", "an"):
            return " ".join(words[k:])
    return None


def _after(step: str, prepositions: tuple[str, ...]) -> str | None:
    """The phrase after the last of ``prepositions`` in a step (``stack it on the blue block`` → ``the blue block``)."""
    words = step.split()
    for k in range(len(words) - 1, -1, -1):
        if words[k] in prepositions:
            return _object(" ".join(words[k + 1 :]))
    return None
