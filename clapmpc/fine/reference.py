"""Online jerk-limited reference trajectories (ruckig), re-targetable every tick."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import ruckig

from clapmpc.errors import ConfigError, TargetError
from clapmpc.robot.model import RobotModel


def _advance(otg: ruckig.Ruckig, inp: ruckig.InputParameter, out: ruckig.OutputParameter) -> bool:
    """One ruckig period: the output becomes the next input. True once at the target."""
    result = otg.update(inp, out)
    out.pass_to_input(inp)
    return bool(result == ruckig.Result.Finished)


class JointReference:
    """A jerk-limited joint-space reference from the current state to a target.

    Args:
        velocity, acceleration, jerk: per-joint limits [rad/s, rad/s², rad/s³].
        dt: control period [s].
        lower, upper: position limits [rad]; targets outside them are rejected.
    """

    def __init__(
        self,
        velocity: np.ndarray,
        acceleration: np.ndarray,
        jerk: np.ndarray,
        dt: float,
        lower: np.ndarray | None = None,
        upper: np.ndarray | None = None,
    ):
        self.dof = len(velocity)
        self.dt = dt
        self.lower = None if lower is None else np.asarray(lower, dtype=float)
        self.upper = None if upper is None else np.asarray(upper, dtype=float)
        self._otg = ruckig.Ruckig(self.dof, dt)
        self._inp = ruckig.InputParameter(self.dof)
        self._out = ruckig.OutputParameter(self.dof)
        self._velocity = np.asarray(velocity, dtype=float)
        self._speed_scale = 1.0
        self._inp.max_velocity = self._velocity
        self._inp.max_acceleration = np.asarray(acceleration, dtype=float)
        self._inp.max_jerk = np.asarray(jerk, dtype=float)
        self._finished = True

    def __repr__(self) -> str:
        return f"JointReference(dof={self.dof}, dt={self.dt})"

    @property
    def speed_scale(self) -> float:
        """The fraction (0, 1] of the velocity limits the reference moves at; kept until set again."""
        return self._speed_scale

    @speed_scale.setter
    def speed_scale(self, scale: float) -> None:
        if not 0.0 < scale <= 1.0:
            raise ConfigError(f"JointReference.speed_scale must be in (0, 1], got {scale}")
        self._speed_scale = float(scale)
        self._inp.max_velocity = self._velocity * scale

    def reset(self, q: np.ndarray, dq: np.ndarray | None = None) -> None:
        """Start at rest (or with velocity ``dq``) at ``q``; the target is ``q`` itself."""
        self._inp.current_position = np.asarray(q, dtype=float)
        self._inp.current_velocity = np.zeros(self.dof) if dq is None else np.asarray(dq, dtype=float)
        self._inp.current_acceleration = np.zeros(self.dof)
        self.set_target(q)

    def set_target(self, q_target: np.ndarray) -> None:
        """Move towards ``q_target`` (reached at rest); may be called every tick."""
        q_target = np.asarray(q_target, dtype=float)
        if q_target.shape != (self.dof,) or not np.all(np.isfinite(q_target)):
            raise TargetError(f"joint target must be {self.dof} finite numbers, got {q_target}")
        if self.lower is not None and self.upper is not None:
            bad = np.flatnonzero((q_target < self.lower - 1e-9) | (q_target > self.upper + 1e-9))
            if bad.size:
                i = int(bad[0])
                raise TargetError(
                    f"joint {i} target {q_target[i]:.4f} outside [{self.lower[i]:.4f}, {self.upper[i]:.4f}]"
                )
        self._inp.target_position = q_target
        self._inp.target_velocity = np.zeros(self.dof)
        self._inp.target_acceleration = np.zeros(self.dof)
        self._finished = False

    def step(self) -> tuple[np.ndarray, np.ndarray]:
        """Advance one period; return (position, velocity) of the reference."""
        if not self._finished:
            self._finished = _advance(self._otg, self._inp, self._out)
        return np.asarray(self._inp.current_position), np.asarray(self._inp.current_velocity)

    @property
    def finished(self) -> bool:
        """True once the reference rests at the target."""
        return self._finished


def path_speed_scale(
    robot: RobotModel, q_from: np.ndarray, q_to: np.ndarray, point_speed: float, samples: int = 8, reach: float = 0.1
) -> float:
    """The fraction of the joint velocity limits at which no part of the arm moves faster than ``point_speed``.

    Along the straight joint path ``q_from → q_to`` [rad] at ``samples`` points, the speed of a
    link is bounded by its joint origin's linear speed plus ``reach`` [m] times its angular speed
    (the TCP's own speed counts too); at full speed the synchronized path runs at the rate its
    slowest joint allows. Returns 1 when even full speed keeps every point under ``point_speed`` [m/s].
    """
    q_from = np.asarray(q_from, dtype=float)
    delta = np.asarray(q_to, dtype=float) - q_from
    if not np.any(delta):
        return 1.0
    rate = float(np.min(robot.velocity_limits / np.maximum(np.abs(delta), 1e-12)))  # [1/s] of the path
    model = robot.model
    data = model.createData()
    v = np.zeros(model.nv)
    v[robot.arm.pin_v] = delta
    world = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    fastest = 0.0  # [m] per unit of path
    for s in np.linspace(0.0, 1.0, samples):
        pin.forwardKinematics(model, data, robot.full_q(q_from + s * delta), v)
        for j in range(1, model.njoints):
            twist = pin.getVelocity(model, data, j, world)
            fastest = max(fastest, float(np.linalg.norm(twist.linear) + reach * np.linalg.norm(twist.angular)))
        tcp = pin.getFrameVelocity(model, data, robot.tcp_frame_id, world)
        fastest = max(fastest, float(np.linalg.norm(tcp.linear)))
    full = fastest * rate
    return 1.0 if full <= point_speed else point_speed / full


def _skew_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector [rad] of a rotation matrix."""
    return np.asarray(pin.log3(R))


class PoseReference:
    """A jerk-limited TCP pose reference: position and rotation vector, on a straight line.

    The rotation is parametrized as ``R(t) = R0 · exp(φ(t))`` around the orientation ``R0`` it
    had when the target was last set, so a re-target never accumulates error. Per-axis limits
    are scaled by the direction of motion, so the limits bound the speed along the path.
    """

    def __init__(self, linear: tuple[float, float, float], angular: tuple[float, float, float], dt: float):
        self.dt = dt
        self.linear = np.asarray(linear, dtype=float)  # (velocity, acceleration, jerk)
        self.angular = np.asarray(angular, dtype=float)
        self._otg = ruckig.Ruckig(6, dt)
        self._inp = ruckig.InputParameter(6)
        self._out = ruckig.OutputParameter(6)
        self._inp.synchronization = ruckig.Synchronization.Phase
        self._R0 = np.eye(3)
        self._finished = True
        self.T = np.eye(4)
        self.twist = np.zeros(6)

    def __repr__(self) -> str:
        return f"PoseReference(linear={self.linear.tolist()}, angular={self.angular.tolist()}, dt={self.dt})"

    def reset(self, T_world_tcp: np.ndarray) -> None:
        """Rest at a pose."""
        self._R0 = T_world_tcp[:3, :3].copy()
        self._inp.current_position = np.concatenate((T_world_tcp[:3, 3], np.zeros(3)))
        self._inp.current_velocity = np.zeros(6)
        self._inp.current_acceleration = np.zeros(6)
        self.T = T_world_tcp.copy()
        self.twist = np.zeros(6)
        self._finished = True

    def set_target(self, T_target: np.ndarray) -> None:
        """Head for ``T_target`` (world frame), from the reference's current state."""
        if T_target.shape != (4, 4) or not np.all(np.isfinite(T_target)):
            raise TargetError("pose target must be a finite 4×4 matrix")
        # re-base the rotation on the current reference orientation
        cur = np.asarray(self._inp.current_position)
        R_now = self.T[:3, :3]
        omega = self.twist[3:]
        self._R0 = R_now.copy()
        phi_target = _skew_log(R_now.T @ T_target[:3, :3])
        inp = self._inp
        inp.current_position = np.concatenate((cur[:3], np.zeros(3)))
        vel = np.asarray(inp.current_velocity)
        acc = np.asarray(inp.current_acceleration)
        inp.current_velocity = np.concatenate((vel[:3], R_now.T @ omega))
        inp.current_acceleration = np.concatenate((acc[:3], np.zeros(3)))
        inp.target_position = np.concatenate((T_target[:3, 3], phi_target))
        inp.target_velocity = np.zeros(6)
        inp.target_acceleration = np.zeros(6)
        lin_dir = np.abs(T_target[:3, 3] - cur[:3])
        ang_dir = np.abs(phi_target)
        lin_dir = lin_dir / max(np.linalg.norm(lin_dir), 1e-9)
        ang_dir = ang_dir / max(np.linalg.norm(ang_dir), 1e-9)
        scale = np.concatenate((np.maximum(lin_dir, 0.05), np.maximum(ang_dir, 0.05)))
        limits = np.concatenate((np.repeat(self.linear[None], 3, 0), np.repeat(self.angular[None], 3, 0)))
        inp.max_velocity = limits[:, 0] * scale
        inp.max_acceleration = limits[:, 1] * scale
        inp.max_jerk = limits[:, 2] * scale
        self._finished = False

    def step(self) -> tuple[np.ndarray, np.ndarray]:
        """Advance one period; return (T_world_ref, twist_ref = [v; ω] in the world)."""
        if not self._finished:
            self._finished = _advance(self._otg, self._inp, self._out)
            pos = np.asarray(self._inp.current_position)
            vel = np.asarray(self._inp.current_velocity)
            self.T[:3, :3] = self._R0 @ pin.exp3(pos[3:])
            self.T[:3, 3] = pos[:3]
            self.twist[:3] = vel[:3]
            self.twist[3:] = self._R0 @ vel[3:]  # exact on a fixed-axis rotation (phase sync)
            if self._finished:
                self.twist[:] = 0.0
        return self.T, self.twist

    @property
    def finished(self) -> bool:
        return self._finished
