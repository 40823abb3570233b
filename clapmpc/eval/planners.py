"""Planner factories for evaluation: build a fresh planner for each episode's environment."""

from __future__ import annotations

from clapmpc.errors import ClapmpcError, UnknownNameError
from clapmpc.eval.rollout import PlannerFactory
from clapmpc.robot.model import RobotModel


def planner_factory(kind: str, checkpoint: str, robot: RobotModel) -> PlannerFactory:
    """``oracle`` reads the simulator's state; ``learned`` and ``tokens`` load a checkpoint folder once."""
    if kind == "oracle":
        from clapmpc.sim.oracle import OraclePlanner

        return OraclePlanner
    if kind in ("learned", "tokens") and not checkpoint:
        raise ClapmpcError(f"--planner {kind} needs --checkpoint DIR (a folder written by `clapmpc train coarse`)")
    if kind == "learned":
        from clapmpc.policy.learned import LearnedPlanner

        planner = LearnedPlanner.load(checkpoint, robot)

        def fresh(env: object) -> LearnedPlanner:  # one set of weights, its memory reset per episode
            return planner

        return fresh
    if kind == "tokens":
        from clapmpc.policy.learned import TokenPlanner

        tokens = TokenPlanner.load(checkpoint, robot)
        return lambda env: tokens
    raise UnknownNameError("planner", kind, ["oracle", "learned", "tokens"])
