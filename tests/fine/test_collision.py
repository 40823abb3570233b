"""Collision rows: their Jacobians match finite differences of the true distances; allow_contacts."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from clapmpc.errors import ClapmpcError
from clapmpc.fine.collision import CollisionModel
from clapmpc.fine.obstacles import Obstacle
from clapmpc.robot.model import RobotModel

from ._helpers import TABLE_ARGS

EPS = 1e-6


def _near_configurations(robot: RobotModel, obstacles: list[Obstacle], count: int, seed: int = 0) -> list[np.ndarray]:
    """Configurations near home where some pair is within 5 cm but none is in contact."""
    cm = CollisionModel(robot, obstacles)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(2000):
        q = np.clip(robot.home + rng.uniform(-0.6, 0.6, robot.dof), robot.lower, robot.upper)
        d = cm.distances(robot.full_q(q))
        if d.min() > 2e-3 and (d < 0.05).any():
            out.append(q)
            if len(out) == count:
                return out
    raise AssertionError("no configuration near the obstacle found")


@pytest.mark.parametrize("seed", [0, 1])
def test_rows_match_finite_differences_of_distances(panda: RobotModel, seed: int) -> None:
    box = Obstacle.box("box", (0.1, 0.1, 0.1), (0.45, 0.0, 0.35))
    checker = CollisionModel(panda, [box])
    data = panda.model.createData()
    rng = np.random.default_rng(100 + seed)
    checked = 0
    for q in _near_configurations(panda, [box], 4, seed):
        cm = CollisionModel(panda, [box])
        q_full = panda.full_q(q)
        pin.computeJointJacobians(panda.model, data, q_full)
        rows = cm.rows(data, 0.002)
        assert rows.G.shape == (len(rows.pairs), panda.dof)
        d0 = checker.distances(q_full)
        np.testing.assert_allclose(rows.distances, d0[rows.pairs], atol=1e-9)
        assert np.all(rows.distances < cm.influence_distance)
        np.testing.assert_allclose(rows.h, cm.gain * (rows.distances - cm.safety_distance))
        for _ in range(3):
            dq = rng.normal(size=panda.dof)
            dq /= np.linalg.norm(dq)
            d_plus = checker.distances(panda.full_q(q + EPS * dq))[rows.pairs]
            d_minus = checker.distances(panda.full_q(q - EPS * dq))[rows.pairs]
            numeric = (d_plus - d_minus) / (2 * EPS)  # ḋ along dq
            analytic = -rows.G @ dq
            np.testing.assert_allclose(analytic, numeric, rtol=1e-3, atol=1e-4)
            checked += len(rows.pairs)
    assert checked > 0


def test_self_collision_rows_match_finite_differences(panda: RobotModel) -> None:
    """Self pairs subtract the second body's point Jacobian: check them alone."""
    cm0 = CollisionModel(panda, [])
    data = panda.model.createData()
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(400):
        q = panda.random_configuration(rng)
        d0 = cm0.distances(panda.full_q(q))
        if not (d0.min() > 2e-3 and (d0 < 0.05).any()):
            continue
        cm = CollisionModel(panda, [])
        pin.computeJointJacobians(panda.model, data, panda.full_q(q))
        rows = cm.rows(data, 0.002)
        dq = rng.normal(size=panda.dof)
        dq /= np.linalg.norm(dq)
        num = (cm0.distances(panda.full_q(q + EPS * dq)) - cm0.distances(panda.full_q(q - EPS * dq)))[rows.pairs]
        np.testing.assert_allclose(-rows.G @ dq, num / (2 * EPS), rtol=1e-3, atol=1e-4)
        checked += len(rows.pairs)
        if checked >= 6:
            break
    assert checked > 0


def test_rows_empty_far_from_everything(panda: RobotModel) -> None:
    far = Obstacle.box("far", (0.1, 0.1, 0.1), (3.0, 3.0, 3.0))
    cm = CollisionModel(panda, [far])
    data = panda.model.createData()
    pin.computeJointJacobians(panda.model, data, panda.full_q(panda.home))
    rows = cm.rows(data, 0.002)
    assert rows.G.shape == (0, panda.dof) and rows.min_distance == float("inf")


