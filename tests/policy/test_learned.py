"""The learned planner's decoding of steps into intents, with stand-in models (no training)."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from clapmpc.geometry.pointcloud import PointCloud
from clapmpc.geometry.se3 import rz
from clapmpc.geometry.views import render_views
from clapmpc.geometry.workspace import DEFAULT_WORKSPACE
from clapmpc.intent import Intent, Primitive
from clapmpc.observation import Observation
from clapmpc.policy.learned import LearnedPlanner
from clapmpc.robot.model import RobotModel

SIDEWAYS = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # tool axis +x, fingers closing vertically
TURNS = [(rz(0.3) @ SIDEWAYS).tolist(), (rz(-0.3) @ SIDEWAYS).tolist()]
HANDLE = np.array([0.7, 0.05, 0.22])


class OneStep:
    """A step planner that writes one step, then done."""

    def rollout(self, instruction: str, max_steps: int) -> list[str]:
        return ["pull the drawer handle"][:max_steps]


def pull_table(**changes: Any) -> dict[str, dict[str, Any]]:
    row = {"primitive": "pull", "offset": [0.3, 0.0, -0.2], "offset_spread": 0.05, "rotation": TURNS[0],
           "rotations": TURNS, "keep_rotation": False, "top_down": False, "gripper_width": 0.0,
           "approach": [1.0, 0.0, 0.0], "direction": [-1.0, 0.0, 0.0], "distance": 0.15}  # fmt: skip
    return {"pull": {**row, **changes}}


@pytest.fixture(scope="module")
def panda() -> RobotModel:
    return RobotModel.from_name("panda")


def planner(panda: RobotModel, table: dict[str, dict[str, Any]]) -> LearnedPlanner:
    lp = LearnedPlanner(OneStep(), SimpleNamespace(config=SimpleNamespace(image_size=32)), table, panda)
    lp._keypoint = lambda obs, step: (HANDLE.copy(), 0.0, 0.9)  # type: ignore[method-assign]
    lp.reset("open the drawer")
    return lp


def _handle_move(out: Intent | list[Intent] | None) -> Intent | None:
    """The pull of a planner's answer, after the joint move to a posture where one comes first."""
    if isinstance(out, list):
        posture, out = out
        assert posture.primitive == Primitive.REACH and posture.q_target is not None
        assert posture.step_text == "move to a posture"
    return out


def test_each_new_attempt_at_a_sideways_step_takes_the_next_demonstrated_rotation(panda: RobotModel) -> None:
    lp = planner(panda, pull_table())
    obs = Observation(panda.home, np.zeros(panda.dof), 0.08, "open the drawer")
    attempts = [_handle_move(lp.plan(obs))]
    for _ in range(3):  # the first two failures let go and go home before the step is tried again
        again = lp.replan(obs)
        if isinstance(again, list) and again[0].primitive == Primitive.RELEASE:
            assert [i.primitive for i in again] == [Primitive.RELEASE, Primitive.REACH]
            assert again[0].approach == (1.0, 0.0, 0.0) and again[1].step_text == "move back"
            again = lp.plan(obs)  # home again: the same step, as its next attempt
        attempts.append(_handle_move(again))
    for intent, rotation in zip(attempts, (TURNS[0], TURNS[1], TURNS[0], TURNS[1]), strict=True):
        assert isinstance(intent, Intent) and intent.primitive == Primitive.PULL
        assert np.allclose(intent.T_world_tcp[:3, :3], rotation) and np.allclose(intent.T_world_tcp[:3, 3], HANDLE)
        assert intent.direction == (-1.0, 0.0, 0.0) and intent.distance == 0.15 and intent.approach == (1.0, 0.0, 0.0)
    assert lp.memory == []
    retract = lp.plan(obs)  # the pull was carried out: back home, then done
    assert isinstance(retract, Intent) and retract.step_text == "move back"
    assert lp.plan(obs) is None and lp.memory == ["pull the drawer handle"]


