"""``robot check --scene`` and the refusal of tasks a robot cannot do."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from clapmpc.errors import ConfigError
from clapmpc.robot.import_spec import write_spec
from clapmpc.robot.importer import plan_import
from clapmpc.robot.model import RobotModel
from clapmpc.robot.reach import Reacher
from clapmpc.robot.spec import load_spec
from clapmpc.sim.robot_fit import check_can_run, family_limit, needs_gripper, scene_checks
from clapmpc.sim.task_spec import find_family
from tests.robot.toy import toy_urdf


@pytest.fixture(scope="module")
def flange_arm(tmp_path_factory: pytest.TempPathFactory) -> RobotModel:
    folder = tmp_path_factory.mktemp("flange")
    jaws = (
        toy_urdf().replace('type="prismatic"', 'type="fixed"').replace('\n    <mimic joint="left_finger_joint"/>', "")
    )
    (folder / "arm.urdf").write_text(jaws)
    plan = plan_import(folder / "arm.urdf", "flange_arm", samples=100)
    return RobotModel.from_spec(load_spec(write_spec(plan, folder / "robots")))


def test_which_families_need_a_gripper() -> None:
    assert needs_gripper(find_family("put_on")) and needs_gripper(find_family("open_drawer"))
    assert not needs_gripper(find_family("press_button"))


def test_a_grasping_task_on_an_arm_without_a_gripper_is_refused(flange_arm: RobotModel) -> None:
    with pytest.raises(ConfigError, match=r"put_on needs a gripper.*flange_arm.*fixed-jaw tool"):
        check_can_run([find_family("put_on")], flange_arm)
    check_can_run([find_family("press_button")], flange_arm)  # pressing needs no gripper


def test_the_limit_is_named_in_one_line(flange_arm: RobotModel) -> None:
    reacher = Reacher(flange_arm, starts=2)
    assert "needs a gripper" in (family_limit(flange_arm, find_family("put_on"), reacher) or "")
    line = family_limit(flange_arm, find_family("press_button"), reacher) or ""
    assert line.startswith("press_button: degrees of freedom: 3 arm joints") and "\n" not in line


def test_the_panda_fits_every_family(panda: RobotModel) -> None:
    rows, limits = scene_checks(panda)
    assert limits == []
    assert all(r.passed for r in rows), [r for r in rows if not r.passed]


def test_a_home_in_the_table_fails_the_scene_check(panda: RobotModel, tmp_path: Path) -> None:
    text = panda.spec.spec_path.read_text().replace("\nxyz = [0.0, 0.0, 0.0]\n", "\nxyz = [0.0, 0.0, -0.3]\n", 1)
    assert "-0.3" in text
    (tmp_path / "robot.toml").write_text(text.replace('name = "panda"', 'name = "sunk"'))
    rows, _ = scene_checks(RobotModel.from_spec(load_spec(tmp_path / "robot.toml")), [find_family("put_on")])
    assert not next(r for r in rows if r.name == "scene_home_contact").passed


def test_a_tool_wider_than_a_button_is_told_it_cannot_press(tmp_path: Path, panda: RobotModel) -> None:
    from clapmpc.sim.hand_geometry import tool_face_radius

    plate = (
        toy_urdf().replace('type="prismatic"', 'type="fixed"').replace('\n    <mimic joint="left_finger_joint"/>', "")
    )
    plate = plate.replace('xyz="0 0.01 0.1"', 'xyz="0 0.06 0.1"').replace('xyz="0 -0.01 0.1"', 'xyz="0 -0.06 0.1"')
    (tmp_path / "plate.urdf").write_text(plate)  # two fixed jaws 12 cm apart: wider than a button's base
    wide = RobotModel.from_spec(load_spec(write_spec(plan_import(tmp_path / "plate.urdf", "plate", samples=100),
                                                     tmp_path / "robots")))  # fmt: skip
    assert tool_face_radius(wide) > 0.035
    line = family_limit(wide, find_family("press_button"), Reacher(wide, starts=2)) or ""
    assert line.startswith("press_button: tool: its face reaches") and "button's base (3.5 cm)" in line
    assert tool_face_radius(panda) < 0.025  # the closed fingertips fit on a cap
    reacher = Reacher(panda, starts=2)
    assert family_limit(panda, find_family("press_button"), reacher) is None


def test_an_arm_standing_too_close_is_told_what_it_cannot_reach(panda: RobotModel, tmp_path: Path) -> None:
    """Its area's corners are within reach, but not what lies right in front of its base, where it
    has to fold: the scene check names that point, and `robot place` moves it back."""
    text = panda.spec.spec_path.read_text().replace("\nxyz = [0.0, 0.0, 0.0]\n", "\nxyz = [0.36, 0.0, 0.0]\n", 1)
    assert "0.36" in text
    (tmp_path / "robot.toml").write_text(text.replace('name = "panda"', 'name = "close"'))
    close = RobotModel.from_spec(load_spec(tmp_path / "robot.toml"))
    family = find_family("pick_and_lift")
    line = family_limit(close, family, Reacher(close, starts=4)) or ""
    assert line.startswith("pick_and_lift: reach:") and "the nearest at [0.4, 0.0," in line, line
    far_corner = np.array([family.placement.x[1], family.placement.y[0], 0.03])
    assert Reacher(close, starts=4).reach(far_corner) is not None  # the corners alone would pass it
