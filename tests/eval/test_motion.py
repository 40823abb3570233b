"""What the evaluator measures of the motion: contacts with what the intent does not target, jerk."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import mujoco
import numpy as np

from clapmpc.eval.motion import MotionWatch
from clapmpc.intent import Intent, Primitive
from clapmpc.robot.model import RobotModel
from clapmpc.sim.env import TaskEnv
from clapmpc.sim.task_spec import find_family

UP = np.array([0.0, 0.0, 0.3])


def _z(dz: float) -> np.ndarray:
    return np.array([0.0, 0.0, dz])


def _action(primitive: Primitive, at: np.ndarray, **kw: Any) -> SimpleNamespace:
    """An action whose intent aims the TCP at ``at`` (the allowed contacts name nothing: the evaluator judges)."""
    T = np.eye(4)
    T[:3, 3] = at
    return SimpleNamespace(intent=Intent(primitive, T, **kw), min_distance=0.02)


def _tcp_to(env: TaskEnv, target: np.ndarray) -> None:
    """Move the arm (its joints, kinematically) so the TCP is at ``target``: damped least squares."""
    robot = env.robot
    q = env.sim.q_arm.copy()
    for _ in range(60):
        p = robot.tcp_pose(q)[:3, 3]
        if np.linalg.norm(target - p) < 1e-4:
            break
        J = np.column_stack([(robot.tcp_pose(q + 1e-6 * e)[:3, 3] - p) / 1e-6 for e in np.eye(len(q))])
        q = q + J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(3), target - p)
    env.sim.data.qpos[robot.arm.mj_qpos] = q
    mujoco.mj_forward(env.model, env.sim.data)


def _put(env: TaskEnv, name: str, at: np.ndarray, R: np.ndarray | None = None) -> None:
    """Set an object's pose (and compute the contacts)."""
    body = env.model.body(f"obj/{name}").id
    adr = env.model.jnt_qposadr[env.model.body_jntadr[body]]
    env.sim.data.qpos[adr : adr + 3] = at
    if R is not None:
        mujoco.mju_mat2Quat(env.sim.data.qpos[adr + 3 : adr + 7], R.reshape(-1))
    mujoco.mj_forward(env.model, env.sim.data)


def _names(env: TaskEnv, watch: MotionWatch) -> set[frozenset[str]]:
    """The geom pairs of the counted contacts still touching."""
    n, m = env.model.ngeom, env.model
    return {frozenset(m.geom(int(g)).name or m.body(m.geom_bodyid[int(g)]).name for g in divmod(int(k), n))
            for k in watch._counted}  # fmt: skip


def test_the_hand_in_the_table_is_an_unintended_contact_unless_the_table_is_the_target(panda: RobotModel) -> None:
    env = TaskEnv(find_family("put_on"), panda, 0, 0)
    _tcp_to(env, np.array([0.33, 0.05, 0.004]))  # the fingertips, 1 cm below the TCP, in the table
    watch = MotionWatch(env)
    carry = _action(Primitive.REACH, np.array([0.33, 0.05, 0.3]))  # nothing there
    watch.tick(0, carry)
    watch.tick(watch.every, carry)  # the same contacts still: counted once
    metrics = watch.metrics()
    assert metrics["unintended_contacts"] == 2 and _names(env, watch) == {
        frozenset({"table", "panda_leftfinger"}),
        frozenset({"table", "panda_rightfinger"}),
    }
    assert 1.0 < metrics["deepest_penetration_mm"] < 10.0 and metrics["largest_contact_force_n"] > 0.0
    assert metrics["penetrations_over_1mm"] == 2 and metrics["min_clearance_mm"] == 20.0
    placing = MotionWatch(env)  # a place on the table: the table is the target
    placing.tick(0, _action(Primitive.PLACE, np.array([0.33, 0.05, 0.01])))
    assert placing.metrics()["unintended_contacts"] == 0 and placing.metrics()["largest_contact_force_n"] == 0.0


def test_touching_the_intents_target_is_allowed_and_another_object_is_not(panda: RobotModel) -> None:
    env = TaskEnv(find_family("put_on"), panda, 0, 0)
    tcp = env.sim.tcp_pose()[:3, 3]
    _put(env, "item", tcp + _z(0.02))  # into the open hand: it penetrates the fingers
    target = MotionWatch(env)
    target.tick(0, _action(Primitive.GRASP, tcp + _z(0.01), gripper_width=0.0))  # at the item
    assert target.unintended == 0 and target.deepest == 0.0
    other = MotionWatch(env)
    other.tick(0, _action(Primitive.GRASP, env.object_pose("distractor")[:3, 3], gripper_width=0.0))
    assert other.unintended >= 1 and all("obj/item" in pair for pair in _names(env, other))
    assert other.deepest > 0.0 and other.largest_force > 0.0


