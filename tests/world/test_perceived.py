"""The perceived world on rendered scenes: pieces, geometric contacts, held objects, bad clouds."""

from __future__ import annotations

from dataclasses import replace

import coal
import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial import ConvexHull

from clapmpc.errors import PerceptionError
from clapmpc.fine.collision import CollisionModel
from clapmpc.fine.obstacles import Obstacle
from clapmpc.geometry.se3 import TCP_DOWN
from clapmpc.intent import Intent, Primitive
from clapmpc.observation import Observation
from clapmpc.policy.runtime import CoarseToFinePolicy
from clapmpc.robot.model import RobotModel
from clapmpc.sim.env import TaskEnv
from clapmpc.sim.task_spec import find_family
from clapmpc.world.perceived import SCENE_PREFIX, TARGET_PREFIX, PerceivedWorld, target_region


def _scene(robot: RobotModel, family: str, seed: int = 0) -> tuple[TaskEnv, Observation]:
    env = TaskEnv(find_family(family), robot, 0, seed)
    return env, env.observe(cameras=True)


def _distance(o: Obstacle, p: np.ndarray, radius: float = 1e-3) -> float:
    """Distance from a small sphere at ``p`` to an obstacle [m] (negative: inside)."""
    T = np.eye(4)
    T[:3, 3] = p
    res = coal.DistanceResult()
    Ta = coal.Transform3s(o.T_world_obstacle[:3, :3], o.T_world_obstacle[:3, 3])
    Tb = coal.Transform3s(T[:3, :3], T[:3, 3])
    return float(coal.distance(o.coal_geometry(), Ta, coal.Sphere(radius), Tb, coal.DistanceRequest(), res)) + radius