def test_allow_contacts_removes_finger_rows(panda: RobotModel) -> None:
    # a block between the open fingers: the fingers (and the hand) are within reach of it
    T = panda.tcp_pose(panda.home)
    block = Obstacle.box("block", (0.02, 0.02, 0.04), tuple(T[:3, 3]))
    table = Obstacle.box(*TABLE_ARGS)
    data = panda.model.createData()
    pin.computeJointJacobians(panda.model, data, panda.full_q(panda.home))
    cm = CollisionModel(panda, [block, table])
    fingers = set(cm.gripper_links())
    assert {"panda_leftfinger", "panda_rightfinger"} <= fingers

    def finger_block_rows() -> list[tuple[str, str]]:
        rows = cm.rows(data, 0.002)
        names = [cm.pair_names[k] for k in rows.pairs]
        return [n for n in names if n[1] == "obstacle/block" and n[0] in fingers]

    before = finger_block_rows()
    assert before, "the fingers should be near the block"
    cm.allow_contacts(["block"])
    assert finger_block_rows() == []
    # the allowed pairs report no distance; the other obstacle is untouched
    d = cm.distances(panda.full_q(panda.home))
    for k, (a, b) in enumerate(cm.pair_names):
        if b == "obstacle/block" and a in fingers:
            assert d[k] == np.inf
        if b == "obstacle/table":
            assert np.isfinite(d[k])
    cm.allow_contacts([])  # re-enabled
    assert finger_block_rows() == before


def test_collision_model_rejects_bad_distances(panda: RobotModel) -> None:
    with pytest.raises(ClapmpcError, match="influence distance"):
        CollisionModel(panda, [], influence_distance=0.001, safety_distance=0.005)
    box = Obstacle.box("a", (0.1, 0.1, 0.1), (1, 1, 1))
    with pytest.raises(ClapmpcError, match="two obstacles"):
        CollisionModel(panda, [box, box])


def test_collision_model_repr_mentions_parameters(panda: RobotModel) -> None:
    cm = CollisionModel(panda, [Obstacle.box(*TABLE_ARGS)], influence_distance=0.07, safety_distance=0.004, gain=12.0)
    text = repr(cm)
    for part in ("panda", "table", "0.07", "0.004", "12.0", f"pairs={cm.n_pairs}"):
        assert part in text


def test_point_cloud_piece_matches_the_box_it_samples(panda: RobotModel) -> None:
    """A convex obstacle from points (a piece of a point cloud) behaves as the shape they sample."""
    rng = np.random.default_rng(0)
    center, size = np.array([0.45, 0.05, 0.2]), np.array([0.1, 0.08, 0.06])
    corners = center + size / 2 * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    inside = center + (rng.random((50, 3)) - 0.5) * size
    piece = Obstacle.from_points("piece", np.vstack([corners, inside]))
    box = Obstacle.box("box", tuple(size), tuple(center))
    q = panda.full_q(panda.home)
    d_piece = CollisionModel(panda, [piece], self_collision=False).distances(q)
    d_box = CollisionModel(panda, [box], self_collision=False).distances(q)
    np.testing.assert_allclose(d_piece, d_box, atol=1e-6)
    with pytest.raises(ClapmpcError, match="finite N×3"):
        Obstacle.from_points("bad", np.array([[0.0, np.nan, 0.0]] * 4))


def test_the_rolling_broad_phase_misses_no_near_pair(panda: RobotModel) -> None:
    """Along a path at the broad phase's speed bound, every pair within the influence distance gives a row,
    exactly as with every pair checked every tick."""
    table = Obstacle.box(*TABLE_ARGS)
    box = Obstacle.box("box", (0.08, 0.08, 0.08), (0.5, 0.0, 0.2))
    rolling = CollisionModel(panda, [table, box])
    every_tick = CollisionModel(panda, [table, box], refresh_every=1)
    data = panda.model.createData()
    dt = 0.002
    rng = np.random.default_rng(7)
    q = panda.home.copy()
    v = rng.normal(size=panda.dof)
    rows_seen = 0
    for tick in range(600):
        if tick % 100 == 0:
            v = rng.normal(size=panda.dof)
        pin.computeJointJacobians(panda.model, data, panda.full_q(q))
        pin.updateFramePlacements(panda.model, data)
        J = pin.getFrameJacobian(panda.model, data, panda.tcp_frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        speed = np.linalg.norm(J[:3, panda.arm.pin_v] @ v)
        step = v * (1.0 / max(speed, 1e-9))  # the TCP at 1 m/s (the bound is 1.5 m/s for every point)
        a, b = rolling.rows(data, dt), every_tick.rows(data, dt)
        assert sorted(a.pairs.tolist()) == sorted(b.pairs.tolist()), tick
        rows_seen += len(a.pairs)
        q = np.clip(q + step * dt, panda.lower, panda.upper)
    assert rows_seen > 0