def _hold_item(env: TaskEnv) -> tuple[np.ndarray, np.ndarray]:
    """The 4 cm block ``item`` between the fingers, squeezed by 1 mm each side; the TCP's position and rotation."""
    T, gripper = env.sim.tcp_pose(), env.robot.gripper
    assert gripper is not None
    _put(env, "item", T[:3, 3], T[:3, :3])
    env.sim.data.qpos[gripper.mj_qpos] = env.robot.gripper_joint_values(0.038)
    mujoco.mj_forward(env.model, env.sim.data)
    return T[:3, 3], T[:3, :3]


def _under(tcp: np.ndarray) -> np.ndarray:
    return tcp - _z(0.02 + 0.015 - 0.001)  # the 3 cm base's top 1 mm into the held block's bottom


def test_a_held_object_may_touch_its_support_at_a_place_and_nothing_else(panda: RobotModel) -> None:
    env = TaskEnv(find_family("put_on"), panda, 0, 0)
    tcp, R = _hold_item(env)
    far = env.object_pose("base")[:3, 3]
    carry, place = _action(Primitive.REACH, tcp + UP), _action(Primitive.PLACE, tcp)
    watch = MotionWatch(env)
    watch.tick(0, carry)  # held, touching nothing else
    assert watch._held == {0} and watch.unintended == 0
    under = _under(tcp)
    _put(env, "base", under, R)
    watch.tick(watch.every, place)
    assert watch.unintended == 0  # the place's support
    _put(env, "distractor", tcp + R[:, 0] * 0.039, R)  # beside the block, away from the fingers
    watch.tick(2 * watch.every, place)
    assert watch.unintended == 1 and _names(env, watch) == {frozenset({"obj/item", "obj/distractor"})}
    _put(env, "base", far)
    _put(env, "distractor", far + np.array([0.2, 0.0, 0.0]))
    watch.tick(3 * watch.every, carry)
    _put(env, "base", under, R)
    watch.tick(4 * watch.every, carry)  # under a carry the base is no support
    assert watch.unintended == 2 and _names(env, watch) == {frozenset({"obj/item", "obj/base"})}


def test_what_a_held_object_was_picked_up_from_may_touch_it_near_there(panda: RobotModel) -> None:
    env = TaskEnv(find_family("put_on"), panda, 0, 0)
    tcp, R = _hold_item(env)
    _put(env, "base", _under(tcp), R)
    carry = _action(Primitive.REACH, tcp + UP)
    watch = MotionWatch(env)
    watch.tick(0, carry)  # grasped off the base
    _put(env, "base", _under(tcp) - _z(0.005), R)
    watch.tick(watch.every, carry)  # apart
    _put(env, "base", _under(tcp), R)
    watch.tick(2 * watch.every, carry)  # settled back on it, where it was grasped
    assert watch.unintended == 0
    _put(env, "base", _under(tcp) - _z(0.005), R)
    watch.tick(3 * watch.every, carry)
    _tcp_to(env, tcp + _z(0.03))  # lifted 3 cm, the block still in the hand
    tcp, R = _hold_item(env)
    _put(env, "base", _under(tcp), R)
    watch.tick(4 * watch.every, carry)  # on the base again, away from where it was picked up
    assert watch.unintended == 1 and _names(env, watch) == {frozenset({"obj/item", "obj/base"})}


def test_a_pull_targets_the_drawer_it_grasps_not_its_cabinet(panda: RobotModel) -> None:
    env = TaskEnv(find_family("open_drawer"), panda, 0, 0)
    cabinet = next(iter(env.task.scene.cabinets))
    handle = env.obstacle_pose(f"cabinet/{cabinet}/drawer0/handle")[:3, 3]
    watch = MotionWatch(env)
    pull = _action(Primitive.PULL, handle, direction=(-1.0, 0.0, 0.0), distance=0.1)
    allowed = {env.model.geom(int(g)).name for g in np.flatnonzero(watch._target(pull.intent))}
    assert f"cabinet/{cabinet}/drawer0/handle" in allowed and f"cabinet/{cabinet}/drawer0/panel1" in allowed
    assert all(name.startswith(f"cabinet/{cabinet}/drawer0/") for name in allowed)  # not the shell, not drawer 1
    assert not watch._target(_action(Primitive.REACH, handle + UP).intent).any()  # nothing near


def test_jerk_of_a_smooth_path_is_small_and_of_a_jolt_large(panda: RobotModel) -> None:
    env = TaskEnv(find_family("press_button"), panda, 0, 0)
    watch = MotionWatch(env)
    dt = watch.every * env.dt
    t = np.arange(50) * dt
    watch.tcp = [np.array([0.1 * x, 0.0, 0.0]) for x in t]  # constant velocity: no jerk
    assert watch.metrics()["jerk_rms"] < 1e-6
    watch.tcp[25] = watch.tcp[25] + [0.0, 0.0, 0.01]  # a 1 cm jolt
    assert watch.metrics()["jerk_rms"] > 100.0
