"""Another grasp yaw before another plan: when a grasp or place is blocked, turn the hand.

A parallel gripper holds a block as well turned by a quarter turn (and the fine stage already
takes the half turn); an obstacle beside the object often blocks one yaw and not the other. The
runtime tries the yaws the gripper allows, best clearance first, measured with its own collision
model at an IK solution for the turned pose, before it asks the planner again.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from clapmpc.fine.collision import CollisionModel
from clapmpc.geometry.se3 import rz
from clapmpc.intent import Intent, Primitive
from clapmpc.robot.model import RobotModel
from clapmpc.robot.reach import solve_tcp

TURNS = (math.pi / 2, -math.pi / 2, math.pi / 4, -math.pi / 4)  # [rad] about the tool's axis
RETRY_PRIMITIVES = (Primitive.GRASP, Primitive.PLACE)


def turned(intent: Intent, angle: float) -> Intent:
    """``intent`` with its target turned by ``angle`` about the tool axis (world z for a tool pointing down)."""
    T = np.asarray(intent.T_world_tcp, dtype=float).copy()
    T[:3, :3] = T[:3, :3] @ rz(angle)
    return replace(intent, T_world_tcp=T)


def other_yaws(intent: Intent, robot: RobotModel, probe: CollisionModel, q: np.ndarray, gripper: float) -> list[Intent]:
    """The turned intents an IK solution reaches, the clearest first (min distance to the obstacles)."""
    if intent.primitive not in RETRY_PRIMITIVES or intent.q_target is not None:
        return []
    data = robot.model.createData()
    scored = []
    for angle in TURNS:
        candidate = turned(intent, angle)
        sol = solve_tcp(robot, data, q, np.asarray(candidate.T_world_tcp, dtype=float))
        if sol is None:
            continue
        d = probe.distances(robot.full_q(sol, gripper))
        scored.append((float(d.min()) if d.size else math.inf, angle, candidate))
    return [c for _, _, c in sorted(scored, key=lambda s: (-s[0], abs(s[1])))]
