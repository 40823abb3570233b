"""The fine stage: an intent in, joint targets out, every control tick.

    intent ──expand──► waypoints ──refiner──► refined waypoints ──ruckig──► reference pose + twist
        ──IK backend──► q̇ ──► q

The refiner (:mod:`clapmpc.fine.refiner`; ``qp``: none) is asked on the approach segments of the
contact primitives at its own rate; what it returns moves the waypoints (and, for a chunk, the
reference's way there), and the QP with its limits and collision rows still tracks every pose.

The IK integrates its own commanded configuration (clipped to the joint limits, so the command
never leaves them); the robot's position servos follow it. Status each tick: ``tracking``,
``reached`` (every waypoint done), ``blocked`` (stalled against an obstacle, or past the
intent's timeout), ``unreachable`` (stalled with no obstacle in the way: outside the arm's
reach or its joint limits), ``infeasible`` (the constrained QP had no solution: braking).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum

import numpy as np
import pinocchio as pin

from clapmpc.errors import TargetError
from clapmpc.fine.alignment import Waypoint, expand
from clapmpc.fine.backends import IKConfig, IKTarget, make_backend
from clapmpc.fine.collision import CollisionModel
from clapmpc.fine.obstacles import Obstacle
from clapmpc.fine.reference import JointReference, PoseReference
from clapmpc.fine.refiner import LocalObservation, QPRefiner, Refiner, RefinerInput, correction, refined_labels
from clapmpc.geometry.se3 import pose_error
from clapmpc.intent import Intent
from clapmpc.robot.model import RobotModel

GRIPPER_RESOLUTION = 1e-4  # [m] finger moves smaller than this leave the collision model's fingers where they are


class Status(StrEnum):
    IDLE = "idle"
    TRACKING = "tracking"
    REACHED = "reached"
    BLOCKED = "blocked"
    UNREACHABLE = "unreachable"
    INFEASIBLE = "infeasible"


@dataclass
class RobotState:
    """What the fine stage reads from the robot: arm joints [rad], velocities [rad/s], gripper [m]."""

    q: np.ndarray
    dq: np.ndarray | None = None
    gripper_width: float | None = None


@dataclass
class Command:
    """What the fine stage sends: joint targets, their velocity (feed-forward), gripper width."""

    q: np.ndarray
    dq: np.ndarray
    gripper_width: float | None
    status: Status
    waypoint: int = 0
    label: str = ""
    min_distance: float = float("inf")


@dataclass(frozen=True)
class FineConfig:
    """Settings of the fine stage (the IK's own are in ``ik``)."""

    backend: str = "pinocchio"
    solver: str = "daqp"
    ik: IKConfig = field(default_factory=IKConfig)
    workspace_factor: float = 1.25  # targets farther than this × the arm's reach are rejected
    stall_time: float = 0.5  # [s] without progress before blocked/unreachable
    stall_progress: float = 2e-4  # [m] progress that counts within stall_time
    rotation_tolerance: float = np.deg2rad(0.5)  # [rad] for the final waypoint
    via_rotation_tolerance: float = np.deg2rad(3.0)  # [rad] for the waypoints before it
    refine_until: float = 0.01  # [m] a refined waypoint this close to the TCP is committed: no more calls
    refine_for: float = 3.0  # [s] a refiner steers one segment at most this long; then its last target holds
    max_refinement: float = 0.10  # [m] a refinement that moves a waypoint farther is refused (TargetError)


class FineStage:
    """Tracks intents on one robot at control rate (see the module docstring)."""

    def __init__(
        self,
        robot: RobotModel,
        obstacles: Sequence[Obstacle] = (),
        config: FineConfig | None = None,
        dt: float = 0.002,
        refiner: Refiner | None = None,
    ):
        self.robot = robot
        self.config = config = config or FineConfig()
        self.dt = dt
        self.refiner: Refiner = refiner or QPRefiner()
        self.refiner_ms: list[float] = []  # the wall time of every refiner call [ms]
        self._obstacle_names = tuple(o.name for o in obstacles)
        self.backend = make_backend(config.backend, robot, obstacles, config.ik, config.solver)
        self._probe = CollisionModel(robot, obstacles, self_collision=config.ik.self_collision)
        tcp = robot.spec.tcp
        self.reference = PoseReference(
            (tcp.linear_velocity, tcp.linear_acceleration, tcp.linear_jerk),
            (tcp.angular_velocity, tcp.angular_acceleration, tcp.angular_jerk),
            dt,
        )
        self._shoulder, self.reach = _reach(robot)
        self._joint_ref = JointReference(
            robot.velocity_limits, robot.acceleration_limits, robot.jerk_limits, dt, robot.lower, robot.upper
        )
        g = robot.spec.gripper
        self.open_width = g.open_width if g is not None else 0.0
        self.reset(robot.home)

    def __repr__(self) -> str:
        return f"FineStage(robot={self.robot.name!r}, backend={self.backend!r}, refiner={self.refiner!r}, dt={self.dt})"

    # -- lifecycle ------------------------------------------------------------------------
    def reset(self, q: np.ndarray, gripper_width: float | None = None) -> None:
        """Start at rest at ``q`` with no intent."""
        self.q = np.clip(np.asarray(q, dtype=float), self.robot.lower, self.robot.upper)
        self.dq = np.zeros(self.robot.dof)
        self.gripper = self.open_width if gripper_width is None else gripper_width
        self._backend_gripper = float("nan")  # the width the backend's collision model holds [m]
        self._set_backend_gripper(self.gripper)
        self.reference.reset(self.robot.tcp_pose(self.q, self.gripper))
        self.intent: Intent | None = None
        self.waypoints: list[Waypoint] = []
        self._expanded: list[Waypoint] = []  # the waypoints before any refinement
        self.index = 0
        self.status = Status.IDLE
        self._refined: tuple[str, ...] = ()
        self.refiner_ms.clear()
        self._contacts: tuple[str, ...] | None = None
        self._set_contacts(())

    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        self._obstacle_names = tuple(o.name for o in obstacles)
        self.backend.set_obstacles(obstacles)
        self._backend_gripper = float("nan")  # a rebuilt backend holds its default width
        self._set_backend_gripper(self.gripper)
        self._probe.set_obstacles(obstacles)
        self._contacts = None
        self._set_contacts(self._wanted_contacts())

    def move_obstacle(self, name: str, T_world_obstacle: np.ndarray) -> None:
        """Move an obstacle (one being carried, say) without rebuilding anything."""
        self.backend.move_obstacle(name, T_world_obstacle)
        self._probe.move_obstacle(name, T_world_obstacle)

    def set_intent(self, intent: Intent) -> list[Waypoint]:
        """Validate ``intent``, expand it into waypoints and start on the first.

        Raises:
            TargetError: a non-finite value, or a target outside the workspace.
        """
        intent.validate()
        distance = float(np.linalg.norm(intent.T_world_tcp[:3, 3] - self._shoulder))
        limit = self.config.workspace_factor * self.reach
        if distance > limit:
            p = np.round(intent.T_world_tcp[:3, 3], 3).tolist()
            raise TargetError(
                f"{intent.primitive.value} target {p} is {distance:.2f} m from the shoulder; the workspace of "
                f"{self.robot.name} ends at {limit:.2f} m "
                f"({self.config.workspace_factor} × its reach {self.reach:.2f} m)"
            )
        self.intent = intent
        if intent.q_target is not None:  # a jerk-limited joint-space move (a retract), no IK
            q_target = np.asarray(intent.q_target, dtype=float)
            self._joint_ref.reset(self.q, self.dq)
            self._joint_ref.set_target(q_target)  # raises TargetError outside the joint limits
            self.waypoints = [Waypoint(self.robot.tcp_pose(q_target, self.gripper), None, 0.0, False, "joint move")]
            self.index, self.status, self.elapsed = 0, Status.TRACKING, 0.0
            return self.waypoints
        T_now = self.robot.tcp_pose(self.q, self.gripper)
        self.waypoints = expand(intent, T_now, self.open_width, self.robot.gripper is not None)
        self._expanded = list(self.waypoints)
        self._refined = refined_labels(intent) if self.refiner.rate_hz > 0 else ()
        self.refiner.reset()
        self._start(0)
        return self.waypoints

    # -- per tick -------------------------------------------------------------------------
    @property
    def refiner_due(self) -> bool:
        """Will the next :meth:`step` call the refiner? (Then it takes the local observation, if it needs one.)"""
        if not self._refined or self.status is not Status.TRACKING or self._hold_left is not None:
            return False
        if self.waypoints[self.index].label not in self._refined or self._committed:
            return False
        return self._refine_at <= self.elapsed < self._refine_stop

    def step(
        self, state: RobotState | None = None, dt: float | None = None, local: LocalObservation | None = None
    ) -> Command:
        """One control tick: ask the refiner if due, advance the reference, solve the IK, integrate the command.

        Raises:
            TargetError: the refiner returned a malformed or too large refinement.
        """
        dt = self.dt if dt is None else dt
        if state is not None and state.gripper_width is not None:
            self._set_backend_gripper(state.gripper_width)
        if self.status in (Status.IDLE, Status.REACHED) or not self.waypoints:
            self.dq[:] = 0.0
            return self._command(float("inf"))
        if self.intent is not None and self.intent.q_target is not None:
            return self._joint_step(dt)
        if self.refiner_due:
            self._refine(state, local)
        if self._chunk is not None:
            self._follow_chunk()
        T_ref, twist = self.reference.step()
        result = self.backend.solve(self.q, self.dq, IKTarget(T_ref, twist), dt)
        self.dq = result.dq
        self.q = np.clip(self.q + self.dq * dt, self.robot.lower, self.robot.upper)
        self.elapsed += dt
        self._update_status(result.feasible, dt)
        return self._command(result.min_distance)

    def _joint_step(self, dt: float) -> Command:
        q, dq = self._joint_ref.step()
        self.q, self.dq = np.clip(q, self.robot.lower, self.robot.upper), dq.copy()
        self.elapsed += dt
        if self._joint_ref.finished:
            self.status = Status.REACHED
            self.reference.reset(self.robot.tcp_pose(self.q, self.gripper))
        return self._command(float("inf"))

    def _command(self, min_distance: float) -> Command:
        label = self.waypoints[self.index].label if self.waypoints else ""
        return Command(self.q.copy(), self.dq.copy(), self.gripper, self.status, self.index, label, min_distance)

    # -- internals ------------------------------------------------------------------------
    def _start(self, index: int) -> None:
        self.index = index
        wp = self.waypoints[index]
        self.reference.set_target(wp.T_world_tcp)
        self._set_contacts(self._wanted_contacts())
        self.status = Status.TRACKING
        self.elapsed = getattr(self, "elapsed", 0.0) if index else 0.0
        self._hold_left: float | None = None
        self._best_error = np.inf
        self._since_progress = 0.0
        self._refine_at = self.elapsed  # the first call comes at once
        self._refine_stop = self.elapsed + self.config.refine_for
        self._committed = False
        self._chunk: tuple[np.ndarray, float, float, int] | None = None  # (poses, spacing, start, index tracked)

    def _refine(self, state: RobotState | None, local: LocalObservation | None) -> None:
        """Ask the refiner about the waypoint tracked; move it (and the later ones) where it says."""
        assert self.intent is not None
        q = self.q if state is None else np.asarray(state.q, dtype=float)
        dq = self.dq if state is None or state.dq is None else np.asarray(state.dq, dtype=float)
        width = self.gripper if state is None or state.gripper_width is None else float(state.gripper_width)
        i = self.index
        base = self._expanded[i]
        key = self._expanded[min(self._key_index(), len(self._expanded) - 1)]
        T_tcp = self.robot.tcp_pose(q, width)
        inp = RefinerInput(self.intent, base.label, base.T_world_tcp, key.T_world_tcp, T_tcp, q, dq, width, local,
                           self.elapsed)  # fmt: skip
        t0 = time.perf_counter()
        ref = self.refiner.refine(inp)
        self.refiner_ms.append((time.perf_counter() - t0) * 1e3)
        self._refine_at = self.elapsed + 1.0 / self.refiner.rate_hz
        if ref is None:
            return
        ref.validate()
        C = correction(base.T_world_tcp, ref.poses[-1])
        shift = float(np.linalg.norm(C[:3, :3] @ base.T_world_tcp[:3, 3] + C[:3, 3] - base.T_world_tcp[:3, 3]))
        if shift > self.config.max_refinement:
            raise TargetError(
                f"refiner {self.refiner.name!r} moved the {base.label} waypoint by {shift:.3f} m; "
                f"at most {self.config.max_refinement} m is allowed (FineConfig.max_refinement)"
            )
        for j in range(i, len(self.waypoints)):
            self.waypoints[j] = replace(self._expanded[j], T_world_tcp=C @ self._expanded[j].T_world_tcp)
        width_ref = float(ref.gripper[-1])
        if np.isfinite(width_ref) and self.waypoints[i].gripper_width is not None:
            closed = self.robot.spec.gripper.closed_width if self.robot.spec.gripper is not None else 0.0
            width_ref = float(np.clip(width_ref, closed, self.open_width))
            self.waypoints[i] = replace(self.waypoints[i], gripper_width=width_ref)
        if not ref.collision:  # the unfiltered ablation: the hand ignores the obstacles on this segment
            self._set_contacts(self._obstacle_names)
        target = self.waypoints[i].T_world_tcp
        self._committed = float(np.linalg.norm(T_tcp[:3, 3] - target[:3, 3])) < self.config.refine_until
        if len(ref.poses) > 1:
            self._chunk = (np.asarray(ref.poses, dtype=float), float(ref.spacing), self.elapsed, -1)
        else:
            self._chunk = None
            self.reference.set_target(target)

    def _key_index(self) -> int:
        """Index of the intent's key waypoint (the last refined label) among the expanded waypoints."""
        labels = [w.label for w in self._expanded]
        return labels.index(self._refined[-1]) if self._refined and self._refined[-1] in labels else 0

    def _follow_chunk(self) -> None:
        """Re-target the reference along the chunk: pose k from k spacings after the call; then the waypoint."""
        assert self._chunk is not None
        poses, spacing, start, tracked = self._chunk
        k = min(len(poses) - 1, int((self.elapsed - start) / spacing))
        if k != tracked:
            self.reference.set_target(poses[k] if k < len(poses) - 1 else self.waypoints[self.index].T_world_tcp)
            self._chunk = (poses, spacing, start, k)

    def _near_obstacle(self) -> bool:
        """Is anything watched within the influence distance? (Asked once, when the arm stalls.)"""
        self._probe.allow_contacts(self._contacts or ())
        d = self._probe.distances(self.robot.full_q(self.q, self.gripper))
        return bool(d.size and d.min() < self.config.ik.influence_distance)

    def _wanted_contacts(self) -> tuple[str, ...]:
        if self.intent is None or not self.waypoints:
            return ()
        return self.intent.allowed_contacts if self.waypoints[self.index].contact else ()

    def _set_backend_gripper(self, width: float) -> None:
        # the measured width wobbles by micrometres every tick: move the fingers only when it really changed
        if not abs(width - self._backend_gripper) <= GRIPPER_RESOLUTION:
            self.backend.set_gripper(width)
            self._backend_gripper = width

    def _set_contacts(self, names: tuple[str, ...]) -> None:
        if names != self._contacts:
            self.backend.allow_contacts(names)
            self._contacts = names

    def _update_status(self, feasible: bool, dt: float) -> None:
        wp = self.waypoints[self.index]
        last = self.index == len(self.waypoints) - 1
        if self._hold_left is not None:  # pose reached: gripper set, waiting
            self._hold_left -= dt
            if self._hold_left <= 0.0:
                if last:
                    self.status = Status.REACHED
                else:
                    self._start(self.index + 1)
            return
        dp, dr = pose_error(self.robot.tcp_pose(self.q, self.gripper), wp.T_world_tcp)
        rot_tol = self.config.rotation_tolerance if last else self.config.via_rotation_tolerance
        if self.reference.finished and dp <= wp.tolerance and dr <= rot_tol:
            if wp.gripper_width is not None and wp.gripper_width != self.gripper:
                self.gripper = wp.gripper_width
                self._set_backend_gripper(self.gripper)  # its collision model moves the fingers too
            self._hold_left = wp.hold
            if wp.hold <= 0.0:
                self._hold_left = None
                if last:
                    self.status = Status.REACHED
                else:
                    self._start(self.index + 1)
            return
        timed_out = self.intent is not None and self.elapsed > self.intent.timeout
        if not feasible and not timed_out:
            self.status = Status.INFEASIBLE
            return
        if dp < self._best_error - self.config.stall_progress:
            self._best_error = dp
            self._since_progress = 0.0
        else:
            self._since_progress += dt
        if self.status in (Status.BLOCKED, Status.UNREACHABLE):
            return  # holding where it stopped (see below) until the next intent
        if (self.reference.finished and self._since_progress > self.config.stall_time) or timed_out:
            self.status = Status.BLOCKED if timed_out or self._near_obstacle() else Status.UNREACHABLE
            # stop pushing towards a target it cannot reach: hold the current pose and come to rest
            self.reference.reset(self.robot.tcp_pose(self.q, self.gripper))
        else:
            self.status = Status.TRACKING


def _reach(robot: RobotModel, samples: int = 400) -> tuple[np.ndarray, float]:
    """(shoulder position, farthest TCP distance from it over random configurations) [m]."""
    rng = np.random.default_rng(0)
    shoulder_joint = robot.model.getJointId(robot.spec.arm.joints[0])
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, robot.full_q(robot.home))
    shoulder = np.asarray(data.oMi[shoulder_joint].translation).copy()
    far = max(
        float(np.linalg.norm(robot.tcp_pose(robot.random_configuration(rng))[:3, 3] - shoulder)) for _ in range(samples)
    )
    return shoulder, far
