"""A short joint-space motion in MuJoCo: ruckig references tracked by the position actuators."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from clapmpc.fine.reference import JointReference
from clapmpc.robot.check import MujocoRobot
from clapmpc.robot.model import RobotModel
from clapmpc.sim.render import FrameRenderer, write_video
from clapmpc.sim.robot_scene import OVERVIEW_CAMERA, robot_on_floor

VIDEO_FPS = 25


@dataclass(frozen=True)
class MotionResult:
    """How well the simulated arm followed the reference."""

    robot: str
    waypoints: int
    sim_seconds: float
    max_tracking_error: float  # [rad], simulated joints vs the reference
    final_error: float  # [rad], simulated joints vs the last waypoint
    within_limits: bool
    video: str | None


def waypoints_around_home(robot: RobotModel, count: int, seed: int = 0) -> list[np.ndarray]:
    """Configurations reached from home by moving each joint up to 40 % of its range."""
    rng = np.random.default_rng(seed)
    span = robot.upper - robot.lower
    lo, hi = robot.lower + 0.05 * span, robot.upper - 0.05 * span
    out = [
        np.clip(robot.home + rng.uniform(-0.2, 0.2, robot.dof) * np.minimum(span, 2 * np.pi), lo, hi)
        for _ in range(count)
    ]
    return [*out, robot.home.copy()]


def run_motion(robot: RobotModel, waypoints: list[np.ndarray], video: str | Path | None = None) -> MotionResult:
    """Track ``waypoints`` in turn, each reached at rest, through the MuJoCo actuators."""
    sim = MujocoRobot(robot, robot_on_floor(robot) if video is not None else None)
    sim.set_state(robot.home)
    dt = sim.model.opt.timestep
    ref = JointReference(
        robot.velocity_limits, robot.acceleration_limits, robot.jerk_limits, dt, robot.lower, robot.upper
    )
    ref.reset(robot.home)
    renderer = FrameRenderer(sim.model) if video is not None else None
    frames: list[np.ndarray] = []
    every = max(1, round(1.0 / (VIDEO_FPS * dt)))
    worst, steps, inside = 0.0, 0, True
    for target in waypoints:
        ref.set_target(target)
        settle = 0
        while settle < int(0.3 / dt):  # hold the target 0.3 s once the reference has arrived
            q_ref, dq_ref = ref.step()
            sim.command_arm(q_ref, dq_ref)
            mujoco.mj_step(sim.model, sim.data)
            q = sim.q_arm
            worst = max(worst, float(np.abs(q - q_ref).max()))
            inside &= bool(np.all(q >= robot.lower - 1e-3) and np.all(q <= robot.upper + 1e-3))
            settle += ref.finished
            if renderer is not None and steps % every == 0:
                frames.append(renderer.render(sim.data, OVERVIEW_CAMERA))
            steps += 1
    final = float(np.abs(sim.q_arm - waypoints[-1]).max())
    path = None
    if renderer is not None and video is not None:
        renderer.close()
        path = str(write_video(frames, video, VIDEO_FPS))
    return MotionResult(robot.name, len(waypoints), steps * dt, worst, final, inside, path)
