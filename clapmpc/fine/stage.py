"""The fine stage: an intent in, joint targets out, every control tick.

    intent ──expand──► waypoints ──ruckig──► reference pose + twist ──IK backend──► q̇ ──► q

The IK integrates its own commanded configuration (clipped to the joint limits, so the command
never leaves them); the robot's position servos follow it. Status each tick: ``tracking``,
``reached`` (every waypoint done), ``blocked`` (stalled against an obstacle, or past the
intent's timeout), ``unreachable`` (stalled with no obstacle in the way: outside the arm's
reach or its joint limits), ``infeasible`` (the constrained QP had no solution: braking).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
import pinocchio as pin

from clapmpc.errors import TargetError
from clapmpc.fine.alignment import Waypoint, expand
from clapmpc.fine.backends import IKConfig, IKTarget, make_backend
from clapmpc.fine.collision import CollisionModel
from clapmpc.fine.obstacles import Obstacle
from clapmpc.fine.reference import JointReference, PoseReference
from clapmpc.geometry.se3 import pose_error
from clapmpc.intent import Intent
from clapmpc.robot.model import RobotModel


class Status(StrEnum):
    IDLE = "idle"
    TRACKING = "tracking"
    REACHED = "reached"
    BLOCKED = "blocked"
    UNREACHABLE = "unreachable"
    INFEASIBLE = "infeasible"


@dataclass
class RobotState:
    """What the fine stage reads from the robot: arm joints [rad], velocities [rad/s], gripper [m]."""

    q: np.ndarray
    dq: np.ndarray | None = None
    gripper_width: float | None = None


@dataclass
class Command:
    """What the fine stage sends: joint targets, their velocity (feed-forward), gripper width."""

    q: np.ndarray
    dq: np.ndarray
    gripper_width: float | None
    status: Status
    waypoint: int = 0
    label: str = ""
    min_distance: float = float("inf")


@dataclass(frozen=True)
class FineConfig:
    """Settings of the fine stage (the IK's own are in ``ik``)."""

    backend: str = "pinocchio"
    solver: str = "daqp"
    ik: IKConfig = field(default_factory=IKConfig)
    workspace_factor: float = 1.25  # targets farther than this × the arm's reach are rejected
    stall_time: float = 0.5  # [s] without progress before blocked/unreachable
    stall_progress: float = 2e-4  # [m] progress that counts within stall_time
    rotation_tolerance: float = np.deg2rad(0.5)  # [rad] for the final waypoint
    via_rotation_tolerance: float = np.deg2rad(3.0)  # [rad] for the waypoints before it


class FineStage:
    """Tracks intents on one robot at control rate (see the module docstring)."""

    def __init__(
        self, robot: RobotModel, obstacles: Sequence[Obstacle] = (), config: FineConfig | None = None, dt: float = 0.002
    ):
        self.robot = robot
        self.config = config = config or FineConfig()
        self.dt = dt
        self.backend = make_backend(config.backend, robot, obstacles, config.ik, config.solver)
        self._probe = CollisionModel(robot, obstacles, self_collision=config.ik.self_collision)
        tcp = robot.spec.tcp
        self.reference = PoseReference(
            (tcp.linear_velocity, tcp.linear_acceleration, tcp.linear_jerk),
            (tcp.angular_velocity, tcp.angular_acceleration, tcp.angular_jerk),
            dt,
        )
        self._shoulder, self.reach = _reach(robot)
        self._joint_ref = JointReference(
            robot.velocity_limits, robot.acceleration_limits, robot.jerk_limits, dt, robot.lower, robot.upper
        )
        g = robot.spec.gripper
        self.open_width = g.open_width if g is not None else 0.0
        self.reset(robot.home)

    def __repr__(self) -> str:
        return f"FineStage(robot={self.robot.name!r}, backend={self.backend!r}, dt={self.dt})"

    # -- lifecycle ------------------------------------------------------------------------
    def reset(self, q: np.ndarray, gripper_width: float | None = None) -> None:
        """Start at rest at ``q`` with no intent."""
        self.q = np.clip(np.asarray(q, dtype=float), self.robot.lower, self.robot.upper)
        self.dq = np.zeros(self.robot.dof)
        self.gripper = self.open_width if gripper_width is None else gripper_width
        self._backend_gripper = float("nan")  # the width the backend's collision model holds [m]
        self._set_backend_gripper(self.gripper)
        self.reference.reset(self.robot.tcp_pose(self.q, self.gripper))
        self.intent: Intent | None = None
        self.waypoints: list[Waypoint] = []
        self.index = 0
        self.status = Status.IDLE
        self._contacts: tuple[str, ...] | None = None
        self._set_contacts(())

    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        self.backend.set_obstacles(obstacles)
        self._backend_gripper = float("nan")  # a rebuilt backend holds its default width
        self._set_backend_gripper(self.gripper)
        self._probe.set_obstacles(obstacles)
        self._contacts = None
        self._set_contacts(self._wanted_contacts())

    def move_obstacle(self, name: str, T_world_obstacle: np.ndarray) -> None:
        """Move an obstacle (one being carried, say) without rebuilding anything."""
        self.backend.move_obstacle(name, T_world_obstacle)
        self._probe.move_obstacle(name, T_world_obstacle)

    def set_intent(self, intent: Intent) -> list[Waypoint]:
        """Validate ``intent``, expand it into waypoints and start on the first.

        Raises:
            TargetError: a non-finite value, or a target outside the workspace.
        """
        intent.validate()
        distance = float(np.linalg.norm(intent.T_world_tcp[:3, 3] - self._shoulder))
        limit = self.config.workspace_factor * self.reach
        if distance > limit:
            p = np.round(intent.T_world_tcp[:3, 3], 3).tolist()
            raise TargetError(
                f"{intent.primitive.value} target {p} is {distance:.2f} m from the shoulder; the workspace of "
                f"{self.robot.name} ends at {limit:.2f} m "
                f"({self.config.workspace_factor} × its reach {self.reach:.2f} m)"
            )
        self.intent = intent
        if intent.q_target is not None:  # a jerk-limited joint-space move (a retract), no IK
            q_target = np.asarray(intent.q_target, dtype=float)
            self._joint_ref.reset(self.q, self.dq)
            self._joint_ref.set_target(q_target)  # raises TargetError outside the joint limits
            self.waypoints = [Waypoint(self.robot.tcp_pose(q_target, self.gripper), None, 0.0, False, "joint move")]
            self.index, self.status, self.elapsed = 0, Status.TRACKING, 0.0
            return self.waypoints
        T_now = self.robot.tcp_pose(self.q, self.gripper)
        self.waypoints = expand(intent, T_now, self.open_width, self.robot.gripper is not None)
        self._start(0)
        return self.waypoints

    # -- per tick -------------------------------------------------------------------------
    def step(self, state: RobotState | None = None, dt: float | None = None) -> Command:
        """One control tick: advance the reference, solve the IK, integrate the command."""
        dt = self.dt if dt is None else dt
        if state is not None and state.gripper_width is not None:
            self._set_backend_gripper(state.gripper_width)
        if self.status in (Status.IDLE, Status.REACHED) or not self.waypoints:
            self.dq[:] = 0.0
            return self._command(float("inf"))
        if self.intent is not None and self.intent.q_target is not None:
            return self._joint_step(dt)
        T_ref, twist = self.reference.step()
        result = self.backend.solve(self.q, self.dq, IKTarget(T_ref, twist), dt)
        self.dq = result.dq
        self.q = np.clip(self.q + self.dq * dt, self.robot.lower, self.robot.upper)
        self.elapsed += dt
        self._update_status(result.feasible, dt)
        return self._command(result.min_distance)

    def _joint_step(self, dt: float) -> Command:
        q, dq = self._joint_ref.step()
        self.q, self.dq = np.clip(q, self.robot.lower, self.robot.upper), dq.copy()
        self.elapsed += dt
        if self._joint_ref.finished:
            self.status = Status.REACHED
            self.reference.reset(self.robot.tcp_pose(self.q, self.gripper))
        return self._command(float("inf"))

    def _command(self, min_distance: float) -> Command:
        label = self.waypoints[self.index].label if self.waypoints else ""
        return Command(self.q.copy(), self.dq.copy(), self.gripper, self.status, self.index, label, min_distance)

    # -- internals ------------------------------------------------------------------------
    def _start(self, index: int) -> None:
        self.index = index
        wp = self.waypoints[index]
        self.reference.set_target(wp.T_world_tcp)
        self._set_contacts(self._wanted_contacts())
        self.status = Status.TRACKING
        self.elapsed = getattr(self, "elapsed", 0.0) if index else 0.0
        self._hold_left: float | None = None
        self._best_error = np.inf
        self._since_progress = 0.0

    def _near_obstacle(self) -> bool:
        """Is anything watched within the influence distance? (Asked once, when the arm stalls.)"""
        self._probe.allow_contacts(self._contacts or ())
        d = self._probe.distances(self.robot.full_q(self.q, self.gripper))
        return bool(d.size and d.min() < self.config.ik.influence_distance)

    def _wanted_contacts(self) -> tuple[str, ...]:
        if self.intent is None or not self.waypoints:
            return ()
        return self.intent.allowed_contacts if self.waypoints[self.index].contact else ()

    def _set_backend_gripper(self, width: float) -> None:
        if width != self._backend_gripper:  # at rest the measured width repeats: nothing to move
            self.backend.set_gripper(width)
            self._backend_gripper = width

    def _set_contacts(self, names: tuple[str, ...]) -> None:
        if names != self._contacts:
            self.backend.allow_contacts(names)
            self._contacts = names

    def _update_status(self, feasible: bool, dt: float) -> None:
        wp = self.waypoints[self.index]
        last = self.index == len(self.waypoints) - 1
        if self._hold_left is not None:  # pose reached: gripper set, waiting
            self._hold_left -= dt
            if self._hold_left <= 0.0:
                if last:
                    self.status = Status.REACHED
                else:
                    self._start(self.index + 1)
            return
        dp, dr = pose_error(self.robot.tcp_pose(self.q, self.gripper), wp.T_world_tcp)
        rot_tol = self.config.rotation_tolerance if last else self.config.via_rotation_tolerance
        if self.reference.finished and dp <= wp.tolerance and dr <= rot_tol:
            if wp.gripper_width is not None and wp.gripper_width != self.gripper:
                self.gripper = wp.gripper_width
                self._set_backend_gripper(self.gripper)  # its collision model moves the fingers too
            self._hold_left = wp.hold
            if wp.hold <= 0.0:
                self._hold_left = None
                if last:
                    self.status = Status.REACHED
                else:
                    self._start(self.index + 1)
            return
        timed_out = self.intent is not None and self.elapsed > self.intent.timeout
        if not feasible and not timed_out:
            self.status = Status.INFEASIBLE
            return
        if dp < self._best_error - self.config.stall_progress:
            self._best_error = dp
            self._since_progress = 0.0
        else:
            self._since_progress += dt
        if self.status in (Status.BLOCKED, Status.UNREACHABLE):
            return  # holding where it stopped (see below) until the next intent
        if (self.reference.finished and self._since_progress > self.config.stall_time) or timed_out:
            self.status = Status.BLOCKED if timed_out or self._near_obstacle() else Status.UNREACHABLE
            # stop pushing towards a target it cannot reach: hold the current pose and come to rest
            self.reference.reset(self.robot.tcp_pose(self.q, self.gripper))
        else:
            self.status = Status.TRACKING


def _reach(robot: RobotModel, samples: int = 400) -> tuple[np.ndarray, float]:
    """(shoulder position, farthest TCP distance from it over random configurations) [m]."""
    rng = np.random.default_rng(0)
    shoulder_joint = robot.model.getJointId(robot.spec.arm.joints[0])
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, robot.full_q(robot.home))
    shoulder = np.asarray(data.oMi[shoulder_joint].translation).copy()
    far = max(
        float(np.linalg.norm(robot.tcp_pose(robot.random_configuration(rng))[:3, 3] - shoulder)) for _ in range(samples)
    )
    return shoulder, far
