"""`robot import` on URDFs it has never seen produces specs that pass `robot check`."""

from __future__ import annotations

from pathlib import Path

import pytest

from clapmpc.errors import RobotSpecError
from clapmpc.robot.check import run_checks
from clapmpc.robot.importer import find_arm_chain, plan_import, propose_tcp, write_spec
from clapmpc.robot.model import RobotModel
from clapmpc.robot.spec import load_spec
from clapmpc.robot.urdf import parse_urdf, read_urdf
from tests.robot.toy import toy_urdf

ARMS = {
    "z1": ("z1_description/urdf/z1.urdf", 6, ["jointGripper"]),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", 7, []),
    "so101": ("so_arm_description/urdf/so101.urdf", 5, ["gripper"]),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", 6, []),
}


@pytest.mark.parametrize("name", sorted(ARMS))
def test_import_example_robot_data_arm(name: str, erd_robots: Path, tmp_path: Path) -> None:
    rel, dof, gripper = ARMS[name]
    plan = plan_import(erd_robots / rel, name, samples=300)
    assert len(plan.arm_joints) == dof
    assert plan.gripper_joints == gripper
    spec = load_spec(write_spec(plan, tmp_path))
    assert spec.urdf.package == "example-robot-data"
    failed = [r for r in run_checks(RobotModel.from_spec(spec)) if not r.passed]
    assert not failed


def test_panda_analysis_matches_the_hand_written_spec(erd_robots: Path, panda: RobotModel) -> None:
    doc = read_urdf(erd_robots / "panda_description/urdf/panda.urdf")
    arm, gripper = find_arm_chain(doc)
    assert tuple(arm) == panda.spec.arm.joints
    assert tuple(gripper) == panda.spec.gripper.joints
    assert propose_tcp(doc, doc.joints[arm[-1]].child) == "panda_hand_tcp"


def test_import_with_a_gripper_file(erd_robots: Path, tmp_path: Path) -> None:
    gripper = Path(__file__).parents[2] / "robots" / "ur5" / "gripper.urdf"
    plan = plan_import(erd_robots / "ur_description/urdf/ur5_robot.urdf", "ur5g", gripper=str(gripper), samples=300)
    assert plan.tcp_frame == "gripper_tcp"
    assert plan.gripper_joints == ["gripper_left_joint", "gripper_right_joint"]
    assert plan.attach[0]["parent"] == "tool0"
    path = write_spec(plan, tmp_path)
    assert load_spec(path).attach[0].file == str(gripper.resolve())
    assert all(r.passed for r in run_checks(RobotModel.from_spec(load_spec(path))))


def test_sampling_disables_adjacent_and_never_pairs(tmp_path: Path) -> None:
    urdf = tmp_path / "toy.urdf"
    urdf.write_text(toy_urdf())
    plan = plan_import(urdf, "toy", samples=200)
    pairs = set(plan.disabled_pairs)
    assert ("base", "link1") in pairs and ("link1", "link2") in pairs
    assert plan.tcp_frame == "tool_tcp"
    assert plan.gripper_joints == ["left_finger_joint", "right_finger_joint"]
    assert plan.gripper is not None and plan.gripper["open_width"] == pytest.approx(0.06)


def test_urdf_without_actuated_joints(tmp_path: Path) -> None:
    urdf = tmp_path / "rock.urdf"
    urdf.write_text("<robot name='rock'><link name='a'/></robot>")
    with pytest.raises(RobotSpecError, match="no actuated joint"):
        plan_import(urdf, "rock")


def test_unknown_tcp(tmp_path: Path) -> None:
    urdf = tmp_path / "toy.urdf"
    urdf.write_text(toy_urdf())
    with pytest.raises(RobotSpecError, match="unknown frame 'flange'"):
        plan_import(urdf, "toy", tcp="flange", samples=100)


def test_parse_skips_transmission_joints() -> None:
    text = toy_urdf().replace("</robot>", "<transmission name='t'><joint name='j1'/></transmission></robot>")
    assert len(parse_urdf(text, "mem").joints) == 6
