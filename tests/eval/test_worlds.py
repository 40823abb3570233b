"""What the fine stage is given in each world, and that a perceived episode reads no simulator state."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from clapmpc.errors import UnknownNameError
from clapmpc.eval.episode import run_episode
from clapmpc.eval.planners import PLANNERS, world_for
from clapmpc.geometry.se3 import TCP_DOWN
from clapmpc.intent import Intent, Primitive
from clapmpc.observation import Observation
from clapmpc.policy.runtime import CoarseToFinePolicy
from clapmpc.robot.model import RobotModel
from clapmpc.sim.env import TaskEnv
from clapmpc.sim.task_spec import find_family


class _Reach:
    """A planner that reads nothing of the simulator: one reach above the table, then done."""

    name, uses_cameras = "reach", False

    def __init__(self) -> None:
        self.calls = 0

    def reset(self, instruction: str) -> None:
        self.calls = 0

    def plan(self, obs: Observation) -> Intent | None:
        self.calls += 1
        if self.calls > 1:
            return None
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = TCP_DOWN, [0.45, 0.1, 0.25]
        return Intent(Primitive.REACH, T)

    replan = plan


def _forbid(monkeypatch: pytest.MonkeyPatch) -> None:
    def privileged(*args: Any, **kw: Any) -> None:
        raise AssertionError("a privileged accessor was read")

    for name in ("obstacles", "obstacle_pose", "moving_obstacles"):
        monkeypatch.setattr(TaskEnv, name, privileged)


def test_a_perceived_episode_reads_no_scene_geometry_and_names_nothing(
    panda: RobotModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[CoarseToFinePolicy] = []
    original = CoarseToFinePolicy.__init__

    def keep(self: CoarseToFinePolicy, *args: Any, **kw: Any) -> None:
        original(self, *args, **kw)
        seen.append(self)

    monkeypatch.setattr(CoarseToFinePolicy, "__init__", keep)
    _forbid(monkeypatch)
    rec = run_episode(find_family("put_on"), panda, 0, 3, lambda env: _Reach(), world="perceived")
    assert rec.error is None and rec.world == "perceived"
    assert rec.world_updates >= 1 and rec.world_ms_per_update > 0
    policy = seen[0]
    assert policy.world is not None
    names = list(policy.fine.probe.obstacles)
    assert names and all(n.startswith(("fixture/", "perceived/")) for n in names)
    assert any(n.startswith("perceived/") for n in names)  # the blocks were seen


def test_a_table_world_has_the_fixtures_only(panda: RobotModel, monkeypatch: pytest.MonkeyPatch) -> None:
    _forbid(monkeypatch)
    rec = run_episode(find_family("put_on"), panda, 0, 3, lambda env: _Reach(), world="table")
    assert rec.world == "table" and rec.world_updates == 0 and rec.error is None


def test_the_privileged_world_is_the_simulators(panda: RobotModel, monkeypatch: pytest.MonkeyPatch) -> None:
    _forbid(monkeypatch)
    with pytest.raises(AssertionError, match="privileged accessor"):
        run_episode(find_family("put_on"), panda, 0, 3, lambda env: _Reach(), world="privileged")


def test_each_planner_has_its_default_world() -> None:
    assert world_for(PLANNERS.load("oracle")) == "privileged"
    assert world_for(PLANNERS.load("learned")) == "perceived"
    assert world_for(PLANNERS.load("tokens")) == "perceived"
    assert world_for(PLANNERS.load("oracle"), "table") == "table"
    with pytest.raises(UnknownNameError, match="perceived, privileged, table"):
        world_for(PLANNERS.load("oracle"), "magic")


def test_a_perceived_world_is_refreshed_from_the_wrist_between_planning_ticks(
    panda: RobotModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    from clapmpc.eval.planners import policy_config

    _forbid(monkeypatch)
    off = run_episode(find_family("put_on"), panda, 0, 3, lambda env: _Reach(), world="perceived")
    on = run_episode(find_family("put_on"), panda, 0, 3, lambda env: _Reach(), world="perceived",
                     config=policy_config("pinocchio", wrist_every=0.1))  # fmt: skip
    assert off.wrist_refreshes == 0 and on.error is None and on.success == off.success
    assert on.wrist_refreshes >= 0.5 * on.sim_seconds / 0.1 and on.wrist_ms_per_refresh > 0
    assert on.world_updates == off.world_updates  # the planning ticks' refreshes are the same


def test_a_grasped_piece_joins_the_hand_where_the_fingers_closed(
    panda: RobotModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The grasp is reached after its lift; the held piece is found where the fingers closed, a lift below."""
    from clapmpc.eval.planners import planner_factory
    from clapmpc.fine.stage import FineStage

    attached: list[tuple[Any, np.ndarray]] = []
    original = FineStage.attach

    def keep(self: FineStage, held: Any) -> bool:
        attached.append((held, self.robot.tcp_pose(self.q, self.gripper)))
        return original(self, held)

    monkeypatch.setattr(FineStage, "attach", keep)
    oracle = planner_factory("oracle", "", panda)
    rec = run_episode(find_family("pick_and_lift"), panda, 0, 3, oracle, world="perceived")
    assert rec.error is None and rec.success
    held = [(h, T) for h, T in attached if h is not None]
    assert len(held) == 1
    piece, T = held[0]
    v = np.asarray(piece.vertices)
    assert np.abs(v).max() < 0.06  # the block around the TCP, in its frame
    assert T[2, 3] > 0.08  # attached once the hand had lifted (TCP z) …
    assert np.linalg.norm(v.mean(axis=0)) < 0.03  # … with the piece where the fingers closed, not a lift below
