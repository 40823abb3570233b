"""The contract every IK backend keeps, and the settings they share."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import pinocchio as pin

from clapmpc.errors import ConfigError
from clapmpc.fine.kernels import velocity_box
from clapmpc.fine.obstacles import Obstacle
from clapmpc.robot.model import RobotModel


@dataclass(frozen=True)
class IKConfig:
    """Weights, gains and limits of the differential IK (the same for every backend).

    Units: gains in 1/s; weights are relative (position error in m, orientation in rad).
    """

    position_weight: float = 1.0  # [cost] / [m/s]²
    orientation_weight: float = 0.1  # [cost] / [rad/s]²
    position_gain: float = 30.0  # [1/s]: twist feedback on the pose error
    orientation_gain: float = 30.0  # [1/s]
    posture_weight: float = 1e-3  # [cost] / [rad/s]²
    posture_gain: float = 1.0  # [1/s]
    damping: float = 1e-5  # [cost] / [rad/s]²
    limit_gain: float = 0.5  # fraction of the distance to a joint limit that one tick may cover
    influence_distance: float = 0.05  # [m]
    safety_distance: float = 0.005  # [m]
    collision_gain: float = 20.0  # [1/s]: approach speed ≤ gain · (d − d_safe)
    self_collision: bool = True
    slack_weight: float = 1e6  # [cost] / [m/s]² of a relaxed collision row
    nominal: tuple[float, ...] | None = None  # posture target [rad]; default: the robot's home


@dataclass(frozen=True)
class IKTarget:
    """Where the TCP should be now and how it should be moving (world frame), or a joint-space target.

    With ``q_ref`` (a joint-space move) the task is the joint velocity ``q̇ = (q_ref − q) / dt``
    [rad/s] instead of the TCP twist: the joint reference's own step to where it is one tick
    from now, plus its tracking error closed within the tick. The limits and collision rows are
    the same as a Cartesian target's; ``T_world_tcp`` and ``twist`` are then not used.
    """

    T_world_tcp: np.ndarray
    twist: np.ndarray = field(default_factory=lambda: np.zeros(6))  # [v (m/s); ω (rad/s)]
    q_ref: np.ndarray | None = None  # arm joints the reference reaches at the end of this tick [rad]


@dataclass
class IKResult:
    """One tick's answer."""

    dq: np.ndarray  # arm joint velocity [rad/s]
    feasible: bool = True  # False: the constrained QP had no solution; ``dq`` brakes
    min_distance: float = float("inf")  # closest pair within the influence distance [m]
    active_pairs: int = 0  # collision rows in the QP


class IKBackend(Protocol):
    """Differential IK with limits and collision avoidance.

    Every backend takes the arm configuration and velocity and a target, and returns an arm
    joint velocity that respects position, velocity and acceleration limits and keeps every
    watched pair at least ``safety_distance`` apart.
    """

    name: str

    def solve(self, q: np.ndarray, dq: np.ndarray, target: IKTarget, dt: float) -> IKResult: ...

    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None: ...

    def move_obstacle(self, name: str, T_world_obstacle: np.ndarray) -> None: ...

    def allow_contacts(self, obstacles: Iterable[str]) -> None: ...

    def set_gripper(self, width: float) -> None: ...

    def attach(self, held: Obstacle | None) -> None: ...


