"""The pinocchio backend's task Jacobian, and joint limits under random targets."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from clapmpc.fine.backends import IKConfig, IKTarget, make_backend
from clapmpc.robot.model import RobotModel

EPS = 1e-6


def _numeric_tcp_jacobian(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    """[dp/dq; ω/q̇] with ω in the world frame (LOCAL_WORLD_ALIGNED), by central differences."""
    J = np.zeros((6, robot.dof))
    for i in range(robot.dof):
        e = np.zeros(robot.dof)
        e[i] = EPS
        Tp, Tm = robot.tcp_pose(q + e).copy(), robot.tcp_pose(q - e).copy()
        J[:3, i] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * EPS)
        J[3:, i] = pin.log3(Tp[:3, :3] @ Tm[:3, :3].T) / (2 * EPS)
    return J


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_frame_jacobian_matches_finite_differences(robot: RobotModel, seed: int) -> None:
    q = robot.random_configuration(np.random.default_rng(seed))
    data = robot.model.createData()
    pin.computeJointJacobians(robot.model, data, robot.full_q(q))
    pin.updateFramePlacement(robot.model, data, robot.tcp_frame_id)
    J = pin.getFrameJacobian(robot.model, data, robot.tcp_frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    np.testing.assert_allclose(J[:, robot.arm.pin_v], _numeric_tcp_jacobian(robot, q), atol=1e-6)


@pytest.mark.parametrize("seed", [0, 1])
def test_backend_qp_uses_the_true_task_jacobian(robot: RobotModel, seed: int) -> None:
    """Recover J from the QP the backend builds: ∂c/∂ξ_ref = −Jᵀ W, so a unit reference twist on
    axis i shifts c by −W_i J[i]. The backend's pose error must also vanish at the current pose."""
    cfg = IKConfig()
    backend = make_backend("pinocchio", robot, (), cfg)
    q = robot.random_configuration(np.random.default_rng(10 + seed))
    T = robot.tcp_pose(q).copy()
    dq = np.zeros(robot.dof)
    c0 = backend.build(q, dq, IKTarget(T, np.zeros(6)), 0.002).c.copy()
    W = np.array([cfg.position_weight] * 3 + [cfg.orientation_weight] * 3)
    J = np.zeros((6, robot.dof))
    for i in range(6):
        twist = np.zeros(6)
        twist[i] = 1.0
        c = backend.build(q, dq, IKTarget(T, twist), 0.002).c
        J[i] = -(c - c0) / W[i]
    np.testing.assert_allclose(J, _numeric_tcp_jacobian(robot, q), atol=1e-6)
    # zero pose error at the current pose: c0 is the posture term only
    expected_c0 = cfg.posture_weight * cfg.posture_gain * (q - robot.home)
    np.testing.assert_allclose(c0, expected_c0, atol=1e-9)
    # and H = Jᵀ W J + (w_p + μ) I
    H = backend.last_qp.H
    np.testing.assert_allclose(
        H, J.T @ np.diag(W) @ J + (cfg.posture_weight + cfg.damping) * np.eye(robot.dof), atol=1e-6
    )


def _workspace_pose(robot: RobotModel, u: list[float]) -> np.ndarray:
    """A target pose from 6 numbers in [0, 1]: a point up to 1.2 × the arm's length from the
    shoulder (often beyond reach, which drives joints into their limits), a random orientation."""
    T = np.eye(4)
    direction = np.array([2 * u[0] - 1, 2 * u[1] - 1, u[2] - 0.3])
    direction /= max(np.linalg.norm(direction), 1e-6)
    T[:3, 3] = np.array([0.0, 0.0, 0.35]) + (0.2 + u[3]) * direction
    T[:3, :3] = pin.exp3(np.array([np.pi * (2 * u[4] - 1), np.pi * (2 * u[5] - 1), 0.7]))
    return T


TICKS_PER_TARGET = 625
TARGETS = 4
EXAMPLES = 4  # 4 × 4 × 625 = 10,000 ticks per robot


@pytest.mark.parametrize("name", ["panda", "ur5"])
@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.lists(st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6), min_size=TARGETS, max_size=TARGETS))
def test_joint_limits_never_exceeded(name: str, data: list[list[float]], request: pytest.FixtureRequest) -> None:
    """Closed loop on the raw backend output (no clipping): q += q̇ dt stays within the position
    limits and q̇ within the velocity limits, for step targets anywhere. (The acceleration limit
    is soft by design: it is dropped when braking for a limit or an obstacle.)"""
    robot: RobotModel = request.getfixturevalue(name)
    backend = _backend(robot)
    dt = 0.002
    q = robot.home.copy()
    dq = np.zeros(robot.dof)
    tol = 1e-9
    for u in data:
        target = IKTarget(_workspace_pose(robot, u))
        for _ in range(TICKS_PER_TARGET):
            result = backend.solve(q, dq, target, dt)
            assert np.all(np.isfinite(result.dq))
            assert np.all(np.abs(result.dq) <= robot.velocity_limits * (1 + 1e-6) + tol)
            dq = result.dq
            q = q + dq * dt
            assert np.all(q >= robot.lower - tol) and np.all(q <= robot.upper + tol), q


_BACKENDS: dict[str, object] = {}


def _backend(robot: RobotModel):
    if robot.name not in _BACKENDS:
        _BACKENDS[robot.name] = make_backend("pinocchio", robot, ())
    return _BACKENDS[robot.name]


def test_rotation_log_kernel_matches_pinocchio_near_pi() -> None:
    import pinocchio as pin

    from clapmpc.fine.kernels import _log3

    rng = np.random.default_rng(0)
    axes = [np.array([1.0, -1.0, 0.0]), np.array([0.0, 1.0, 1.0]), *rng.normal(size=(20, 3))]
    for axis in axes:
        axis = axis / np.linalg.norm(axis)
        for angle in (1e-8, 0.3, 2.0, np.pi - 1e-3, np.pi - 1e-6, np.pi):
            R = pin.exp3(axis * angle)
            out = np.empty(3)
            _log3(R, out)
            np.testing.assert_allclose(pin.exp3(out), R, atol=1e-6)
