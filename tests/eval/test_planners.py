"""The planner and policy registries: every entry can be built the way the episode loop builds it."""

from __future__ import annotations

import pytest

from clapmpc.errors import ClapmpcError, UnknownNameError
from clapmpc.eval.planners import PLANNERS, check_planner, planner_factory
from clapmpc.policy.base import POLICIES, Policy
from clapmpc.policy.planner import CoarsePlanner
from clapmpc.robot.model import RobotModel


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_every_planner_is_privileged_or_loads_a_checkpoint(name: str) -> None:
    cls = PLANNERS.load(name)
    assert cls.name == name
    assert getattr(cls, "privileged", False) or callable(getattr(cls, "load", None))
    for method in ("reset", "plan", "replan"):
        assert callable(getattr(cls, method))


def test_a_learned_planner_needs_a_checkpoint(panda: RobotModel) -> None:
    with pytest.raises(ClapmpcError, match="needs --checkpoint"):
        planner_factory("learned", "", panda)
    with pytest.raises(UnknownNameError, match="available: flat, learned, oracle, tokens, tokens_every"):
        check_planner("magic", "")


def test_the_oracle_is_built_from_the_episode_environment(panda: RobotModel) -> None:
    from clapmpc.sim.env import TaskEnv
    from clapmpc.sim.task_spec import find_family

    env = TaskEnv(find_family("press_button"), panda, 0, 0)
    planner = planner_factory("oracle", "", panda)(env)
    assert isinstance(planner, CoarsePlanner) and planner.env is env


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_every_policy_keeps_the_contract(name: str, panda: RobotModel) -> None:
    from clapmpc.sim.env import TaskEnv
    from clapmpc.sim.task_spec import find_family

    env = TaskEnv(find_family("press_button"), panda, 0, 0)
    policy = POLICIES.load(name)(panda, planner_factory("oracle", "", panda)(env), None, env.obstacles(), dt=env.dt)
    assert isinstance(policy, Policy) and policy.name == name
    policy.reset(env.task.instruction, env.sim.q_arm, env.gripper_width())
    assert policy.plans_next and not policy.done
    action = policy.act(env.observe(cameras=policy.needs_cameras))
    assert action.q.shape == (panda.dof,) and action.intent is not None
    assert policy.hold().q.shape == (panda.dof,)