class BackendBase(ABC):
    """The construction every backend shares: the robot, the IK settings and the QP solver's name.

    Args:
        robot: the robot to drive.
        obstacles: the world's obstacles (see :meth:`IKBackend.set_obstacles`).
        config: weights, gains and limits; default :class:`IKConfig`.
        solver: the QP solver (a qpsolvers name); a backend with its own solver keeps it unused.
    """

    name: str

    def __init__(
        self,
        robot: RobotModel,
        obstacles: Sequence[Obstacle] = (),
        config: IKConfig | None = None,
        solver: str = "daqp",
    ):
        self.robot = robot
        self.config = config or IKConfig()
        self.solver_name = solver
        self._setup(obstacles)

    @abstractmethod
    def _setup(self, obstacles: Sequence[Obstacle]) -> None:
        """Build the backend's own models and solver for ``self.robot`` and ``obstacles``."""

    def attach(self, held: Obstacle | None) -> None:
        """Carry ``held`` (pose relative to the TCP) in the collision model as part of the hand, or nothing.

        Raises:
            ConfigError: this backend cannot carry objects (every built-in backend can).
        """
        if held is not None:
            raise ConfigError(
                f"the {self.name} IK backend cannot carry a held object in its collision model; "
                "use one of the built-in backends (pinocchio, mink, placo)"
            )


def lead_pose(target: IKTarget, horizon: float) -> np.ndarray:
    """The reference pose moved ahead along its twist by ``horizon`` seconds.

    For backends that only take a pose target (mink, placo): if a backend closes the pose
    error at rate ``K`` [1/s], aiming at ``exp(ξ/K) · T_ref`` adds the reference twist ``ξ``
    to its feedback, to first order (``horizon = 1/K``; ``dt`` for one that closes it in a tick).
    """
    T = target.T_world_tcp.copy()
    T[:3, 3] += target.twist[:3] * horizon
    T[:3, :3] = pin.exp3(target.twist[3:] * horizon) @ T[:3, :3]
    return T


class VelocityBounds:
    """Box on the next joint velocity from position, velocity and acceleration limits.

    Position and velocity limits are hard. Where the acceleration limit cannot be met
    without leaving them, it is dropped for that joint (rare: the references respect it).
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, v_max: np.ndarray, a_max: np.ndarray, limit_gain: float):
        self.lower, self.upper = np.asarray(lower, float), np.asarray(upper, float)
        self.v_max, self.a_max = np.asarray(v_max, float), np.asarray(a_max, float)
        self.limit_gain = limit_gain
        self._dt = -1.0

    def __repr__(self) -> str:
        return f"VelocityBounds(dof={self.lower.size}, limit_gain={self.limit_gain})"

    def __call__(self, q: np.ndarray, dq: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) bound on the next joint velocity [rad/s]; fresh arrays."""
        lb, ub = np.empty_like(self.lower), np.empty_like(self.lower)
        self.into(q, dq, dt, lb, ub)
        return lb, ub

    def into(self, q: np.ndarray, dq: np.ndarray, dt: float, lb: np.ndarray, ub: np.ndarray) -> None:
        """Write the bounds into ``lb`` and ``ub``."""
        if dt != self._dt:
            self._dt = dt
            self._k = self.limit_gain / dt
            self._lo_k, self._hi_k = self.lower * self._k, self.upper * self._k
            self._da = self.a_max * dt
        velocity_box(q, dq, self._lo_k, self._hi_k, self._k, self.v_max, self._da, lb, ub)


class WrappedSolverBackend(BackendBase):
    """A backend that drives another library's solver (mink, placo).

    It keeps what that library does not: the obstacles the fingers may touch (``_allowed``), the
    gripper width (``_width``, [m]) and velocity bounds whose limit gain is 1 (``_bounds``: the
    library integrates one whole tick). Subclasses build their own models in :meth:`_build`.
    """

    def _setup(self, obstacles: Sequence[Obstacle]) -> None:
        robot = self.robot
        self._allowed: set[str] = set()
        self._width = robot.spec.gripper.open_width if robot.spec.gripper is not None else 0.0
        self._bounds = VelocityBounds(robot.lower, robot.upper, robot.velocity_limits, robot.acceleration_limits, 1.0)
        self._build(obstacles)

    @abstractmethod
    def _build(self, obstacles: Sequence[Obstacle]) -> None:
        """Build the wrapped library's models and solver for ``self.robot`` and ``obstacles``."""
