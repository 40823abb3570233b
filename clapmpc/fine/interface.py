"""What goes in and out of the fine stage (:mod:`clapmpc.fine.stage`, which re-exports all of it).

Its settings (:class:`FineConfig`), the robot state it reads every tick (:class:`RobotState`), the
command it sends back (:class:`Command`) and the status that command carries (:class:`Status`), and
the checks of what comes in: :func:`check_state` (a measured state), :func:`check_workspace` (an
intent's target against the arm's reach, :func:`arm_reach`) and :func:`checked_width` (an intent's
gripper width against the robot's gripper).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import StrEnum

import numpy as np
import pinocchio as pin

from clapmpc.errors import ConfigError, ObservationError, TargetError
from clapmpc.fine.backends import IKConfig
from clapmpc.intent import Intent
from clapmpc.robot.model import RobotModel

GRIPPER_WIDTH_TOLERANCE = 1e-3  # [m] an intent's width this far outside the gripper's range is clipped into it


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
    resynced: bool = False  # this tick restarted the command from the measured state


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
    refine_until: float = 0.01  # [m] a refined waypoint this close to the TCP is committed: no more calls
    refine_for: float = 3.0  # [s] a refiner steers one segment at most this long; then its last target holds
    max_refinement: float = 0.10  # [m] a refinement that moves a waypoint farther is refused (TargetError)
    resync_error: float = 0.05  # [rad] largest |measured − commanded| arm joint before a resync; inf disables
    stall_rotation: float = 2e-3  # [rad] rotation progress that counts within stall_time while resyncing
    joint_tolerance: float = 1e-3  # [rad] largest joint error of a finished joint-space move that counts as reached
    joint_stall_progress: float = 1e-3  # [rad] progress of a joint-space move's largest joint error within stall_time
    # [m/s] fastest any part of the arm moves in a joint-space move (the collision dampers must be able to stop
    # it in time); None: the TCP's linear velocity limit of the robot spec
    joint_point_speed: float | None = None

    def __post_init__(self) -> None:
        if not self.resync_error > 0.0:
            raise ConfigError(f"FineConfig.resync_error must be > 0 [rad] (inf disables it), got {self.resync_error}")
        if not self.stall_rotation >= 0.0:
            raise ConfigError(f"FineConfig.stall_rotation must be ≥ 0 [rad], got {self.stall_rotation}")
        if self.joint_point_speed is not None and not 0.0 < self.joint_point_speed < math.inf:
            raise ConfigError(
                f"FineConfig.joint_point_speed must be > 0 [m/s] and finite, or None; got {self.joint_point_speed}"
            )


def check_state(state: RobotState, dof: int) -> None:
    """Raise :class:`ObservationError` unless the gripper width [m] and ``dq`` [rad/s], where given, are finite.

    (A measured ``q`` is checked where the fine stage compares it with its command, naming the joint.)
    """
    width = state.gripper_width
    if width is not None and not math.isfinite(width):
        raise ObservationError(f"gripper width is {width} m; expected a finite width or None")
    dq = state.dq
    # every tick: one dot product says "finite" for all but huge or non-finite values; those are looked at closely
    if dq is not None and not (isinstance(dq, np.ndarray) and dq.shape == (dof,) and math.isfinite(dq @ dq)):
        check_joints(dq, dof, "measured arm joint velocities [rad/s]")


def check_joints(values: np.ndarray, dof: int, what: str) -> np.ndarray:
    """``values`` as a float array; :class:`ObservationError` naming ``what`` unless they are ``dof`` finite numbers."""
    v = np.asarray(values, dtype=float)
    if v.shape != (dof,) or not np.isfinite(v).all():
        raise ObservationError(f"{what}: expected {dof} finite values, got {v.tolist()}")
    return v


def checked_width(intent: Intent, robot: RobotModel) -> Intent:
    """``intent`` with its gripper width [m] inside the robot's gripper range (clipped within the tolerance).

    Raises:
        TargetError: a width for a robot without a gripper, or one farther than
            :data:`GRIPPER_WIDTH_TOLERANCE` outside ``[closed_width, open_width]``.
    """
    width = intent.gripper_width
    if width is None:
        return intent
    gripper = robot.spec.gripper
    what = f"{intent.primitive.value}: gripper width {width!r} m"
    if gripper is None:
        raise TargetError(f"{what} given, but {robot.name} has no gripper; expected gripper_width None")
    low, high = sorted((gripper.closed_width, gripper.open_width))
    if not low - GRIPPER_WIDTH_TOLERANCE <= width <= high + GRIPPER_WIDTH_TOLERANCE:
        raise TargetError(
            f"{what} is outside the gripper range of {robot.name}: expected [{low}, {high}] m "
            f"(± {GRIPPER_WIDTH_TOLERANCE} m)"
        )
    if low <= width <= high:
        return intent
    return replace(intent, gripper_width=min(max(width, low), high))


def arm_reach(robot: RobotModel, samples: int = 400) -> tuple[np.ndarray, float]:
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


def check_workspace(intent: Intent, robot_name: str, shoulder: np.ndarray, reach: float, factor: float) -> None:
    """Raise :class:`TargetError` if the intent's target lies farther than ``factor × reach`` [m] from ``shoulder``."""
    distance = float(np.linalg.norm(intent.T_world_tcp[:3, 3] - shoulder))
    limit = factor * reach
    if distance > limit:
        p = np.round(intent.T_world_tcp[:3, 3], 3).tolist()
        raise TargetError(
            f"{intent.primitive.value} target {p} is {distance:.2f} m from the shoulder; the workspace of "
            f"{robot_name} ends at {limit:.2f} m ({factor} × its reach {reach:.2f} m)"
        )
