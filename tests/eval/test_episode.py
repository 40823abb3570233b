"""The one episode loop: demonstrations are what the runtime did; errors end an episode, not a run."""

from __future__ import annotations

import numpy as np
import pytest

from clapmpc.errors import TaskSpecError
from clapmpc.eval.episode import EpisodeRecord, Recording, run_episode, run_guarded
from clapmpc.eval.planners import planner_factory
from clapmpc.robot.model import RobotModel
from clapmpc.sim.task_spec import find_family


def test_recorded_key_frames_are_the_intents_the_runtime_carried_out(panda: RobotModel) -> None:
    rec = run_episode(find_family("put_on"), panda, 0, 3, planner_factory("oracle", "", panda),
                      recording=Recording(keyframes=True, proprio_hz=50))  # fmt: skip
    assert rec.success and rec.failure is None
    assert [kf.intent.step_text for kf in rec.keyframes] == [s["text"] for s in rec.steps]
    assert all(kf.obs.cameras for kf in rec.keyframes)  # rendered for the label, though the oracle reads none
    assert rec.keyframes[0].memory == [] and rec.keyframes[-1].memory == [rec.keyframes[0].intent.step_text]
    t = rec.proprio["t"]
    np.testing.assert_allclose(np.diff(t), 0.02, atol=1e-9)
    assert rec.proprio["q"].shape == (len(t), panda.dof)
    assert set(rec.segments) >= {"robot", "table"}
    assert "keyframes" not in rec.to_json() and rec.to_json()["steps"] == rec.steps


def test_nothing_is_recorded_unless_asked(panda: RobotModel) -> None:
    rec = run_episode(find_family("press_button"), panda, 0, 0, planner_factory("oracle", "", panda))
    assert rec.success and rec.keyframes == [] and rec.proprio == {} and rec.coarse_calls >= 1
    loop_seconds = sum(rec.loop_us_per_tick.values()) * rec.ticks / 1e6
    assert 0 < loop_seconds <= rec.wall_seconds  # the whole episode's wall time holds the loop's


class _Broken:
    name = "broken"
    uses_cameras = False

    def reset(self, instruction: str) -> None: ...

    def plan(self, obs: object) -> None:
        raise RuntimeError("the planner fell over")

    replan = plan


def test_an_error_inside_an_episode_is_a_failed_record(panda: RobotModel) -> None:
    rec = run_guarded(find_family("press_button"), panda, 0, 0, lambda env: _Broken(), "broken")
    assert isinstance(rec, EpisodeRecord) and not rec.success
    assert rec.failure == "error" and rec.error == "RuntimeError: the planner fell over"
    assert rec.level == "L1" and rec.planner == "broken" and rec.refiner == "qp"
    looked = run_guarded(find_family("press_button"), panda, 0, 0, lambda env: _Broken(), "broken",
                         refiner=_LookingRefiner())  # fmt: skip
    assert looked.failure == "error" and looked.refiner == "looking"  # the record names the refiner that ran


def test_a_spec_error_is_the_runs(panda: RobotModel) -> None:
    def bad(env: object) -> _Broken:
        raise TaskSpecError("no such entity", "tasks/x.toml", "success")

    with pytest.raises(TaskSpecError, match="no such entity"):
        run_guarded(find_family("press_button"), panda, 0, 0, bad, "broken")


class _LookingRefiner:
    """Reads the local observation at every call and changes nothing: counts what it was given."""

    name = "looking"
    rate_hz = 10.0
    needs_local = True

    def __init__(self) -> None:
        self.inputs: list[object] = []

    def reset(self) -> None: ...

    def refine(self, inp: object) -> None:
        self.inputs.append(inp)


def test_a_refiner_gets_the_local_observation_and_its_calls_are_recorded(panda: RobotModel) -> None:
    refiner = _LookingRefiner()
    rec = run_episode(find_family("press_button"), panda, 0, 0, planner_factory("oracle", "", panda), refiner=refiner)
    assert rec.success and rec.refiner == "looking"
    assert rec.refiner_calls == len(refiner.inputs) >= 2 and rec.refiner_ms_per_call >= 0.0
    local = refiner.inputs[-1].local  # type: ignore[attr-defined]
    assert local is not None and local.wrist is not None and local.wrist.depth.shape == (64, 64)
    assert len(local.points) > 50  # the planning tick's fused cloud around the button
    assert np.all(np.abs(local.points - local.center) <= 0.12 + 1e-9)
    assert rec.to_json()["refiner_calls"] == rec.refiner_calls and rec.penetrations_over_1mm == 0


def test_dense_tracks_name_the_active_intent_and_waypoint(panda: RobotModel) -> None:
    rec = run_episode(find_family("press_button"), panda, 0, 1, planner_factory("oracle", "", panda),
                      recording=Recording(keyframes=True, proprio_hz=50, wrist_hz=10))  # fmt: skip
    p = rec.proprio
    assert p["T_world_tcp"].shape == (len(p["t"]), 4, 4)
    assert set(np.unique(p["keyframe"])) <= {-1, *range(len(rec.keyframes))}
    pressed = [rec.waypoint_labels[w] for w, k in zip(p["waypoint"], p["keyframe"], strict=True) if k == 0 and w >= 0]
    assert {"above", "press"} <= set(pressed)
    w = rec.wrist
    assert len(w["t"]) >= 3 and w["rgb"].shape[1:] == (64, 64, 3)
    assert all(rec.waypoint_labels[p["waypoint"][s]] in ("above", "press") for s in w["sample"])
