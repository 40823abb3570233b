"""Token mode at a chosen planning rate (Libra-VLA's asynchronous planner): re-plan every K token steps.

:class:`~clapmpc.policy.learned.TokenPlanner` predicts H token steps of ``chunk_seconds`` each and
is asked again once the whole chunk is done (every H steps). :class:`TokenRatePlanner` is the same
planner asked every K of its steps instead (``K ≤ H``; K = H is the token planner's own rate): the
policy's ``plan_every`` is K · ``chunk_seconds`` / dt ticks, and each new chunk replaces what was left
of the last. K is read from ``rate.json`` (``{"every": K}``) in the checkpoint folder beside
``tokens.json``, so one folder names the whole planner.
"""

from __future__ import annotations

import json
from pathlib import Path

from clapmpc.errors import CheckpointError
from clapmpc.policy.learned import TokenPlanner
from clapmpc.robot.model import RobotModel

RATE_FILE = "rate.json"


class TokenRatePlanner(TokenPlanner):
    """A :class:`TokenPlanner` re-planned every ``every`` token steps (see the module)."""

    name = "tokens_every"
    every: int = 0  # token steps between planning calls (set by load)

    @classmethod
    def load(cls, directory: str | Path, robot: RobotModel) -> TokenRatePlanner:
        """The token model of ``directory`` with the rate of its ``rate.json``.

        Raises:
            CheckpointError: no token model, or ``rate.json`` missing or not ``{"every": K}`` with 1 ≤ K ≤ H.
        """
        base = TokenPlanner.load(directory, robot)
        path = Path(directory) / RATE_FILE
        try:
            every = json.loads(path.read_text())["every"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise CheckpointError(f'{path}: expected a JSON object {{"every": K}} ({type(exc).__name__})') from None
        if isinstance(every, bool) or not isinstance(every, int) or not 1 <= every <= base.horizon:
            raise CheckpointError(f"{path}: every: expected an integer in [1, {base.horizon}], got {every!r}")
        planner = cls(base.model, base.codec, base.chunk_seconds, robot)
        planner.every = every
        planner.replan_seconds = every * base.chunk_seconds
        return planner


def write_rate(directory: Path, every: int) -> None:
    """Write ``rate.json`` (re-plan every ``every`` token steps) into ``directory``."""
    directory.mkdir(parents=True, exist_ok=True)
    tmp = directory / (RATE_FILE + ".tmp")
    tmp.write_text(json.dumps({"every": every}))
    tmp.replace(directory / RATE_FILE)
