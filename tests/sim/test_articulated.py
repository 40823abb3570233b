"""Articulated objects: the hinged door, joint predicates, L3 cabinets, postures and the door oracle."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from clapmpc.errors import TaskSpecError
from clapmpc.eval.episode import Recording
from clapmpc.geometry.se3 import TCP_DOWN
from clapmpc.robot.model import RobotModel
from clapmpc.robot.reach import SELF_CLEARANCE, self_clearance
from clapmpc.sim.env import TaskEnv
from clapmpc.sim.grasp_clearance import rect_gap
from clapmpc.sim.ik import PostureFinder
from clapmpc.sim.oracle import OraclePlanner
from clapmpc.sim.task import footprint_gap, instantiate
from clapmpc.sim.task_spec import find_family, load_family
from tests.helpers import assert_bad_task_files, oracle_episode

TASKS = Path(__file__).parents[2] / "tasks"


def _set_joint(env: TaskEnv, joint: str, value: float) -> None:
    env.sim.data.qpos[env.model.jnt_qposadr[env.model.joint(joint).id]] = value
    mujoco.mj_forward(env.model, env.sim.data)


@pytest.mark.parametrize("variation", range(4))
def test_door_builds_with_a_hinge_and_a_handle(panda: RobotModel, variation: int) -> None:
    env = TaskEnv(find_family("open_door"), panda, variation, 0)
    m = env.model
    j = m.joint("cabinet/cabinet/door")
    assert j.type[0] == mujoco.mjtJoint.mjJNT_HINGE and abs(j.axis[2]) == pytest.approx(1.0)
    lo, hi = m.jnt_range[j.id]
    assert lo == 0.0 and hi > 1.5
    assert m.jnt_limited[j.id] and m.dof_damping[m.jnt_dofadr[j.id]] > 0 and m.dof_frictionloss[m.jnt_dofadr[j.id]] > 0
    assert env.task.instruction.endswith(("cabinet door", "cabinet door open"))
    assert env.task.step_texts == ("pull the door handle",)
    # the door is a cabinet part: the planner names it, the segmentation finds it, the fine stage tracks it
    assert env.entity_key("cabinet") == "cabinet/cabinet"
    door_geoms = {m.geom(f"cabinet/cabinet/door/{g}").id for g in ("panel", "handle", "handle_post0")}
    assert door_geoms <= set(env.segments()["cabinet/cabinet"])
    assert {"cabinet/cabinet/door/panel", "cabinet/cabinet/door/handle"} <= set(env.moving_obstacles())
    # opening swings the free edge (and the handle) towards the robot
    handle = env.obstacle_pose("cabinet/cabinet/door/handle")[:3, 3].copy()
    _set_joint(env, "cabinet/cabinet/door", 1.0)
    assert env.obstacle_pose("cabinet/cabinet/door/handle")[0, 3] < handle[0] - 0.1


def test_door_swings_clear_of_its_cabinet(panda: RobotModel) -> None:
    env = TaskEnv(find_family("open_door"), panda, 0, 0)
    for angle in np.linspace(0.0, 1.7, 8):
        _set_joint(env, "cabinet/cabinet/door", angle)
        panel = env.model.geom("cabinet/cabinet/door/panel").id
        for i in range(env.sim.data.ncon):
            c = env.sim.data.contact[i]
            assert panel not in (c.geom1, c.geom2) or c.dist > -1e-4, f"door in the shell at {angle:.2f} rad"


def test_joint_open_on_constructed_states(panda: RobotModel) -> None:
    env = TaskEnv(find_family("open_door"), panda, 1, 0)
    assert env.articulation("cabinet") == "cabinet/cabinet/door"
    assert not env.success() and env.joint_fraction("cabinet/cabinet/door") == 0.0
    hi = env.model.jnt_range[env.model.joint("cabinet/cabinet/door").id][1]
    _set_joint(env, "cabinet/cabinet/door", 0.45 * hi)
    assert not env.success()
    _set_joint(env, "cabinet/cabinet/door", 0.55 * hi)
    assert env.success() and env.joint_fraction("cabinet/cabinet/door") == pytest.approx(0.55)
    drawers = TaskEnv(find_family("open_drawer"), panda, 3, 0)  # three drawers: the plan works drawer 0
    assert drawers.articulation("cabinet") == "cabinet/cabinet/drawer0"
    _set_joint(drawers, "cabinet/cabinet/drawer1", 0.18)  # another drawer does not count
    assert not drawers.success()
    _set_joint(drawers, "cabinet/cabinet/drawer0", 0.7 * 0.18)
    assert drawers.success()


def test_door_spec_errors(tmp_path: Path) -> None:
    good = (TASKS / "open_door.toml").read_text()
    door = 'door = { hinge = "left", bottom = 0.08, height = 0.32 }\n'
    cases = {
        good.replace(door, "drawers = [{ height = 0.2 }]\n" + door, 1): "either 'drawers'",
        good.replace('hinge = "left", bottom = 0.08', 'hinge = "up", bottom = 0.08', 1): "Input should be",
        good.replace("jitter = [0.04, 0.05]", "jitter = [0.04, -0.05]"): "'jitter' must be",
        good.replace('success = "joint_open(cabinet, 0.5)"', 'success = "joint_open(handle, 0.5)"'): "unknown entity",
    }
    assert_bad_task_files(tmp_path, cases)
    # a handle that does not fit on its door, in a variation: named when the file is read
    path = tmp_path / "handle.toml"
    path.write_text(good.replace("handle_length = 0.18", "handle_length = 0.5"))
    with pytest.raises(TaskSpecError, match="does not fit on the door") as info:
        load_family(path)
    assert info.value.field == "variations[2].overrides.cabinet.door"
    # a door step on a cabinet with drawers
    drawer = (TASKS / "open_drawer.toml").read_text().replace('primitive = "pull_drawer"', 'primitive = "pull_door"')
    path = tmp_path / "door_on_drawers.toml"
    path.write_text(drawer)
    with pytest.raises(TaskSpecError, match="needs a cabinet with a door") as info:
        load_family(path)
    assert "plan[0].primitive" in str(info.value)


def test_l3_cabinets_are_unseen(panda: RobotModel) -> None:
    """L3 drawers differ from L1's in number, heights or handles; doors exist only at L3."""
    for name in ("open_drawer", "close_drawer"):
        family = find_family(name)
        seen = {instantiate(family, panda, v, 0).scene.cabinets["cabinet"].drawers for v in family.variations_of("L1")}
        for v in family.variations_at("L3"):
            assert instantiate(family, panda, v, 0).scene.cabinets["cabinet"].drawers not in seen
    doors = find_family("open_door")
    assert doors.levels() == ["L3"]
    specs = {instantiate(doors, panda, v, 0).scene.cabinets["cabinet"].door for v in doors.variations_of("L3")}
    assert len(specs) == 4 and {d.hinge for d in specs if d is not None} == {"left", "right"}


