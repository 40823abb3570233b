"""The fine stage: convergence, collision safety, unreachable and invalid targets, MuJoCo."""

from __future__ import annotations

import numpy as np
import pytest

from clapmpc.errors import TargetError
from clapmpc.fine.collision import CollisionModel
from clapmpc.fine.obstacles import Obstacle
from clapmpc.fine.stage import FineConfig, FineStage, Status
from clapmpc.geometry.se3 import pose_error
from clapmpc.intent import Intent, Primitive
from clapmpc.robot.model import RobotModel
from clapmpc.robot.mujoco_robot import MujocoRobot

from ._helpers import TABLE_ARGS, reachable_pose, run_until_done


def test_idle_stage_holds_still(robot: RobotModel) -> None:
    stage = FineStage(robot)
    assert stage.status is Status.IDLE
    cmd = stage.step()
    assert cmd.status is Status.IDLE
    np.testing.assert_array_equal(cmd.q, robot.home)
    np.testing.assert_array_equal(cmd.dq, np.zeros(robot.dof))


def test_reaches_reachable_targets(robot: RobotModel) -> None:
    stage = FineStage(robot)
    rng = np.random.default_rng(42)
    for _ in range(4):
        T = reachable_pose(robot, rng)
        stage.reset(robot.home)
        waypoints = stage.set_intent(Intent(Primitive.REACH, T))
        ticks = run_until_done(stage, 3000)
        assert stage.status is Status.REACHED, (stage.status, ticks)
        T_goal = waypoints[-1].T_world_tcp
        # the goal is the target or its π-flip about the tool axis (symmetric gripper)
        flipped = T[:3, :3] @ np.diag([-1.0, -1.0, 1.0])
        assert np.allclose(T_goal[:3, 3], T[:3, 3])
        assert np.allclose(T_goal[:3, :3], T[:3, :3]) or np.allclose(T_goal[:3, :3], flipped)
        dp, dr = pose_error(robot.tcp_pose(stage.q, stage.gripper), T_goal)
        assert dp <= 5e-4, dp
        assert np.rad2deg(dr) <= 0.5, np.rad2deg(dr)
        assert np.all(stage.q >= robot.lower) and np.all(stage.q <= robot.upper)
        cmd = stage.step()  # once reached, the command rests
        assert cmd.status is Status.REACHED and np.all(cmd.dq == 0.0)


def _table_run(robot: RobotModel, backend: str) -> tuple[float, Status]:
    table = Obstacle.box(*TABLE_ARGS)
    stage = FineStage(robot, [table], FineConfig(backend=backend))
    checker = CollisionModel(robot, [table])
    T = robot.tcp_pose(robot.home).copy()
    T[:3, 3] = [0.45, 0.05, -0.05]  # 5 cm inside the table
    stage.set_intent(Intent(Primitive.REACH, T))
    worst = np.inf
    for tick in range(2000):
        cmd = stage.step()
        if tick % 4 == 0:
            worst = min(worst, float(checker.distances(robot.full_q(cmd.q, cmd.gripper_width)).min()))
    return worst, stage.status


@pytest.mark.parametrize("backend", ["pinocchio", "mink", "placo"])
def test_target_inside_table_never_penetrates(robot: RobotModel, backend: str) -> None:
    """Every backend, mink included (its QP holds the gripper joints: it cannot meet a finger's bound by sliding it)."""
    worst, status = _table_run(robot, backend)
    assert worst >= -1e-3, f"penetration {-worst * 1000:.1f} mm"
    assert status is not Status.REACHED


def test_target_inside_table_is_blocked(robot: RobotModel) -> None:
    worst, status = _table_run(robot, "pinocchio")
    assert status is Status.BLOCKED
    assert worst >= FineConfig().ik.safety_distance - 5e-4  # stops at the safety distance


def _unreachable_run(panda: RobotModel) -> tuple[list[Status], list[float]]:
    stage = FineStage(panda)
    T = panda.tcp_pose(panda.home).copy()
    direction = np.array([1.0, 0.3, 0.2]) / np.linalg.norm([1.0, 0.3, 0.2])
    T[:3, 3] = stage._shoulder + 1.05 * direction  # beyond reach, inside the workspace bound
    assert stage.reach < 1.05 < stage.config.workspace_factor * stage.reach
    stage.set_intent(Intent(Primitive.REACH, T, timeout=60.0))
    seen, speeds = [], []
    for _ in range(3000):
        cmd = stage.step()
        assert np.all(cmd.q >= panda.lower) and np.all(cmd.q <= panda.upper)
        assert np.all(np.abs(cmd.dq) <= panda.velocity_limits * (1 + 1e-6))
        seen.append(cmd.status)
        speeds.append(float(np.abs(cmd.dq).max()))
    return seen, speeds


def test_unreachable_target_reports_unreachable(panda: RobotModel) -> None:
    seen, _ = _unreachable_run(panda)
    assert Status.UNREACHABLE in seen
    assert seen[-1] is Status.UNREACHABLE
    assert Status.REACHED not in seen and Status.BLOCKED not in seen
    first = seen.index(Status.UNREACHABLE)
    assert first * 0.002 < 4.0  # reported within a few seconds


