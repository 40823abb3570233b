"""IK backends and QP solvers: agreement, names, reprs."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from clapmpc.errors import ClapmpcError, UnknownNameError
from clapmpc.fine.backends import BACKENDS, IKConfig, IKTarget, make_backend
from clapmpc.fine.backends.base import BackendBase, VelocityBounds
from clapmpc.fine.obstacles import Obstacle
from clapmpc.fine.qp import QP, SOLVERS, QPSolver
from clapmpc.fine.stage import FineConfig, FineStage
from clapmpc.geometry.se3 import pose_error
from clapmpc.robot.model import RobotModel

from ._helpers import reachable_pose

BACKEND_PARAMS = ["pinocchio", "mink", "placo"]


def _closed_loop(robot: RobotModel, backend_name: str, T: np.ndarray, seconds: float = 1.5) -> np.ndarray:
    backend = make_backend(backend_name, robot, ())
    dt = 0.002
    q, dq = robot.home.copy(), np.zeros(robot.dof)
    for _ in range(round(seconds / dt)):
        result = backend.solve(q, dq, IKTarget(T), dt)
        assert result.feasible
        dq = result.dq
        q = q + dq * dt
    return q


@pytest.fixture(scope="module")
def reference_runs(panda: RobotModel, ur5: RobotModel) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The pinocchio backend's final TCP position per robot, with the target."""
    out = {}
    for robot in (panda, ur5):
        T = reachable_pose(robot, np.random.default_rng(3), 0.2)
        out[robot.name] = (T, robot.tcp_pose(_closed_loop(robot, "pinocchio", T))[:3, 3].copy())
    return out


@pytest.mark.parametrize("backend", BACKEND_PARAMS)
def test_backends_reach_and_agree(robot: RobotModel, backend: str, reference_runs: dict) -> None:
    T, p_ref = reference_runs[robot.name]
    q = _closed_loop(robot, backend, T)
    assert np.all(q >= robot.lower - 1e-9) and np.all(q <= robot.upper + 1e-9)
    dp, dr = pose_error(robot.tcp_pose(q), T)
    assert dp < 3e-3 and dr < np.deg2rad(1.0), (dp, np.rad2deg(dr))
    assert np.linalg.norm(robot.tcp_pose(q)[:3, 3] - p_ref) < 5e-3


@pytest.mark.parametrize("backend", ["pinocchio", "mink", "placo"])
def test_fine_stage_runs_each_backend(panda: RobotModel, backend: str) -> None:
    """Smooth references: every backend makes progress towards a nearby target within the limits."""
    from clapmpc.intent import Intent, Primitive

    stage = FineStage(panda, (), FineConfig(backend=backend))
    T = reachable_pose(panda, np.random.default_rng(11), 0.2)
    start = pose_error(panda.tcp_pose(panda.home), T)[0]
    stage.set_intent(Intent(Primitive.REACH, T))
    for _ in range(1000):
        cmd = stage.step()
        assert np.all(cmd.q >= panda.lower) and np.all(cmd.q <= panda.upper)
    assert pose_error(panda.tcp_pose(stage.q), T)[0] < 0.2 * start


def _qp_with_collision_rows(panda: RobotModel) -> QP:
    """A QP of the pinocchio backend near a box, with active collision rows."""
    from .test_collision import _near_configurations

    box = Obstacle.box("box", (0.1, 0.1, 0.1), (0.45, 0.0, 0.35))
    backend = make_backend("pinocchio", panda, [box])
    q = _near_configurations(panda, [box], 1, seed=0)[0]
    T = panda.tcp_pose(q).copy()
    T[:3, 3] += [0.1, 0.05, -0.1]
    twist = np.array([0.2, 0.1, -0.3, 0.1, 0.0, 0.2])
    qp = backend.build(q, np.zeros(panda.dof), IKTarget(T, twist), 0.002)
    return QP(qp.H.copy(), qp.c.copy(), qp.lb.copy(), qp.ub.copy(), qp.G.copy(), qp.h.copy())


def test_solvers_agree_on_the_same_qp(panda: RobotModel) -> None:
    qp = _qp_with_collision_rows(panda)
    assert qp.G.shape[0] > 0
    solutions = {}
    for name in SOLVERS:
        x = QPSolver(name).solve(qp)
        assert x is not None, name
        solutions[name] = x
    ref = solutions["daqp"]
    for name, x in solutions.items():
        np.testing.assert_allclose(x, ref, atol=1e-4, err_msg=name)
        assert np.all(x >= qp.lb - 1e-6) and np.all(x <= qp.ub + 1e-6)
        assert np.all(qp.G @ x <= qp.h + 1e-6)
    # some constraint binds: the constrained optimum differs from the free one
    free = np.linalg.solve(qp.H, -qp.c)
    assert np.linalg.norm(free - ref) > 1e-3


