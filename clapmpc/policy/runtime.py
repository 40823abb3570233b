"""``CoarseToFinePolicy``: the coarse planner at its own rate, an intent FIFO, the fine stage every tick.

    obs ──► planner.plan (once per key frame, or every ``plan_every`` ticks in token mode)
                │ intents
                ▼
          IntentBuffer (FIFO) ──► FineStage.step every tick ──► Action (joint targets + gripper)

The policy advances to the next buffered intent when the fine stage reports ``reached``; it asks
the planner to re-plan when the fine stage is blocked, the target is unreachable, the intent's
timeout passes, or (optionally) the planner's confidence is below a threshold. It needs nothing
from the simulator: fill an :class:`~clapmpc.observation.Observation` and send the action's
joint targets to any arm.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum

import numpy as np

from clapmpc.errors import ConfigError, PerceptionError, PlannerError, TargetError
from clapmpc.fine.obstacles import Obstacle
from clapmpc.fine.refiner import LocalObservation, Refiner
from clapmpc.fine.stage import FineConfig, FineStage, RobotState, Status
from clapmpc.intent import Intent, IntentBuffer, Primitive
from clapmpc.observation import Observation
from clapmpc.policy.base import Action, Latency, StepRecord
from clapmpc.policy.contacts import CONTACT_PRIMITIVES, contacts_by_geometry
from clapmpc.policy.grasp_yaw import other_yaws
from clapmpc.policy.planner import CoarsePlanner
from clapmpc.policy.runtime_setup import RuntimeSetup
from clapmpc.robot.model import RobotModel
from clapmpc.world.perceived import PerceivedWorld, fused_cloud

LOCAL_HALF = 0.12  # [m] half the side of the cube around the target that a refiner's local cloud covers
GRIPPER_SLACK = 0.005  # [m] fingers closed this much short of open hold something
HOLDING = 0.003  # [m] fingers stopped this much short of closed after a grasp hold something
CLOSING = "grasp"  # the waypoint of a grasp at which the fingers close (where the held piece is found)


class Phase(StrEnum):
    """Where the policy stands: running, finished (the planner said done), or given up."""

    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"


@dataclass(frozen=True)
class PolicyConfig:
    """Rates and replanning rules.

    Attributes:
        fine: the fine stage's settings.
        plan_every: in token mode, re-plan every this many control ticks even while intents
            remain buffered (Libra-VLA's asynchronous planner runs once per K·H steps); 0 plans
            only when the buffer runs empty (key-frame mode); None (the default) takes the
            planner's own rate (its ``replan_seconds``; 0 for a planner without one).
        min_confidence: re-plan when a buffered intent's confidence is below this; 0 disables.
        max_replans: consecutive failed attempts at one step before the policy gives up.
        buffer_capacity: intents the FIFO holds.
        auto_contacts: an intent that names no allowed contacts (a learned planner knows no object
            names) may touch the obstacles that reach into its target region (a box around the
            target sized by the primitive, :func:`clapmpc.world.perceived.target_region`) and,
            when placing or reaching with closed fingers (a lift), the obstacle within
            ``held_radius`` [m] of the TCP (the object it holds). Large supports (the table: any
            side over 0.4 m) are never allowed. Geometry decides, never names. With a perceived
            world, the world's own target pieces are the allowed ones (see
            :class:`~clapmpc.world.perceived.PerceivedWorld`).
        wrist_every: with a perceived world, refresh it from the wrist camera every this many
            seconds of control time between planning ticks (:meth:`PerceivedWorld.update_wrist`);
            0 (the default) never.
    """

    fine: FineConfig = field(default_factory=FineConfig)
    plan_every: int | None = None
    auto_contacts: bool = True
    held_radius: float = 0.06
    min_confidence: float = 0.0
    max_replans: int = 2
    buffer_capacity: int = 16
    wrist_every: float = 0.0

    def __post_init__(self) -> None:
        for name in ("plan_every", "max_replans", "wrist_every"):
            if (getattr(self, name) or 0) < 0:
                raise ConfigError(f"PolicyConfig.{name} must be ≥ 0, got {getattr(self, name)}")
        if self.buffer_capacity < 1:
            raise ConfigError(f"PolicyConfig.buffer_capacity must be ≥ 1, got {self.buffer_capacity}")
        if not 0.0 <= self.min_confidence <= 1.0:
            raise ConfigError(f"PolicyConfig.min_confidence must lie in [0, 1], got {self.min_confidence}")


class CoarseToFinePolicy(RuntimeSetup):
    """See the module docstring.

    Without a ``config``, a planner that says how often it wants to be asked again
    (``replan_seconds``, token mode) gets ``plan_every`` from it. A ``refiner`` (default: ``qp``,
    none) refines the approach segments inside the fine stage; one that reads a local observation
    gets the planning ticks' fused cloud around the target and the wrist camera when it is due.

    With a ``world`` (a :class:`~clapmpc.world.perceived.PerceivedWorld`), the fine stage avoids
    what the cameras saw: the world is rebuilt from the cameras at every planning tick and, in
    between, refreshed from the wrist camera when its schedule says (the fine stage then tracks the
    same intent in the new world), the ``obstacles`` given here are only the calibrated fixtures,
    and whatever a grasp closes on is carried as part of the hand until it is placed.
    """

    name = "coarse_to_fine"

    def __init__(
        self,
        robot: RobotModel,
        planner: CoarsePlanner,
        config: PolicyConfig | None = None,
        obstacles: Sequence[Obstacle] = (),
        dt: float = 0.002,
        refiner: Refiner | None = None,
        world: PerceivedWorld | None = None,
    ):
        self.robot = robot
        self.world = world
        self.planner = planner
        config = config or PolicyConfig()
        if config.plan_every is None:
            period = float(getattr(planner, "replan_seconds", 0.0))
            config = replace(config, plan_every=max(1, round(period / dt)) if period else 0)
        self.config = config
        self.dt = dt
        self.fine = FineStage(robot, obstacles, config.fine, dt=dt, refiner=refiner)
        self.refiner = self.fine.refiner
        self._obstacles: dict[str, Obstacle] = {o.name: o for o in obstacles}
        self.buffer = IntentBuffer(config.buffer_capacity)
        self.latency = Latency()
        self.reset("")

    def __repr__(self) -> str:
        return f"CoarseToFinePolicy(planner={self.planner.name!r}, fine={self.fine!r}, config={self.config})"

    # -- lifecycle ------------------------------------------------------------------------
    def reset(self, instruction: str, q: np.ndarray | None = None, gripper: float | None = None) -> None:
        """Start a new task from joint positions ``q`` (default: the robot's home)."""
        self.instruction = instruction
        self.planner.reset(instruction)
        self.fine.reset(self.robot.home if q is None else np.asarray(q, dtype=float), gripper)
        self.buffer.clear()
        self.current: Intent | None = None
        self.phase = Phase.RUNNING
        self.steps: list[StepRecord] = []
        self.failure: str | None = None
        self.latency = Latency(refiner_ms=self.fine.refiner_ms)
        if self.world is not None:
            self.world.reset()
            self.world.update_ms.clear()
            self.world.wrist_ms.clear()
            self.latency.world_ms, self.latency.wrist_ms = self.world.update_ms, self.world.wrist_ms
            self.fine.attach(None)
        self._gripper_seen = self.fine.gripper
        self._q_seen = self.fine.q.copy()
        self._closed_at: tuple[np.ndarray, float] | None = None  # measured (q, width) as a grasp's fingers closed
        self._asked, self._region_shift = None, np.zeros(3)
        self._follows = self.refiner.rate_hz > 0  # a refiner may move the key pose
        self._cloud: tuple[np.ndarray, np.ndarray] | None = None  # the last planning tick's fused cloud
        self._attempt = 0
        self._ticks = 0
        self._since_plan = 0
        self._intent_time = 0.0
        self._wrist_next = 0.0  # [s] of control time: the next wrist refresh of the world
        self._need_plan = True
        self._retry = False
        self._planner_done = False
        self._clock: float | None = None  # the last Observation.time consumed [s]
        self._yaws: list[Intent] | None = None  # the turned grasps left to try before re-planning

    # -- per tick -------------------------------------------------------------------------
    def act(self, obs: Observation) -> Action:
        """One control tick: plan if due, then one fine-stage step.

        ``obs.cameras`` are needed only on ticks where :attr:`needs_cameras` is true (the planner
        runs); leave them empty on the others to save rendering.
        """
        self._gripper_seen, self._q_seen = obs.gripper, obs.q
        if self.phase is Phase.RUNNING and self._plan_due():
            if self.refiner.needs_local and obs.cameras:
                self._cloud = fused_cloud(obs)
            if self.world is not None:
                if not obs.cameras:
                    raise PerceptionError(
                        "a perceived world needs the fixed cameras at every planning tick (Observation.cameras "
                        "is empty); render them when Policy.needs_cameras is true"
                    )
                self.world.update(obs)
            self._run_planner(obs)
        elif obs.wrist is not None and self._wrist_world_due():
            self._refresh_from_wrist(obs)
        state: RobotState | None = RobotState(obs.q, obs.dq, obs.gripper)
        for _ in range(self._ticks_due(obs.time)):  # the measured state on the first, the command's own after
            local = self._local(obs) if self.refiner.needs_local and self.fine.refiner_due else None
            t0 = time.perf_counter()
            cmd = self.fine.step(state, local=local)
            self.latency.fine_us.append((time.perf_counter() - t0) * 1e6)
            if cmd.label == CLOSING:
                self._closed_at = (obs.q, obs.gripper)
            if self._follows:
                self._follow_refined_target()
            state = None
            self._ticks += 1
            self._since_plan += 1
            if self.current is not None:
                self._intent_time += self.dt
                self._after_step(cmd.status)
            if self.phase is not Phase.RUNNING or self._plan_due():
                break  # the planner needs this tick's cameras: the next call
        reason = self.failure or (
            "" if cmd.status in (Status.TRACKING, Status.REACHED, Status.IDLE) else cmd.status.value
        )
        return Action(cmd.q, cmd.dq, cmd.gripper_width, cmd.status, self.current, self.robot.tcp_pose, cmd.label,
                      cmd.min_distance, reason)  # fmt: skip

    def hold(self) -> Action:
        """The command that holds the arm where the fine stage left it (after the episode)."""
        q = self.fine.q.copy()
        return Action(q, np.zeros_like(q), self.fine.gripper, self.fine.status, None, self.robot.tcp_pose)

    @property
    def plans_next(self) -> bool:
        """Will the next :meth:`act` call the planner?"""
        return self.phase is Phase.RUNNING and self._plan_due()

    @property
    def needs_cameras(self) -> bool:
        """Will the next :meth:`act` call a planner (or keep a cloud for a refiner) that reads images?"""
        reads = getattr(self.planner, "uses_cameras", True) or self.refiner.needs_local or self.world is not None
        return self.plans_next and reads

    @property
    def needs_wrist(self) -> bool:
        """Will the next :meth:`act` read the wrist camera (``Observation.wrist``): a refiner that reads
        it, or the perceived world's refresh between planning ticks?"""
        return (self.refiner.needs_local and self.fine.refiner_due) or self._wrist_world_due()

    @property
    def done(self) -> bool:
        return self.phase is not Phase.RUNNING

    # -- internals ------------------------------------------------------------------------
    def _local(self, obs: Observation) -> LocalObservation:
        """The planning tick's cloud inside the cube around the intent's target, and the wrist camera now."""
        assert self.current is not None
        center = np.asarray(self.current.T_world_tcp, dtype=float)[:3, 3]
        if self._cloud is None:
            points, colors = np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint8)
        else:
            inside = np.all(np.abs(self._cloud[0] - center) <= LOCAL_HALF, axis=1)
            points, colors = self._cloud[0][inside], self._cloud[1][inside]
        return LocalObservation(points, colors, center, obs.wrist)

    def _plan_due(self) -> bool:
        if self._need_plan:
            return True
        every = self.config.plan_every
        return bool(every and self._since_plan >= every)

    def _run_planner(self, obs: Observation) -> None:
        retry = self._retry
        t0 = time.perf_counter()
        out = self.planner.replan(obs) if retry else self.planner.plan(obs)
        self.latency.coarse_ms.append((time.perf_counter() - t0) * 1e3)
        self._need_plan, self._retry, self._since_plan = False, False, 0
        intents = [] if out is None else [out] if isinstance(out, Intent) else list(out)
        if not intents:  # the planner believes the task is complete: finish what is buffered
            self._planner_done = True
            if self.current is None:
                self._next_intent()
            return
        if len(intents) > self.config.buffer_capacity:
            raise PlannerError(
                f"planner {self.planner.name!r} returned {len(intents)} intents; the buffer holds "
                f"{self.config.buffer_capacity} (raise PolicyConfig.buffer_capacity)"
            )
        self._planner_done = False
        if self.config.plan_every:  # token mode: a fresh chunk replaces what was left of the old one
            self.buffer.clear()
        for intent in intents:
            self.buffer.push(intent)  # validates: a NaN or malformed intent raises TargetError here
        if self.current is None or self.config.plan_every:
            self._next_intent()

    def _next_intent(self) -> None:
        while True:
            intent = self.buffer.pop()
            if intent is None:
                self.current = None
                if self._planner_done:
                    self.phase = Phase.DONE
                else:
                    self._need_plan = True
                return
            if self.config.min_confidence and intent.confidence < self.config.min_confidence:
                self._intent_time = 0.0
                self._record(intent, "low_confidence")
                self._fail_step("low_confidence")
                return
            intent = self._chosen_contacts(intent)
            try:
                self.fine.set_intent(intent)
            except TargetError:  # outside the workspace or the joint limits
                self._intent_time = 0.0
                self._record(intent, Status.UNREACHABLE.value)
                self._fail_step(Status.UNREACHABLE.value)
                return
            self.current, self._yaws = intent, None
            self._intent_time = 0.0
            return

    def _with_contacts(self, intent: Intent) -> Intent:
        """The intent with the obstacles its fingers may touch, chosen by geometry (see PolicyConfig.auto_contacts)."""
        if self.world is not None:  # the perceived world for this intent: its target pieces may be touched
            obstacles, allowed = self.world.obstacles(intent)
            self.fine.set_obstacles(obstacles)
            return replace(intent, allowed_contacts=allowed)
        holding = intent.primitive in (Primitive.PLACE, Primitive.RELEASE) or (
            intent.primitive is Primitive.REACH and self.fine.gripper < self.fine.open_width - GRIPPER_SLACK
        )  # a reach with closed fingers (a lift) carries what they hold
        if (
            intent.allowed_contacts
            or not self.config.auto_contacts
            or not (intent.primitive in CONTACT_PRIMITIVES or holding)
        ):
            return intent
        tcp = self.robot.tcp_pose(self.fine.q, self.fine.gripper)[:3, 3]
        names = contacts_by_geometry(intent, self._obstacles, tcp, holding, self.config.held_radius)
        return replace(intent, allowed_contacts=names)

    def _carry(self, intent: Intent) -> None:
        """After a grasp, the perceived piece the fingers closed on joins the hand; after a place, it leaves."""
        assert self.world is not None
        if intent.primitive is Primitive.GRASP:
            closed = self.robot.spec.gripper.closed_width if self.robot.spec.gripper is not None else 0.0
            if self._gripper_seen > closed + HOLDING:
                # the piece is found where the fingers closed on it (the grasp is reached only after its
                # lift, with the hand a lift above the voxels seen), wherever a refiner moved the grasp
                q, width = self._closed_at or (self._q_seen, self._gripper_seen)
                self._closed_at = None
                T = self.robot.tcp_pose(np.asarray(q), width)
                held = self.world.grasp(replace(intent, T_world_tcp=T), T)
                if held is not None:
                    self.fine.attach(held)
        elif intent.primitive in (Primitive.PLACE, Primitive.RELEASE) and self.world.held is not None:
            self.world.release()
            self.fine.attach(None)

    def _after_step(self, status: Status) -> None:
        assert self.current is not None
        if status is Status.REACHED:
            if self.world is not None:
                self._carry(self.current)
            self._record(self.current, status.value)
            self._attempt, self.failure = 0, None
            self._next_intent()
        elif self._intent_time >= self.current.timeout or status in (Status.BLOCKED, Status.UNREACHABLE):
            outcome = "timeout" if self._intent_time >= self.current.timeout else status.value
            self._record(self.current, outcome)
            if status is Status.BLOCKED and self._turn_hand():
                return
            self._fail_step(outcome)

    def _turn_hand(self) -> bool:
        """After a blocked grasp or place: start the same intent with the hand turned, if a turn is left."""
        assert self.current is not None
        if self._yaws is None:
            self._yaws = other_yaws(self.current, self.robot, self.fine.probe.model, self.fine.q, self.fine.gripper)
        while self._yaws:
            intent = self._chosen_contacts(self._yaws.pop(0))
            try:
                self.fine.set_intent(intent)
            except TargetError:
                continue
            self.current, self._intent_time = intent, 0.0
            return True
        return False

    def _fail_step(self, outcome: str) -> None:
        self.current = None
        self.buffer.clear()
        self._attempt += 1
        if self._attempt > self.config.max_replans:
            self.phase, self.failure = Phase.FAILED, outcome
            return
        self.failure = outcome
        self._need_plan, self._retry, self._planner_done = True, True, False

    def _record(self, intent: Intent, status: str) -> None:
        self.steps.append(
            StepRecord(intent.step_text, intent.primitive.value, status, round(self._intent_time, 3), self._attempt)
        )
