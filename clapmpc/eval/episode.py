"""The one episode loop: a planner, through a policy, acting in a task environment.

Demonstrations, the oracle bench, evaluations and ``clapmpc run`` all run this loop, so a
demonstration is exactly what the policy runtime did. The policy sees only what a real robot
would give it (camera views at planning ticks, proprioception, the instruction); only a
privileged planner (the oracle) reads the simulator, through the environment its factory gets.
The evaluator alone reads privileged state to score the episode and to name what went wrong:
``wrong_object``, ``grasp_miss``, ``collision``, ``unreachable``, ``timeout``, ``low_confidence``,
``goal_not_met`` or ``error``.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from clapmpc.data.keyframe import KeyFrame
from clapmpc.errors import SpecError, UnknownNameError
from clapmpc.eval.dense_track import KEYFRAME, DenseTrack
from clapmpc.eval.motion import MotionWatch
from clapmpc.eval.planners import world_for
from clapmpc.fine.refiner import Refiner
from clapmpc.intent import Intent, Primitive
from clapmpc.observation import Observation
from clapmpc.policy.base import POLICIES, Policy
from clapmpc.policy.planner import CoarsePlanner, PlannerFactory
from clapmpc.policy.runtime import PolicyConfig
from clapmpc.robot.model import RobotModel
from clapmpc.sim.env import TaskEnv
from clapmpc.sim.phrasing import instruction_for
from clapmpc.sim.robot_fit import check_can_run
from clapmpc.sim.task_spec import TaskFamily
from clapmpc.sim.video import VideoRecorder

OBSTACLE_UPDATE_EVERY = 10  # ticks between updates of the moving obstacles' poses
MOVED = 1e-4  # [m] (and rotation-matrix entries): an obstacle that moved less since its last update is left as it is
SETTLE = 0.5  # [s] of simulation after the policy is done, before success is checked
CLOSED_ON_NOTHING = 0.003  # [m] a gripper this closed after a grasp holds nothing
GRASPED_WITHIN = 0.04  # [m] an object this close to the TCP after a grasp is the one grasped
FAILURES = ("wrong_object", "grasp_miss", "collision", "unreachable", "timeout", "low_confidence", "goal_not_met",
            "error")  # fmt: skip
_STATUS_FAILURE = {"blocked": "collision", "infeasible": "collision", "unreachable": "unreachable"}
_NOT_IN_JSON = {"json": False}
LOOP_PARTS = ("observe", "act", "physics", "obstacles", "bookkeeping")
"""Where a tick of the loop goes: the observation, the policy (planner calls and fine stage), the
simulator's step, refreshing moving obstacles, and the evaluator's own watching and recording."""


@dataclass(frozen=True)
class Recording:
    """What an episode keeps beyond its record (for demonstrations).

    Attributes:
        keyframes: every planner call's observation (cameras rendered), intent and memory.
        proprio_hz: sample the dense tracks (joints, gripper, TCP, active intent and waypoint) at
            this rate [Hz]; 0: not at all.
        wrist_hz: render the wrist camera at this rate during the approach segments [Hz]; 0: never.
    """

    keyframes: bool = False
    proprio_hz: float = 0.0
    wrist_hz: float = 0.0


@dataclass
class EpisodeRecord:
    """One episode's outcome, as written to ``episodes.jsonl`` (the recorded data stays out of it)."""

    task: str
    variation: int
    level: str
    seed: int
    robot: str
    planner: str
    instruction: str
    refiner: str = "qp"
    world: str = "privileged"  # what the fine stage avoided (see clapmpc.eval.planners.WORLDS)
    phrasing: str = "train"  # the instruction's phrasing (see clapmpc.sim.phrasing.PHRASINGS)
    world_ms_per_update: float = 0.0  # the perceived world's refresh per planning tick and intent [ms]
    world_updates: int = 0
    wrist_ms_per_refresh: float = 0.0  # the perceived world's refresh from the wrist camera, in between [ms]
    wrist_refreshes: int = 0
    resyncs: int = 0  # times the fine stage re-synchronized its command from the measured joints
    success: bool = False
    failure: str | None = None
    steps: list[dict[str, Any]] = field(default_factory=list)
    sim_seconds: float = 0.0
    wall_seconds: float = 0.0
    coarse_ms_per_call: float = 0.0
    coarse_calls: int = 0
    fine_us_per_tick: float = 0.0
    refiner_ms_per_call: float = 0.0
    refiner_calls: int = 0
    ticks: int = 0
    jerk_rms: float = 0.0  # [m/s³] of the TCP (see clapmpc.eval.motion)
    min_clearance_mm: float | None = None
    penetrations_over_1mm: int = 0
    unintended_contacts: int = 0  # contact onsets with what the intent did not target (see clapmpc.eval.motion)
    deepest_penetration_mm: float = 0.0  # of those contacts
    largest_contact_force_n: float = 0.0  # normal force [N] of those contacts
    video: str | None = None
    error: str | None = None  # the message, when an error ended the episode
    loop_us_per_tick: dict[str, float] = field(default_factory=dict)  # the loop's parts (see LOOP_PARTS) [µs]
    keyframes: list[KeyFrame] = field(default_factory=list, repr=False, metadata=_NOT_IN_JSON)
    proprio: dict[str, np.ndarray] = field(default_factory=dict, repr=False, metadata=_NOT_IN_JSON)
    waypoint_labels: list[str] = field(default_factory=list, repr=False, metadata=_NOT_IN_JSON)
    wrist: dict[str, np.ndarray] = field(default_factory=dict, repr=False, metadata=_NOT_IN_JSON)
    tcp_path: np.ndarray | None = field(default=None, repr=False, metadata=_NOT_IN_JSON)
    segments: dict[str, list[int]] = field(default_factory=dict, repr=False, metadata=_NOT_IN_JSON)

    def to_json(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.metadata.get("json", True)}

    @classmethod
    def failed(cls, exc: Exception, task: str, variation: int, level: str, seed: int, robot: str, planner: str,
               ) -> EpisodeRecord:  # fmt: skip
        """The record of an episode that an error ended (the error's type and message in ``error``)."""
        message = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
        failure = str(getattr(exc, "failure", "error"))  # a LowConfidenceError says "low_confidence"
        return cls(task, variation, level, seed, robot, planner, "", failure=failure, error=message)