def _pose(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = TCP_DOWN
    T[:3, 3] = p
    return T


@pytest.fixture(scope="module")
def bin_scene(panda: RobotModel) -> tuple[TaskEnv, PerceivedWorld]:
    env, obs = _scene(panda, "put_in_bin")
    world = PerceivedWorld(panda)
    world.update(obs)
    return env, world


def test_a_bin_is_walls_and_a_floor_not_a_solid_block(bin_scene: tuple[TaskEnv, PerceivedWorld]) -> None:
    env, world = bin_scene
    pieces = [o for o in world.obstacles(None)[0] if o.name.startswith(SCENE_PREFIX)]
    floor = next(o for o in env.obstacles() if o.name.endswith("bin/floor"))
    inside = floor.T_world_obstacle[:3, 3] + [0.0, 0.0, 0.035]  # the middle of the bin's hollow
    assert min(_distance(o, inside) for o in pieces) > 0.02  # the hollow stays free
    for wall in [o for o in env.obstacles() if "bin/wall" in o.name]:
        top = wall.T_world_obstacle[:3, 3] + [0.0, 0.0, wall.size[2] / 2 - 0.005]
        assert min(_distance(o, top) for o in pieces) <= world.config.resolution  # every rim is there


def test_nothing_of_the_scene_or_its_names_reaches_the_world(bin_scene: tuple[TaskEnv, PerceivedWorld]) -> None:
    env, world = bin_scene
    names = [o.name for o in world.obstacles(None)[0]]
    assert names[0] == "fixture/table"
    assert all(n.startswith(("fixture/", "perceived/")) for n in names)
    assert not set(names) & {o.name for o in env.obstacles()}


def _grasp_scene(robot: RobotModel) -> tuple[PerceivedWorld, np.ndarray, Intent]:
    """A perceived put_on scene, the first block's position and a grasp of it."""
    env, obs = _scene(robot, "put_on")
    world = PerceivedWorld(robot)
    world.update(obs)
    block = env.object_pose(env.task.plan[0].object)[:3, 3]
    return world, block, Intent(Primitive.GRASP, _pose(block), gripper_width=0.0)


def test_contacts_are_allowed_inside_the_target_region_only(panda: RobotModel) -> None:
    world, block, grasp = _grasp_scene(panda)
    obstacles, allowed = world.obstacles(grasp)
    assert allowed and all(n.startswith(TARGET_PREFIX) for n in allowed)
    region = target_region(grasp)
    assert region is not None
    grow = world.config.resolution + world.config.inflation
    for o in obstacles:
        if o.name in allowed:  # a target piece lies inside the region
            v = np.asarray(o.vertices) + o.T_world_obstacle[:3, 3]
            assert np.all(v >= region.lo - grow) and np.all(v <= region.hi + grow)
    assert min(_distance(o, block) for o in obstacles if o.name in allowed) <= 0.0  # the block is a target piece
    others = [o for o in obstacles if o.name.startswith(SCENE_PREFIX)]
    assert others  # the other block stays an obstacle
    assert world.obstacles(None)[1] == ()  # a reach touches nothing


def test_no_scene_piece_spans_a_pull_s_region(panda: RobotModel) -> None:
    """A drawer front with the handle's region cut out of it is the parts around the region: none reaches across it
    (a one-voxel slab over the cut-out stopped the fingers short of the handle)."""
    env = TaskEnv(find_family("open_drawer"), panda, 3, 1000)  # the bottom drawer
    world = PerceivedWorld(panda)
    world.update(env.observe(cameras=True))
    T = np.eye(4)
    T[:3, 3] = (0.768, 0.043, 0.201)  # near the handle, as a learned keypoint put it
    pull = Intent(Primitive.PULL, T, approach=(1.0, 0.0, 0.0), direction=(-1.0, 0.0, 0.0), distance=0.15)
    region = target_region(pull)
    assert region is not None
    obstacles, allowed = world.obstacles(pull)
    reach = world.config.resolution / 2 + world.config.inflation + 1e-3  # a piece's cubes reach this far past it
    axes = [np.linspace(a + reach, b - reach, 9) for a, b in zip(region.lo, region.hi, strict=True)]
    core = np.stack(np.meshgrid(*axes), -1).reshape(-1, 3)
    scene = [o for o in obstacles if o.name.startswith(SCENE_PREFIX)]
    assert scene and allowed
    for o in scene:
        v = np.asarray(o.vertices) @ o.T_world_obstacle[:3, :3].T + o.T_world_obstacle[:3, 3]
        planes = ConvexHull(v).equations
        inside = np.all(core @ planes[:, :3].T + planes[:, 3] < 0.0, axis=1)
        assert not inside.any(), f"{o.name} covers {int(inside.sum())} points of the region's core"


def test_a_place_by_a_wall_may_touch_the_floor_under_the_hand_not_the_wall_beside_it(
    bin_scene: tuple[TaskEnv, PerceivedWorld],
) -> None:
    """A place aimed near a bin's wall, at the rim's height: the fingers touched the rim when the region let them."""
    env, world = bin_scene
    floor = next(o for o in env.obstacles() if o.name.endswith("bin/floor"))
    wall = next(o for o in env.obstacles() if "bin/wall" in o.name)
    centre, at = floor.T_world_obstacle[:3, 3], wall.T_world_obstacle[:3, 3]
    rim = at + np.array([0.0, 0.0, wall.size[2] / 2 - 0.001])  # the wall's top face
    target = centre + 0.4 * (at - centre)  # 3.6 cm from the centre towards the wall
    target[2] = rim[2] + 0.005  # the TCP 4 mm over the rim, as a learned place put it
    place = Intent(Primitive.PLACE, _pose(target), gripper_width=0.08)
    obstacles, allowed = world.obstacles(place)
    touchable = [o for o in obstacles if o.name in allowed]
    scene = [o for o in obstacles if o.name.startswith(SCENE_PREFIX)]
    near = centre + 0.4 * (at - centre) * np.array([1.0, 1.0, 0.0]) + [0.0, 0.0, 0.005]  # the floor under it
    assert min(_distance(o, near) for o in touchable) <= world.config.resolution
    assert min(_distance(o, rim) for o in scene) <= 0.0  # the rim beside the hand is an obstacle
    assert min(_distance(o, rim) for o in touchable) > 0.0


def test_a_held_object_moves_with_the_hand_and_leaves_the_scene(panda: RobotModel) -> None:
    world, block, grasp = _grasp_scene(panda)
    before = len(world.obstacles(grasp)[1])
    held = world.grasp(grasp, _pose(block))
    assert held is not None and held.name == "held"
    v = np.asarray(held.vertices)
    assert np.abs(v).max() < 0.06  # around the TCP, in its frame
    assert world.obstacles(grasp)[1] == () or len(world.obstacles(grasp)[1]) < before
    # carried by the collision model: its geometry sits at the TCP wherever the arm goes
    model = CollisionModel(panda, [Obstacle.box("wall", (0.02, 0.4, 0.4), (0.9, 0.0, 0.3))], self_collision=False)
    model.attach(held)
    assert "held" in {a for a, _ in model.pair_names}
    for q in (panda.home, panda.random_configuration(np.random.default_rng(3))):
        data = panda.model.createData()
        pin.framesForwardKinematics(panda.model, data, panda.full_q(q))
        pin.updateGeometryPlacements(panda.model, data, model.geom, model.gdata)
        k = next(i for i, o in enumerate(model.geom.geometryObjects) if o.name == "held")
        placed = model.gdata.oMg[k].homogeneous
        np.testing.assert_allclose(placed, panda.tcp_pose(q), atol=1e-9)
    model.attach(None)
    assert "held" not in {a for a, _ in model.pair_names}


def test_a_carried_object_keeps_its_distance_by_itself(panda: RobotModel) -> None:
    """A block held below the fingers is watched: the wall under the hand is nearer to it than to the hand."""
    T = panda.tcp_pose(panda.home)
    wall = Obstacle.box("wall", (0.1, 0.1, 0.02), (T[0, 3], T[1, 3], 0.10))  # its top face: z = 0.11
    below = np.array([[x, y, z] for x in (-0.02, 0.02) for y in (-0.02, 0.02) for z in (0.02, 0.10)])  # tool z: down
    model = CollisionModel(panda, [wall], self_collision=False)
    model.attach(Obstacle("held", "convex", (), np.eye(4), below))
    d = dict(zip(model.pair_names, model.distances(panda.full_q(panda.home)), strict=True))
    held = d[("held", "obstacle/wall")]
    assert held == pytest.approx(T[2, 3] - 0.10 - 0.11, abs=2e-3)
    fingers = min(v for (a, _), v in d.items() if a in model.gripper_links())
    assert held < fingers - 0.05


@pytest.mark.parametrize("damage", ["no_cameras", "nan_depth", "no_depth", "far"])
def test_a_bad_cloud_gives_the_fixtures_only_or_a_clear_error(panda: RobotModel, damage: str) -> None:
    _, obs = _scene(panda, "put_on")
    cams = {}
    for name, cam in obs.cameras.items():
        depth = cam.depth.copy()
        if damage == "nan_depth":
            depth[:] = np.nan
        elif damage == "no_depth":
            depth[:] = 0.0
        elif damage == "far":
            depth[:] = 50.0  # everything seen lies far outside the workspace
        cams[name] = replace(cam, depth=depth)
    bad = replace(obs, cameras={} if damage == "no_cameras" else cams)
    world = PerceivedWorld(panda)
    if damage == "nan_depth":
        with pytest.raises(PerceptionError, match="NaN"):
            world.update(bad)
        return
    world.update(bad)
    obstacles, allowed = world.obstacles(None)
    assert [o.name for o in obstacles] == ["fixture/table"] and allowed == ()


def test_a_policy_with_a_perceived_world_needs_its_cameras(panda: RobotModel) -> None:
    class Reach:
        name, uses_cameras = "reach", False

        def reset(self, instruction: str) -> None: ...

        def plan(self, obs: Observation) -> Intent:
            return Intent(Primitive.REACH, _pose(np.array([0.5, 0.0, 0.3])))

        replan = plan

    world = PerceivedWorld(panda)
    policy = CoarseToFinePolicy(panda, Reach(), obstacles=world.fixtures, world=world)
    policy.reset("reach", panda.home, 0.08)
    assert policy.needs_cameras  # it asks for them even though the planner reads no images
    with pytest.raises(PerceptionError, match="cameras"):
        policy.act(Observation(panda.home, np.zeros(panda.dof), 0.08, "reach"))
