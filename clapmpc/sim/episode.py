"""One episode: a planner's intents tracked by the fine stage in a task environment."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw

from clapmpc.fine.stage import FineConfig, FineStage, RobotState, Status
from clapmpc.robot.model import RobotModel
from clapmpc.sim.env import KeyFrame, TaskEnv
from clapmpc.sim.oracle import OraclePlanner
from clapmpc.sim.render import FrameRenderer, write_video
from clapmpc.sim.task_spec import TaskFamily

OBSTACLE_UPDATE_EVERY = 10  # ticks between updates of the moving obstacles' poses
SETTLE = 0.5  # [s] of simulation after the last intent, before success is checked


@dataclass
class EpisodeResult:
    task: str
    variation: int
    level: str
    seed: int
    success: bool
    sim_seconds: float
    wall_seconds: float
    instruction: str = ""
    steps: list[dict[str, object]] = field(default_factory=list)  # per intent: text, status, seconds
    failure: str | None = None
    proprio: dict[str, np.ndarray] | None = None  # the low-rate trajectory, when asked for
    segments: dict[str, list[int]] | None = None  # entity → geom ids, when key frames are recorded

    def record(self) -> dict[str, object]:
        return {
            "task": self.task,
            "variation": self.variation,
            "level": self.level,
            "seed": self.seed,
            "success": self.success,
            "sim_seconds": round(self.sim_seconds, 3),
            "wall_seconds": round(self.wall_seconds, 3),
            "instruction": self.instruction,
            "failure": self.failure,
            "steps": self.steps,
        }


def run_episode(
    family: TaskFamily,
    robot: RobotModel,
    variation: int,
    seed: int,
    video: str | Path | None = None,
    fine: FineConfig | None = None,
    keyframes: list[Any] | None = None,
    proprio_hz: float | None = None,
) -> EpisodeResult:
    """Run the oracle planner through the fine stage until the plan ends or the horizon passes.

    With ``keyframes`` (a list), each key frame's camera observation, the intent planned from it
    and the planner's memory of completed steps are appended to it; with ``proprio_hz``,
    ``result.proprio`` holds the joint trajectory at that rate.
    """
    t0 = time.perf_counter()
    env = TaskEnv(family, robot, variation, seed)
    stage = FineStage(robot, env.obstacles(), fine, dt=env.dt)
    moving = env.moving_obstacles()
    planner = OraclePlanner(env)
    planner.reset(env.task.instruction)
    recorder = _video(env, video)
    result = EpisodeResult(family.family, variation, env.task.level, seed, False, 0.0, 0.0, env.task.instruction)
    if keyframes is not None:
        result.segments = env.segments()
    ticks = 0
    every = max(1, round(1.0 / (proprio_hz * env.dt))) if proprio_hz else 0
    track: dict[str, list[Any]] = {"t": [], "q": [], "dq": [], "gripper": []}
    while env.time < family.horizon:
        obs = env.observe(cameras=keyframes is not None)
        intent = planner.plan(obs)
        if intent is None:
            break
        if keyframes is not None:
            keyframes.append(KeyFrame(obs, intent, list(planner.memory)))
        stage.set_intent(intent)
        start = env.time
        while env.time < family.horizon:
            cmd = stage.step(RobotState(env.sim.q_arm, None, env.gripper_width()))  # fingers where they are
            env.step(cmd.q, cmd.dq, cmd.gripper_width)
            ticks += 1
            if every and ticks % every == 0:
                track["t"].append(env.time)
                track["q"].append(env.sim.q_arm)
                track["dq"].append(env.sim.data.qvel[robot.arm.mj_dof].copy())
                track["gripper"].append(env.gripper_width())
            if ticks % OBSTACLE_UPDATE_EVERY == 0:
                for name in moving:
                    stage.move_obstacle(name, env.obstacle_pose(name))
            if recorder is not None:
                recorder.tick(env, intent.step_text)
            if cmd.status in (Status.REACHED, Status.BLOCKED, Status.UNREACHABLE):
                break
        result.steps.append(
            {"text": intent.step_text, "status": stage.status.value, "seconds": round(env.time - start, 3)}
        )
        if stage.status is not Status.REACHED:
            result.failure = stage.status.value if env.time < family.horizon else "timeout"
            break
    settle_until = env.time + SETTLE
    hold = stage.step()
    while env.time < settle_until:
        env.step(hold.q, None, hold.gripper_width)
        if recorder is not None:
            recorder.tick(env, "")
    result.success = env.success()
    if result.success:
        result.failure = None  # a step that stalled after the goal was already met (a door open enough)
    elif result.failure is None:
        result.failure = "timeout" if env.time >= family.horizon else "predicate"
    result.sim_seconds = env.time
    if every:
        result.proprio = {k: np.asarray(v, dtype=float) for k, v in track.items()}
    if recorder is not None:
        recorder.close()
    result.wall_seconds = time.perf_counter() - t0
    return result


def _video(env: TaskEnv, path: str | Path | None) -> VideoRecorder | None:
    return None if path is None else VideoRecorder(env, path)


class VideoRecorder:
    """Frames of the front camera with the instruction and the current step written on them."""

    def __init__(self, env: TaskEnv, path: str | Path):
        self.path = path
        self.renderer = FrameRenderer(env.model, 360, 480)
        self.every = max(1, round(1.0 / (25 * env.dt)))
        self.frames: list[np.ndarray] = []
        self.count = 0

    def tick(self, env: TaskEnv, step_text: str) -> None:
        if self.count % self.every == 0:
            frame = self.renderer.render(env.sim.data, "cam/left")
            self.frames.append(_caption(frame, env.task.instruction, step_text))
        self.count += 1

    def close(self) -> None:
        self.renderer.close()
        write_video(self.frames, self.path, 25)


def _caption(frame: np.ndarray, instruction: str, step: str) -> np.ndarray:
    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    draw.rectangle((0, 0, img.width, 34), fill=(0, 0, 0))
    draw.text((6, 3), instruction, fill=(255, 255, 255))
    draw.text((6, 18), f"step: {step}" if step else "", fill=(255, 220, 120))
    return np.asarray(img)
