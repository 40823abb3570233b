"""A posture before a handle move, found on the robot model alone."""

from __future__ import annotations

import numpy as np

from clapmpc.policy.posture import MAX_TURN, handle_posture, nearest_turn
from clapmpc.robot.model import RobotModel
from clapmpc.robot.reach import Reacher

FORWARD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # the tool along +x, fingers vertical


def test_a_low_handle_the_arm_cannot_start_for_from_home_gets_a_posture(ur5: RobotModel) -> None:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = FORWARD, [0.5, 0.0, 0.1]
    q = handle_posture(ur5, ur5.home, T)
    assert q is not None
    assert np.linalg.norm(ur5.tcp_pose(q)[:3, 3] - T[:3, 3]) < 1e-3
    assert Reacher(ur5).free(q) and float(np.max(np.abs(q - ur5.home))) <= MAX_TURN


def test_no_posture_where_the_arm_gets_there_from_where_it_is(panda: RobotModel) -> None:
    T = panda.tcp_pose(panda.home)
    T[:3, 3] += [0.05, 0.02, -0.05]
    assert handle_posture(panda, panda.home, T) is None


def test_whole_turns_bring_a_joint_nearest_within_its_limits() -> None:
    lower, upper = np.full(3, -2 * np.pi), np.array([2 * np.pi, 2 * np.pi, 3.5])
    out = nearest_turn(np.array([3.0, -3.0, -3.0]), np.array([-3.0, 3.0, 3.0]), lower, upper)
    np.testing.assert_allclose(out, [3.0 - 2 * np.pi, -3.0 + 2 * np.pi, -3.0 + 2 * np.pi])
    kept = nearest_turn(np.array([-3.0]), np.array([3.0]), np.array([-3.2]), np.array([3.1]))
    np.testing.assert_allclose(kept, [-3.0])  # −3 + 2π lies beyond the upper limit