def run_episode(
    family: TaskFamily,
    robot: RobotModel,
    variation: int,
    seed: int,
    planner: PlannerFactory,
    config: PolicyConfig | None = None,
    video: str | Path | None = None,
    recording: Recording | None = None,
    policy: str = "coarse_to_fine",
    refiner: Refiner | None = None,
    world: str | None = None,
    phrasing: str = "train",
) -> EpisodeRecord:
    """Run one episode of ``family`` (variation, seed) with the planner ``planner(env)`` gives.

    Args:
        family: the task family.
        robot: the robot.
        variation: the family's variation index.
        seed: the scene's seed.
        planner: builds the episode's planner from its environment (see :mod:`clapmpc.eval.planners`).
        config: the policy's settings (default: the policy's own).
        video: write an MP4 of the episode here.
        recording: what to keep beyond the record (key frames, proprioception).
        policy: the registered policy that runs the planner (:data:`clapmpc.policy.base.POLICIES`).
        refiner: the fine stage's refiner (default: ``qp``, none); see :mod:`clapmpc.policy.refiners`.
        world: what the fine stage avoids (:data:`clapmpc.eval.planners.WORLDS`; default: ``perceived``
            for learned planners, ``privileged`` for the oracle). Only ``privileged`` hands the policy
            the simulator's obstacles and streams their poses; the others give it the cell's
            calibrated fixtures, and ``perceived`` a world it builds from its cameras.
        phrasing: the task file's instruction (``train``) or a held-out one (``held_out``,
            :mod:`clapmpc.sim.phrasing`), the same scene either way.

    Deterministic: the same arguments give the same record, timings aside.
    """
    check_can_run([family], robot)
    started, recording = time.perf_counter(), recording or Recording()
    env = TaskEnv(family, robot, variation, seed)
    coarse = planner(env)
    instruction = instruction_for(env.task, phrasing)
    rec = EpisodeRecord(family.family, variation, env.task.level, seed, robot.name, coarse.name, instruction)
    rec.phrasing = phrasing
    if recording.keyframes:
        coarse = _KeyframeTap(coarse, rec.keyframes)
        rec.segments = env.segments()
    rec.world = world = world_for(coarse, world)
    runner = _policy(policy, world, env, robot, coarse, config, refiner, instruction)
    rec.refiner = "qp" if refiner is None else refiner.name
    streamed = env.moving_obstacles() if world == "privileged" else []
    sent = {name: env.obstacle_pose(name) for name in streamed}  # what the policy was told
    recorder = None if video is None else VideoRecorder(env, video)
    dense = DenseTrack(env, recording.proprio_hz, recording.wrist_hz)
    motion = MotionWatch(env)
    grasped = _GraspJudge(env)
    ticks, spent = _run_ticks(env, family.horizon, runner, recording, sent, (dense, motion, grasped), recorder)
    _settle(env, runner, recorder)
    if recorder is not None:
        recorder.close()
        rec.video = str(video)
    rec.success = env.success()
    if not rec.success:
        rec.failure = grasped.verdict or _failure(runner, env.time >= family.horizon)
    _fill_timings(rec, runner, env.time, ticks, spent)
    _fill_tracks(rec, motion, dense)
    rec.wall_seconds = round(time.perf_counter() - started, 3)
    return rec


