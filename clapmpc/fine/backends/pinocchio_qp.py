"""The default backend: our own QP differential IK on Pinocchio + coal.

Decision variable: the arm joint velocity ``v`` (Δq = v·dt). Per tick:

    minimize  ‖W (J v − ξ)‖² + w_p ‖v − k_p (q_nom − q)‖² + μ ‖v‖²
    subject to  box bounds from position, velocity and acceleration limits
                G v ≤ h   (velocity dampers of the pairs within the influence distance)

with ``ξ = ξ_ref + K · log(T_ref ⊖ T)`` the reference twist plus feedback on the pose error
(position error, and the world-frame rotation vector of ``R_ref Rᵀ``). A joint-space target
(``IKTarget.q_ref``) replaces the pose task and the posture by ``‖v − (q_ref − q)/dt‖²``, under
the same bounds and collision rows.

If the constrained QP is infeasible (the arm comes at an obstacle faster than the acceleration
limits let it slow down), it brakes: as close as it can to the acceleration-limited stop
``v_b`` (``‖v − v_b‖²``) with the collision rows and the position and velocity limits kept hard and
the acceleration limit given up where the rows need it, so the command never enters an obstacle.
Where even that has no solution, a relaxed QP (slack on the collision rows, heavily weighted)
comes to rest within the acceleration limits.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import pinocchio as pin

from clapmpc.fine.backends.base import BackendBase, IKResult, IKTarget, VelocityBounds
from clapmpc.fine.collision import CollisionModel, CollisionRows
from clapmpc.fine.kernels import assemble_task
from clapmpc.fine.obstacles import Obstacle
from clapmpc.fine.qp import QP, QPSolver


class PinocchioQPBackend(BackendBase):
    """QP differential IK with velocity-damper collision avoidance (see the module docstring)."""

    name = "pinocchio"

    def _setup(self, obstacles: Sequence[Obstacle]) -> None:
        robot, config = self.robot, self.config
        self.solver = QPSolver(self.solver_name)
        self.collision = CollisionModel(
            robot,
            obstacles,
            influence_distance=config.influence_distance,
            safety_distance=config.safety_distance,
            gain=config.collision_gain,
            self_collision=config.self_collision,
        )
        self.model = robot.model
        self.data = robot.model.createData()
        n = robot.dof
        self._q_full = robot.full_q(robot.home)
        self._arm_q = robot.arm.pin_q
        self._arm_v = robot.arm.pin_v
        self._tcp = robot.tcp_frame_id
        w = np.array([config.position_weight] * 3 + [config.orientation_weight] * 3)
        self._W = w
        self._K = np.array([config.position_gain] * 3 + [config.orientation_gain] * 3)
        self._reg = config.posture_weight + config.damping
        self._H, self._c = np.empty((n, n)), np.empty(n)
        self._lb, self._ub = np.empty(n), np.empty(n)
        arm_v = robot.arm.pin_v
        contiguous = np.array_equal(arm_v, np.arange(arm_v[0], arm_v[0] + n))
        self._arm_cols: slice | np.ndarray = slice(int(arm_v[0]), int(arm_v[0]) + n) if contiguous else arm_v
        self._nominal = np.array(config.nominal if config.nominal is not None else robot.home, dtype=float)
        self._bounds = VelocityBounds(
            robot.lower, robot.upper, robot.velocity_limits, robot.acceleration_limits, config.limit_gain
        )
        self._stop_bounds = VelocityBounds(  # the brake's: position and velocity limits only
            robot.lower, robot.upper, robot.velocity_limits, np.full(n, np.inf), config.limit_gain
        )
        self._posture_c = config.posture_weight * config.posture_gain
        self._err = np.empty(6)
        self.last_qp: QP | None = None
        self.last_rows: CollisionRows | None = None

    def __repr__(self) -> str:
        return f"PinocchioQPBackend(robot={self.robot.name!r}, solver={self.solver.name!r}, {self.collision!r})"

    # -- configuration --------------------------------------------------------------------
    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        self.collision.set_obstacles(obstacles)

    def move_obstacle(self, name: str, T_world_obstacle: np.ndarray) -> None:
        self.collision.move_obstacle(name, T_world_obstacle)

    def allow_contacts(self, obstacles: Iterable[str]) -> None:
        self.collision.allow_contacts(obstacles)

    def attach(self, held: Obstacle | None) -> None:
        self.collision.attach(held)

    def set_gripper(self, width: float) -> None:
        if self.robot.gripper is not None:
            self._q_full[self.robot.gripper.pin_q] = self.robot.gripper_joint_values(width)

    # -- per tick -------------------------------------------------------------------------
    def build(self, q: np.ndarray, dq: np.ndarray, target: IKTarget, dt: float) -> QP:
        """The QP of one tick (also kept as ``last_qp``; its arrays are reused next tick)."""
        model, data = self.model, self.data
        self._q_full[self._arm_q] = q
        pin.computeJointJacobians(model, data, self._q_full)
        if target.q_ref is not None:
            return self._build_joint(q, dq, target.q_ref, dt)
        pin.updateFramePlacement(model, data, self._tcp)
        J = pin.getFrameJacobian(model, data, self._tcp, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:, self._arm_cols]
        T = data.oMf[self._tcp].homogeneous
        assemble_task(
            J,
            T,
            target.T_world_tcp,
            target.twist,
            self._W,
            self._K,
            self._reg,
            self._posture_c,
            q,
            self._nominal,
            self._H,
            self._c,
            self._err,
        )
        self._bounds.into(q, dq, dt, self._lb, self._ub)
        rows = self.collision.rows(data, dt)
        self.last_rows = rows
        self.last_qp = QP(self._H, self._c, self._lb, self._ub, rows.G, rows.h)
        return self.last_qp

    def _build_joint(self, q: np.ndarray, dq: np.ndarray, q_ref: np.ndarray, dt: float) -> QP:
        """The QP of a joint-space tick: ``H = I``, ``c = −(q_ref − q)/dt``, the same bounds and rows."""
        H, c = self._H, self._c
        H[:] = 0.0
        np.fill_diagonal(H, 1.0)
        np.subtract(q, q_ref, out=c)
        c /= dt
        self._bounds.into(q, dq, dt, self._lb, self._ub)
        rows = self.collision.rows(self.data, dt)
        self.last_rows = rows
        self.last_qp = QP(H, c, self._lb, self._ub, rows.G, rows.h)
        return self.last_qp

    def solve(self, q: np.ndarray, dq: np.ndarray, target: IKTarget, dt: float) -> IKResult:
        qp = self.build(q, dq, target, dt)
        rows = self.last_rows
        assert rows is not None
        v = self.solver.solve(qp)
        if v is not None:
            return IKResult(v, True, rows.min_distance, rows.G.shape[0])
        return IKResult(self._brake(qp, q, dq, dt), False, rows.min_distance, rows.G.shape[0])

    def _brake(self, qp: QP, q: np.ndarray, dq: np.ndarray, dt: float) -> np.ndarray:
        """Stop with the collision rows hard, the acceleration limit given up where they need it (see the module)."""
        n = qp.H.shape[0]
        lb, ub = self._stop_bounds(q, dq, dt)
        stop = np.clip(np.zeros(n), qp.lb, qp.ub)  # the acceleration-limited stop
        v = self.solver.solve(QP(np.eye(n), -stop, lb, ub, qp.G, qp.h))
        return v if v is not None else self._relaxed_brake(qp)

    def _relaxed_brake(self, qp: QP) -> np.ndarray:
        """Relaxed QP: come to rest within the acceleration limits, collision rows softened by slack variables."""
        n, k = qp.H.shape[0], qp.G.shape[0]
        H = np.eye(n + k)
        H[n:, n:] *= self.config.slack_weight
        G = np.hstack((qp.G, -np.eye(k)))
        relaxed = QP(
            H, np.zeros(n + k), np.concatenate((qp.lb, np.zeros(k))), np.concatenate((qp.ub, np.full(k, 1e30))), G, qp.h
        )
        x = self.solver.solve(relaxed)
        if x is not None:
            return x[:n]
        return np.clip(np.zeros(n), qp.lb, qp.ub)  # as close to rest as the limits allow
