"""The flat baseline planner: one network from the views, the instruction and the TCP to a motion chunk.

Every ``horizon · spacing`` seconds (the policy's ``plan_every``, from ``replan_seconds``) the flat
policy (:class:`~clapmpc.coarse.flat_policy.FlatPolicyNet`) samples a chunk of H TCP states
relative to the TCP now; they become H short REACH intents (position, yaw about the world z, the
gripper width) that the QP fine stage tracks with its limits and collision rows, exactly as it
tracks every other planner's intents. There is no step decomposition, no keypoint and no notion
of "done": the episode's horizon ends it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from clapmpc.coarse.checkpoint import load_model
from clapmpc.coarse.flat_policy import FLAT_MODELS
from clapmpc.coarse.proprio import PROPRIO_DIM, tcp_proprio
from clapmpc.errors import CheckpointError, ObservationError
from clapmpc.geometry.pointcloud import fuse_cameras
from clapmpc.geometry.se3 import rz
from clapmpc.geometry.views import render_views
from clapmpc.geometry.workspace import DEFAULT_WORKSPACE
from clapmpc.intent import Intent, Primitive
from clapmpc.observation import Observation
from clapmpc.robot.model import RobotModel

MAX_WIDTH = 0.08  # [m] the chunk's gripper widths are clipped to [0, MAX_WIDTH]


class FlatPlanner:
    """A :class:`~clapmpc.policy.planner.CoarsePlanner` whose every call is one sampled motion chunk."""

    name = "flat"
    uses_cameras = True

    def __init__(self, model: Any, robot: RobotModel, seed: int = 0):
        self.model, self.robot = model, robot
        self.horizon = int(model.config.horizon)
        self.spacing = float(model.config.spacing)
        self.replan_seconds = self.horizon * self.spacing  # the policy's plan_every, in seconds
        self.seed = seed
        self.reset("")

    @classmethod
    def load(cls, directory: str | Path, robot: RobotModel) -> FlatPlanner:
        """The flat policy of a checkpoint folder (``flat.json`` + ``flat.safetensors``).

        Raises:
            CheckpointError: a missing, corrupt or mismatched model file.
        """
        directory = Path(directory)
        if not (directory / "flat.json").is_file():
            raise CheckpointError(
                f"{directory / 'flat.json'}: no flat policy here (train it with `clapmpc train flat`)"
            )
        model, _ = load_model(directory, "flat", FLAT_MODELS)
        if int(getattr(model.config, "proprio_dim", 0)) != PROPRIO_DIM:
            raise CheckpointError(f"{directory / 'flat.json'}: another proprio layout than {PROPRIO_DIM} values")
        return cls(model, robot)

    def reset(self, instruction: str) -> None:
        self.instruction = instruction
        self.calls = 0
        self._generator = torch.Generator().manual_seed(self.seed)  # one sampling stream per episode

    @torch.no_grad()
    def plan(self, obs: Observation) -> list[Intent]:
        """H REACH intents from the chunk sampled under the current views (rotation about world z)."""
        if not obs.cameras:
            raise ObservationError("the flat planner needs camera views in the observation on planning ticks")
        size = int(self.model.config.image_size)
        views = render_views(fuse_cameras(obs.cameras, DEFAULT_WORKSPACE), DEFAULT_WORKSPACE, size, allow_empty=True)
        T_now = self.robot.tcp_pose(obs.q, obs.gripper)
        proprio = torch.as_tensor(tcp_proprio(T_now, obs.gripper))[None]
        text = [obs.instruction or self.instruction]
        chunk = self.model.predict(views.normalized(), views.valid, text, proprio, self._generator)[0].double().numpy()
        self.calls += 1
        return [self._intent(T_now, state, h) for h, state in enumerate(chunk)]

    def _intent(self, T_now: np.ndarray, state: np.ndarray, h: int) -> Intent:
        T = np.eye(4)
        T[:3, :3] = rz(float(state[3])) @ T_now[:3, :3]
        T[:3, 3] = T_now[:3, 3] + state[:3]
        width = float(np.clip(state[4], 0.0, MAX_WIDTH))
        return Intent(Primitive.REACH, T, gripper_width=width, step_text=f"flat chunk {h + 1}/{self.horizon}",
                      timeout=2 * self.spacing + 0.5)  # fmt: skip

    def replan(self, obs: Observation) -> list[Intent]:
        return self.plan(obs)