def _run_ticks(env: TaskEnv, horizon: float, runner: Policy, recording: Recording, sent: dict[str, np.ndarray],
               watches: tuple[DenseTrack, MotionWatch, _GraspJudge], recorder: VideoRecorder | None,
               ) -> tuple[int, list[float]]:  # fmt: skip
    """The control ticks until the policy is done or the horizon passes: (ticks, seconds per loop part)."""
    dense, motion, grasped = watches
    ticks, clock = 0, time.perf_counter
    spent = [0.0] * len(LOOP_PARTS)  # [s] per part, over the ticks (plain floats: no array per tick)
    while env.time < horizon and not runner.done:
        t0 = clock()
        obs = env.observe(cameras=runner.needs_cameras or (recording.keyframes and runner.plans_next),
                          wrist=runner.needs_wrist)  # fmt: skip
        t1 = clock()
        action = runner.act(obs)
        t2 = clock()
        env.step(action.q, action.dq, action.gripper)
        t3 = clock()
        ticks += 1
        if ticks % OBSTACLE_UPDATE_EVERY == 0:
            _refresh_moved(env, runner, sent)
        t4 = clock()
        dense.tick(ticks, action)
        motion.tick(ticks, action)
        grasped.watch(runner)
        if recorder is not None:
            recorder.tick(env, action.intent.step_text if action.intent is not None else "")
        t5 = clock()
        spent[0] += t1 - t0
        spent[1] += t2 - t1
        spent[2] += t3 - t2
        spent[3] += t4 - t3
        spent[4] += t5 - t4
    return ticks, spent


def _policy(name: str, world: str, env: TaskEnv, robot: RobotModel, coarse: CoarsePlanner,
            config: PolicyConfig | None, refiner: Refiner | None, instruction: str) -> Policy:  # fmt: skip
    """The registered policy ``name``, reset at the episode's start, knowing what ``world`` gives it.

    ``privileged``: the simulator's obstacles; ``table``: the cell's calibrated fixtures;
    ``perceived``: the fixtures and a world built from its own cameras.
    """
    extra: dict[str, Any] = {}
    if world == "privileged":
        obstacles = env.obstacles()
    else:
        from clapmpc.world.calibration import load_cell

        cell = load_cell()
        obstacles = cell.fixtures()
        if world == "perceived":
            from clapmpc.world.perceived import PerceivedWorld

            extra["world"] = PerceivedWorld(robot, cell)
    runner: Policy = POLICIES.load(name)(robot, coarse, config, obstacles, dt=env.dt, refiner=refiner, **extra)
    runner.reset(instruction, env.sim.q_arm, env.gripper_width())
    return runner


def _fill_tracks(rec: EpisodeRecord, motion: MotionWatch, dense: DenseTrack) -> None:
    """The record's motion metrics, TCP path and dense tracks."""
    for key, value in motion.metrics().items():
        setattr(rec, key, value)
    rec.tcp_path = motion.path()
    rec.proprio, rec.wrist, rec.waypoint_labels = dense.arrays(), dense.wrist_arrays(), dense.labels


def _settle(env: TaskEnv, policy: Policy, recorder: VideoRecorder | None) -> None:
    """:data:`SETTLE` seconds holding where the policy left the arm (no more planning), before scoring."""
    hold = policy.hold()
    settle_until = env.time + SETTLE
    while env.time < settle_until:
        env.step(hold.q, None, hold.gripper)
        if recorder is not None:
            recorder.tick(env, "")


def _refresh_moved(env: TaskEnv, policy: Policy, sent: dict[str, np.ndarray]) -> None:
    """Tell the policy the poses of the obstacles that moved since it was last told (``sent``)."""
    for name, before in sent.items():
        pose = env.obstacle_pose(name)
        if np.abs(pose[:3] - before[:3]).max() > MOVED:  # at rest, nothing to refresh
            policy.move_obstacle(name, pose)
            sent[name] = pose


