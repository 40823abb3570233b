"""A stall short of a pose no configuration reaches is ``unreachable``, even beside an obstacle."""

from __future__ import annotations

import numpy as np

from clapmpc.fine.obstacles import Obstacle
from clapmpc.fine.stage import FineConfig, FineStage, Status
from clapmpc.intent import Intent, Primitive
from clapmpc.robot.model import RobotModel

from ._helpers import TABLE_ARGS


def _stall(panda: RobotModel, xyz: list[float]) -> Status:
    stage = FineStage(panda, [Obstacle.box(*TABLE_ARGS)], FineConfig())
    T = panda.tcp_pose(panda.home).copy()
    T[:3, 3] = xyz
    stage.set_intent(Intent(Primitive.REACH, T, timeout=60.0))
    for _ in range(4000):
        if stage.step().status in (Status.BLOCKED, Status.UNREACHABLE):
            break
    return stage.status


def test_out_of_reach_low_over_the_table_is_unreachable(panda: RobotModel) -> None:
    far = np.array([1.05, 0.0, 0.03])  # past the arm's reach, at table height
    assert _stall(panda, far.tolist()) is Status.UNREACHABLE


def test_inside_the_table_is_still_blocked(panda: RobotModel) -> None:
    assert _stall(panda, [0.45, 0.05, -0.05]) is Status.BLOCKED
