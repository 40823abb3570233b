"""Pose-alignment primitives: one intent becomes a short list of waypoints.

    reach(pose)                      → pose
    grasp(pose, width)               → pre-grasp (back along the approach) → pose → close → lift
    place(pose)                      → (carry straight up) → above → pose → open → retreat above
    push(pose, direction, distance)  → above the start → behind it → along the direction → up
                                       (along the approach, as a drawer shut: behind → push → back)
    pull(handle, direction, distance)→ grasp the handle → along the direction → open → back off
    press(pose)                      → above → pose → above
    release                          → open → retreat against the approach

For a symmetric parallel gripper the target yaw is taken modulo π, choosing the equivalent
closest to the current wrist, or the other one when only it is reached from the current
configuration (a wrist near a joint limit turns the long way or not at all).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from clapmpc.geometry.se3 import Array, rotation_angle, rz
from clapmpc.intent import Intent, Primitive

PRE_GRASP = 0.10  # [m] pre-grasp offset along the approach axis
VIA = 0.006  # [m] tolerance of a waypoint that only leads to the next one (pre-grasp)
HANDLE = 0.005  # [m] a handle bar is grasped along its length: millimetres do not matter
LIFT = 0.10  # [m]
ABOVE = 0.10  # [m]
CARRY_BELOW = 0.10  # [m] a place whose "above" pose is this much higher than the TCP first carries straight up
BEHIND = 0.04  # [m] push start behind the contact
GRIPPER_SETTLE = 0.5  # [s] wait for the fingers after a width change
BACK_OFF = 0.05  # [m] retreat from a released handle
SETTLE = 0.3  # [s] for the arm to catch up with its command against a resisting joint


@dataclass(frozen=True)
class Waypoint:
    """One leg of a primitive: move to ``T_world_tcp`` (then set the gripper, then wait)."""

    T_world_tcp: Array
    gripper_width: float | None = None  # set once the pose is reached
    hold: float = 0.0  # [s] wait after reaching (and setting the gripper)
    contact: bool = False  # the fingers may touch the intent's allowed objects
    label: str = ""
    tolerance: float = 0.002  # [m] position tolerance to count as reached (the rotation's: see FineConfig)


def closest_symmetric(T_target: Array, R_current: Array, solve: Callable[[Array], Any] | None = None) -> Array:
    """Of the target and the target turned by π about its tool axis (z), the one nearer ``R_current``;
    with ``solve`` (IK from the arm's configuration: a solution or None), the other one when only it is reached."""
    flipped = T_target.copy()
    flipped[:3, :3] = T_target[:3, :3] @ rz(np.pi)
    a = rotation_angle(R_current.T @ T_target[:3, :3])
    b = rotation_angle(R_current.T @ flipped[:3, :3])
    near, far = (flipped, T_target) if b < a else (T_target, flipped)
    if solve is not None and solve(near) is None and solve(far) is not None:
        return far
    return near


def _shifted(T: Array, offset: np.ndarray) -> Array:
    out = T.copy()
    out[:3, 3] = T[:3, 3] + offset
    return out


def expand(
    intent: Intent,
    T_current: Array,
    open_width: float,
    symmetric_gripper: bool = True,
    solve: Callable[[Array], Any] | None = None,
) -> list[Waypoint]:
    """Waypoints that realize ``intent`` from the current TCP pose ``T_current`` (``solve``: see
    :func:`closest_symmetric`)."""
    T = np.asarray(intent.T_world_tcp, dtype=float)
    if symmetric_gripper and intent.primitive is not Primitive.RELEASE:
        T = closest_symmetric(T, T_current[:3, :3], solve)
    approach = np.asarray(intent.approach, dtype=float)
    approach = approach / max(np.linalg.norm(approach), 1e-9)
    up = np.array([0.0, 0.0, 1.0])
    direction = np.asarray(intent.direction, dtype=float)
    if np.linalg.norm(direction) > 1e-9:
        direction = direction / np.linalg.norm(direction)
    width = intent.gripper_width
    p = intent.primitive
    if p is Primitive.REACH:
        hold = GRIPPER_SETTLE if width is not None else 0.0
        return [Waypoint(T, width, hold, bool(intent.allowed_contacts), "reach", 0.001)]
    if p is Primitive.GRASP:
        return [
            Waypoint(_shifted(T, -PRE_GRASP * approach), open_width, 0.0, label="pre-grasp", tolerance=VIA),
            Waypoint(T, width if width is not None else 0.0, GRIPPER_SETTLE, True, "grasp", 0.001),
            Waypoint(_shifted(T, LIFT * up), None, 0.0, True, "lift"),
        ]
    if p is Primitive.PLACE:
        rise = T[2, 3] + ABOVE - T_current[2, 3]
        carry = []  # the held object is no obstacle the QP avoids: it must not sweep through what lies between
        if rise > CARRY_BELOW:
            carry = [Waypoint(_shifted(T_current, rise * up), None, 0.0, True, "carry", VIA)]
        return [
            *carry,
            Waypoint(_shifted(T, ABOVE * up), None, 0.0, True, "above"),
            Waypoint(T, width if width is not None else open_width, GRIPPER_SETTLE, True, "place", 0.001),
            Waypoint(_shifted(T, ABOVE * up), None, 0.0, True, "retreat"),
        ]
    if p is Primitive.PUSH:
        start = _shifted(T, -BEHIND * direction)
        end = _shifted(T, intent.distance * direction)
        if float(approach @ direction) > 0.5:  # pushing along the approach (a drawer shut): straight in and out
            return [
                Waypoint(start, width, GRIPPER_SETTLE if width is not None else 0.0, label="behind"),
                Waypoint(end, open_width, GRIPPER_SETTLE, True, "push"),  # open: let go of a wedged handle
                Waypoint(_shifted(end, -BACK_OFF * direction - BEHIND * direction), None, 0.0, True, "back off"),
            ]
        return [
            Waypoint(_shifted(start, ABOVE * up), width, 0.0, label="above"),
            Waypoint(start, None, 0.0, True, "behind"),
            Waypoint(_shifted(T, intent.distance * direction), None, 0.0, True, "push"),
            Waypoint(_shifted(T, intent.distance * direction + ABOVE * up), None, 0.0, True, "retreat"),
        ]
    if p is Primitive.PULL:
        end = _shifted(T, intent.distance * direction)
        return [
            Waypoint(_shifted(T, -PRE_GRASP * approach), open_width, 0.0, label="pre-grasp", tolerance=VIA),
            Waypoint(T, width if width is not None else 0.0, GRIPPER_SETTLE, True, "grasp handle", HANDLE),
            Waypoint(end, None, SETTLE, True, "pull"),
            Waypoint(end, open_width, GRIPPER_SETTLE, True, "let go"),
            Waypoint(_shifted(end, -BACK_OFF * approach), None, 0.0, True, "back off"),
        ]
    if p is Primitive.PRESS:
        return [
            Waypoint(_shifted(T, ABOVE * up), 0.0, 0.0, label="above"),
            Waypoint(T, None, 0.2, True, "press", 0.001),
            Waypoint(_shifted(T, ABOVE * up), None, 0.0, True, "retreat"),
        ]
    # RELEASE: open where we are, then retreat against the approach
    here = np.asarray(T_current, dtype=float)
    return [
        Waypoint(here, width if width is not None else open_width, GRIPPER_SETTLE, True, "open"),
        Waypoint(_shifted(here, -PRE_GRASP * approach), None, 0.0, True, "retreat"),
    ]
