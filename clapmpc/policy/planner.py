"""The coarse planner contract, shared by the oracle and the learned planners."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

from clapmpc.intent import Intent
from clapmpc.observation import Observation


@runtime_checkable
class CoarsePlanner(Protocol):
    """Turns an observation into the next key-frame intent(s).

    ``plan`` advances the planner's memory: it is called once the previous intents were carried
    out. ``replan`` is called instead when they failed (the fine stage was blocked, the target
    unreachable or the intent timed out): it plans the current step again from the new view.
    Either may return one intent, a chunk of them (token mode), or None when the planner
    believes the task is complete.
    """

    name: str
    uses_cameras: bool  # False for planners that read no images (the oracle): nothing is rendered

    def reset(self, instruction: str) -> None: ...

    def plan(self, obs: Observation) -> Intent | list[Intent] | None: ...

    def replan(self, obs: Observation) -> Intent | list[Intent] | None: ...


PlannerFactory = Callable[[Any], CoarsePlanner]
"""Gives the planner of one episode from that episode's environment (only a privileged planner reads it)."""
