"""Online jerk-limited reference trajectories (ruckig), re-targetable every tick."""

from __future__ import annotations

import numpy as np
import ruckig

from clapmpc.errors import TargetError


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
        self._inp.max_velocity = np.asarray(velocity, dtype=float)
        self._inp.max_acceleration = np.asarray(acceleration, dtype=float)
        self._inp.max_jerk = np.asarray(jerk, dtype=float)
        self._finished = True

    def __repr__(self) -> str:
        return f"JointReference(dof={self.dof}, dt={self.dt})"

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
            result = self._otg.update(self._inp, self._out)
            self._out.pass_to_input(self._inp)
            self._finished = result == ruckig.Result.Finished
        return np.asarray(self._inp.current_position), np.asarray(self._inp.current_velocity)

    @property
    def finished(self) -> bool:
        """True once the reference rests at the target."""
        return self._finished
