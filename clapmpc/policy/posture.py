"""A posture to start a handle move from, found on the robot model alone.

A pull or a push at a handle starts from a pose facing the cabinet, often low and turned: the
fine stage's local IK, started from wherever the arm is (home, after the last step), can run
into the arm's own links or its joint limits on the way and stall. The simulator's oracle moves
the arm in joint space to a good posture first (:mod:`clapmpc.sim.ik`), but checks it in MuJoCo;
a robot has only its model. :func:`handle_posture` asks the model: if damped least squares from
the current configuration reaches the move's first pose, clear of the table and of itself by the
fine stage's margins and away from its joint limits, nothing is needed; else the nearest such
configuration from other starts (each joint turned by whole turns to lie nearest, and none
turning more than :data:`MAX_TURN`). The scene is not consulted: the fine stage tracks the joint
move there with its collision rows, as every joint move, and a posture it cannot get to ends as
``blocked`` and is planned again.
"""

from __future__ import annotations

import numpy as np

from clapmpc.geometry.se3 import Array
from clapmpc.robot.model import RobotModel
from clapmpc.robot.reach import Reacher, solve_tcp

STARTS = 24  # random IK starts, besides home and half as many near the current configuration
MIN_ROOM = 0.04  # fraction of a joint's range a posture keeps to its limits
MAX_TURN = np.pi  # [rad] the most a joint turns to a posture (farther ones are other IK branches: a long detour)


def handle_posture(robot: RobotModel, q_now: Array, T_first: Array, seed: int = 0) -> Array | None:
    """A configuration to move to before a handle move whose first pose is ``T_first``; None if none is needed
    (or none is found: the fine stage then tries from where the arm is)."""
    reacher = Reacher(robot, starts=0, seed=seed)
    q_now = np.asarray(q_now, dtype=float)
    local = solve_tcp(robot, reacher.data, q_now, T_first)
    if local is not None and reacher.room(local) >= MIN_ROOM and reacher.free(local):
        return None  # the fine stage's local IK gets there from here
    rng = np.random.default_rng(seed)
    near = [q_now + rng.normal(0.0, 0.3, q_now.shape) for _ in range(STARTS // 2)]
    best: tuple[float, Array] | None = None
    for q0 in [robot.home, *near, *(robot.random_configuration(rng) for _ in range(STARTS))]:
        q = solve_tcp(robot, reacher.data, np.clip(q0, robot.lower, robot.upper), T_first)
        if q is None:
            continue
        q = nearest_turn(q, q_now, robot.lower, robot.upper)
        if reacher.room(q) < MIN_ROOM or not reacher.free(q):
            continue
        cost = float(np.max(np.abs(q - q_now)))
        if cost <= MAX_TURN and (best is None or cost < best[0]):
            best = (cost, q)
    return None if best is None else best[1]


def nearest_turn(q: Array, q_ref: Array, lower: Array, upper: Array) -> Array:
    """``q`` with each joint turned by whole turns (the same pose) to lie nearest ``q_ref``, within the limits."""
    out = q.copy()
    for j in range(len(q)):
        for k in (-2, -1, 1, 2):
            v = q[j] + 2.0 * np.pi * k
            if lower[j] <= v <= upper[j] and abs(v - q_ref[j]) < abs(out[j] - q_ref[j]):
                out[j] = v
    return out