@pytest.mark.parametrize("name", SOLVERS)
def test_solvers_agree_without_rows(name: str) -> None:
    rng = np.random.default_rng(0)
    A = rng.normal(size=(7, 7))
    H = A @ A.T + 0.1 * np.eye(7)
    qp = QP(H, rng.normal(size=7), -np.ones(7), np.ones(7), np.zeros((0, 7)), np.zeros(0))
    x = QPSolver(name).solve(qp)
    np.testing.assert_allclose(x, QPSolver("daqp").solve(qp), atol=1e-4)


@pytest.mark.parametrize("name", SOLVERS)
def test_solvers_report_infeasible(name: str) -> None:
    qp = QP(
        np.eye(2), np.zeros(2), -np.ones(2), np.ones(2), np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([-2.0, -2.0])
    )
    assert QPSolver(name).solve(qp) is None


def test_unknown_solver_lists_choices(panda: RobotModel) -> None:
    with pytest.raises(UnknownNameError) as info:
        QPSolver("cplex")
    for name in SOLVERS:
        assert name in str(info.value)
    assert "cplex" in str(info.value)
    with pytest.raises(UnknownNameError):
        make_backend("pinocchio", panda, (), solver="nope")
    with pytest.raises(UnknownNameError):
        FineStage(panda, (), FineConfig(solver="nope"))


def test_unknown_backend_lists_choices(panda: RobotModel) -> None:
    with pytest.raises(UnknownNameError) as info:
        make_backend("drake", panda)
    assert isinstance(info.value, ClapmpcError)
    for name in BACKENDS:
        assert name in str(info.value)
    with pytest.raises(UnknownNameError):
        FineStage(panda, (), FineConfig(backend="drake"))


def test_reprs_mention_parameters(panda: RobotModel) -> None:
    qp = _qp_with_collision_rows(panda)
    assert repr(qp) == f"QP(n={panda.dof}, rows={qp.G.shape[0]})"
    assert repr(QPSolver("osqp")) == "QPSolver('osqp')"
    cfg = IKConfig(influence_distance=0.06, safety_distance=0.003, collision_gain=15.0)
    box = Obstacle.box("box", (0.1, 0.1, 0.1), (1.0, 1.0, 1.0))
    text = repr(make_backend("pinocchio", panda, [box], cfg, solver="quadprog"))
    for part in ("PinocchioQPBackend", "panda", "quadprog", "CollisionModel", "box", "0.06", "0.003", "15.0"):
        assert part in text, part
    text = repr(make_backend("mink", panda, [box], cfg, solver="quadprog"))
    assert "MinkBackend" in text and "quadprog" in text and "obstacle/box" in text
    text = repr(make_backend("placo", panda, [box], cfg))
    assert "PlacoBackend" in text and "box" in text
    assert repr(VelocityBounds(panda.lower, panda.upper, panda.velocity_limits, panda.acceleration_limits, 0.5)) == (
        "VelocityBounds(dof=7, limit_gain=0.5)"
    )
    assert "box" in repr(box) and "size=(0.1, 0.1, 0.1)" in repr(box)


@pytest.mark.parametrize("backend", BACKEND_PARAMS)
def test_backends_share_their_construction(panda: RobotModel, backend: str) -> None:
    cfg = IKConfig(position_gain=12.0)
    built = make_backend(backend, panda, (), cfg, solver="quadprog")
    assert isinstance(built, BackendBase) and built.name == backend
    assert built.robot is panda and built.config is cfg and built.solver_name == "quadprog"


def test_velocity_bounds_respect_limits(panda: RobotModel) -> None:
    bounds = VelocityBounds(panda.lower, panda.upper, panda.velocity_limits, panda.acceleration_limits, 0.5)
    rng = np.random.default_rng(1)
    for _ in range(200):
        q = panda.random_configuration(rng)
        dq = rng.uniform(-panda.velocity_limits, panda.velocity_limits)
        lb, ub = bounds(q, dq, 0.002)
        assert np.all(lb <= ub)
        assert np.all(ub <= panda.velocity_limits + 1e-12) and np.all(lb >= -panda.velocity_limits - 1e-12)
        assert np.all(q + ub * 0.002 <= panda.upper + 1e-12) and np.all(q + lb * 0.002 >= panda.lower - 1e-12)


def test_lead_pose_adds_the_twist() -> None:
    from clapmpc.fine.backends.base import lead_pose

    T = np.eye(4)
    twist = np.array([0.3, 0.0, -0.6, 0.0, 0.0, 1.5])
    L = lead_pose(IKTarget(T, twist), 1.0 / 30.0)  # horizon [s]
    np.testing.assert_allclose(L[:3, 3], twist[:3] / 30.0)
    np.testing.assert_allclose(pin.log3(L[:3, :3]), twist[3:] / 30.0, atol=1e-12)
