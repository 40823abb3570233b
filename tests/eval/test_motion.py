"""What the evaluator measures of the motion: penetrations of what the intent did not allow, jerk."""

from __future__ import annotations

from types import SimpleNamespace

import mujoco
import numpy as np

from clapmpc.eval.motion import MotionWatch
from clapmpc.intent import Intent, Primitive
from clapmpc.robot.model import RobotModel
from clapmpc.sim.env import TaskEnv
from clapmpc.sim.task_spec import find_family


def _block_in_the_hand(env: TaskEnv) -> str:
    """Move the first object into the hand (its geom then penetrates the fingers); its geom's name."""
    name = next(iter(env.task.scene.objects))
    body = env.model.body(f"obj/{name}")
    joint = env.model.body_jntadr[body.id]
    adr = env.model.jnt_qposadr[joint]
    env.sim.data.qpos[adr : adr + 3] = env.sim.tcp_pose()[:3, 3] + [0.0, 0.0, 0.02]
    mujoco.mj_forward(env.model, env.sim.data)
    return str(env.model.geom(int(env.model.body_geomadr[body.id])).name)


def _action(allowed: tuple[str, ...]) -> SimpleNamespace:
    intent = Intent(Primitive.GRASP, np.eye(4), allowed_contacts=allowed)
    return SimpleNamespace(intent=intent, min_distance=0.02)


def test_a_penetration_counts_unless_the_intent_allows_that_contact(panda: RobotModel) -> None:
    env = TaskEnv(find_family("put_on"), panda, 0, 0)
    geom = _block_in_the_hand(env)
    watch = MotionWatch(env)
    watch.tick(0, _action(()))
    watch.tick(watch.every, _action(()))  # the same contact still: one event, not two
    assert watch.penetrations == 1 and watch.metrics()["min_clearance_mm"] == 20.0
    allowed = MotionWatch(env)
    allowed.tick(0, _action((geom,)))
    assert allowed.penetrations == 0


def test_jerk_of_a_smooth_path_is_small_and_of_a_jolt_large(panda: RobotModel) -> None:
    env = TaskEnv(find_family("press_button"), panda, 0, 0)
    watch = MotionWatch(env)
    dt = watch.every * env.dt
    t = np.arange(50) * dt
    watch.tcp = [np.array([0.1 * x, 0.0, 0.0]) for x in t]  # constant velocity: no jerk
    assert watch.metrics()["jerk_rms"] < 1e-6
    watch.tcp[25] = watch.tcp[25] + [0.0, 0.0, 0.01]  # a 1 cm jolt
    assert watch.metrics()["jerk_rms"] > 100.0
