"""docs/integrate.md's complete example runs as written: a base offset, another tool point, lagging
servos and a 20 Hz loop, and the stand-in's own TCP reaches every target."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

DOC = Path(__file__).parents[2] / "docs" / "integrate.md"


def _example() -> str:
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    assert len(blocks) == 1, "docs/integrate.md should hold exactly one complete example"
    return blocks[0]


def test_the_integration_example_reaches_its_targets_on_the_stand_in() -> None:
    scope: dict[str, object] = {}
    exec(compile(_example(), str(DOC), "exec"), scope)
    assert scope["policy"].failure is None  # type: ignore[attr-defined]
    assert max(scope["errors_mm"]) < 5.0, scope["errors_mm"]  # type: ignore[call-overload]
    # 20 Hz calls: the policy's clock advanced 25 ticks per call, not one
    assert scope["calls"] < 400  # three reaches of a few seconds each, not 25× longer


def test_without_the_remount_the_same_loop_misses() -> None:
    code = _example().replace("policy.remount(T_world_base=T_WORLD_BASE, T_flange_tcp=T_FLANGE_TCP)\n", "")
    scope: dict[str, object] = {}
    exec(compile(code, str(DOC), "exec"), scope)
    assert min(scope["errors_mm"]) > 20.0  # type: ignore[call-overload]


def test_a_clock_that_goes_back_is_refused() -> None:
    from clapmpc.errors import ObservationError
    from clapmpc.observation import Observation

    scope: dict[str, object] = {}
    exec(compile(_example().split("robot = RobotModel")[0], str(DOC), "exec"), scope)
    from clapmpc.policy.runtime import CoarseToFinePolicy
    from clapmpc.robot.model import RobotModel

    robot = RobotModel.from_name("panda")
    planner = scope["Waypoints"]([robot.tcp_pose(robot.home)])  # type: ignore[operator]
    policy = CoarseToFinePolicy(robot, planner)
    policy.reset("stay")
    obs = Observation(robot.home, np.zeros(robot.dof), 0.08, "stay", time=1.0)
    policy.act(obs)
    obs.time = 0.5
    try:
        policy.act(obs)
    except ObservationError as exc:
        assert "never go back" in str(exc)
    else:
        raise AssertionError("a clock going back was accepted")
