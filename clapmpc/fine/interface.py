"""What goes in and out of the fine stage (:mod:`clapmpc.fine.stage`, which re-exports all of it).

Its settings (:class:`FineConfig`), the robot state it reads every tick (:class:`RobotState`), the
command it sends back (:class:`Command`) and the status that command carries (:class:`Status`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from clapmpc.errors import ConfigError
from clapmpc.fine.backends import IKConfig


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

    def __post_init__(self) -> None:
        if not self.resync_error > 0.0:
            raise ConfigError(f"FineConfig.resync_error must be > 0 [rad] (inf disables it), got {self.resync_error}")
        if not self.stall_rotation >= 0.0:
            raise ConfigError(f"FineConfig.stall_rotation must be ≥ 0 [rad], got {self.stall_rotation}")