def test_cabinet_position_varies_per_seed_only_by_its_jitter(panda: RobotModel) -> None:
    family = find_family("open_door")
    spots = [instantiate(family, panda, 0, seed).scene.cabinets["cabinet"].position for seed in range(6)]
    assert len(set(spots)) == 6
    assert all(abs(x - 0.85) <= 0.04 and abs(y - 0.05) <= 0.05 for x, y in spots)
    assert instantiate(family, panda, 0, 3).scene.cabinets == instantiate(family, panda, 0, 3).scene.cabinets


def test_footprints_keep_the_fingers_room(panda: RobotModel) -> None:
    assert footprint_gap((0.0, 0.0), (0.1, 0.1, 0.0), (0.3, 0.0), (0.0, 0.0, 0.02)) == pytest.approx(0.18)
    assert footprint_gap((0.0, 0.0), (0.1, 0.1, 0.0), (0.2, 0.2), (0.0, 0.0, 0.0)) == pytest.approx(np.hypot(0.1, 0.1))
    assert footprint_gap((0.0, 0.0), (0.1, 0.1, 0.0), (0.05, 0.0), (0.0, 0.0, 0.0)) < 0.0
    family = find_family("two_in_bin")
    for seed in range(10):
        task = instantiate(family, panda, 0, seed)
        b = task.scene.containers["bin"]
        for o in task.scene.objects.values():
            r = np.hypot(o.size[0], o.size[1]) / 2
            gap = footprint_gap(b.position, (b.size[0] / 2, b.size[1] / 2, 0.0), o.position, (0.0, 0.0, r))
            assert gap >= family.placement.clearance - 1e-9


