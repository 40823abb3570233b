"""Shared helpers of the fine-stage tests (not a test module)."""

from __future__ import annotations

import numpy as np

from clapmpc.fine.stage import FineStage, Status
from clapmpc.robot.model import RobotModel

TABLE_ARGS = ("table", (1.2, 1.2, 0.04), (0.5, 0.0, -0.02))  # top at z = 0


def nearby_configuration(robot: RobotModel, rng: np.random.Generator, spread: float = 0.3) -> np.ndarray:
    """A configuration near home, within the limits."""
    return np.clip(robot.home + rng.uniform(-spread, spread, robot.dof), robot.lower, robot.upper)


def reachable_pose(robot: RobotModel, rng: np.random.Generator, spread: float = 0.3) -> np.ndarray:
    """A TCP pose known to be reachable: the FK of a configuration near home."""
    return robot.tcp_pose(nearby_configuration(robot, rng, spread)).copy()


def run_until_done(stage: FineStage, max_ticks: int) -> int:
    """Step until the stage leaves ``tracking``/``infeasible``; return the number of ticks."""
    for tick in range(max_ticks):
        stage.step()
        if stage.status not in (Status.TRACKING, Status.INFEASIBLE):
            return tick + 1
    return max_ticks
