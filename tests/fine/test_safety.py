"""Every motion goes through the safety filter, and nothing non-finite goes in or comes out of the fine stage."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any, cast

import numpy as np
import pytest

from clapmpc.errors import ConfigError, ObservationError, SolverError, TargetError
from clapmpc.fine.backends import IKResult
from clapmpc.fine.collision import CollisionModel
from clapmpc.fine.interface import GRIPPER_WIDTH_TOLERANCE, checked_width
from clapmpc.fine.obstacles import Obstacle
from clapmpc.fine.reference import path_speed_scale
from clapmpc.fine.stage import FineConfig, FineStage, RobotState, Status
from clapmpc.intent import Intent, Primitive
from clapmpc.robot.model import RobotModel

from ._helpers import TABLE_ARGS, reachable_pose

BACKENDS = ["pinocchio", "mink", "placo"]
RUNNING = (Status.TRACKING, Status.INFEASIBLE)


def _sweep(panda: RobotModel) -> tuple[np.ndarray, Obstacle]:
    """A base-joint swing from home and a box where the straight joint-space path puts the hand halfway."""
    goal = panda.home.copy()
    goal[0] += 1.2
    middle = panda.tcp_pose(panda.home + 0.5 * (goal - panda.home))[:3, 3]
    return goal, Obstacle.box("box", (0.08, 0.08, 0.08), tuple(middle.tolist()))


def _joint_run(robot: RobotModel, goal: np.ndarray, obstacle: Obstacle, backend: str) -> tuple[float, FineStage]:
    """Run a joint-space move among ``obstacle``; (smallest distance to it over the commands [m], the stage)."""
    stage = FineStage(robot, [obstacle], FineConfig(backend=backend))
    checker = CollisionModel(robot, [obstacle], self_collision=False)
    stage.set_intent(Intent(Primitive.REACH, robot.tcp_pose(goal), q_target=tuple(goal.tolist()), timeout=6.0))
    worst = np.inf
    for tick in range(4000):
        cmd = stage.step()
        assert np.all(cmd.q >= robot.lower) and np.all(cmd.q <= robot.upper)
        assert np.all(np.abs(cmd.dq) <= robot.velocity_limits * (1 + 1e-9))
        if tick % 4 == 0:
            worst = min(worst, float(checker.distances(robot.full_q(cmd.q, cmd.gripper_width)).min()))
        if cmd.status not in RUNNING:
            break
    return worst, stage


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_joint_move_through_a_box_never_enters_it(panda: RobotModel, backend: str) -> None:
    goal, box = _sweep(panda)
    checker = CollisionModel(panda, [box], self_collision=False)
    straight = [panda.full_q(panda.home + s * (goal - panda.home)) for s in np.linspace(0.0, 1.0, 21)]
    assert min(checker.distances(q).min() for q in straight) < -0.02  # open loop, the hand went through it
    worst, stage = _joint_run(panda, goal, box, backend)
    assert worst >= 0.0, f"penetration {-worst * 1000:.1f} mm"
    assert stage.status is Status.BLOCKED or (stage.status is Status.REACHED and np.allclose(stage.q, goal, atol=1e-3))


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_joint_move_into_the_table_is_blocked(panda: RobotModel, backend: str) -> None:
    goal = panda.home.copy()
    goal[1], goal[3] = 1.4, -1.0  # lean forward and stretch: the hand ends well below the table top
    assert panda.tcp_pose(goal)[2, 3] < -0.1
    worst, stage = _joint_run(panda, goal, Obstacle.box(*TABLE_ARGS), backend)
    assert worst >= 0.0, f"penetration {-worst * 1000:.1f} mm"
    assert stage.status is Status.BLOCKED


def test_a_joint_move_keeps_every_point_under_the_point_speed(panda: RobotModel) -> None:
    goal = panda.home + np.array([1.5, 0.4, -0.5, 0.6, 0.8, -0.6, 1.0])
    wrist = panda.home.copy()
    wrist[6] += 1.0  # turning the hand about its axis moves no point faster than 0.1 m × 2.61 rad/s: full speed
    assert path_speed_scale(panda, panda.home, wrist, 0.5) == 1.0
    assert path_speed_scale(panda, panda.home, goal, 0.5) < 1.0
    stage = FineStage(panda)
    stage.set_intent(Intent(Primitive.REACH, panda.tcp_pose(goal), q_target=tuple(goal.tolist())))
    speed_limit = panda.spec.tcp.linear_velocity
    p_before, fastest = panda.tcp_pose(stage.q)[:3, 3], 0.0
    for _ in range(5000):
        cmd = stage.step()
        p = panda.tcp_pose(cmd.q)[:3, 3]
        fastest, p_before = max(fastest, float(np.linalg.norm(p - p_before)) / stage.dt), p
        if cmd.status is not Status.TRACKING:
            break
    assert stage.status is Status.REACHED
    np.testing.assert_allclose(stage.q, goal, atol=1e-9)
    assert 0.2 * speed_limit < fastest <= speed_limit * 1.02, fastest


def _moving_stage(panda: RobotModel, backend: str) -> FineStage:
    stage = FineStage(panda, [Obstacle.box(*TABLE_ARGS)], FineConfig(backend=backend))
    stage.set_intent(Intent(Primitive.REACH, reachable_pose(panda, np.random.default_rng(4), 0.2)))
    for _ in range(20):
        stage.step(RobotState(stage.q.copy(), stage.dq.copy(), stage.gripper))
    return stage


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("field", ["gripper_width", "q", "dq"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_non_finite_measured_state_is_refused_on_every_backend(
    panda: RobotModel, backend: str, field: str, bad: float
) -> None:
    stage = _moving_stage(panda, backend)
    state: dict[str, Any] = {"q": stage.q.copy(), "dq": stage.dq.copy(), "gripper_width": stage.gripper}
    if field == "gripper_width":
        state[field] = bad
    else:
        state[field][2] = bad
    with pytest.raises(ObservationError, match="gripper width" if field == "gripper_width" else "arm joint"):
        stage.step(RobotState(**state))
    for _ in range(20):  # nothing of it stayed behind: the commands go on, finite
        cmd = stage.step(RobotState(stage.q.copy(), stage.dq.copy(), stage.gripper))
        assert np.all(np.isfinite(cmd.q)) and np.all(np.isfinite(cmd.dq))
        assert cmd.gripper_width is not None and np.isfinite(cmd.gripper_width)


def test_a_non_finite_start_is_refused(panda: RobotModel) -> None:
    stage = FineStage(panda)
    q = panda.home.copy()
    q[1] = np.nan
    with pytest.raises(ObservationError, match="start arm joints"):
        stage.reset(q)
    with pytest.raises(ObservationError, match="gripper width"):
        stage.reset(panda.home, np.inf)
    np.testing.assert_array_equal(stage.step().q, panda.home)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_non_finite_backend_answer_is_a_solver_error(
    panda: RobotModel, backend: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    stage = _moving_stage(panda, backend)
    monkeypatch.setattr(stage.backend, "solve", lambda *args: IKResult(np.full(panda.dof, np.nan)))
    with pytest.raises(SolverError, match=f"the {backend} IK backend returned a non-finite joint velocity"):
        stage.step()
    goal = panda.home + 0.1
    stage.set_intent(Intent(Primitive.REACH, panda.tcp_pose(goal), q_target=tuple(goal.tolist())))
    with pytest.raises(SolverError, match=backend):
        stage.step()


@pytest.mark.parametrize("width", [-1.0, 5.0, 1e300, -0.002, 0.0815, -np.inf])
@pytest.mark.parametrize("primitive", [Primitive.GRASP, Primitive.REACH, Primitive.PLACE])
def test_a_gripper_width_outside_the_gripper_range_is_refused(
    panda: RobotModel, width: float, primitive: Primitive
) -> None:
    stage = FineStage(panda)
    T = reachable_pose(panda, np.random.default_rng(2), 0.2)
    with pytest.raises(TargetError, match="gripper width"):
        stage.set_intent(Intent(primitive, T, gripper_width=width))
    assert stage.intent is None and stage.status is Status.IDLE


def test_the_range_message_names_the_value_and_the_range(panda: RobotModel) -> None:
    stage = FineStage(panda)
    T = reachable_pose(panda, np.random.default_rng(2), 0.2)
    with pytest.raises(TargetError, match=r"grasp: gripper width 5\.0 m .*panda: expected \[0\.0, 0\.08\] m"):
        stage.set_intent(Intent(Primitive.GRASP, T, gripper_width=5.0))


def test_a_width_within_the_tolerance_is_clipped_into_the_range(panda: RobotModel) -> None:
    stage = FineStage(panda)
    T = reachable_pose(panda, np.random.default_rng(2), 0.2)
    g = panda.spec.gripper
    assert g is not None
    for width, expected in ((g.open_width + 0.5 * GRIPPER_WIDTH_TOLERANCE, g.open_width), (-1e-4, 0.0), (0.03, 0.03)):
        waypoints = stage.set_intent(Intent(Primitive.GRASP, T, gripper_width=width))
        assert waypoints[1].gripper_width == expected
    waypoints = stage.set_intent(Intent(Primitive.REACH, T))  # None keeps the width
    assert waypoints[0].gripper_width is None


def test_a_robot_without_a_gripper_refuses_any_width() -> None:
    bare = cast(RobotModel, SimpleNamespace(name="bare_arm", spec=SimpleNamespace(gripper=None)))
    intent = Intent(Primitive.REACH, np.eye(4), gripper_width=0.0)
    with pytest.raises(TargetError, match="bare_arm has no gripper"):
        checked_width(intent, bare)
    plain = Intent(Primitive.REACH, np.eye(4))
    assert checked_width(plain, bare) is plain


@pytest.mark.parametrize("speed", [0.0, -0.5, np.inf, np.nan])
def test_a_bad_joint_point_speed_is_refused(speed: float) -> None:
    with pytest.raises(ConfigError, match=r"FineConfig\.joint_point_speed"):
        FineConfig(joint_point_speed=speed)


@pytest.mark.parametrize("backend", BACKENDS)
def test_every_backend_carries_a_held_object_clear_of_a_box_below(panda: RobotModel, backend: str) -> None:
    """A block held 2–10 cm below the TCP stops the hand 10 cm higher over a box than the fingers alone would."""
    T = panda.tcp_pose(panda.home)
    box = Obstacle.box("box", (0.12, 0.12, 0.04), (T[0, 3], T[1, 3], T[2, 3] - 0.30))  # its top: 0.28 m below
    below = np.array([[x, y, z] for x in (-0.02, 0.02) for y in (-0.02, 0.02) for z in (0.02, 0.10)])  # tool z: down
    held = Obstacle("held", "convex", (), np.eye(4), below)
    checker = CollisionModel(panda, [box], self_collision=False)
    checker.attach(held)
    k = checker.pair_names.index(("held", "obstacle/box"))
    stops = {}
    for carried in (False, True):
        stage = FineStage(panda, [box], FineConfig(backend=backend))
        assert stage.attach(held if carried else None)
        goal = T.copy()
        goal[2, 3] -= 0.27  # the TCP 1 cm above the box: the fingers alone nearly reach it
        stage.set_intent(Intent(Primitive.REACH, goal, timeout=6.0))
        worst = np.inf
        for _tick in range(3000):
            cmd = stage.step()
            if carried:
                worst = min(worst, float(checker.distances(panda.full_q(cmd.q, cmd.gripper_width))[k]))
            if cmd.status not in RUNNING:
                break
        stops[carried] = panda.tcp_pose(stage.q)[2, 3]
        if carried:
            assert worst >= -1e-3, f"{backend}: the held block went {-worst * 1000:.1f} mm into the box"
    assert stops[True] - stops[False] > 0.06, stops
