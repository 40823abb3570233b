"""What every policy offers the episode loop, and the registry of policies.

A policy turns observations into joint targets, one control tick at a time. The episode loop
(:mod:`clapmpc.eval.episode`) drives any registered policy through :class:`Policy`; a new policy
(a flat one, say) is one module with a class of this shape and one line in :data:`POLICIES`,
built as ``cls(robot, planner, config, obstacles, dt=dt, refiner=refiner)`` (a
:class:`~clapmpc.fine.refiner.Refiner` or None).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Protocol, runtime_checkable

import numpy as np

from clapmpc.fine.obstacles import Obstacle
from clapmpc.fine.stage import Status
from clapmpc.intent import Intent
from clapmpc.observation import Observation
from clapmpc.registry import Registry

POLICIES = Registry("policy", {"coarse_to_fine": "clapmpc.policy.runtime:CoarseToFinePolicy"})


@dataclass
class Action:
    """What the policy sends to the robot for one control tick.

    Attributes:
        q: arm joint position targets [rad]; ``dq`` their velocity feed-forward [rad/s].
        gripper: gripper width to command [m] (None: leave it).
        status: the fine stage's status this tick.
        intent: the intent being tracked (None before the first plan or after the last).
        forward_kinematics: arm joints and gripper width → the TCP pose (see :attr:`T_world_tcp`).
        label: the fine stage's waypoint being tracked ("pre-grasp", "grasp" …; "" when idle).
        min_distance: the fine stage's closest watched pair this tick [m] (inf: none within reach).
        reason: why the step stopped or failed ("blocked", "unreachable", "timeout", …; "" while fine).
    """

    q: np.ndarray
    dq: np.ndarray
    gripper: float | None
    status: Status
    intent: Intent | None
    forward_kinematics: Callable[[np.ndarray, float | None], np.ndarray] = field(repr=False)
    label: str = ""
    min_distance: float = float("inf")
    reason: str = ""

    @cached_property
    def T_world_tcp(self) -> np.ndarray:
        """The TCP pose the joint targets give (4×4, world), for arms driven in Cartesian space.

        Computed when first read: a joint-position arm never pays for it.
        """
        return self.forward_kinematics(self.q, self.gripper)


@dataclass
class StepRecord:
    """One intent's outcome: what it was, how it ended, how long it took [s of control time]."""

    text: str
    primitive: str
    status: str
    seconds: float
    attempt: int


@dataclass
class Latency:
    """Per-stage timings: coarse [ms per call], fine [µs per tick], refiner [ms per call], world [ms per refresh
    at planning ticks] and wrist [ms per refresh of the world from the wrist camera, between them]."""

    coarse_ms: list[float] = field(default_factory=list)
    fine_us: list[float] = field(default_factory=list)
    refiner_ms: list[float] = field(default_factory=list)
    world_ms: list[float] = field(default_factory=list)
    wrist_ms: list[float] = field(default_factory=list)


@runtime_checkable
class Policy(Protocol):
    """The contract of a policy (see the module docstring).

    Attributes:
        name: its registry name.
        steps: the intents carried out so far, with their outcomes.
        latency: per-stage timings.
        failure: why the last step failed (``None`` while nothing failed).
    """

    name: str
    steps: list[StepRecord]
    latency: Latency
    failure: str | None

    def reset(self, instruction: str, q: np.ndarray | None = None, gripper: float | None = None) -> None: ...

    def act(self, obs: Observation) -> Action: ...

    def hold(self) -> Action: ...

    def move_obstacle(self, name: str, T_world_obstacle: np.ndarray) -> None: ...

    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None: ...

    @property
    def done(self) -> bool: ...

    @property
    def plans_next(self) -> bool: ...

    @property
    def needs_cameras(self) -> bool: ...

    @property
    def needs_wrist(self) -> bool: ...
