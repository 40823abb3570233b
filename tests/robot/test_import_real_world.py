"""URDFs as people have them: COLLADA meshes, name clashes, package:// outside installed packages,
fixed jaws, a TCP to place; a failed import leaves nothing behind."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from clapmpc.errors import RobotSpecError
from clapmpc.robot.import_spec import write_spec
from clapmpc.robot.importer import plan_import
from clapmpc.robot.model import RobotModel
from clapmpc.robot.spec import load_spec
from clapmpc.robot.urdf import package_paths
from tests.robot.toy import toy_urdf

trimesh = pytest.importorskip("trimesh")


def _box_dae(path: Path, size: tuple[float, float, float]) -> None:
    path.write_bytes(trimesh.exchange.dae.export_collada(trimesh.creation.box(extents=size)))


def _with_mesh(uri: str) -> str:
    """The toy arm with link1's collision box replaced by a mesh (0.04 × 0.04 × 0.3 m, centred)."""
    return toy_urdf().replace(
        '<collision><origin xyz="0 0 0.15"/><geometry><box size="0.04 0.04 0.3"/></geometry></collision>',
        f'<collision><origin xyz="0 0 0.15"/><geometry><mesh filename="{uri}"/></geometry></collision>',
        1,
    )


def _nothing_left(out: Path) -> bool:
    return not out.exists() or not any(out.iterdir())


def test_collada_meshes_are_converted_for_both_models(tmp_path: Path) -> None:
    src = tmp_path / "src"
    (src / "meshes").mkdir(parents=True)
    _box_dae(src / "meshes" / "link1.dae", (0.04, 0.04, 0.3))
    (src / "arm.urdf").write_text(_with_mesh("meshes/link1.dae"))
    path = write_spec(plan_import(src / "arm.urdf", "daearm", samples=100), tmp_path / "robots")
    converted = list((path.parent / "meshes").rglob("*.stl"))
    assert len(converted) == 1 and "link1_" in converted[0].name
    assert ".dae" not in (path.parent / "arm.urdf").read_text()
    robot = RobotModel.from_spec(load_spec(path))
    shapes = [o for o in robot.collision_model.geometryObjects if o.name.startswith("link1")]
    shapes[0].geometry.computeLocalAABB()
    extent = np.asarray(shapes[0].geometry.aabb_local.max_) - np.asarray(shapes[0].geometry.aabb_local.min_)
    assert extent == pytest.approx([0.04, 0.04, 0.3], abs=1e-4)  # the COLLADA file's unit kept


def test_an_unreadable_mesh_leaves_nothing_behind(tmp_path: Path) -> None:
    src = tmp_path / "src"
    (src / "meshes").mkdir(parents=True)
    (src / "meshes" / "link1.dae").write_text("<COLLADA>not a mesh</COLLADA>")
    (src / "arm.urdf").write_text(_with_mesh("meshes/link1.dae"))
    out = tmp_path / "robots"
    with pytest.raises(RobotSpecError, match=r"link1\.dae"):
        write_spec(plan_import(src / "arm.urdf", "broken", samples=100), out)
    assert _nothing_left(out)


