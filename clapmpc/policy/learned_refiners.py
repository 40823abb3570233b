"""The learned refiners at run time: :class:`~clapmpc.fine.refiner.Refiner` wrappers of the trained networks.

The fine stage reads a refinement's last pose as the refined pose of the waypoint being tracked
(it moves that waypoint and the later ones by the rigid :func:`~clapmpc.fine.refiner.correction`
between the two), so both refiners express what they know about the key pose as a correction
``C`` of it and return ``C`` applied to the tracked waypoint (on the key waypoint itself, the
refined key pose).

* :class:`ResidualRefiner` (``residual``, 10 Hz): ``C`` a bounded translation and turn about the
  world z (the tool's tilt kept) predicted by the network; ``Refinement(poses=(1, 4, 4))``, with
  the gripper width corrected on the key waypoint where the intent commands one (NaN otherwise).
  It corrects grasps and places, the primitives its validation measures (on pulls at unseen
  handles it did harm: 5/8 against 8/8 on L3), and leaves the others to the QP.
  It re-evaluates the correction on the leg before the key pose (the pre-grasp, the pose above);
  on the final leg it keeps the last one (a correction that moved at every call near contact
  kept the TCP from settling), unless the intent starts there.
* :class:`DiffusionRefiner` (``diffusion``, a chunk every 0.2 s): the H sampled states as world
  TCP poses 0.1 s apart (the current TCP moved by each state and turned by its yaw about the world
  z), with their widths, then the tracked waypoint moved by ``C``: the correction of the key pose to
  where the chunk comes to rest when it does so near the key pose (the demonstrations' chunks stop
  at the key pose), else none. The chunk of a place, a push or a pull goes no farther along the
  approach than the key pose (what it meets there: a place's support, the table behind a pushed
  object, a drawer's front); a press's may (a button gives). On the last leg of a press, push or
  pull it runs straight along the approach (a chunk that wandered across a handle bar came down
  onto it and the hand was pushed up into the next drawer's handle), and its rest keeps the key
  pose's depth along the approach and its height.
  Its last width is NaN: the primitive closes or opens the gripper as it commands.
  :class:`UnfilteredDiffusionRefiner` (``diffusion_unfiltered``, also
  ``DiffusionRefiner(collision=False)``) is the ablation whose chunk the QP tracks without its
  collision rows.

Both read their inputs through :func:`~clapmpc.coarse.refiner_inputs.refiner_features`, the function
their training used, run on one thread under ``torch.inference_mode``, reuse their input buffers
and embed a step text once per intent. Any input (an empty cloud, no wrist camera, NaN depth)
gives a finite, orthonormal, bounded refinement; a key, waypoint or TCP pose that is not finite
gives none (the primitive's waypoints as they are).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from clapmpc.coarse.checkpoint import load_model
from clapmpc.coarse.refiner_diffusion import DiffusionRefinerNet
from clapmpc.coarse.refiner_inputs import (
    INTENT_DIM,
    KEY_PRIMITIVES,
    MAP_CHANNELS,
    MAP_SIZE,
    RefinerFeatures,
    refiner_features,
)
from clapmpc.coarse.refiner_residual import ResidualRefinerNet
from clapmpc.errors import CheckpointError
from clapmpc.fine.refiner import APPROACH_LABELS, Refinement, RefinerInput, correction
from clapmpc.geometry.se3 import TOOL_ALONG_Z, rz
from clapmpc.intent import Primitive
from clapmpc.robot.model import RobotModel

DEFAULT_OPEN = 0.08  # [m] the gripper's opening when the robot has no gripper spec
REST = 0.003  # [m] a chunk whose last two states are closer than this comes to rest
RESISTED = (Primitive.PRESS, Primitive.PUSH, Primitive.PULL)  # their key pose meets something that resists
STOPPED = (Primitive.PLACE, Primitive.PUSH, Primitive.PULL)  # their chunk goes no farther along the approach
KEY_RADIUS = 0.05  # [m] … and its rest is taken for the key pose only this close to the expanded one


@contextmanager
def one_thread() -> Iterator[None]:
    """Torch on one thread inside the block (the caller's setting restored after)."""
    before = torch.get_num_threads()
    if before != 1:
        torch.set_num_threads(1)
    try:
        yield
    finally:
        if before != 1:
            torch.set_num_threads(before)


def _load(directory: str | Path, name: str, cls: type) -> tuple[Any, dict[str, Any]]:
    directory = Path(directory)
    if not directory.is_dir():
        raise CheckpointError(f"{directory}: no such checkpoint folder (train with `clapmpc train refiner`)")
    model, extra = load_model(directory, name)
    if not isinstance(model, cls):
        raise CheckpointError(f"{directory / (name + '.json')}: holds a {type(model).__name__}, not a {cls.__name__}")
    return model, extra


def _open_width(robot: RobotModel) -> float:
    return float(robot.spec.gripper.open_width) if robot.spec.gripper is not None else DEFAULT_OPEN


class _LearnedRefiner:
    """What both learned refiners share: features into reused buffers, the step sentence cached per intent."""

    needs_local = True

    def __init__(self, model: Any, robot: RobotModel):
        self.model = model
        self.open_width = _open_width(robot)
        self._features = RefinerFeatures(
            np.zeros((MAP_CHANNELS, MAP_SIZE, MAP_SIZE), dtype=np.float32), np.zeros(INTENT_DIM, dtype=np.float32)
        )
        self._map = torch.from_numpy(self._features.local_map)[None]  # views of the buffers
        self._intent = torch.from_numpy(self._features.intent)[None]
        self._sentences: dict[str, torch.Tensor] = {}

    def reset(self) -> None:
        self._sentences.clear()

    def _inputs(self, inp: RefinerInput) -> bool:
        """Fill the input buffers from ``inp``; False when its poses are not finite (nothing to refine)."""
        poses = (inp.key_pose, inp.waypoint_pose, inp.T_world_tcp)
        if not all(np.all(np.isfinite(np.asarray(p, dtype=float))) for p in poses):
            return False
        local = inp.local
        points = local.points if local is not None else np.zeros((0, 3))
        colors = local.colors if local is not None else np.zeros((0, 3), dtype=np.uint8)
        refiner_features(points, colors, local.wrist if local is not None else None, inp.T_world_tcp,
                         float(inp.gripper), inp.key_pose, inp.intent.primitive.value, inp.waypoint,
                         self._features)  # fmt: skip
        return True

    @staticmethod
    def _on_key(inp: RefinerInput) -> bool:
        """Is the waypoint tracked the key waypoint (the last refined label of its primitive)?"""
        return inp.waypoint == APPROACH_LABELS.get(inp.intent.primitive, (inp.waypoint,))[-1]

    def _sentence(self, text: str) -> torch.Tensor:
        if text not in self._sentences:
            self._sentences[text] = self.model.encoder.sentence([text])
        return self._sentences[text]


class ResidualRefiner(_LearnedRefiner):
    """The residual refiner (see the module docstring)."""

    name = "residual"
    rate_hz = 10.0

    def __init__(self, model: ResidualRefinerNet, robot: RobotModel):
        super().__init__(model, robot)
        self.bounds = np.asarray(model.config.bounds, dtype=float)
        self._corrected = False

    @classmethod
    def load(cls, directory: str | Path, robot: RobotModel) -> ResidualRefiner:
        """The ``residual`` model of a checkpoint folder.

        Raises:
            CheckpointError: a missing, corrupt or mismatched model file.
        """
        return cls(_load(directory, "residual", ResidualRefinerNet)[0], robot)

    def __repr__(self) -> str:
        c = self.model.config
        return f"ResidualRefiner(max_shift={c.max_shift}, max_yaw_deg={c.max_yaw_deg}, max_width={c.max_width})"

    def reset(self) -> None:
        super().reset()
        self._corrected = False  # this intent's waypoints already carry a correction

    def refine(self, inp: RefinerInput) -> Refinement | None:
        if inp.intent.primitive.value not in KEY_PRIMITIVES:
            return None  # validated on grasps and places only; on unseen handles and buttons it did harm
        if self._corrected and self._on_key(inp):
            return None  # on the final leg to the key pose the last correction holds: no jitter at contact
        if not self._inputs(inp):
            return None
        self._corrected = True
        with one_thread(), torch.inference_mode():
            delta = self.model.correction(self._map, self._intent, self._sentence(inp.intent.step_text))[0]
        d = np.clip(np.nan_to_num(delta.numpy().astype(float)), -self.bounds, self.bounds)
        key = np.asarray(inp.key_pose, dtype=float)
        refined = key.copy()
        refined[:3, 3] += d[:3]
        if abs(key[2, 2]) >= TOOL_ALONG_Z:
            refined[:3, :3] = rz(float(d[3])) @ key[:3, :3]
        pose = correction(key, refined) @ np.asarray(inp.waypoint_pose, dtype=float)
        width = inp.intent.gripper_width
        gripper = np.nan
        if width is not None and self._on_key(inp):
            gripper = float(np.clip(width + d[4], 0.0, self.open_width))
        return Refinement(pose[None], np.array([gripper]))


class DiffusionRefiner(_LearnedRefiner):
    """The diffusion refiner (see the module docstring); ``collision=False``: the unfiltered ablation.

    Args:
        model: the trained network.
        robot: the robot (its gripper's opening bounds the widths).
        collision: track the chunk with the QP's collision rows.
        seed: of the sampler's noise, drawn again from it at every :meth:`reset`.
    """

    rate_hz = 5.0

    def __init__(self, model: DiffusionRefinerNet, robot: RobotModel, collision: bool = True, seed: int = 0):
        super().__init__(model, robot)
        self.collision, self.seed = collision, seed
        self.name = "diffusion" if collision else "diffusion_unfiltered"
        self.spacing = float(model.config.spacing)
        self._generator = torch.Generator().manual_seed(seed)

    @classmethod
    def load(cls, directory: str | Path, robot: RobotModel, collision: bool = True) -> DiffusionRefiner:
        """The ``diffusion`` model of a checkpoint folder.

        Raises:
            CheckpointError: a missing, corrupt or mismatched model file.
        """
        return cls(_load(directory, "diffusion", DiffusionRefinerNet)[0], robot, collision)

    def __repr__(self) -> str:
        c = self.model.config
        return (f"DiffusionRefiner(horizon={c.horizon}, spacing={c.spacing}, steps={c.inference_steps}, "
                f"collision={self.collision})")  # fmt: skip

    def reset(self) -> None:
        super().reset()
        self._generator.manual_seed(self.seed)

    def refine(self, inp: RefinerInput) -> Refinement | None:
        if not self._inputs(inp):
            return None
        with one_thread(), torch.inference_mode():
            cond = self.model.condition(self._map, self._intent, self._sentence(inp.intent.step_text))
            chunk = self.model.sample(cond, self._generator)[0]
        c = np.nan_to_num(chunk.numpy().astype(float))
        now = np.asarray(inp.T_world_tcp, dtype=float)
        poses = np.repeat(now[None], len(c) + 1, axis=0)
        poses[:-1, :3, 3] += c[:, :3]
        for h, dyaw in enumerate(c[:, 3]):
            poses[h, :3, :3] = rz(float(dyaw)) @ now[:3, :3]
        key = np.asarray(inp.key_pose, dtype=float)
        a = np.asarray(inp.intent.approach, dtype=float)
        a /= np.linalg.norm(a)
        primitive = inp.intent.primitive
        along = (poses[:-1, :3, 3] - key[:3, 3]) @ a
        past = np.maximum(along, 0.0) if primitive in STOPPED else np.zeros_like(along)  # into what it meets there
        if primitive in RESISTED and self._on_key(inp):  # the last leg: straight along the approach
            poses[:-1, :3, 3] = key[:3, 3] + (along - past)[:, None] * a
        else:
            poses[:-1, :3, 3] -= past[:, None] * a
        end = poses[-2].copy()
        if primitive in RESISTED:  # contact stops the TCP short: its depth along the approach stays,
            end[:3, 3] -= float((end[:3, 3] - key[:3, 3]) @ a) * a
            end[2, 3] = key[2, 3]  # and its height (a handle's neighbours lie above and below it)
        rests = np.linalg.norm(c[-1, :3] - c[-2, :3]) < REST
        C = correction(key, end) if rests and np.linalg.norm(end[:3, 3] - key[:3, 3]) < KEY_RADIUS else np.eye(4)
        poses[-1] = C @ np.asarray(inp.waypoint_pose, dtype=float)
        gripper = np.append(np.clip(c[:, 4], 0.0, self.open_width), np.nan)
        return Refinement(poses, gripper, self.spacing, self.collision)


class UnfilteredDiffusionRefiner(DiffusionRefiner):
    """The ``diffusion_unfiltered`` ablation: :class:`DiffusionRefiner` with ``collision=False``."""

    def __init__(self, model: DiffusionRefinerNet, robot: RobotModel, collision: bool = False, seed: int = 0):
        super().__init__(model, robot, collision, seed)

    @classmethod
    def load(cls, directory: str | Path, robot: RobotModel, collision: bool = False) -> DiffusionRefiner:
        """The ``diffusion`` model of a checkpoint folder, tracked without collision rows.

        Raises:
            CheckpointError: a missing, corrupt or mismatched model file.
        """
        return cls(_load(directory, "diffusion", DiffusionRefinerNet)[0], robot, collision)