def _fill_timings(rec: EpisodeRecord, policy: Policy, sim_seconds: float, ticks: int, spent: list[float]) -> None:
    """The record's steps, simulated time, ticks and latencies (coarse, fine, the loop's parts)."""
    rec.steps = [asdict(s) for s in policy.steps]
    rec.sim_seconds = round(sim_seconds, 3)
    rec.ticks = ticks
    lat = policy.latency
    rec.coarse_calls = len(lat.coarse_ms)
    rec.coarse_ms_per_call = round(float(np.mean(lat.coarse_ms)), 3) if lat.coarse_ms else 0.0
    rec.fine_us_per_tick = round(float(np.median(lat.fine_us)), 2) if lat.fine_us else 0.0
    rec.refiner_calls = len(lat.refiner_ms)
    rec.refiner_ms_per_call = round(float(np.mean(lat.refiner_ms)), 3) if lat.refiner_ms else 0.0
    rec.world_updates = len(lat.world_ms)
    rec.world_ms_per_update = round(float(np.mean(lat.world_ms)), 3) if lat.world_ms else 0.0
    rec.wrist_refreshes = len(lat.wrist_ms)
    rec.wrist_ms_per_refresh = round(float(np.mean(lat.wrist_ms)), 3) if lat.wrist_ms else 0.0
    rec.resyncs = int(getattr(getattr(policy, "fine", None), "resyncs", 0))
    rec.loop_us_per_tick = {k: round(1e6 * s / max(ticks, 1), 2) for k, s in zip(LOOP_PARTS, spent, strict=True)}


def run_guarded(
    family: TaskFamily, robot: RobotModel, variation: int, seed: int, planner: PlannerFactory, planner_name: str,
    **kw: Any,
) -> EpisodeRecord:  # fmt: skip
    """:func:`run_episode`, with an error inside the episode turned into a failed record.

    A spec or name error is the run's, not the episode's (every episode would fail the same
    way): it propagates.
    """
    try:
        return run_episode(family, robot, variation, seed, planner, **kw)
    except (SpecError, UnknownNameError):
        raise
    except Exception as exc:  # a planner or solver error ends this episode, not the run
        level = family.variations[variation].level
        rec = EpisodeRecord.failed(exc, family.family, variation, level, seed, robot.name, planner_name)
        refiner = kw.get("refiner")
        rec.refiner = "qp" if refiner is None else refiner.name
        rec.world = world_for(planner, kw.get("world"))
        rec.phrasing = kw.get("phrasing", "train")
        return rec


def _failure(policy: Policy, out_of_time: bool) -> str:
    if policy.failure is not None:
        return _STATUS_FAILURE.get(policy.failure, policy.failure)
    return "timeout" if out_of_time else "goal_not_met"


class _KeyframeTap:
    """Passes a planner's calls through and keeps each call's observation, intent and memory."""

    def __init__(self, planner: CoarsePlanner, sink: list[KeyFrame]):
        self.inner = planner
        self.sink = sink
        self.name = planner.name
        self.uses_cameras = planner.uses_cameras

    def __getattr__(self, name: str) -> Any:  # the planner's other attributes (replan_seconds …)
        return getattr(self.inner, name)

    def reset(self, instruction: str) -> None:
        self.inner.reset(instruction)

    def plan(self, obs: Observation) -> Intent | list[Intent] | None:
        return self._keep(obs, self.inner.plan(obs))

    def replan(self, obs: Observation) -> Intent | list[Intent] | None:
        return self._keep(obs, self.inner.replan(obs))

    def _keep(self, obs: Observation, out: Intent | list[Intent] | None) -> Intent | list[Intent] | None:
        memory = list(getattr(self.inner, "memory", []))
        for intent in [] if out is None else [out] if isinstance(out, Intent) else out:
            intent.metadata[KEYFRAME] = len(self.sink)  # the dense tracks name the active intent by it
            self.sink.append(KeyFrame(obs, intent, memory))
        return out


class _GraspJudge:
    """After each grasp the policy completes: did it close on nothing, or on the wrong object?"""

    def __init__(self, env: TaskEnv):
        self.env = env
        self.wanted = {s.object for s in env.task.plan if s.primitive == "grasp"}
        self.seen = 0
        self.verdict: str | None = None

    def watch(self, policy: Policy) -> None:
        if len(policy.steps) == self.seen:
            return
        for step in policy.steps[self.seen :]:
            if step.primitive == Primitive.GRASP.value and step.status == "reached" and self.verdict is None:
                self.verdict = self._judge()
        self.seen = len(policy.steps)

    def _judge(self) -> str | None:
        env = self.env
        tcp = env.sim.tcp_pose()[:3, 3]
        near = {name: float(np.linalg.norm(env.object_pose(name)[:3, 3] - tcp)) for name in env.task.scene.objects}
        closest = min(near, key=near.__getitem__) if near else None
        if closest is not None and near[closest] < GRASPED_WITHIN and closest not in self.wanted:
            return "wrong_object"
        if env.robot.gripper is not None and env.gripper_width() < CLOSED_ON_NOTHING:
            return "grasp_miss"
        return None