def test_a_failed_import_keeps_the_earlier_robot(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    (src / "arm.urdf").write_text(toy_urdf())
    out = tmp_path / "robots"
    first = write_spec(plan_import(src / "arm.urdf", "arm", samples=100), out)
    before = first.read_text()
    (src / "meshes").mkdir()
    (src / "meshes" / "link1.dae").write_text("garbage")
    (src / "arm.urdf").write_text(_with_mesh("meshes/link1.dae"))
    with pytest.raises(RobotSpecError):
        write_spec(plan_import(src / "arm.urdf", "arm", samples=100), out)
    assert first.read_text() == before
    assert sorted(p.name for p in out.iterdir()) == ["arm"]


def test_a_link_and_a_joint_may_share_a_name(tmp_path: Path) -> None:
    text = toy_urdf().replace('name="link3"', 'name="j3"').replace('link="link3"', 'link="j3"')
    (tmp_path / "clash.urdf").write_text(text)
    plan = plan_import(tmp_path / "clash.urdf", "clash", tcp="j3", samples=100)
    robot = RobotModel.from_spec(load_spec(write_spec(plan, tmp_path / "robots")))
    assert robot.tcp_pose(robot.home)[2, 3] > 0.3  # the TCP is on the link j3, not on the joint frame j3


def test_package_uris_resolve_through_package_paths_and_are_copied(tmp_path: Path) -> None:
    ws = tmp_path / "ws"
    (ws / "my_arm" / "meshes").mkdir(parents=True)
    trimesh.creation.box(extents=(0.04, 0.04, 0.3)).export(ws / "my_arm" / "meshes" / "link1.stl")
    (tmp_path / "arm.urdf").write_text(_with_mesh("package://my_arm/meshes/link1.stl"))
    with pytest.raises(RobotSpecError, match="--package-path"):
        plan_import(tmp_path / "arm.urdf", "pkgarm", samples=100)
    with package_paths([ws]):
        path = write_spec(plan_import(tmp_path / "arm.urdf", "pkgarm", samples=100), tmp_path / "robots")
    assert "package://" not in (path.parent / "arm.urdf").read_text()
    RobotModel.from_spec(load_spec(path))  # later commands need no package path


def test_tcp_offset_by_hand(tmp_path: Path) -> None:
    (tmp_path / "arm.urdf").write_text(toy_urdf())
    plan = plan_import(tmp_path / "arm.urdf", "off", tcp="link3", tcp_offset=(0.0, 0.0, 0.12), samples=100)
    spec = load_spec(write_spec(plan, tmp_path / "robots"))
    assert spec.tcp.frame == "link3" and spec.tcp.xyz == (0.0, 0.0, 0.12)
    with pytest.raises(RobotSpecError, match="--tcp-offset"):
        plan_import(tmp_path / "arm.urdf", "off", tcp_offset=(0.0, 0.1), samples=100)


def test_the_tcp_is_proposed_between_the_fingertips(tmp_path: Path) -> None:
    (tmp_path / "arm.urdf").write_text(toy_urdf())  # fingers 0.10–0.14 m along link3; tool_tcp at 0.15
    plan = plan_import(tmp_path / "arm.urdf", "tips", samples=100)
    robot = RobotModel.from_spec(load_spec(write_spec(plan, tmp_path / "robots")))
    q = np.zeros(3)
    data = robot.model.createData()
    import pinocchio as pin

    pin.framesForwardKinematics(robot.model, data, robot.full_q(q, 0.0))
    T_link3 = data.oMf[robot.model.getFrameId("link3", pin.FrameType.BODY)].homogeneous
    local = np.linalg.inv(T_link3) @ robot.tcp_pose(q, 0.0)
    assert local[:3, 3] == pytest.approx([0.0, 0.0, 0.13], abs=2e-3)  # 1 cm inside the tips
    assert local[:3, 2] == pytest.approx([0.0, 0.0, 1.0], abs=1e-6)  # approach: along the fingers
    assert abs(local[:3, 1] @ [0.0, 1.0, 0.0]) == pytest.approx(1.0)  # closing: the fingers' slide axis


def _one_jaw_urdf() -> str:
    """The toy arm whose fingers are a fixed jaw and one jaw swinging open about x by up to 1.2 rad."""
    from tests.robot.toy import JOINT, LINK

    text = toy_urdf().split('  <link name="left_finger">')[0]
    for name in ("stator_jaw", "mover_jaw"):
        text += LINK.format(name=name, length=0.04, half=0.02).replace("0.04 0.04 0.04", "0.01 0.01 0.04")
    text += '  <joint name="stator_joint" type="fixed"><parent link="link3"/><child link="stator_jaw"/>'
    text += '<origin xyz="0 -0.01 0.1"/></joint>\n'
    text += JOINT.format(name="jaw_joint", type="revolute", parent="link3", child="mover_jaw", xyz="0 0.01 0.1",
                         axis="1 0 0", lower=0.0, upper=1.2, extra="")  # fmt: skip
    return text + "</robot>\n"


def test_a_swinging_jaw_s_tcp_is_where_it_closes_on_the_fixed_one(tmp_path: Path) -> None:
    (tmp_path / "jaw.urdf").write_text(_one_jaw_urdf())
    plan = plan_import(tmp_path / "jaw.urdf", "jaw", samples=100)
    assert plan.gripper_joints == ["jaw_joint"] and plan.gripper is not None and plan.gripper["open_width"] == 1.2
    robot = RobotModel.from_spec(load_spec(write_spec(plan, tmp_path / "robots")))
    import pinocchio as pin

    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.full_q(np.zeros(3), 0.0))
    T_link3 = data.oMf[robot.model.getFrameId("link3", pin.FrameType.BODY)].homogeneous
    local = np.linalg.inv(T_link3) @ robot.tcp_pose(np.zeros(3), 0.0)
    assert local[:3, 3] == pytest.approx([0.0, 0.0, 0.13], abs=2e-3)  # between the closed jaws, 1 cm inside
    assert local[:3, 2] == pytest.approx([0.0, 0.0, 1.0], abs=1e-6)


def test_a_gripper_of_fixed_links_is_a_fixed_jaw_tool(tmp_path: Path) -> None:
    text = (
        toy_urdf().replace('type="prismatic"', 'type="fixed"').replace('\n    <mimic joint="left_finger_joint"/>', "")
    )
    (tmp_path / "jaws.urdf").write_text(text)
    plan = plan_import(tmp_path / "jaws.urdf", "jaws", samples=100)
    assert plan.tool == "fixed_jaw" and plan.gripper is None
    spec = load_spec(write_spec(plan, tmp_path / "robots"))
    assert spec.tool_kind == "fixed_jaw"
    robot = RobotModel.from_spec(spec)
    import pinocchio as pin

    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.full_q(np.zeros(3)))
    T_link3 = data.oMf[robot.model.getFrameId("link3", pin.FrameType.BODY)].homogeneous
    local = np.linalg.inv(T_link3) @ robot.tcp_pose(np.zeros(3))
    assert local[2, 3] == pytest.approx(0.14, abs=2e-3)  # at the jaw tips, where it presses


