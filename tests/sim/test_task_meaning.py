"""Task files are checked for meaning when read: what `task list` accepts also runs."""

from __future__ import annotations

from pathlib import Path

import pytest

from clapmpc.errors import TaskSpecError
from clapmpc.robot.model import RobotModel
from clapmpc.sim.env import TaskEnv
from clapmpc.sim.task_spec import available_families, find_family, load_family

TASKS = Path(__file__).parents[2] / "tasks"
PUT_ON = (TASKS / "put_on.toml").read_text()
PUT_IN_BIN = (TASKS / "put_in_bin.toml").read_text()
OPEN_DRAWER = (TASKS / "open_drawer.toml").read_text()
CLOSE_DRAWER = (TASKS / "close_drawer.toml").read_text()
LIFT = (TASKS / "pick_and_lift.toml").read_text()

CASES = [
    # references of the right kind
    (PUT_ON.replace('success = "on(item, base)"', 'success = "on(item, nowhere)"'), "success", "unknown entity"),
    (PUT_ON.replace('success = "on(item, base)"', 'success = "on(item, item)"'), "success", "on itself"),
    (
        PUT_IN_BIN.replace('success = "inside(item, bin)"', 'success = "inside(item, distractor)"'),
        "success",
        "is a object",
    ),
    (PUT_ON.replace('primitive = "grasp"', 'primitive = "press"'), "plan[0].primitive", "acts on a button"),
    (PUT_ON.replace('primitive = "place_on"', 'primitive = "lift"'), "plan[1].object", "gripper holds 'item'"),
    (
        PUT_ON.replace('primitive = "grasp"\nobject = "item"', 'primitive = "grasp"\nobject = "base"'),
        "plan[1].object",
        "on itself",
    ),
    (OPEN_DRAWER.replace("drawer = 0", "drawer = 2"), "plan[0].drawer", "no drawer 2"),
    (LIFT.replace('success = "lifted(target, 0.08)"', 'success = "lifted(target, high)"'), "success", "height"),
    (LIFT.replace('success = "lifted(target, 0.08)"', 'success = "lifted(target, 0)"'), "success", "[0.01, 0.5] m"),
    # numbers in physical ranges, with their unit; booleans are not numbers
    (PUT_ON.replace("horizon = 25.0", "horizon = 1e-6"), "horizon", "[1, 600] s"),
    (PUT_ON.replace("size = [0.07, 0.07, 0.03]", "size = []"), "objects[1]", "3 values"),
    (PUT_ON.replace("size = [0.07, 0.07, 0.03]", "size = [0.07, -0.07, 0.03]"), "objects[1].size[1]", "m"),
    (PUT_ON.replace("size = [0.07, 0.07, 0.03]", "size = [0.07, true, 0.03]"), "objects[1].size[1]", "boolean"),
    (PUT_ON.replace("min_separation = 0.12", "min_separation = 1e300"), "placement.min_separation", "m"),
    (PUT_ON.replace("min_separation = 0.12", "min_separation = nan"), "placement.min_separation", "finite"),
    (OPEN_DRAWER.replace("drawer = 0", "drawer = 0.0"), "plan[0].drawer", "whole number"),
    (
        OPEN_DRAWER.replace("position = [0.88, 0.05]", "position = [1e6, 0.05]"),
        "cabinets[0].position[0]",
        "on the table",
    ),
    # texts: none empty, every brace a reference, no instruction that cannot tell two entities apart
    (PUT_ON.replace('"put the {item} on the {base}"', '""'), "instructions[0]", "non-empty"),
    (PUT_ON.replace('"put the {item} on the {base}"', '"put the {item on the {base}"'), "instructions[0]", "brace"),
    (
        PUT_ON.replace('base = { color = "blue" }', 'base = { color = "red" }', 1),
        "instructions[0]",
        "both read 'red block'",
    ),
    (
        LIFT.replace('distractor = { color = "blue" }', 'distractor = { color = "red" }', 1),
        "instructions[0]",
        "cannot tell them apart",
    ),
    # nothing left to do at reset
    (
        CLOSE_DRAWER.replace('"joint_closed(cabinet, 0.1)"', '"joint_closed(cabinet, 1.0)"'),
        "success",
        "already holds at reset",
    ),
    (
        OPEN_DRAWER.replace(
            "drawers = [{ height = 0.22 }, { height = 0.34 }]",
            "drawers = [{ height = 0.22 }, { height = 0.34 }]\nopened = [0.7]",
        ),
        "success",
        "already holds at reset",
    ),
    (
        OPEN_DRAWER.replace('"joint_open(cabinet, 0.6)"', '"joint_open(cabinet, 0.6) and joint_closed(cabinet, 0.2)"'),
        "success",
        "at once",
    ),
    # cabinets on the table and clear of the robot, and so is the placement box
    (OPEN_DRAWER.replace("position = [0.88, 0.05]", "position = [0.3, 0.05]"), "cabinets[0].position", "robot's base"),
    (OPEN_DRAWER.replace("position = [0.88, 0.05]", "position = [1.2, 0.05]"), "cabinets[0].position", "table"),
    (
        PUT_ON.replace("min_separation = 0.12", "min_separation = 0.12\nx = [0.0, 0.2]\ny = [-0.1, 0.1]"),
        "placement",
        "robot's base",
    ),
    # the plan leaves the success condition behind
    (CLOSE_DRAWER.replace('primitive = "push_drawer"', 'primitive = "pull_drawer"'), "success", "never leaves"),
    (PUT_ON.replace('object = "base"\ntext', 'object = "distractor"\ntext'), "success", "never leaves on(item, base)"),
    (LIFT.replace('[[plan]]\nprimitive = "lift"', '[[plan]]\nprimitive = "press"'), "plan[1].primitive", "button"),
    # overrides are checked like the entries
    (
        PUT_ON.replace('item = { color = "red" }', 'item = { name = "other" }', 1),
        "variations[0].overrides.item.name",
        "rename",
    ),
    (
        PUT_ON.replace('item = { color = "red" }', "item = { size = [0.04] }", 1),
        "variations[0].overrides.item",
        "3 values",
    ),
]


@pytest.mark.parametrize(("text", "field", "words"), CASES)
def test_meaningless_files_are_refused_when_read(tmp_path: Path, text: str, field: str, words: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(TaskSpecError) as info:
        load_family(path)
    assert words in str(info.value)
    assert info.value.field == field and info.value.file == str(path.resolve())
    assert len(str(info.value).splitlines()) == 1


def test_the_project_files_mean_something() -> None:
    assert len(available_families()) >= 11
    for name in available_families():
        find_family(name)


def test_the_built_scene_is_judged_at_reset(tmp_path: Path, panda: RobotModel) -> None:
    """The load-time judgement and the built scene agree: a file the check lets through is not done at reset."""
    for name in ("close_drawer", "open_drawer", "put_on"):
        family = find_family(name)
        for variation in range(len(family.variations)):
            assert not TaskEnv(family, panda, variation, 0).success()
