from __future__ import annotations

import numpy as np
import pinocchio as pin

from clapmpc.robot.model import RobotModel
from clapmpc.robot.pinocchio_model import geometry_vertices
from clapmpc.world.self_filter import Polytope, SelfFilter


def _surface_points(robot: RobotModel, q: np.ndarray, per_link: int = 60) -> np.ndarray:
    """Points on the robot's collision geometry at ``q`` (its vertices, world frame)."""
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, robot.full_q(q))
    rng = np.random.default_rng(0)
    out = []
    for obj in robot.collision_model.geometryObjects:
        v = geometry_vertices(obj.geometry)
        v = v[rng.choice(len(v), min(per_link, len(v)), replace=False)]
        T = (data.oMi[obj.parentJoint] * obj.placement).homogeneous
        out.append(v @ T[:3, :3].T + T[:3, 3])
    return np.concatenate(out)


def test_the_arm_is_removed_and_the_scene_is_kept(robot: RobotModel) -> None:
    rng = np.random.default_rng(1)
    q = robot.random_configuration(rng)
    arm = _surface_points(robot, q)
    far = np.array([[0.6, 0.3, 0.05], [0.5, -0.3, 0.02], [0.9, 0.0, 0.3]])  # nowhere near the arm at home
    f = SelfFilter(robot, margin=0.01)
    keep = f.keep(np.concatenate([arm, far]), q)
    assert not keep[: len(arm)].any()  # every point of the arm is gone
    tcp = robot.tcp_pose(q)[:3, 3]
    distant = np.linalg.norm(far - tcp, axis=1) > 0.3
    assert keep[len(arm) :][distant].all()


def test_the_filter_follows_the_configuration(panda: RobotModel) -> None:
    f = SelfFilter(panda, margin=0.01)
    arm_at_home = _surface_points(panda, panda.home)
    moved = panda.home.copy()
    moved[0] += 1.0  # the whole arm swings about its base
    keep = f.keep(arm_at_home, moved)
    assert keep.mean() > 0.3  # where the arm was is no longer the arm (the base stays)


def test_an_attached_polytope_is_removed_too(panda: RobotModel) -> None:
    box = Polytope.hull(np.array([[x, y, z] for x in (-0.02, 0.02) for y in (-0.02, 0.02) for z in (-0.02, 0.02)]))
    T = np.eye(4)
    T[:3, 3] = [0.7, 0.3, 0.2]
    points = np.array([[0.7, 0.3, 0.2], [0.7, 0.3, 0.25]])
    keep = SelfFilter(panda, margin=0.0).keep(points, panda.home, attached=[(T, box)])
    assert keep.tolist() == [False, True]


def test_the_compiled_filter_drops_exactly_the_points_inside_some_body(panda: RobotModel) -> None:
    """Against every body's polytope tested on every point, at random configurations, a held polytope included."""
    f = SelfFilter(panda, 0.015)
    rng = np.random.default_rng(21)
    held = Polytope.hull(rng.normal(size=(12, 3)) * 0.03, 0.015)
    data = panda.model.createData()
    for k in range(6):
        q = panda.random_configuration(rng)
        pin.forwardKinematics(panda.model, data, panda.full_q(q, 0.03))
        bodies = [((data.oMi[j] * placement).homogeneous, poly) for j, placement, poly in f._links]
        attached = [(panda.tcp_pose(q, 0.03), held)] if k % 2 else []
        points = rng.uniform((-0.6, -0.6, -0.1), (0.8, 0.6, 1.1), size=(4000, 3))
        inside = np.zeros(len(points), dtype=bool)
        for T, poly in bodies + attached:
            inside |= poly.inside((points - T[:3, 3]) @ T[:3, :3])
        assert inside.sum() > 20
        assert np.array_equal(f.keep(points, q, 0.03, attached), ~inside)
