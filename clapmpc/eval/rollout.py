"""One evaluation episode: a :class:`CoarseToFinePolicy` acting in a task environment.

The policy sees only what a real robot would give it (camera views at planning ticks,
proprioception, the instruction). The evaluator alone reads privileged state, to score the
episode and to name what went wrong: ``wrong_object``, ``grasp_miss``, ``collision``,
``unreachable``, ``timeout``, ``low_confidence`` or ``goal_not_met``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clapmpc.intent import Primitive
from clapmpc.policy.planner import CoarsePlanner
from clapmpc.policy.runtime import CoarseToFinePolicy, PolicyConfig
from clapmpc.robot.model import RobotModel
from clapmpc.sim.env import TaskEnv
from clapmpc.sim.episode import OBSTACLE_UPDATE_EVERY, SETTLE, VideoRecorder
from clapmpc.sim.task_spec import TaskFamily

CLOSED_ON_NOTHING = 0.003  # [m] a gripper this closed after a grasp holds nothing
GRASPED_WITHIN = 0.04  # [m] an object this close to the TCP after a grasp is the one grasped
FAILURES = ("wrong_object", "grasp_miss", "collision", "unreachable", "timeout", "low_confidence", "goal_not_met",
            "error")  # fmt: skip
_STATUS_FAILURE = {"blocked": "collision", "infeasible": "collision", "unreachable": "unreachable"}

PlannerFactory = Callable[[TaskEnv], CoarsePlanner]


@dataclass
class EpisodeRecord:
    """One episode's outcome, as written to ``episodes.jsonl``."""

    task: str
    variation: int
    level: str
    seed: int
    robot: str
    planner: str
    instruction: str
    success: bool = False
    failure: str | None = None
    steps: list[dict[str, Any]] = field(default_factory=list)
    sim_seconds: float = 0.0
    wall_seconds: float = 0.0
    coarse_ms_per_call: float = 0.0
    coarse_calls: int = 0
    fine_us_per_tick: float = 0.0
    ticks: int = 0
    video: str | None = None
    error: str | None = None  # the message, when an error ended the episode

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def run_policy_episode(
    family: TaskFamily,
    robot: RobotModel,
    variation: int,
    seed: int,
    planner: PlannerFactory,
    config: PolicyConfig | None = None,
    video: str | Path | None = None,
) -> EpisodeRecord:
    """Run one episode of ``family`` (variation, seed) with a planner built by ``planner(env)``.

    The factory gets the environment so the oracle can read privileged state; a learned
    planner ignores it. Deterministic: the same arguments give the same record, timings aside.
    """
    t0 = time.perf_counter()
    env = TaskEnv(family, robot, variation, seed)
    coarse = planner(env)
    period = getattr(coarse, "replan_seconds", 0.0)
    if config is None and period:  # token mode: re-plan every K·H control steps
        config = PolicyConfig(plan_every=max(1, round(period / env.dt)))
    policy = CoarseToFinePolicy(robot, coarse, config, env.obstacles(), dt=env.dt)
    policy.reset(env.task.instruction, env.sim.q_arm, env.gripper_width())
    moving = env.moving_obstacles()
    recorder = None if video is None else VideoRecorder(env, video)
    rec = EpisodeRecord(family.family, variation, env.task.level, seed, robot.name, coarse.name, env.task.instruction)
    grasped = _GraspJudge(env)
    ticks = 0
    while env.time < family.horizon and not policy.done:
        obs = env.observe(cameras=policy.needs_cameras)
        action = policy.act(obs)
        env.step(action.q, action.dq, action.gripper)
        ticks += 1
        if ticks % OBSTACLE_UPDATE_EVERY == 0:
            for name in moving:
                policy.move_obstacle(name, env.obstacle_pose(name))
        grasped.watch(policy)
        if recorder is not None:
            recorder.tick(env, action.intent.step_text if action.intent is not None else "")
    hold_q, hold_gripper = policy.fine.q.copy(), policy.fine.gripper  # no more planning: hold where it is
    settle_until = env.time + SETTLE
    while env.time < settle_until:
        env.step(hold_q, None, hold_gripper)
        if recorder is not None:
            recorder.tick(env, "")
    if recorder is not None:
        recorder.close()
        rec.video = str(video)
    rec.success = env.success()
    rec.steps = [asdict(s) for s in policy.steps]
    rec.sim_seconds = round(env.time, 3)
    rec.ticks = ticks
    lat = policy.latency
    rec.coarse_calls = len(lat.coarse_ms)
    rec.coarse_ms_per_call = round(float(np.mean(lat.coarse_ms)), 3) if lat.coarse_ms else 0.0
    rec.fine_us_per_tick = round(float(np.median(lat.fine_us)), 2) if lat.fine_us else 0.0
    if not rec.success:
        rec.failure = grasped.verdict or _failure(policy, env.time >= family.horizon)
    rec.wall_seconds = round(time.perf_counter() - t0, 3)
    return rec


def _failure(policy: CoarseToFinePolicy, out_of_time: bool) -> str:
    if policy.failure is not None:
        return _STATUS_FAILURE.get(policy.failure, policy.failure)
    return "timeout" if out_of_time else "goal_not_met"


class _GraspJudge:
    """After each grasp the policy completes: did it close on nothing, or on the wrong object?"""

    def __init__(self, env: TaskEnv):
        self.env = env
        self.wanted = {s.object for s in env.task.plan if s.primitive == "grasp"}
        self.seen = 0
        self.verdict: str | None = None

    def watch(self, policy: CoarseToFinePolicy) -> None:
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
