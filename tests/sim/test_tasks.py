"""Task families: specs parse, scenes build, predicates judge, the oracle solves them."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from clapmpc.errors import TaskSpecError, UnknownNameError, UsageError
from clapmpc.robot.model import RobotModel
from clapmpc.sim.env import TaskEnv
from clapmpc.sim.task import instantiate
from clapmpc.sim.task_spec import available_families, find_family, load_family
from tests.helpers import assert_bad_task_files, oracle_episode

FAMILIES = sorted(available_families())


TABLETOP = ["pick_and_lift", "put_on", "put_in_bin", "stack_blocks", "press_button", "stack_three", "two_in_bin"]


def test_suite_has_the_families() -> None:
    assert set(TABLETOP) | {"open_drawer", "close_drawer", "drawer_and_put", "open_door"} <= set(FAMILIES)
    levels = {lvl for name in FAMILIES for lvl in find_family(name).levels()}
    assert levels == {"L1", "L2", "L3", "L4"}


@pytest.mark.parametrize("name", FAMILIES)
def test_every_spec_parses_with_levels(name: str) -> None:
    family = find_family(name)
    assert family.levels() and set(family.levels()) <= {"L1", "L2", "L3", "L4"}
    assert all("{" not in t or "}" in t for t in family.instructions)


@pytest.mark.parametrize("name", FAMILIES)
def test_every_family_builds_resets_and_steps(name: str, robot: RobotModel) -> None:
    env = TaskEnv(find_family(name), robot, 0, 0)
    assert "{" not in env.task.instruction and all("{" not in t for t in env.task.step_texts)
    q0 = env.sim.q_arm
    for _ in range(50):
        env.step(robot.home, None, None)
    np.testing.assert_allclose(env.sim.q_arm, q0, atol=1e-3)
    assert not env.success()  # nothing has been done yet


def test_reset_is_deterministic_per_seed(panda: RobotModel) -> None:
    family = find_family("put_on")
    a = instantiate(family, panda, 1, 7)
    b = instantiate(family, panda, 1, 7)
    c = instantiate(family, panda, 1, 8)
    assert a.scene.objects == b.scene.objects and a.instruction == b.instruction
    assert a.scene.objects != c.scene.objects


def test_placements_keep_their_distance(panda: RobotModel) -> None:
    family = find_family("put_in_bin")
    for seed in range(10):
        task = instantiate(family, panda, 0, seed)
        spots = [o.position for o in task.scene.objects.values()] + [c.position for c in task.scene.containers.values()]
        for i in range(len(spots)):
            for j in range(i + 1, len(spots)):
                assert np.hypot(spots[i][0] - spots[j][0], spots[i][1] - spots[j][1]) >= 0.16 - 1e-9


def _teleport(env: TaskEnv, name: str, xyz: tuple[float, float, float]) -> None:
    adr = env.model.jnt_qposadr[env.model.joint(f"obj/{name}").id]
    env.sim.data.qpos[adr : adr + 3] = xyz
    env.sim.data.qpos[adr + 3 : adr + 7] = [1, 0, 0, 0]
    env.sim.data.qvel[:] = 0
    mujoco.mj_forward(env.model, env.sim.data)


def test_predicates_on_constructed_states(panda: RobotModel) -> None:
    env = TaskEnv(find_family("put_on"), panda, 0, 0)
    base = env.object_pose("base")[:3, 3]
    top = base[2] + env.task.scene.objects["base"].height / 2
    _teleport(env, "item", (base[0], base[1], top + 0.02))
    assert env.success()
    _teleport(env, "item", (base[0] + 0.2, base[1], 0.02))
    assert not env.success()
    lift = TaskEnv(find_family("pick_and_lift"), panda, 0, 0)
    p = lift.object_pose("target")[:3, 3]
    _teleport(lift, "target", (p[0], p[1], p[2] + 0.1))
    assert lift.success()
    bin_env = TaskEnv(find_family("put_in_bin"), panda, 0, 0)
    c = bin_env.task.scene.containers["bin"].position
    _teleport(bin_env, "item", (c[0], c[1], 0.03))
    assert bin_env.success()
    _teleport(bin_env, "item", (c[0] + 0.12, c[1], 0.02))
    assert not bin_env.success()


def test_pressed_latches_when_the_cap_goes_down(panda: RobotModel) -> None:
    env = TaskEnv(find_family("press_button"), panda, 0, 0)
    adr = env.model.jnt_qposadr[env.model.joint("button/button").id]
    assert not env.success()
    env.sim.data.qpos[adr] = -0.011
    env.step(panda.home, None, None)
    assert env.success()


@pytest.mark.parametrize("name", TABLETOP)
def test_oracle_solves_one_episode(name: str, robot: RobotModel) -> None:
    result = oracle_episode(find_family(name), robot, 0, 3)
    assert result.success, result.to_json()
    assert all(s["status"] == "reached" for s in result.steps)


@pytest.mark.parametrize("name", ["open_drawer", "close_drawer"])
def test_oracle_works_drawers_with_the_panda(name: str, panda: RobotModel) -> None:
    result = oracle_episode(find_family(name), panda, 0, 0)
    assert result.success, result.to_json()


def test_bad_spec_files(tmp_path: Path) -> None:
    good = (Path(__file__).parents[2] / "tasks" / "put_on.toml").read_text()
    cases = {
        "name = [": "malformed TOML",
        good.replace('object = "base"', 'object = "nowhere"'): "unknown entity 'nowhere'",
        good.replace('success = "on(item, base)"', 'success = "near(item, base)"'): "unknown predicate 'near'",
        good.replace('"place it on the {base}"', '"place it on the {table}"'): "unknown entity 'table'",
        good.replace('level = "L2"', 'level = "L9"', 1): "Input should be",
    }
    assert_bad_task_files(tmp_path, cases)


def test_unknown_colour_and_variation(tmp_path: Path, panda: RobotModel) -> None:
    good = (Path(__file__).parents[2] / "tasks" / "put_on.toml").read_text()
    path = tmp_path / "colour.toml"
    path.write_text(good.replace('item = { color = "red" }', 'item = { color = "mauve" }', 1))
    with pytest.raises(TaskSpecError, match="unknown colour 'mauve'") as info:
        load_family(path)  # a variation's override is checked when the file is read
    assert info.value.field == "variations[0].overrides.item.color"
    with pytest.raises(UnknownNameError, match="unknown variation '99'"):
        instantiate(find_family("put_on"), panda, 99, 0)
    with pytest.raises(UsageError, match="≥ 0"):
        instantiate(find_family("put_on"), panda, 0, -1)


def test_unplaceable_scene_is_a_clear_error(tmp_path: Path, panda: RobotModel) -> None:
    good = (Path(__file__).parents[2] / "tasks" / "put_on.toml").read_text()
    path = tmp_path / "crowded.toml"
    path.write_text(good.replace("min_separation = 0.12", "min_separation = 0.9"))
    with pytest.raises(TaskSpecError, match="cannot place 3 entities"):
        instantiate(load_family(path), panda, 0, 0)


def test_camera_observation(panda: RobotModel) -> None:
    env = TaskEnv(find_family("put_on"), panda, 0, 0)
    obs = env.observe(cameras=True)
    assert set(obs.cameras) == {"front", "left", "right"}
    cam = obs.cameras["front"]
    assert cam.rgb.shape == (128, 128, 3) and cam.depth.shape == (128, 128)
    item = env.model.geom("obj/item").id
    assert (cam.segmentation == item).any()
    # the item's pixels back-project onto the item: depth along the optical axis, OpenCV frame
    v, u = np.argwhere(cam.segmentation == item).mean(axis=0).round().astype(int)
    z = cam.depth[v, u]
    p_cam = z * np.linalg.inv(cam.K) @ np.array([u, v, 1.0])
    p_world = cam.T_world_cam[:3, :3] @ p_cam + cam.T_world_cam[:3, 3]
    assert np.linalg.norm(p_world - env.object_pose("item")[:3, 3]) < 0.03


def test_drawer_predicates_on_constructed_states(panda: RobotModel) -> None:
    env = TaskEnv(find_family("open_drawer"), panda, 0, 0)
    adr = env.model.jnt_qposadr[env.model.joint("cabinet/cabinet/drawer0").id]
    assert not env.success()
    env.sim.data.qpos[adr] = 0.7 * env.task.scene.cabinets["cabinet"].drawers[0].travel
    mujoco.mj_forward(env.model, env.sim.data)
    assert env.success()
    closing = TaskEnv(find_family("close_drawer"), panda, 0, 0)
    assert closing.drawer_fraction("cabinet", 0) == pytest.approx(0.8)  # opened at reset
    assert not closing.success()
    closing.sim.data.qpos[closing.model.jnt_qposadr[closing.model.joint("cabinet/cabinet/drawer0").id]] = 0.0
    assert closing.success()
