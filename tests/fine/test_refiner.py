"""The refiner seam inside the fine stage: where refinements go, what they may not do, the QP stays last."""

from __future__ import annotations

import numpy as np
import pytest

from clapmpc.errors import TargetError
from clapmpc.fine.obstacles import Obstacle
from clapmpc.fine.refiner import QPRefiner, Refinement, RefinerInput, correction, refined_labels
from clapmpc.fine.stage import FineConfig, FineStage, RobotState, Status
from clapmpc.geometry.se3 import TCP_DOWN, rz
from clapmpc.intent import Intent, Primitive
from clapmpc.robot.model import RobotModel

from ._helpers import TABLE_ARGS


def _grasp(x: float = 0.5, y: float = 0.0, z: float = 0.03) -> Intent:
    T = np.eye(4)
    T[:3, :3] = TCP_DOWN
    T[:3, 3] = [x, y, z]
    return Intent(Primitive.GRASP, T, gripper_width=0.0)


class ShiftRefiner:
    """Moves the key pose by a fixed offset and turn (a stand-in for a learned residual)."""

    name = "shift"
    rate_hz = 10.0
    needs_local = False

    def __init__(self, offset: tuple[float, float, float], yaw: float = 0.0):
        self.offset, self.yaw = np.asarray(offset), yaw
        self.calls: list[RefinerInput] = []

    def reset(self) -> None:
        pass

    def refine(self, inp: RefinerInput) -> Refinement:
        self.calls.append(inp)
        key = inp.key_pose.copy()
        key[:3, 3] += self.offset
        key[:3, :3] = rz(self.yaw) @ key[:3, :3]
        C = correction(inp.key_pose, key)
        return Refinement((C @ inp.waypoint_pose)[None])


class RandomRefiner:
    """Wild chunks of poses (some far off, some into the table): the QP must keep the command sane."""

    name = "random"
    rate_hz = 50.0
    needs_local = False

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        pass

    def refine(self, inp: RefinerInput) -> Refinement:
        poses = np.repeat(inp.waypoint_pose[None], 4, axis=0)
        poses[:, :3, 3] += self.rng.uniform(-0.04, 0.04, (4, 3))
        poses[:, 2, 3] -= 0.03  # below the key pose: into whatever lies there
        return Refinement(poses, self.rng.uniform(-0.02, 0.1, 4), spacing=0.02)


def test_qp_refiner_changes_nothing(panda: RobotModel) -> None:
    plain, refined = FineStage(panda), FineStage(panda, refiner=QPRefiner())
    for stage in (plain, refined):
        stage.set_intent(_grasp())
    for _ in range(300):
        a, b = plain.step(), refined.step()
        np.testing.assert_array_equal(a.q, b.q)
    assert refined.refiner_ms == [] and not refined.refiner_due


def test_a_residual_moves_the_approach_the_key_pose_and_the_lift(panda: RobotModel) -> None:
    refiner = ShiftRefiner((0.02, -0.01, 0.0), yaw=np.deg2rad(5))
    stage = FineStage(panda, refiner=refiner)
    expanded = [w.T_world_tcp.copy() for w in stage.set_intent(_grasp())]
    labels_seen, grasp_pose = set(), None
    for _ in range(6000):
        cmd = stage.step(RobotState(stage.q, stage.dq, stage.gripper))
        labels_seen.add(cmd.label)
        if cmd.label == "lift" and grasp_pose is None:
            grasp_pose = panda.tcp_pose(stage.q, stage.gripper)
        if stage.status is Status.REACHED:
            break
    assert stage.status is Status.REACHED
    assert {c.waypoint for c in refiner.calls} == set(refined_labels(_grasp()))
    assert len(stage.refiner_ms) == len(refiner.calls) >= 2
    for moved, before in zip([w.T_world_tcp for w in stage.waypoints], expanded, strict=True):
        np.testing.assert_allclose(moved[:3, 3] - before[:3, 3], [0.02, -0.01, 0.0], atol=0.006)
    assert grasp_pose is not None  # the fingers closed at the corrected key pose
    np.testing.assert_allclose(grasp_pose[:3, 3], [0.52, -0.01, 0.03], atol=2e-3)
    np.testing.assert_allclose(stage.steering.key_shift, [0.02, -0.01, 0.0], atol=1e-9)


