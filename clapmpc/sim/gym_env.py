"""A Gymnasium environment over a task family: ``ManipulationEnv``.

Action: arm joint position targets [rad] followed by the gripper width [m]; one ``step`` is one
control tick (the physics step, 2 ms). Observation: ``q``, ``dq``, ``gripper`` and, when
``cameras=True``, each camera's ``rgb``, ``depth`` [m], ``segmentation`` (geom ids), ``K`` and
``T_world_cam`` (rendering costs ~3 × 45 ms on a CPU, so ask for it at key frames only with
``camera_every``). The instruction is in ``info["instruction"]``; ``info["privileged"]`` holds
the true object poses, which learned planners must not use.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from clapmpc.errors import UsageError
from clapmpc.robot.model import RobotModel
from clapmpc.sim.cameras import RESOLUTION
from clapmpc.sim.env import TaskEnv
from clapmpc.sim.task_spec import find_family


class ManipulationEnv(gym.Env[dict[str, Any], np.ndarray]):
    """One task family at one level; ``reset(seed=…)`` picks the variation and placements."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}  # noqa: RUF012 (gymnasium declares it so)

    def __init__(
        self,
        task: str = "pick_and_lift",
        robot: str | RobotModel = "panda",
        level: str = "L1",
        cameras: bool = True,
        camera_every: int = 1,
        render_mode: str | None = None,
    ):
        self.family = find_family(task)
        self.level = level
        self.variations = self.family.variations_at(level)
        self.robot = robot if isinstance(robot, RobotModel) else RobotModel.from_name(robot)
        self.cameras, self.camera_every, self.render_mode = cameras, max(1, camera_every), render_mode
        n = self.robot.dof
        g = self.robot.spec.gripper
        widths = (min(g.open_width, g.closed_width), max(g.open_width, g.closed_width)) if g else (0.0, 0.0)
        self.action_space: spaces.Box = spaces.Box(
            np.append(self.robot.lower, widths[0]), np.append(self.robot.upper, widths[1]), dtype=np.float64
        )
        obs: dict[str, spaces.Space[Any]] = {
            "q": spaces.Box(self.robot.lower, self.robot.upper, dtype=np.float64),
            "dq": spaces.Box(-np.inf, np.inf, (n,), dtype=np.float64),
            "gripper": spaces.Box(-np.inf, np.inf, (), dtype=np.float64),
        }
        if cameras:
            h, w = RESOLUTION
            cam = spaces.Dict({
                "rgb": spaces.Box(0, 255, (h, w, 3), dtype=np.uint8),
                "depth": spaces.Box(0.0, np.inf, (h, w), dtype=np.float32),
                "segmentation": spaces.Box(-1, np.iinfo(np.int32).max, (h, w), dtype=np.int32),
                "K": spaces.Box(-np.inf, np.inf, (3, 3), dtype=np.float64),
                "T_world_cam": spaces.Box(-np.inf, np.inf, (4, 4), dtype=np.float64),
            })  # fmt: skip
            obs["cameras"] = spaces.Dict({name: cam for name in ("front", "left", "right")})
        self.observation_space = spaces.Dict(obs)
        self.env: TaskEnv | None = None
        self._ticks = 0
        self._last_cameras: dict[str, Any] = {}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        variation = int(options.get("variation", self.np_random.integers(len(self.variations))))
        episode_seed = int(seed if seed is not None else self.np_random.integers(2**31))
        self.env = TaskEnv(self.family, self.robot, self.variations[variation % len(self.variations)], episode_seed)
        self._ticks = 0
        return self._obs(force_cameras=True), self._info()

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        if self.env is None:
            raise UsageError("ManipulationEnv.step: call reset() first")
        action = np.asarray(action, dtype=float)
        if action.shape != self.action_space.shape:
            expected = self.action_space.shape
            raise UsageError(f"ManipulationEnv.step: action of shape {action.shape}, expected {expected}")
        if not np.all(np.isfinite(action)):
            raise UsageError(f"ManipulationEnv.step: action must be finite, got {action.tolist()}")
        action = np.clip(action, self.action_space.low, self.action_space.high)
        self.env.step(action[:-1], None, float(action[-1]))
        self._ticks += 1
        success = self.env.success()
        truncated = self.env.time >= self.family.horizon
        return self._obs(), float(success), success, truncated, self._info()

    def _obs(self, force_cameras: bool = False) -> dict[str, Any]:
        assert self.env is not None
        want = self.cameras and (force_cameras or self._ticks % self.camera_every == 0)
        o = self.env.observe(cameras=want)
        out: dict[str, Any] = {"q": o.q, "dq": o.dq, "gripper": np.asarray(o.gripper, dtype=np.float64)}
        if self.cameras:
            if want:
                self._last_cameras = {
                    name: {
                        "rgb": c.rgb,
                        "depth": c.depth,
                        "segmentation": c.segmentation,
                        "K": c.K,
                        "T_world_cam": c.T_world_cam,
                    }
                    for name, c in o.cameras.items()
                }
            out["cameras"] = self._last_cameras
        return out

    def _info(self) -> dict[str, Any]:
        assert self.env is not None
        env = self.env
        return {
            "instruction": env.task.instruction,
            "variation": env.task.variation,
            "success": env.success(),
            "privileged": {name: env.object_pose(name) for name in env.task.scene.objects},
        }

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self.env is None:
            return None
        from clapmpc.sim.cameras import render_cameras

        return render_cameras(self.env.model, self.env.sim.data, ("cam/left",), (240, 320))["left"].rgb
