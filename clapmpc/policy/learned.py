"""The learned coarse planner: step planner → keypoint (and mask + grasp) → :class:`Intent`.

From the instruction and the memory of the steps before, the step planner writes each step
instruction ("grasp the red block") until it says done; the plan is carried out in support
order, so nothing is stacked on an object that is moved later (:mod:`clapmpc.coarse.plan_order`).
The keypoint model turns a step and the canonical views of the fused cameras into per-view
heatmaps, lifted to a 3D point; when a mask model is in the checkpoint, the best planar grasp
inside the referred object's mask gives the yaw and width of top-down grasps. How a step
becomes an intent (which primitive, whether the target is the keypoint or an offset from the
TCP, the rotation, the gripper command, the push/pull direction and travel) is read from the
step-template table that training measured on the demonstrations. A place "in" something aims
inside the cavity nearest its keypoint (:mod:`clapmpc.geometry.cavity`). Intents are in the
world frame and name no objects, so the planner drives any robot; the policy allows contacts
near the target (``PolicyConfig.auto_contacts``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from clapmpc.coarse.checkpoint import load_model
from clapmpc.coarse.plan_order import support_first
from clapmpc.coarse.step_understanding import understand
from clapmpc.coarse.templates import template_row
from clapmpc.coarse.understanding import Understanding
from clapmpc.errors import CheckpointError, EncoderMismatchError, LowConfidenceError, ObservationError, PlannerError
from clapmpc.fine.alignment import expand
from clapmpc.geometry.cavity import find_cavity, top_height_map
from clapmpc.geometry.lifting import lift_heatmaps, roi_box, zoom_workspace
from clapmpc.geometry.pointcloud import fuse_cameras
from clapmpc.geometry.se3 import TCP_DOWN, rz
from clapmpc.geometry.views import render_views
from clapmpc.geometry.workspace import DEFAULT_WORKSPACE
from clapmpc.intent import Intent, Primitive
from clapmpc.observation import Observation
from clapmpc.policy.posture import handle_posture
from clapmpc.robot.model import RobotModel

RETRACT_AFTER = (Primitive.PUSH, Primitive.PULL)  # sideways handle work: back home before the next step
STEP_TIMEOUT = 10.0  # [s]
LOOK_AGAIN = 2  # failed attempts at a sideways step that go back home before the next
MAX_PLAN = 16  # steps: a step planner that never says "done" stops here
INSIDE_WORDS = frozenset({"in", "into", "inside"})  # a place with one of these puts the object into a cavity


class LearnedPlanner:
    """A :class:`~clapmpc.policy.planner.CoarsePlanner` made of trained coarse models."""

    name = "learned"
    uses_cameras = True

    def __init__(
        self,
        planner: Any,
        keypoint: Any,
        templates: dict[str, dict[str, Any]],
        robot: RobotModel,
        mask: Any | None = None,
        zoom: tuple[Any, dict[str, Any]] | None = None,
    ):
        self.planner, self.keypoint, self.mask = planner, keypoint, mask
        self.zoom = zoom
        self.templates = templates
        self.robot = robot
        self.size = int(keypoint.config.image_size)
        self.workspace = DEFAULT_WORKSPACE
        self.reset("")

    @property
    def text_encoder(self) -> str:
        """The kind of text encoder the models use (``pretrained`` or ``trainable``)."""
        return str(self.planner.config.text.kind)

    @classmethod
    def load(cls, directory: str | Path, robot: RobotModel, text_encoder: str | None = None) -> LearnedPlanner:
        """The models of a checkpoint folder (``planner`` and ``keypoint`` required, ``mask`` optional).

        ``keypoint_zoom`` (the zoom stage) is used when present. Every model's manifest records its
        text encoder (``config.text.kind``); the step planner's must match ``text_encoder`` if given.

        Raises:
            CheckpointError: a missing, corrupt or mismatched model file.
            EncoderMismatchError: the step planner uses another text encoder than asked.
        """
        directory = Path(directory)
        if not directory.is_dir():
            raise CheckpointError(f"{directory}: no such checkpoint folder (train with `clapmpc train coarse`)")
        check_text_encoder(directory, text_encoder)
        planner, _ = load_model(directory, "planner")
        keypoint, extra = load_model(directory, "keypoint")
        templates = extra.get("templates")
        if not isinstance(templates, dict) or not templates:
            raise CheckpointError(f"{directory / 'keypoint.json'}: no step-template table in its extra data")
        mask = load_model(directory, "mask")[0] if (directory / "mask.json").is_file() else None
        zoom = None
        if (directory / "keypoint_zoom.json").is_file():
            model, zextra = load_model(directory, "keypoint_zoom")
            zoom = (model, zextra["zoom"])
        return cls(planner, keypoint, templates, robot, mask, zoom)

    # -- CoarsePlanner --------------------------------------------------------------------------
    def reset(self, instruction: str) -> None:
        self.instruction = instruction
        self.memory: list[str] = []
        self._last: str | None = None  # the step of the last intent issued
        self._last_primitive: Primitive | None = None
        self._last_approach: tuple[float, float, float] = (0.0, 0.0, -1.0)
        self._retract_pending = False
        self._look_again = False  # a retract after a failed attempt is under way
        self._attempt = 0  # of the current step: 0, then 1, 2 … after each re-plan
        self._written: tuple[str, list[str]] | None = None  # (instruction, its plan in support order)
        self.last_prediction: dict[str, Any] = {}
        self.understanding = Understanding()  # of the last instruction whose plan was written

    def plan(self, obs: Observation) -> Intent | list[Intent] | None:
        """The next step's intent (the previous one was carried out), or None when done; a handle move
        may come after a joint move to a posture it can start from (:func:`_with_posture`)."""
        if self._last is not None:
            self.memory.append(self._last)
            self._retract_pending = self._last_primitive in RETRACT_AFTER
            self._last = None
        if self._retract_pending:
            self._retract_pending = False
            return self._retract()
        if self._look_again:  # back home after a failed attempt: the step again, as its next attempt
            self._look_again = False
            return self._with_posture(self._step(obs), obs)
        self._attempt = 0
        return self._with_posture(self._step(obs), obs)

    def replan(self, obs: Observation) -> Intent | list[Intent] | None:
        """The step that failed, predicted again from the current views (the memory stays).

        A failed sideways step (a pull or push at a handle) first lets go, backs off along its
        approach and goes back home, up to ``LOOK_AGAIN`` times per step: the arm is then out of
        the views the keypoint is predicted from, and the next attempt starts where the
        demonstrations started.
        """
        self._last = None
        self._attempt += 1
        if self._last_primitive in RETRACT_AFTER and self._attempt <= LOOK_AGAIN:
            self._look_again = True
            here = self.robot.tcp_pose(obs.q, obs.gripper)
            let_go = Intent(Primitive.RELEASE, here, approach=self._last_approach, step_text="let go")
            return [let_go, self._retract()]
        return self._with_posture(self._step(obs), obs)

    # -- internals ------------------------------------------------------------------------------
    def _with_posture(self, intent: Intent | None, obs: Observation) -> Intent | list[Intent] | None:
        """A handle move the arm cannot start from where it is goes to a posture in joint space first
        (:func:`~clapmpc.policy.posture.handle_posture`, on the robot model alone)."""
        if intent is None or intent.primitive not in RETRACT_AFTER:
            return intent
        spec = self.robot.spec.gripper
        first = expand(intent, self.robot.tcp_pose(obs.q, obs.gripper), spec.open_width if spec else 0.0)[0]
        q = handle_posture(self.robot, np.asarray(obs.q, dtype=float), first.T_world_tcp, seed=self._attempt)
        if q is None:
            return intent
        move = Intent(
            Primitive.REACH, self.robot.tcp_pose(q), step_text="move to a posture", q_target=tuple(q.tolist())
        )
        return [move, intent]

    def _retract(self) -> Intent:
        home = self.robot.home
        return Intent(Primitive.REACH, self.robot.tcp_pose(home), step_text="move back", q_target=tuple(home.tolist()))

    def _next_step(self, instruction: str) -> str | None:
        """The step after the memory in the instruction's written plan, or None when it is done.

        The step planner reads only text, so its whole plan is written once per instruction
        (each step from the ones before it) and put in support order (:mod:`clapmpc.coarse.plan_order`).
        """
        if self._written is None or self._written[0] != instruction:
            written, self.understanding = understand(self.planner, instruction, MAX_PLAN)
            if self.understanding.low_confidence:  # say so rather than act on the wrong object
                u = self.understanding
                raise LowConfidenceError(u.phrase or instruction, u.confidence, instruction)
            self._written = (instruction, support_first(written, self._primitive_of))
        plan, k = self._written[1], len(self.memory)
        return plan[k] if k < len(plan) else None

    def _primitive_of(self, step: str) -> str | None:
        table = template_row(self.templates, step)
        return None if table is None else str(table["primitive"])

    @torch.no_grad()
    def _step(self, obs: Observation) -> Intent | None:
        step = self._next_step(obs.instruction or self.instruction)
        if step is None:
            return None
        table = template_row(self.templates, step)
        if table is None:  # not "done": say what went wrong instead of ending the task
            raise PlannerError(f"the step planner wrote {step!r}, which matches no trained step template")
        primitive = Primitive(table["primitive"])
        T_now = self.robot.tcp_pose(obs.q, obs.gripper)
        T = np.eye(4)
        yaw_pred, confidence, point = 0.0, 1.0, T_now[:3, 3].copy()
        if table["offset_spread"] < 0.01:  # a move relative to the TCP (a lift)
            point = T_now[:3, 3] + np.asarray(table["offset"])
        else:
            point, yaw_pred, confidence = self._keypoint(obs, step)
            if primitive is Primitive.PLACE and INSIDE_WORDS & set(step.split()):
                point = self._inside(point, table.get("above_floor"))
        if table["keep_rotation"]:
            T[:3, :3] = T_now[:3, :3]
        elif table["rotation"] is not None:  # each new attempt at a step takes the next demonstrated rotation
            rotations = table.get("rotations") or [table["rotation"]]
            T[:3, :3] = np.asarray(rotations[self._attempt % len(rotations)])
        else:
            T[:3, :3] = rz(yaw_pred) @ TCP_DOWN
        T[:3, 3] = point
        width = table["gripper_width"]
        intent = Intent(
            primitive,
            T,
            gripper_width=None if width is None else float(width),
            approach=tuple(table["approach"]) if np.linalg.norm(table["approach"]) > 0.5 else (0.0, 0.0, -1.0),
            direction=tuple(table["direction"]),
            distance=float(table["distance"]),
            step_text=step,
            timeout=STEP_TIMEOUT,
            confidence=float(confidence),
            roi=_roi(point),
        )
        self._last, self._last_primitive, self._last_approach = step, primitive, intent.approach
        return intent

    def _keypoint(self, obs: Observation, step: str) -> tuple[np.ndarray, float, float]:
        if not obs.cameras:
            raise ObservationError("the learned planner needs camera views in the observation on planning ticks")
        cloud = fuse_cameras(obs.cameras, self.workspace)
        views = render_views(cloud, self.workspace, self.size, allow_empty=True)
        x, valid = views.normalized(), views.valid
        pred = self.keypoint.predict(x, valid, [step])
        lifted = lift_heatmaps(pred.heatmaps, self.workspace)
        point = lifted.point[0].double().numpy()
        yaw, confidence = float(pred.yaw[0]), float(pred.confidence[0])
        if self.zoom is not None:  # second stage: re-render a small box around the estimate, predict again
            model, settings = self.zoom
            box = zoom_workspace(self.workspace, lifted.point[0], settings["scale"])
            zviews = render_views(cloud, box, self.size, splat=settings["splat"], allow_empty=True)
            zpred = model.predict(zviews.normalized(), zviews.valid, [step])
            point = lift_heatmaps(zpred.heatmaps, box).point[0].double().numpy()
            yaw, confidence = float(zpred.yaw[0]), min(confidence, float(zpred.confidence[0]))
        if self.mask is not None:
            grasp = self.mask.predict(x, valid, [step])
            if float(grasp.quality[0]) > 0.3:
                yaw = float(grasp.yaw[0])
        self.last_prediction = {"heatmaps": pred.heatmaps[0], "point": point, "views": views, "yaw": yaw}
        return point, yaw, confidence

    def _inside(self, point: np.ndarray, above_floor: float | None) -> np.ndarray:
        """A place "in" something, kept inside the cavity nearest the keypoint (:mod:`clapmpc.geometry.cavity`).

        A keypoint without room around it inside the cavity (on a rim, a drawer's front wall)
        moves to the cavity's innermost spot, and the height is at least ``above_floor``
        (measured on the demonstrations) over its floor.
        """
        views = self.last_prediction["views"]
        height, xs, ys = top_height_map(views.images[0], views.valid[0], views.workspace)
        cavity = find_cavity(height, xs, ys, point)
        if cavity is None:
            return point
        out = point.copy()
        if not cavity.has_room_at(point):
            out[:2] = cavity.center[:2]
        if above_floor is not None:
            out[2] = max(out[2], cavity.center[2] + above_floor)
        self.last_prediction["cavity"] = cavity
        return out


def check_text_encoder(directory: Path, expected: str | None = None) -> str:
    """The text encoder of the step planner in ``directory`` (its manifest's ``config.text.kind``).

    The step planner is the model that reads the user's words; the view models read only the step
    texts it writes, so they may use either encoder (each manifest records its own).

    Raises:
        EncoderMismatchError: the planner records another encoder than ``expected``.
        CheckpointError: a manifest that cannot be read.
    """
    from clapmpc.coarse.checkpoint import read_manifest

    kinds = {}
    for name in ("planner", "keypoint", "keypoint_zoom", "mask"):
        if (directory / f"{name}.json").is_file():
            text = read_manifest(directory, name)["config"].get("text", {})
            kinds[name] = str(text.get("kind", "trainable")) if isinstance(text, dict) else "trainable"
    found = kinds.get("planner", "trainable")
    if expected is not None and found != expected:
        raise EncoderMismatchError(
            f"{directory / 'planner.json'}: trained with the {found!r} text encoder, not {expected!r} "
            f"(models: {kinds}); use a checkpoint trained with --text-encoder {expected}"
        )
    return found


def _roi(point: np.ndarray) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    box = roi_box(torch.as_tensor(point, dtype=torch.float32))
    lo, hi = box.lo.reshape(-1).tolist(), box.hi.reshape(-1).tolist()
    return (lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2])


class TokenPlanner:
    """Token mode (Libra-VLA): every K·H control steps, H macro tokens → H short TCP moves.

    The macro-token model reads the views, the task instruction and the TCP proprioception and
    predicts H tokens of (dx, dy, dz, dgripper) over ``chunk`` proprio samples each; they decode to
    bin centres and become a chunk of REACH intents (rotation kept) that the policy buffers and
    replaces with the next chunk. It has no notion of "done": the episode's horizon ends it.
    """

    name = "tokens"
    uses_cameras = True

    def __init__(self, model: Any, codec: Any, chunk_seconds: float, robot: RobotModel):
        self.model, self.codec, self.robot = model, codec, robot
        self.chunk_seconds = chunk_seconds
        self.horizon = int(model.config.horizon)
        self.replan_seconds = self.horizon * chunk_seconds  # the policy's plan_every, in seconds
        self.instruction = ""

    @classmethod
    def load(cls, directory: str | Path, robot: RobotModel) -> TokenPlanner:
        from clapmpc.coarse.proprio import PROPRIO_DIM
        from clapmpc.schema.demo import PROPRIO_HZ
        from clapmpc.tokens import MacroTokenCodec

        loaded = load_model(Path(directory), "tokens")
        model: Any = loaded[0]
        extra = loaded[1]
        if "codec" not in extra or int(model.config.proprio_dim) != PROPRIO_DIM:
            raise CheckpointError(f"{Path(directory) / 'tokens.json'}: no token codec, or another proprio layout")
        return cls(model, MacroTokenCodec.from_dict(extra["codec"]), float(extra["chunk"]) / PROPRIO_HZ, robot)

    def reset(self, instruction: str) -> None:
        self.instruction = instruction

    @torch.no_grad()
    def plan(self, obs: Observation) -> list[Intent]:
        from clapmpc.coarse.proprio import tcp_proprio

        if not obs.cameras:
            raise ObservationError("the token planner needs camera views in the observation on planning ticks")
        views = render_views(fuse_cameras(obs.cameras, DEFAULT_WORKSPACE), DEFAULT_WORKSPACE,
                             int(self.model.config.image_size), allow_empty=True)  # fmt: skip
        T_now = self.robot.tcp_pose(obs.q, obs.gripper)
        proprio = torch.as_tensor(tcp_proprio(T_now, obs.gripper))[None]
        pred = self.model.predict(views.normalized(), views.valid, [obs.instruction or self.instruction], proprio)
        tokens = pred.tokens[0].numpy()  # (H, A) bin indices
        moves = np.asarray(self.codec.decode(tokens), dtype=float)  # (H, A)
        steps = np.cumsum(moves, axis=0)
        out = []
        for h in range(self.horizon):
            T = T_now.copy()
            T[:3, 3] += steps[h, :3]
            width = float(np.clip(obs.gripper + steps[h, 3], 0.0, 0.08)) if moves.shape[1] > 3 else None
            out.append(Intent(Primitive.REACH, T, gripper_width=width, step_text=f"token chunk {h + 1}/{self.horizon}",
                              timeout=2 * self.chunk_seconds + 0.5, confidence=float(pred.confidence[0]),
                              tokens=tuple(int(t) for t in tokens[h])))  # fmt: skip
        return out

    def replan(self, obs: Observation) -> list[Intent]:
        return self.plan(obs)
