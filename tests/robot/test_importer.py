"""`robot import` on URDFs it has never seen produces specs that pass `robot check`."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from clapmpc.errors import RobotSpecError
from clapmpc.robot.check import run_checks
from clapmpc.robot.import_files import needs_copy
from clapmpc.robot.import_spec import write_spec
from clapmpc.robot.importer import find_arm_chain, plan_import, propose_tcp
from clapmpc.robot.model import RobotModel
from clapmpc.robot.spec import load_spec
from clapmpc.robot.urdf import parse_urdf, read_urdf
from tests.robot.toy import toy_urdf

# a binary STL tetrahedron [m]: a small mesh for a URDF to name
_CORNERS = ((0, 0, 0), (0.04, 0, 0), (0, 0.04, 0), (0, 0, 0.1))
_FACES = ((0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3))
BOX_STL = (
    bytes(80)
    + struct.pack("<I", len(_FACES))
    + b"".join(struct.pack("<12fH", 0, 0, 0, *(c for i in f for c in _CORNERS[i]), 0) for f in _FACES)
)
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
    converted = needs_copy(erd_robots / rel)  # a mesh MuJoCo cannot read (the UR's COLLADA visuals)
    assert (spec.urdf.package == "example-robot-data") != converted
    if converted:
        assert spec.urdf.file is not None and list((tmp_path / name / "meshes").rglob("*.stl"))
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
    assert load_spec(path).attach[0].file == "gripper.urdf"  # copied beside the spec: it names no outside path
    assert (path.parent / "gripper.urdf").is_file()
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


def test_urdf_outside_a_package_is_copied_with_its_meshes(tmp_path: Path) -> None:
    source = tmp_path / "src"
    (source / "meshes").mkdir(parents=True)
    (source / "meshes" / "base.stl").write_bytes(BOX_STL)
    text = toy_urdf().replace('<geometry><box size="0.04 0.04 0.1"/></geometry>',
                              '<geometry><mesh filename="meshes/base.stl"/></geometry>', 1)  # fmt: skip
    (source / "toy.urdf").write_text(text)
    path = write_spec(plan_import(source / "toy.urdf", "toy", samples=100), tmp_path / "robots")
    spec = load_spec(path)
    assert spec.urdf.file == "toy.urdf"
    assert (path.parent / "meshes" / "toy" / "base.stl").is_file()
    assert "meshes/toy/base.stl" in (path.parent / "toy.urdf").read_text()
    RobotModel.from_spec(spec)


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