def test_a_refinement_beyond_the_limit_is_refused(panda: RobotModel) -> None:
    stage = FineStage(panda, refiner=ShiftRefiner((0.3, 0.0, 0.0)))
    stage.set_intent(_grasp())
    with pytest.raises(TargetError, match="max_refinement"):
        stage.step()


@pytest.mark.parametrize("bad", ["nan", "shape", "rotation"])
def test_malformed_refinements_are_refused(panda: RobotModel, bad: str) -> None:
    class Bad(ShiftRefiner):
        def refine(self, inp: RefinerInput) -> Refinement:
            P = inp.waypoint_pose.copy()
            if bad == "nan":
                P[0, 3] = np.nan
            if bad == "rotation":
                P[:3, :3] *= 2.0
            return Refinement(P[None] if bad != "shape" else P[None, :3])

    stage = FineStage(panda, refiner=Bad((0.0, 0.0, 0.0)))
    stage.set_intent(_grasp())
    with pytest.raises(TargetError):
        stage.step()


def test_wild_chunks_never_leave_the_limits_nor_the_table(panda: RobotModel) -> None:
    """Thousands of ticks of random chunks: the command stays finite, inside the joint limits, out of the table."""
    from clapmpc.fine.collision import CollisionModel

    table = Obstacle.box(*TABLE_ARGS)
    checker = CollisionModel(panda, [table])
    worst = np.inf
    for seed in range(3):
        stage = FineStage(panda, [table], refiner=RandomRefiner(seed))
        stage.set_intent(_grasp(0.45 + 0.05 * seed, 0.1 * (seed - 1), 0.02))
        for _ in range(1500):
            cmd = stage.step()
            assert np.all(np.isfinite(cmd.q)) and np.all(np.isfinite(cmd.dq))
            assert np.all(cmd.q >= panda.lower - 1e-12) and np.all(cmd.q <= panda.upper + 1e-12)
            d = checker.distances(panda.full_q(cmd.q, stage.gripper))
            worst = min(worst, float(d.min()))
            if stage.status is not Status.TRACKING:
                break
    assert worst > -0.001, f"penetrated the table by {-worst * 1e3:.1f} mm"


def test_joint_moves_and_reaches_are_not_refined(panda: RobotModel) -> None:
    refiner = ShiftRefiner((0.01, 0.0, 0.0))
    stage = FineStage(panda, refiner=refiner)
    stage.set_intent(Intent(Primitive.REACH, panda.tcp_pose(panda.home), q_target=tuple(panda.home.tolist())))
    for _ in range(50):
        stage.step()
    reach = _grasp()
    stage.set_intent(Intent(Primitive.REACH, reach.T_world_tcp))
    for _ in range(50):
        stage.step()
    assert refiner.calls == []


class WanderingRefiner(ShiftRefiner):
    """Never settles: every call sends the waypoint 8 cm from where the last one did (it does not converge)."""

    rate_hz = 20.0

    def refine(self, inp: RefinerInput) -> Refinement:
        self.calls.append(inp)
        P = inp.waypoint_pose.copy()
        P[0, 3] += 0.04 * (-1) ** len(self.calls)
        return Refinement(P[None])


def test_a_refiner_that_never_settles_steers_a_segment_for_a_bounded_time(panda: RobotModel) -> None:
    refiner = WanderingRefiner((0.0, 0.0, 0.0))
    stage = FineStage(panda, config=FineConfig(refine_for=0.5), refiner=refiner)
    stage.set_intent(_grasp())
    for _ in range(8000):
        stage.step()
        if stage.status is Status.REACHED:
            break
    assert stage.status is Status.REACHED  # each segment ends on the refiner's last target
    per_segment = stage.config.refine_for * refiner.rate_hz + 1
    assert len(refiner.calls) <= 2 * per_segment
