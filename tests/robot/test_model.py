"""Building robots from specs: both simulators agree, and every bad spec is caught."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from clapmpc.errors import RobotSpecError
from clapmpc.robot.check import check_fk, run_checks
from clapmpc.robot.model import RobotModel
from clapmpc.robot.mujoco_model import GRIPPER_ACTUATOR, TCP_SITE, arm_actuator
from clapmpc.robot.mujoco_robot import MujocoRobot
from clapmpc.robot.spec import load_spec
from tests.robot.toy import SPEC, toy_urdf, write_toy


def build(path: Path) -> RobotModel:
    return RobotModel.from_spec(load_spec(path))


def test_builtin_robots_have_stable_names(robot: RobotModel) -> None:
    m = robot.mjmodel
    assert m.site(TCP_SITE).id >= 0
    assert m.actuator(GRIPPER_ACTUATOR).id >= 0
    for joint in robot.spec.arm.joints:
        assert m.actuator(arm_actuator(joint)).trnid[0] == m.joint(joint).id
    assert np.all(m.body_gravcomp[1:] == 1.0)
    assert m.opt.timestep == pytest.approx(0.002)


def test_fk_agrees_to_1e6(robot: RobotModel) -> None:
    for result in check_fk(robot, samples=50, seed=3):
        assert result.value <= 1e-6, result


def test_every_check_passes_on_builtin_robots(robot: RobotModel) -> None:
    failed = [r for r in run_checks(robot) if not r.passed]
    assert not failed


def test_joint_map_orders_match(robot: RobotModel) -> None:
    rng = np.random.default_rng(1)
    q = robot.random_configuration(rng)
    sim = MujocoRobot(robot)
    sim.data.qpos[robot.arm.mj_qpos] = q
    mujoco.mj_kinematics(sim.model, sim.data)
    np.testing.assert_allclose(sim.tcp_pose(), robot.tcp_pose(q, robot.spec.gripper.open_width), atol=1e-9)


def test_gripper_fingers_are_coupled(robot: RobotModel) -> None:
    sim = MujocoRobot(robot)
    sim.set_state(robot.home, 0.0)
    sim.command_gripper(0.05)
    sim.simulate(1.5)
    q = sim.data.qpos[robot.gripper.mj_qpos]
    np.testing.assert_allclose(q, robot.gripper_joint_values(0.05), atol=1e-3)


def test_toy_robot_passes_checks(tmp_path: Path) -> None:
    robot = build(write_toy(tmp_path))
    assert robot.dof == 3 and robot.gripper is not None
    assert all(r.passed for r in run_checks(robot))


def test_base_pose_moves_both_models(tmp_path: Path) -> None:
    spec = SPEC + "[base]\nxyz = [0.5, -0.2, 0.1]\nrpy = [0.0, 0.0, 1.0]\n"
    moved = build(write_toy(tmp_path, spec=spec))
    ref_dir = tmp_path / "ref"
    ref_dir.mkdir()
    ref = build(write_toy(ref_dir))
    q = np.array([0.3, -0.4, 0.5])
    T_world_base = moved.T_world_base
    np.testing.assert_allclose(moved.tcp_pose(q), T_world_base @ ref.tcp_pose(q), atol=1e-12)
    assert check_fk(moved, samples=20)[0].value < 1e-9


def test_missing_self_collision_pairs_fail_the_check(tmp_path: Path) -> None:
    """A check that can fail: without the disabled pairs, adjacent links overlap at home."""
    spec = SPEC.split("[collision]")[0]
    robot = build(write_toy(tmp_path, spec=spec))
    failed = {r.name for r in run_checks(robot) if not r.passed}
    assert "self_collision_coal" in failed


@pytest.mark.parametrize(
    ("old", "new", "field", "words"),
    [
        (
            'joints = ["j1", "j2", "j3"]',
            'joints = ["j1", "j2", "jx"]',
            "arm.joints[2]",
            "unknown joint 'jx'; available: j1, j2, j3",
        ),
        ('joints = ["j1", "j2", "j3"]', 'joints = ["j2", "j1", "j3"]', "arm.joints[1]", "not a serial chain"),
        (
            'joints = ["j1", "j2", "j3"]\nhome = [0.0, 0.3, 0.3]',
            'joints = ["j1", "j3"]\nhome = [0.0, 0.3]',
            "arm.joints[1]",
            "not in the arm",
        ),
        ('frame = "tool_tcp"', 'frame = "nowhere"', "tcp.frame", "available"),
        ("home = [0.0, 0.3, 0.3]", "home = [0.0, 9.0, 0.3]", "arm.home[1]", "outside the limits"),
        ('["base", "link1"]', '["base", "link9"]', "collision.disabled_pairs[0]", "unknown link 'link9'"),
        ('"right_finger_joint"]', '"tcp_joint"]', "gripper.joints[1]", "expected revolute or prismatic"),
    ],
)
def test_spec_errors_against_urdf(tmp_path: Path, old: str, new: str, field: str, words: str) -> None:
    assert old in SPEC
    path = write_toy(tmp_path, spec=SPEC.replace(old, new))
    with pytest.raises(RobotSpecError) as info:
        build(path)
    assert info.value.field == field
    assert words in str(info.value)
    assert str(path) in str(info.value)


@pytest.mark.parametrize(
    ("urdf", "words"),
    [
        ("<robot name='x'><link name='a'>", "malformed XML"),
        ("<model/>", "expected <robot>"),
        (toy_urdf(lower=1.0, upper=-1.0), "inconsistent limits"),
        (toy_urdf().replace('<child link="link2"/>', '<child link="link1"/>'), "not a tree"),
        (toy_urdf().replace('<parent link="link1"/>', '<parent link="ghost"/>'), "unknown link 'ghost'"),
        (
            toy_urdf(
                extra_links='<link name="m"><collision><geometry><mesh filename="nope.stl"/></geometry>'
                "</collision></link>"
                '<joint name="mj" type="fixed"><parent link="base"/><child link="m"/></joint>'
            ),
            "mesh file not found",
        ),
        (
            toy_urdf().replace('<origin xyz="0 0 0.3" rpy="0 0 0"/>', '<origin xyz="0 zero 0.3" rpy="0 0 0"/>', 1),
            "expected 3 finite numbers",
        ),
    ],
)
def test_bad_urdf(tmp_path: Path, urdf: str, words: str) -> None:
    path = write_toy(tmp_path, urdf=urdf)
    with pytest.raises(RobotSpecError, match=words) as info:
        build(path)
    assert "toy.urdf" in str(info.value) or "robot.toml" in str(info.value)


def test_missing_urdf(tmp_path: Path) -> None:
    path = write_toy(tmp_path)
    (tmp_path / "toy.urdf").unlink()
    with pytest.raises(RobotSpecError, match="URDF file not found"):
        build(path)


def test_missing_package_resource(tmp_path: Path) -> None:
    spec = SPEC.replace('file = "toy.urdf"', 'package = "example-robot-data"\npath = "robots/nope.urdf"')
    with pytest.raises(RobotSpecError, match=r"no file 'robots/nope\.urdf' in package") as info:
        build(write_toy(tmp_path, spec=spec))
    assert info.value.field == "urdf.path"


def test_continuous_arm_joint_is_bounded(tmp_path: Path) -> None:
    urdf = toy_urdf().replace('name="j1" type="revolute"', 'name="j1" type="continuous"')
    robot = build(write_toy(tmp_path, urdf=urdf))
    assert robot.lower[0] == pytest.approx(-2 * np.pi) and robot.upper[0] == pytest.approx(2 * np.pi)
    assert robot.model.nq == robot.mjmodel.nq


def test_base_pose_moves_every_body_frame(tmp_path: Path) -> None:
    """Frames fixed to the universe (the base link) move with the base pose, as in MuJoCo."""
    import pinocchio as pin

    spec = SPEC + "[base]\nxyz = [0.3, -0.2, 0.1]\nrpy = [0.0, 0.0, 0.7]\n"
    robot = build(write_toy(tmp_path, spec=spec))
    q = np.array([0.2, 0.4, -0.3])
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.full_q(q, 0.03))
    sim = MujocoRobot(robot)
    sim.data.qpos[robot.arm.mj_qpos] = q
    sim.data.qpos[robot.gripper.mj_qpos] = robot.gripper_joint_values(0.03)
    mujoco.mj_kinematics(sim.model, sim.data)
    for link in robot.urdf.links:
        fid = robot.model.getFrameId(link)
        np.testing.assert_allclose(data.oMf[fid].translation, sim.data.body(link).xpos, atol=1e-9, err_msg=link)


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("home = [0.0, 0.3, 0.3]", "home = [0.0, nan, 0.3]", "arm.home[1]"),
        ('frame = "tool_tcp"', 'frame = "tool_tcp"\nxyz = [0.0, inf, 0.0]', "tcp.xyz[1]"),
    ],
)
def test_non_finite_numbers_are_rejected(tmp_path: Path, old: str, new: str, field: str) -> None:
    with pytest.raises(RobotSpecError, match="finite") as info:
        load_spec(write_toy(tmp_path, spec=SPEC.replace(old, new)))
    assert info.value.field == field


@pytest.mark.parametrize(
    ("old", "new", "field", "words"),
    [
        (
            'joints = ["j1", "j2", "j3"]\nhome = [0.0, 0.3, 0.3]',
            'joints = ["j1", "j2"]\nhome = [0.0, 0.3]',
            "tcp.frame",
            "movable joints ['j3']",
        ),
        (
            'joints = ["left_finger_joint", "right_finger_joint"]',
            'joints = ["j3", "right_finger_joint"]',
            "gripper.joints[0]",
            "also an arm joint",
        ),
        ('frame = "tool_tcp"', 'frame = "base"', "tcp.frame", "does not follow the last arm joint"),
    ],
)
def test_tcp_and_gripper_must_follow_the_wrist(tmp_path: Path, old: str, new: str, field: str, words: str) -> None:
    with pytest.raises(RobotSpecError, match=words.replace("[", r"\[").replace("]", r"\]")) as info:
        build(write_toy(tmp_path, spec=SPEC.replace(old, new)))
    assert info.value.field == field


def test_urdf_limit_needs_effort_and_velocity(tmp_path: Path) -> None:
    urdf = toy_urdf().replace('velocity="2.0" effort="50"', 'velocity="2.0"', 1)
    with pytest.raises(RobotSpecError, match="needs 'effort' and 'velocity'"):
        build(write_toy(tmp_path, urdf=urdf))


@pytest.mark.parametrize(
    ("old", "new", "field", "words"),
    [
        (
            'joints = ["left_finger_joint", "right_finger_joint"]\nwidth_per_joint = 2.0\nopen_width = 0.06\n'
            "closed_width = 0.0",
            "",
            "arm.joints",
            "neither arm nor gripper joints",
        ),
        (
            "open_width = 0.06\nclosed_width = 0.0",
            "open_width = 0.0\nclosed_width = 0.06",
            "gripper.open_width",
            "open_width > closed_width",
        ),
        ("open_width = 0.06", "open_width = 0.5", "gripper.open_width", "outside its range"),
        (
            "home = [0.0, 0.3, 0.3]",
            "home = [0.0, 0.3, 0.3]\nvelocity_limits = [1.0, 5.0, 1.0]",
            "arm.velocity_limits[1]",
            "exceeds the URDF's velocity limit",
        ),
    ],
)
def test_spec_meaning_against_urdf(tmp_path: Path, old: str, new: str, field: str, words: str) -> None:
    assert old in SPEC
    spec = SPEC.replace(old, new).replace("[gripper]\n\n", "")
    with pytest.raises(RobotSpecError, match=words) as info:
        build(write_toy(tmp_path, spec=spec))
    assert info.value.field == field and str(tmp_path / "robot.toml") in str(info.value)


def test_files_outside_the_spec_folder_are_refused(tmp_path: Path) -> None:
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "arm.urdf").write_text(toy_urdf())
    folder = tmp_path / "robot"
    folder.mkdir()
    path = write_toy(folder)
    (folder / "link.urdf").symlink_to(outside / "arm.urdf")  # a link out of the folder
    path.write_text(SPEC.replace('file = "toy.urdf"', 'file = "link.urdf"'))
    with pytest.raises(RobotSpecError, match="outside the spec's folder") as info:
        build(path)
    assert info.value.field == "urdf.file"
    mesh = outside / "m.stl"
    mesh.write_bytes(b"")
    urdf = toy_urdf(
        extra_links=f'<link name="m"><collision><geometry><mesh filename="{mesh}"/></geometry></collision></link>'
        '<joint name="mj" type="fixed"><parent link="base"/><child link="m"/></joint>'
    )
    with pytest.raises(RobotSpecError, match="lies outside") as info:
        build(write_toy(folder, urdf=urdf))
    assert info.value.file == str(path.resolve()) and info.value.field == "urdf.file"


def test_urdf_errors_name_the_spec_and_its_field(tmp_path: Path) -> None:
    path = write_toy(tmp_path, urdf="<robot name='x'><link name='a'>")
    with pytest.raises(RobotSpecError, match="malformed XML") as info:
        build(path)
    assert info.value.file == str(path.resolve()) and info.value.field == "urdf.file"
    assert "toy.urdf" in str(info.value)