def test_an_attached_gripper_replaces_the_arms_own_jaws(tmp_path: Path) -> None:
    text = (
        toy_urdf().replace('type="prismatic"', 'type="fixed"').replace('\n    <mimic joint="left_finger_joint"/>', "")
    )
    (tmp_path / "jaws.urdf").write_text(text)
    gripper = Path(__file__).resolve().parents[2] / "robots" / "ur5" / "gripper.urdf"
    plan = plan_import(tmp_path / "jaws.urdf", "swap", gripper=str(gripper), samples=100)
    assert plan.removed == ["left_finger", "right_finger"] and plan.tool == "gripper"
    assert not any("finger" in link for pair in plan.disabled_pairs for link in pair if not link.startswith("gripper"))
    spec = load_spec(write_spec(plan, tmp_path / "robots"))
    assert spec.urdf.remove == ("left_finger", "right_finger")
    robot = RobotModel.from_spec(spec)
    links = {robot.model.frames[o.parentFrame].name for o in robot.collision_model.geometryObjects}
    assert "left_finger" not in links and "gripper_left_finger" in links
    assert robot.gripper is not None
    # mounted where the jaws were (their joints' middle on link3), the new TCP pointing along them
    (att,) = spec.attach
    assert att.parent == "link3" and att.xyz == pytest.approx((0.0, 0.0, 0.1))
    import pinocchio as pin

    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.full_q(np.zeros(3), 0.0))
    T_link3 = data.oMf[robot.model.getFrameId("link3", pin.FrameType.BODY)].homogeneous
    local = np.linalg.inv(T_link3) @ robot.tcp_pose(np.zeros(3), 0.0)
    assert local[:3, 2] == pytest.approx([0.0, 0.0, 1.0], abs=1e-6) and local[2, 3] > 0.1
    assert abs(local[:3, 1] @ [0.0, 1.0, 0.0]) == pytest.approx(1.0)  # closing across the old jaws


@pytest.mark.parametrize(
    ("remove", "message"),
    [('["nowhere"]', "urdf.remove\\[0\\].*unknown link 'nowhere'"), ('["link2"]', "urdf.remove\\[0\\].*cut the arm")],
)
def test_a_removed_link_must_exist_and_spare_the_arm(tmp_path: Path, remove: str, message: str) -> None:
    (tmp_path / "arm.urdf").write_text(toy_urdf())
    plan = plan_import(tmp_path / "arm.urdf", "cut", samples=100)
    spec_file = write_spec(plan, tmp_path / "robots")
    spec_file.write_text(spec_file.read_text().replace('file = "arm.urdf"', f'file = "arm.urdf"\nremove = {remove}'))
    with pytest.raises(RobotSpecError, match=message):
        RobotModel.from_spec(load_spec(spec_file))


def test_the_command_reports_a_bad_import_on_one_line(tmp_path: Path) -> None:
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "link1.dae").write_text("garbage")
    (tmp_path / "arm.urdf").write_text(_with_mesh("meshes/link1.dae"))
    out = tmp_path / "robots"
    cmd = [sys.executable, "-m", "clapmpc.cli", "robot", "import", str(tmp_path / "arm.urdf"), "--name", "bad",
           "--out", str(out), "--samples", "100"]  # fmt: skip
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert run.returncode == 2
    assert "Traceback" not in run.stderr and len(run.stderr.strip().splitlines()) == 1
    assert _nothing_left(out)


def test_home_is_a_ready_pose_over_the_task_area(erd_robots: Path, tmp_path: Path) -> None:
    from clapmpc.robot.import_spec import is_ready
    from clapmpc.robot.reach import Reacher, TaskArea

    gripper = Path(__file__).parents[2] / "robots" / "ur5" / "gripper.urdf"
    plan = plan_import(erd_robots / "xarm_description/urdf/xarm7.urdf", "x7", gripper=str(gripper), samples=100)
    area = TaskArea()
    robot = RobotModel.from_spec(load_spec(write_spec(plan, tmp_path, area=area)))
    assert any("home: chosen by IK" in n for n in plan.notes)  # the URDF's zero is no ready pose with this hand
    assert is_ready(robot, robot.home, area, Reacher(robot))
    T = robot.tcp_pose(robot.home)
    assert T[2, 2] < -0.9 and 0.1 <= T[2, 3] <= 0.45  # pointing down, above the table