def test_a_new_step_starts_again_from_the_most_demonstrated_rotation(panda: RobotModel) -> None:
    lp = planner(panda, pull_table())
    obs = Observation(panda.home, np.zeros(panda.dof), 0.08, "open the drawer")
    lp.plan(obs)
    lp.replan(obs)
    lp.reset("open the drawer")
    intent = _handle_move(lp.plan(obs))
    assert intent is not None and np.allclose(intent.T_world_tcp[:3, :3], TURNS[0])


def test_a_table_of_one_rotation_still_works(panda: RobotModel) -> None:
    """Tables written before ``rotations`` existed hold only ``rotation``."""
    table = pull_table()
    del table["pull"]["rotations"]
    lp = planner(panda, table)
    obs = Observation(panda.home, np.zeros(panda.dof), 0.08, "open the drawer")
    first = _handle_move(lp.plan(obs))
    lp.replan(obs)
    again = _handle_move(lp.plan(obs))
    assert all(isinstance(i, Intent) and np.allclose(i.T_world_tcp[:3, :3], TURNS[0]) for i in (first, again))


class Steps:
    """A step planner whose plan is the given steps."""

    def __init__(self, *steps: str):
        self.steps = steps

    def rollout(self, instruction: str, max_steps: int) -> list[str]:
        return list(self.steps[:max_steps])


def drawer_views() -> Any:
    """Canonical views of an open drawer (floor 0.19 m, walls 0.26 m, 14 cm out, 28 cm wide) on a table."""
    g = np.arange(0.2, 1.0, 0.005)
    x, y = np.meshgrid(g, g - 0.6, indexing="ij")
    z = np.zeros_like(x)
    z[(x > 0.6) & (x < 0.8) & (abs(y) < 0.15)] = 0.26
    z[(x > 0.61) & (x < 0.79) & (abs(y) < 0.14)] = 0.19
    cloud = PointCloud.from_points(np.stack([x, y, z], axis=-1).reshape(-1, 3))
    return render_views(cloud, DEFAULT_WORKSPACE, 96)


def test_a_place_in_a_drawer_goes_inside_it(panda: RobotModel) -> None:
    front_wall = np.array([0.6, 0.03, 0.21])
    row = {"primitive": "place", "offset": [0.2, 0.0, 0.0], "offset_spread": 0.2, "rotation": None, "rotations": [],
           "keep_rotation": True, "top_down": True, "gripper_width": None, "approach": [0.0, 0.0, -1.0],
           "direction": [0.0, 0.0, 0.0], "distance": 0.0, "above_floor": 0.05}  # fmt: skip
    lp = LearnedPlanner(Steps("put it in the drawer", "put it on the drawer"),
                        SimpleNamespace(config=SimpleNamespace(image_size=96)), {"put it": row}, panda)  # fmt: skip
    views = drawer_views()

    def keypoint(obs: Observation, step: str) -> tuple[np.ndarray, float, float]:
        lp.last_prediction = {"views": views}
        return front_wall.copy(), 0.0, 0.5

    lp._keypoint = keypoint  # type: ignore[method-assign]
    lp.reset("put the block in the drawer")
    obs = Observation(panda.home, np.zeros(panda.dof), 0.0, "put the block in the drawer")
    inside = lp.plan(obs)
    assert inside is not None and inside.primitive == Primitive.PLACE
    np.testing.assert_allclose(inside.T_world_tcp[:3, 3], [0.7, 0.0, 0.24], atol=0.011)
    np.testing.assert_allclose(inside.T_world_tcp[:3, :3], panda.tcp_pose(obs.q, obs.gripper)[:3, :3])
    on = lp.plan(obs)  # not "in": the keypoint stays as it is
    assert on is not None
    np.testing.assert_allclose(on.T_world_tcp[:3, 3], front_wall)
    np.testing.assert_allclose(on.T_world_tcp[:3, :3], panda.tcp_pose(obs.q, obs.gripper)[:3, :3])
