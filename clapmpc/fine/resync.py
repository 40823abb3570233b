"""The measured arm against the commanded one: when the fine stage resyncs, and whether a held arm still moves.

The fine stage integrates its own command; every tick :class:`ArmSync` compares the measured arm
joints with it. Past ``FineConfig.resync_error`` [rad] on any joint it validates the measurement
(:class:`~clapmpc.errors.ObservationError` for a non-finite joint), counts the resync and hands back
the state to restart from: the measured joints clipped to the joint limits, the measured velocity
clipped to the velocity limits (zero when missing or malformed).

On the ticks that resync it also keeps the held-progress marks: the measured position [m] and
rotation [rad] errors to the target must keep shrinking (by ``stall_progress`` or ``stall_rotation``
from their last marks) within ``stall_time`` [s], or the held arm counts as stalled.
"""

from __future__ import annotations

import numpy as np

from clapmpc.errors import ObservationError
from clapmpc.fine.interface import FineConfig
from clapmpc.geometry.se3 import pose_error
from clapmpc.robot.model import RobotModel


class ArmSync:
    """The resync bookkeeping of one fine stage (see the module docstring)."""

    def __init__(self, robot: RobotModel, config: FineConfig):
        self.robot = robot
        self.config = config
        self.resyncs = 0  # how many ticks restarted the command from the measured state
        self._gap = np.zeros(robot.dof)  # |measured − commanded| of the last tick [rad]
        self._held_dp: float = np.inf  # measured position error at a resync to improve on [m]
        self._held_dr: float = np.inf  # measured rotation error at a resync to improve on [rad]
        self._held_since: float = 0.0  # elapsed time of the last measured progress at a resync [s]

    def reset(self) -> None:
        """Forget the resyncs counted and the held progress (a fresh start)."""
        self.resyncs = 0
        self.reset_held()

    def restart_state(
        self, q_measured: np.ndarray, dq_measured: np.ndarray | None, q_command: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """(joints [rad], velocities [rad/s]) to restart the command from, or None within ``resync_error``.

        Counts the resync when there is one.

        Raises:
            ObservationError: ``q_measured`` has the wrong length, or (past ``resync_error``) a non-finite value.
        """
        q = np.asarray(q_measured, dtype=float)
        if q.shape != self._gap.shape:
            raise ObservationError(f"measured arm joints: expected {self.robot.dof} values, got shape {q.shape}")
        gap = self._gap
        np.subtract(q, q_command, out=gap)
        np.abs(gap, out=gap)
        if gap.max() <= self.config.resync_error:  # False for NaN as well
            return None
        bad = np.flatnonzero(~np.isfinite(q))
        if bad.size:
            i = int(bad[0])
            raise ObservationError(f"measured arm joint {self.robot.spec.arm.joints[i]!r} (index {i}) is {q[i]}")
        self.resyncs += 1
        dq = None if dq_measured is None else np.asarray(dq_measured, dtype=float)
        if dq is None or dq.shape != q.shape or not np.all(np.isfinite(dq)):
            dq = np.zeros(self.robot.dof)
        else:
            v = self.robot.velocity_limits
            dq = np.clip(dq, -v, v)
        return np.clip(q, self.robot.lower, self.robot.upper), dq

    def mark_progress(self, T_world_tcp: np.ndarray, T_world_target: np.ndarray, elapsed: float) -> None:
        """Note the measured error at a resync: progress if it fell below its mark; pushed back, the mark rises."""
        dp, dr = pose_error(T_world_tcp, T_world_target)
        closer = dp < self._held_dp - self.config.stall_progress
        turned = dr < self._held_dr - self.config.stall_rotation
        if closer or turned:
            self._held_since = elapsed
        if closer or dp > self._held_dp:
            self._held_dp = dp
        if turned or dr > self._held_dr:
            self._held_dr = dr

    def reset_held(self) -> None:
        """Forget the measured progress of earlier resyncs (a new target)."""
        self._held_dp = self._held_dr = np.inf
        self._held_since = 0.0

    def held_too_long(self, elapsed: float) -> bool:
        """Has the arm, resyncing, made no measured progress for longer than ``stall_time`` [s] by ``elapsed`` [s]?

        Asked on the ticks that resync, so a held arm stops at the first resync past ``stall_time``.
        """
        return elapsed - self._held_since > self.config.stall_time
