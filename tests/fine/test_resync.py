"""The fine stage closes the loop on the measured arm: a command that ran ahead of the arm restarts from it."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from clapmpc.errors import ConfigError, ObservationError
from clapmpc.fine.stage import Command, FineConfig, FineStage, RobotState, Status
from clapmpc.geometry.se3 import pose_error
from clapmpc.intent import Intent, Primitive
from clapmpc.robot.model import RobotModel
from clapmpc.robot.mujoco_robot import MujocoRobot

OFFSET = (0.05, 0.25, -0.15)  # [m] the reach target, from the TCP at home


def _reach_stage(panda: RobotModel, config: FineConfig | None = None) -> FineStage:
    stage = FineStage(panda, config=config)
    T = panda.tcp_pose(panda.home).copy()
    T[:3, 3] += OFFSET
    stage.set_intent(Intent(Primitive.REACH, T))
    return stage


def _joint_stage(panda: RobotModel) -> tuple[FineStage, np.ndarray]:
    stage = FineStage(panda)
    goal = panda.home + np.array([0.3, -0.2, 0.1, 0.2, -0.1, 0.2, 0.3])
    stage.set_intent(Intent(Primitive.REACH, panda.tcp_pose(goal), q_target=tuple(goal.tolist())))
    return stage, goal


def _bound(stage: FineStage) -> np.ndarray:
    """How far [rad] the command may lead the measured joints: the threshold plus one tick at full speed."""
    return stage.config.resync_error + stage.robot.velocity_limits * stage.dt + 1e-9


def _follow(stage: FineStage, ticks: int) -> list[Command]:
    """Step with the arm exactly where it was commanded."""
    out = []
    for _ in range(ticks):
        out.append(stage.step(RobotState(stage.q.copy(), stage.dq.copy(), stage.gripper)))
        if stage.status is not Status.TRACKING:
            break
    return out


def _hold(stage: FineStage, q_held: np.ndarray, ticks: int) -> list[Command]:
    """Step with the arm held still at ``q_held``; every command must stay within the bound of it."""
    out = []
    for _ in range(ticks):
        cmd = stage.step(RobotState(q_held, np.zeros(stage.robot.dof), stage.gripper))
        assert np.all(np.abs(cmd.q - q_held) <= _bound(stage)), np.abs(cmd.q - q_held).max()
        out.append(cmd)
    return out


@pytest.mark.parametrize(("field", "value"), [("resync_error", -0.1), ("resync_error", 0.0),
                                              ("resync_error", np.nan), ("stall_rotation", -1e-3)])  # fmt: skip
def test_bad_resync_settings_are_refused(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=f"FineConfig.{field}"):
        FineConfig(**{field: value})  # type: ignore[arg-type]


def test_a_measured_state_equal_to_the_command_changes_nothing(panda: RobotModel) -> None:
    open_loop, closed_loop = _reach_stage(panda), _reach_stage(panda)
    for _ in range(3000):
        a = open_loop.step()
        b = closed_loop.step(RobotState(closed_loop.q.copy(), closed_loop.dq.copy(), closed_loop.gripper))
        np.testing.assert_array_equal(a.q, b.q)
        np.testing.assert_array_equal(a.dq, b.dq)
        assert a.status is b.status and not a.resynced and not b.resynced
        if a.status is not Status.TRACKING:
            break
    assert open_loop.status is Status.REACHED and closed_loop.resyncs == 0


def test_a_lagging_arm_restarts_the_command_from_where_it_is(panda: RobotModel) -> None:
    stage = _reach_stage(panda)
    _follow(stage, 100)
    q_arm = stage.q.copy()
    q_arm[1] -= 2 * stage.config.resync_error  # the shoulder lags behind
    cmd = stage.step(RobotState(q_arm, stage.dq.copy(), stage.gripper))
    assert cmd.resynced and stage.resyncs == 1 and cmd.status is Status.TRACKING
    assert np.all(np.abs(cmd.q - q_arm) <= panda.velocity_limits * stage.dt + 1e-9)
    # the reference restarted from the measured TCP pose, not from the command's
    assert np.linalg.norm(stage.reference.T[:3, 3] - panda.tcp_pose(q_arm)[:3, 3]) < 1e-4
    later = _follow(stage, 3000)
    assert not any(c.resynced for c in later) and stage.resyncs == 1
    assert stage.status is Status.REACHED
    stage.reset(panda.home)
    assert stage.resyncs == 0


def test_an_arm_held_briefly_still_reaches_the_target(panda: RobotModel) -> None:
    stage = _reach_stage(panda)
    _follow(stage, 50)
    held = _hold(stage, stage.q.copy(), int(0.8 * stage.config.stall_time / stage.dt))
    assert any(c.resynced for c in held) and all(c.status is Status.TRACKING for c in held)
    _follow(stage, 3000)
    assert stage.status is Status.REACHED


def test_an_arm_held_for_good_stops_after_the_stall_time(panda: RobotModel) -> None:
    stage = _reach_stage(panda)
    held = _hold(stage, panda.home, 1000)
    first_resync = next(i for i, c in enumerate(held) if c.resynced)
    stopped = next(i for i, c in enumerate(held) if c.status is not Status.TRACKING)
    assert held[stopped].status is Status.UNREACHABLE  # nothing in the way: something holds the arm
    assert stage.resyncs > 2  # resynced again and again, without progress
    # it stops at the first resync past the stall time (the resyncs come every ~0.1-0.2 s here)
    assert held[stopped].resynced
    assert stage.config.stall_time < (stopped - first_resync) * stage.dt < stage.config.stall_time + 0.3
    assert all(c.status is Status.UNREACHABLE for c in held[stopped:])
    # without a resync the command would have run away from the arm
    open_loop = _reach_stage(panda, FineConfig(resync_error=np.inf))
    gaps = [np.abs(open_loop.step(RobotState(panda.home)).q - panda.home).max() for _ in range(1000)]
    assert max(gaps) > 2 * _bound(stage).max() and open_loop.resyncs == 0


def test_a_held_joint_move_resyncs_then_reaches_or_stops(panda: RobotModel) -> None:
    stage, goal = _joint_stage(panda)
    held = _hold(stage, panda.home, 150)
    assert any(c.resynced for c in held) and all(c.status is Status.TRACKING for c in held)
    _follow(stage, 5000)
    assert stage.status is Status.REACHED
    np.testing.assert_allclose(stage.q, goal, atol=1e-9)

    stage, _ = _joint_stage(panda)
    held = _hold(stage, panda.home, 1000)
    assert stage.status is Status.UNREACHABLE and stage.resyncs > 2
    assert all(c.status is Status.UNREACHABLE for c in held[-100:])  # stays stopped, never reached


def test_a_non_finite_measured_joint_is_an_error(panda: RobotModel) -> None:
    stage = _reach_stage(panda)
    q = stage.q.copy()
    q[3] = np.nan
    with pytest.raises(ObservationError, match=r"panda_joint4.*nan"):
        stage.step(RobotState(q))
    with pytest.raises(ObservationError, match="expected 7 values"):
        stage.step(RobotState(stage.q[:6].copy()))
    disabled = _reach_stage(panda, FineConfig(resync_error=np.inf))
    with pytest.raises(ObservationError, match="panda_joint4"):
        disabled.step(RobotState(q))
    # a non-finite measured velocity or gripper width is refused too, resync or not
    for dq in (np.full(panda.dof, np.nan), np.full(panda.dof, np.inf)):
        with pytest.raises(ObservationError, match="velocities"):
            stage.step(RobotState(stage.q - 0.1, dq))
        with pytest.raises(ObservationError, match="velocities"):
            stage.step(RobotState(stage.q.copy(), dq))
    with pytest.raises(ObservationError, match="gripper width"):
        stage.step(RobotState(stage.q.copy(), None, np.nan))
    # a measured velocity of the wrong length is refused; a missing one is fine: the resync starts at rest
    with pytest.raises(ObservationError, match="expected 7 finite values"):
        stage.step(RobotState(stage.q.copy(), np.zeros(6)))
    cmd = stage.step(RobotState(stage.q - 0.1))
    assert cmd.resynced and np.all(np.isfinite(cmd.q)) and np.all(np.isfinite(cmd.dq))


def _weak_arm(panda: RobotModel, scale: float) -> MujocoRobot:
    """The Panda in MuJoCo with its position gains scaled by ``scale`` (same damping ratio)."""
    model = copy.copy(panda.mjmodel)
    act = MujocoRobot(panda, model).arm_act
    model.actuator_gainprm[act, 0] *= scale
    model.actuator_biasprm[act, 1] *= scale
    model.actuator_biasprm[act, 2] *= np.sqrt(scale)
    return MujocoRobot(panda, model)


def test_weak_servos_and_a_push_keep_the_command_near_the_arm_in_mujoco(panda: RobotModel) -> None:
    sim = _weak_arm(panda, 0.1)
    sim.set_state(panda.home)
    stage = _reach_stage(panda)
    hand = sim.model.body("panda_hand").id
    bound = _bound(stage)
    for tick in range(3000):
        q, dq = sim.q_arm, sim.data.qvel[panda.arm.mj_dof].copy()
        cmd = stage.step(RobotState(q, dq, sim.gripper_width))
        assert np.all(np.abs(cmd.q - q) <= bound), (tick, np.abs(cmd.q - q).max())
        sim.data.xfrc_applied[hand, :3] = (0.0, -40.0, 0.0) if 100 <= tick < 250 else 0.0  # [N], for 0.3 s
        sim.command_arm(cmd.q, cmd.dq)
        sim.simulate(stage.dt)
        if cmd.status is not Status.TRACKING:
            break
    assert stage.status is Status.REACHED and stage.resyncs >= 2
    sim.command_arm(stage.q, np.zeros(panda.dof))
    sim.simulate(0.5)  # let the servos settle
    dp, dr = pose_error(sim.tcp_pose(), stage.waypoints[-1].T_world_tcp)
    assert dp < 2e-3 and np.rad2deg(dr) < 1.0, (dp, np.rad2deg(dr))
