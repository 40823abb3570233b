"""The Gymnasium wrapper: spaces, deterministic resets, stepping, success reward."""

from __future__ import annotations

import numpy as np

from clapmpc.robot.model import RobotModel
from clapmpc.sim.gym_env import ManipulationEnv


def test_spaces_reset_and_step(panda: RobotModel) -> None:
    env = ManipulationEnv("put_on", panda, "L1", cameras=True, camera_every=10)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert "{" not in info["instruction"] and set(info["privileged"]) == {"item", "base", "distractor"}
    action = np.append(panda.home, 0.08)
    for _ in range(5):
        obs, reward, terminated, truncated, info = env.step(action)
    assert env.observation_space.contains(obs)
    assert reward == 0.0 and not terminated and not truncated


def test_reset_is_deterministic(panda: RobotModel) -> None:
    a = ManipulationEnv("pick_and_lift", panda, cameras=False)
    b = ManipulationEnv("pick_and_lift", panda, cameras=False)
    _, ia = a.reset(seed=11)
    _, ib = b.reset(seed=11)
    assert ia["instruction"] == ib["instruction"]
    for name in ia["privileged"]:
        np.testing.assert_allclose(ia["privileged"][name], ib["privileged"][name])
    _, ic = b.reset(seed=12)
    assert any(not np.allclose(ia["privileged"][n], ic["privileged"][n]) for n in ia["privileged"])