def test_unreachable_target_comes_to_rest(panda: RobotModel) -> None:
    seen, speeds = _unreachable_run(panda)
    assert seen[-1] is Status.UNREACHABLE
    assert max(speeds[-250:]) < 1e-2, max(speeds[-250:])


@pytest.mark.parametrize(
    "position",
    [[np.nan, 0.0, 0.4], [0.4, np.inf, 0.4], [0.4, 0.0, -np.inf], [5.0, 0.0, 0.4], [0.0, -3.0, 4.0]],
)
def test_bad_targets_raise(panda: RobotModel, position: list[float]) -> None:
    stage = FineStage(panda)
    T = panda.tcp_pose(panda.home).copy()
    T[:3, 3] = position
    with pytest.raises(TargetError):
        stage.set_intent(Intent(Primitive.REACH, T))
    assert stage.status is Status.IDLE and stage.intent is None


def test_nan_rotation_and_bad_shape_raise(panda: RobotModel) -> None:
    stage = FineStage(panda)
    T = panda.tcp_pose(panda.home).copy()
    T[0, 0] = np.nan
    with pytest.raises(TargetError):
        stage.set_intent(Intent(Primitive.REACH, T))
    with pytest.raises(TargetError):
        stage.set_intent(Intent(Primitive.REACH, np.eye(3)))


def test_out_of_workspace_message_names_the_robot(panda: RobotModel) -> None:
    stage = FineStage(panda)
    T = np.eye(4)
    T[:3, 3] = [5.0, 0.0, 0.3]
    with pytest.raises(TargetError, match="panda"):
        stage.set_intent(Intent(Primitive.REACH, T))


def test_drives_mujoco_through_three_poses(robot: RobotModel) -> None:
    stage = FineStage(robot)
    sim = MujocoRobot(robot)
    dt = sim.model.opt.timestep
    assert dt == pytest.approx(stage.dt)
    sim.set_state(robot.home)
    rng = np.random.default_rng(5)
    v_max = robot.velocity_limits
    worst_speed = 0.0
    for _ in range(3):
        T = reachable_pose(robot, rng, 0.35)
        stage.reset(sim.q_arm)
        waypoints = stage.set_intent(Intent(Primitive.REACH, T))
        for _tick in range(4000):
            cmd = stage.step()
            sim.command_arm(cmd.q, cmd.dq)
            sim.simulate(dt)
            q_sim = sim.q_arm
            assert np.all(q_sim >= robot.lower - 1e-6) and np.all(q_sim <= robot.upper + 1e-6)
            speed = np.abs(sim.data.qvel[robot.arm.mj_dof]) / v_max
            worst_speed = max(worst_speed, float(speed.max()))
            if stage.status is Status.REACHED:
                break
        assert stage.status is Status.REACHED
        sim.command_arm(stage.q, np.zeros(robot.dof))
        sim.simulate(0.3)  # let the servos settle
        dp, dr = pose_error(sim.tcp_pose(), waypoints[-1].T_world_tcp)
        assert dp < 2e-3 and np.rad2deg(dr) < 1.0, (dp, np.rad2deg(dr))
    assert worst_speed <= 1.05, worst_speed


def test_repr_mentions_backend(panda: RobotModel) -> None:
    text = repr(FineStage(panda, dt=0.004))
    assert "panda" in text and "PinocchioQPBackend" in text and "0.004" in text


@pytest.mark.parametrize("backend", ["pinocchio", "mink", "placo"])
def test_every_backend_reports_blocked_at_the_table(panda: RobotModel, backend: str) -> None:
    table = Obstacle.box("table", (1.2, 1.2, 0.04), (0.5, 0.0, -0.02))
    stage = FineStage(panda, [table], FineConfig(backend=backend))
    T = panda.tcp_pose(panda.home).copy()
    T[:3, 3] = [0.5, 0.0, -0.05]
    stage.set_intent(Intent(Primitive.REACH, T))
    for _ in range(3000):
        if stage.step().status is Status.BLOCKED:
            break
    assert stage.status is Status.BLOCKED


def test_joint_space_intent_reaches_its_configuration(panda: RobotModel) -> None:
    stage = FineStage(panda)
    goal = panda.home + np.array([0.3, -0.2, 0.1, 0.2, -0.1, 0.2, 0.3])
    T = panda.tcp_pose(goal)
    stage.set_intent(Intent(Primitive.REACH, T, q_target=tuple(goal.tolist())))
    for _ in range(5000):
        cmd = stage.step()
        assert np.all(cmd.q >= panda.lower) and np.all(cmd.q <= panda.upper)
        assert np.all(np.abs(cmd.dq) <= panda.velocity_limits + 1e-9)
        if cmd.status is Status.REACHED:
            break
    assert stage.status is Status.REACHED
    np.testing.assert_allclose(stage.q, goal, atol=1e-9)
    bad = panda.home.copy()
    bad[0] = 10.0
    with pytest.raises(TargetError):
        stage.set_intent(Intent(Primitive.REACH, T, q_target=tuple(bad.tolist())))