def test_rectangle_gap() -> None:
    a = (np.zeros(2), 0.0, (0.1, 0.05))
    assert rect_gap(a, (np.array([0.3, 0.0]), 0.0, (0.1, 0.05))) == pytest.approx(0.1)
    assert rect_gap(a, (np.array([0.3, 0.3]), 0.0, (0.1, 0.05))) == pytest.approx(np.hypot(0.1, 0.2))
    assert rect_gap(a, (np.array([0.12, 0.0]), np.pi / 4, (0.05, 0.05))) < 0.0


def test_posture_finder_reaches_and_touches_nothing(robot: RobotModel) -> None:
    env = TaskEnv(find_family("open_door"), robot, 0, 0)
    finder = PostureFinder(robot, env.model)
    T = np.eye(4)
    T[:3, :3] = TCP_DOWN
    T[:3, 3] = [0.45, -0.1, 0.2]
    way = finder.solve(T, robot.home, env.sim.data.qpos.copy())
    assert way is not None
    q = way[-1]
    p = robot.tcp_pose(q)
    assert np.linalg.norm(p[:3, 3] - T[:3, 3]) < 1e-3 and abs(p[:3, 2] @ T[:3, 2] - 1.0) < 1e-4
    assert np.all(q >= robot.lower) and np.all(q <= robot.upper) and not finder._touches(q, env.sim.data.qpos)
    far = T.copy()
    far[:3, 3] = [3.0, 0.0, 0.2]
    assert finder.solve(far, robot.home, env.sim.data.qpos.copy()) is None


def test_a_posture_closer_to_itself_than_the_fine_stage_allows_is_refused(panda: RobotModel) -> None:
    """The fine stage's self-collision rows hold the links 5 mm apart: a joint move to a posture
    nearer than that would stall short of it, so the finder refuses it though nothing touches."""
    env = TaskEnv(find_family("open_door"), panda, 0, 0)
    finder = PostureFinder(panda, env.model)
    data, gdata = panda.model.createData(), pin.GeometryData(panda.collision_model)
    rng = np.random.default_rng(3)
    close = None
    qpos = env.sim.data.qpos.copy()
    for _ in range(20_000):
        q = panda.random_configuration(rng)
        near = 0.0 < self_clearance(panda, data, gdata, panda.full_q(q)) < 0.8 * SELF_CLEARANCE
        if near and not finder._touches(q, qpos):
            close = q
            break
    assert close is not None and not finder._touches(close, qpos)  # in contact with nothing
    assert finder._cramped(close) and not finder._cramped(panda.home)


def test_door_oracle_moves_to_a_posture_then_pulls_in_chords(panda: RobotModel) -> None:
    env = TaskEnv(find_family("open_door"), panda, 0, 0)
    planner = OraclePlanner(env)
    planner.reset(env.task.instruction)
    first = planner.plan(env.observe())
    assert first is not None and first.q_target is not None and first.step_text == "pull the door handle"
    assert first.metadata["referred"] == "cabinet/cabinet"
    again = planner.replan(env.observe())  # a failed step is planned afresh, not continued
    assert again is not None and again.q_target is not None and planner.memory == []


@pytest.mark.parametrize("variation", [0, 1])
def test_oracle_opens_the_door(robot: RobotModel, variation: int) -> None:
    result = oracle_episode(find_family("open_door"), robot, variation, 2)
    assert result.success, result.to_json()
    reached = [s for s in result.steps if s["text"] == "pull the door handle" and s["status"] == "reached"]
    assert len(reached) >= 4  # postures and chords: the door swings on an arc, the hand in straight lines


def test_drawer_place_is_preceded_by_a_carry_and_the_retract_backs_away(ur5: RobotModel) -> None:
    result = oracle_episode(find_family("drawer_and_put"), ur5, 2, 0, recording=Recording(keyframes=True))
    frames = result.keyframes
    assert result.success, result.to_json()
    kinds = [(kf.intent.primitive.value, kf.intent.step_text, kf.intent.metadata) for kf in frames]
    place = next(i for i, k in enumerate(kinds) if k[0] == "place")
    assert kinds[place - 1][0] == "reach" and kinds[place - 1][2].get("carry")  # straight up first
    assert kinds[place - 1][1] == kinds[place][1] == "put it in the drawer"
    retracts = [kf.intent for kf in frames if kf.intent.metadata.get("retract")]
    # straight home in joint space would sweep the hand through the handle: it backs away first
    assert len(retracts) == 2 and retracts[0].q_target is None and retracts[1].q_target is not None
    assert frames[0].intent.q_target is not None  # the drawer's handle: a posture first
