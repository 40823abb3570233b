"""The fine stage: an intent in, joint targets out, every control tick.

    intent ──expand──► waypoints ──refiner──► refined waypoints ──ruckig──► reference pose + twist
        ──IK backend──► q̇ ──► q

The refiner (:mod:`clapmpc.fine.refiner`; ``qp``: none) is asked on the approach segments of the
contact primitives at its own rate; what it returns moves the waypoints (and, for a chunk, the
reference's way there), and the QP with its limits and collision rows still tracks every pose.

The IK integrates its own commanded configuration (clipped to the joint limits, so the command
never leaves them); the robot's position servos follow it. When the measured joints fall more than
``FineConfig.resync_error`` behind (a lagging servo, a push, a contact holding the arm), the command
re-synchronizes: it restarts from the measured state, and the reference restarts at rest from the
measured TCP pose towards the same target, so the command never winds up far ahead of the arm.

A joint-space intent (``Intent.q_target``: a retract, a posture) follows a jerk-limited joint
reference through the same QP, limits and collision rows (``IKTarget.q_ref``), at a speed that keeps
every part of the arm under ``FineConfig.joint_point_speed``; it stalls and blocks like a Cartesian
one. A non-finite state or intent is an ObservationError or a TargetError, and a non-finite joint
velocity from a backend a SolverError: a command is always finite.

Status each tick: ``tracking``, ``reached`` (every waypoint done), ``blocked`` (stalled against
an obstacle, or past the intent's timeout), ``unreachable`` (stalled with no obstacle in the way,
or short of a pose no configuration within the joint limits reaches), ``infeasible`` (the QP had
no solution: braking). An arm held back (resyncing) without measured progress stalls too."""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np

from clapmpc.errors import ConfigError, SolverError
from clapmpc.fine import interface as checks
from clapmpc.fine.alignment import Waypoint, expand
from clapmpc.fine.backends import IKResult, IKTarget, make_backend
from clapmpc.fine.interface import Command, FineConfig, RobotState, Status
from clapmpc.fine.obstacles import Obstacle
from clapmpc.fine.probe import Probe
from clapmpc.fine.reference import JointReference, PoseReference, path_speed_scale
from clapmpc.fine.refiner import LocalObservation, QPRefiner, Refiner
from clapmpc.fine.resync import ArmSync
from clapmpc.fine.steering import Steering
from clapmpc.geometry.se3 import position_error, rotation_angle
from clapmpc.intent import Intent
from clapmpc.robot.model import RobotModel
from clapmpc.robot.reach import reachable, solve_tcp

__all__ = ["GRIPPER_RESOLUTION", "Command", "FineConfig", "FineStage", "RobotState", "Status"]

GRIPPER_RESOLUTION = 1e-4  # [m] finger moves smaller than this leave the collision model's fingers where they are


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
        self.steering = Steering(robot, self.refiner, config)
        self.refiner_ms = self.steering.refiner_ms  # the wall time of every refiner call [ms]
        self._sync = ArmSync(robot, config)
        self._obstacle_names = tuple(o.name for o in obstacles)
        self.backend = make_backend(config.backend, robot, obstacles, config.ik, config.solver)
        self.probe = Probe(robot, obstacles, self_collision=config.ik.self_collision)  # built when first asked
        self._probe_data = robot.model.createData()  # for the reachability asked at a stall
        tcp = robot.spec.tcp
        linear = (tcp.linear_velocity, tcp.linear_acceleration, tcp.linear_jerk)
        self.reference = PoseReference(linear, (tcp.angular_velocity, tcp.angular_acceleration, tcp.angular_jerk), dt)
        self._shoulder, self.reach = checks.arm_reach(robot)
        self._joint_ref = JointReference(
            robot.velocity_limits, robot.acceleration_limits, robot.jerk_limits, dt, robot.lower, robot.upper
        )
        self.open_width = robot.spec.gripper.open_width if robot.spec.gripper is not None else 0.0
        self.reset(robot.home)

    def __repr__(self) -> str:
        return f"FineStage(robot={self.robot.name!r}, backend={self.backend!r}, refiner={self.refiner!r}, dt={self.dt})"

    # -- lifecycle ------------------------------------------------------------------------
    def reset(self, q: np.ndarray, gripper_width: float | None = None) -> None:
        """Start at rest at ``q`` [rad] (gripper at ``gripper_width`` [m], default open) with no intent.

        Raises:
            ObservationError: ``q`` is not ``dof`` finite values, or the width is not finite.
        """
        q = checks.check_joints(q, self.robot.dof, "start arm joints [rad]")
        checks.check_state(RobotState(q, None, gripper_width), self.robot.dof)
        self.q = np.clip(q, self.robot.lower, self.robot.upper)
        self.dq = np.zeros(self.robot.dof)
        self.gripper = self.open_width if gripper_width is None else gripper_width
        self._backend_gripper = float("nan")  # the width the backend's collision model holds [m]
        self._set_backend_gripper(self.gripper)
        self.reference.reset(self.robot.tcp_pose(self.q, self.gripper))
        self.intent: Intent | None = None
        self.waypoints: list[Waypoint] = []
        self.index = 0
        self.status = Status.IDLE
        self._sync.reset()
        self.steering.clear()
        self._contacts: tuple[str, ...] | None = None
        self._set_contacts(())

    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        self._obstacle_names = tuple(o.name for o in obstacles)
        self.backend.set_obstacles(obstacles)
        self._backend_gripper = float("nan")  # a rebuilt backend holds its default width
        self._set_backend_gripper(self.gripper)
        self.probe.set_obstacles(obstacles)
        self._contacts = None
        self._set_contacts(self._wanted_contacts())

    def move_obstacle(self, name: str, T_world_obstacle: np.ndarray) -> None:  # a carried one: nothing rebuilt
        self.backend.move_obstacle(name, T_world_obstacle)
        self.probe.move_obstacle(name, T_world_obstacle)

    def attach(self, held: Obstacle | None) -> bool:
        """Carry ``held`` (pose relative to the TCP) as part of the hand, or nothing; False if the backend cannot.

        A held object's pairs with the obstacles are watched like the links' (a carried block
        keeps clear of a drawer's wall by itself); it may touch what the fingers may.
        """
        try:
            self.backend.attach(held)
        except ConfigError:
            return False
        self.probe.attach(held)
        self._contacts = None
        self._set_contacts(self._wanted_contacts())
        return True

    def set_intent(self, intent: Intent) -> list[Waypoint]:
        """Validate ``intent``, expand it into waypoints and start on the first.

        Raises:
            TargetError: a non-finite value, a target outside the workspace or the joint limits, or a
                gripper width outside the robot's gripper range (or any width, for a robot without one).
        """
        intent.validate()
        intent = checks.checked_width(intent, self.robot)
        checks.check_workspace(intent, self.robot.name, self._shoulder, self.reach, self.config.workspace_factor)
        if intent.q_target is not None:  # a jerk-limited joint-space move (a retract), through the same QP
            q_target = np.asarray(intent.q_target, dtype=float)
            self._joint_ref.reset(self.q, self.dq)
            self._joint_ref.set_target(q_target)  # raises TargetError outside the joint limits
            speed = self.config.joint_point_speed or self.robot.spec.tcp.linear_velocity
            self._joint_ref.speed_scale = path_speed_scale(self.robot, self.q, q_target, speed)
            self.intent = intent
            T = self.robot.tcp_pose(q_target, self.gripper)
            self.waypoints = [Waypoint(T, None, 0.0, bool(intent.allowed_contacts), "joint move")]
            self.index, self.status, self.elapsed = 0, Status.TRACKING, 0.0
            self._best_error, self._since_progress = np.inf, 0.0
            self._sync.reset_held()
            self._set_contacts(self._wanted_contacts())
            return self.waypoints
        self.intent = intent
        T_now = self.robot.tcp_pose(self.q, self.gripper)
        solve = functools.partial(solve_tcp, self.robot, self._probe_data, self.q)  # IK from here, joint limits only
        self.waypoints = expand(intent, T_now, self.open_width, self.robot.gripper is not None, solve)
        self.steering.begin(intent, self.waypoints)
        self._start(0)
        return self.waypoints

    # -- per tick -------------------------------------------------------------------------
    @property
    def resyncs(self) -> int:
        """How many ticks restarted the command from the measured state (since :meth:`reset`)."""
        return self._sync.resyncs

    @property
    def refiner_due(self) -> bool:
        """Will the next :meth:`step` call the refiner? (Then it takes the local observation, if it needs one.)"""
        if not self.steering.refined or self.status is not Status.TRACKING or self._hold_left is not None:
            return False
        return self.steering.due(self.waypoints[self.index].label, self.elapsed)

    def step(
        self, state: RobotState | None = None, dt: float | None = None, local: LocalObservation | None = None
    ) -> Command:
        """One control tick: resync if the arm fell behind, ask the refiner if due, advance the reference,
        solve the IK, integrate the command.

        Raises:
            TargetError: the refiner returned a malformed or too large refinement.
            ObservationError: ``state.q`` or ``state.dq`` has the wrong length or a non-finite value, or
                ``state.gripper_width`` is not finite.
            SolverError: the IK backend returned a non-finite joint velocity.
        """
        dt = self.dt if dt is None else dt
        if state is not None:
            checks.check_state(state, self.robot.dof)
            if state.gripper_width is not None:
                self._set_backend_gripper(state.gripper_width)
        if self.status in (Status.IDLE, Status.REACHED) or not self.waypoints:
            self.dq[:] = 0.0
            return self._command(float("inf"))
        resynced = state is not None and self._resync(state)
        if self.intent is not None and self.intent.q_target is not None:
            return self._joint_step(dt, resynced)
        if self.refiner_due:
            self._refine(state, local)
        target = self.steering.chunk_target(self.elapsed, self.waypoints[self.index].T_world_tcp)
        if target is not None:
            self.reference.set_target(target)
        T_ref, twist = self.reference.step()
        result = self.backend.solve(self.q, self.dq, IKTarget(T_ref, twist), dt)
        self._integrate(result, dt)
        self._update_status(result.feasible, dt, resynced and self._sync.held_too_long(self.elapsed))
        return self._command(result.min_distance, resynced)

    def _integrate(self, result: IKResult, dt: float) -> None:
        """Take the backend's joint velocity [rad/s] and integrate the command over ``dt`` [s], within the limits."""
        dq = result.dq
        if not math.isfinite(float(np.dot(dq, dq))) and not np.isfinite(dq).all():  # the fast test first
            raise SolverError(
                f"the {self.backend.name} IK backend returned a non-finite joint velocity {np.asarray(dq).tolist()} "
                f"at q = {self.q.tolist()}; expected finite values [rad/s]"
            )
        self.dq = dq
        self.q = np.minimum(np.maximum(self.q + dq * dt, self.robot.lower), self.robot.upper)  # np.clip, faster
        self.elapsed += dt

    def _joint_step(self, dt: float, resynced: bool) -> Command:
        """A tick of a joint-space move: the QP tracks the joint reference, under the same limits and rows."""
        q_ref, _ = self._joint_ref.step()
        result = self.backend.solve(self.q, self.dq, IKTarget(self.waypoints[0].T_world_tcp, q_ref=q_ref), dt)
        self._integrate(result, dt)
        self._update_joint_status(result.feasible, dt, resynced and self._sync.held_too_long(self.elapsed))
        return self._command(result.min_distance, resynced)

    def _update_joint_status(self, feasible: bool, dt: float, held: bool) -> None:
        """Reached, or stalled like a Cartesian move (see :meth:`_stalls`), on the largest joint error [rad]."""
        assert self.intent is not None and self.intent.q_target is not None
        error = float(np.abs(np.asarray(self.intent.q_target) - self.q).max())
        finished = self._joint_ref.finished
        if finished and error <= self.config.joint_tolerance:
            self.status = Status.REACHED
            self.dq[:] = 0.0
            self.reference.reset(self.robot.tcp_pose(self.q, self.gripper))
        elif self._stalls(error, self.config.joint_stall_progress, finished, feasible, held, dt, joint=True):
            self._joint_ref.reset(self.q, self.dq)  # come to rest where the arm is

    def _command(self, min_distance: float, resynced: bool = False) -> Command:
        label = self.waypoints[self.index].label if self.waypoints else ""
        return Command(self.q.copy(), self.dq.copy(), self.gripper, self.status, self.index, label, min_distance,
                       resynced)  # fmt: skip

    # -- resync ---------------------------------------------------------------------------
    def _resync(self, state: RobotState) -> bool:
        """Restart the command from the measured state if it is more than ``resync_error`` away; True if it did.

        The pose reference restarts at rest from the measured TCP pose (a joint move's from the
        measured joints and velocity) towards the same target; a stopped stage, blocked or
        unreachable, only holds where the arm is. Ticks that resync also keep the held-progress
        bookkeeping of :class:`~clapmpc.fine.resync.ArmSync`.
        """
        restart = self._sync.restart_state(state.q, state.dq, self.q)
        if restart is None:
            return False
        self.q, self.dq = restart
        stopped = self.status in (Status.BLOCKED, Status.UNREACHABLE)
        T_now = self.robot.tcp_pose(self.q, self.gripper)
        wp = self.waypoints[self.index]
        if self.intent is not None and self.intent.q_target is not None:
            self._joint_ref.reset(self.q, self.dq)
            if not stopped:
                self._joint_ref.set_target(np.asarray(self.intent.q_target, dtype=float))
        else:
            self.reference.reset(T_now)
            if not stopped and not self.steering.retarget_chunk():  # a chunk re-targets it along itself
                self.reference.set_target(wp.T_world_tcp)
            # the restarted reference is a new approach: the commanded-progress clock starts over
            self._best_error = np.inf
            self._since_progress = 0.0
        self._sync.mark_progress(T_now, wp.T_world_tcp, self.elapsed)
        return True

    # -- internals ------------------------------------------------------------------------
    def _start(self, index: int) -> None:
        self.index = index
        wp = self.waypoints[index]
        self.reference.set_target(wp.T_world_tcp)
        self.elapsed = getattr(self, "elapsed", 0.0) if index else 0.0
        self.steering.start_segment(self.elapsed)
        self._set_contacts(self._wanted_contacts())
        self.status = Status.TRACKING
        self._hold_left: float | None = None
        self._best_error, self._since_progress = np.inf, 0.0
        self._sync.reset_held()

    def _refine(self, state: RobotState | None, local: LocalObservation | None) -> None:
        """Ask the refiner about the waypoint tracked (from the measured state, if any); steer where it says."""
        assert self.intent is not None
        q = self.q if state is None else np.asarray(state.q, dtype=float)
        dq = self.dq if state is None or state.dq is None else np.asarray(state.dq, dtype=float)
        width = self.gripper if state is None or state.gripper_width is None else float(state.gripper_width)
        ref = self.steering.refine(self.intent, self.waypoints, self.index, (q, dq, width), local, self.elapsed)
        if ref is None:
            return
        self._set_contacts(self._wanted_contacts())  # the unfiltered ablation: the hand ignores the obstacles
        if self.steering.chunk is None:
            self.reference.set_target(self.waypoints[self.index].T_world_tcp)

    def _near_obstacle(self) -> bool:
        """Is anything watched within the influence distance? (Asked once, when the arm stalls.)"""
        self.probe.allow_contacts(self._contacts or ())
        d = self.probe.distances(self.robot.full_q(self.q, self.gripper))
        return bool(d.size and d.min() < self.config.ik.influence_distance)

    def _wanted_contacts(self) -> tuple[str, ...]:
        if self.intent is None or not self.waypoints:
            return ()
        if self.steering.unfiltered:  # the ablation's segment: the hand ignores the obstacles
            return self._obstacle_names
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

    def _update_status(self, feasible: bool, dt: float, held: bool = False) -> None:
        """Advance the waypoint, or report a stall; ``held``: resyncing without measured progress too long."""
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
        T = self.robot.tcp_pose(self.q, self.gripper)
        dp = position_error(T, wp.T_world_tcp)
        rot_tol = self.config.rotation_tolerance if last else self.config.via_rotation_tolerance
        there = self.reference.finished and dp <= wp.tolerance  # the rotation's error only then: most ticks are not
        if there and rotation_angle(T[:3, :3].T @ wp.T_world_tcp[:3, :3]) <= rot_tol:
            if wp.gripper_width is not None and wp.gripper_width != self.gripper:
                self.gripper = self.probe.room_to_open(self.q, self.gripper, wp.gripper_width, self._contacts or ())
                self._set_backend_gripper(self.gripper)  # its collision model moves the fingers too
            self._hold_left = wp.hold
            if wp.hold <= 0.0:
                self._hold_left = None
                if last:
                    self.status = Status.REACHED
                else:
                    self._start(self.index + 1)
            return
        if self._stalls(dp, self.config.stall_progress, self.reference.finished, feasible, held, dt):
            # stop pushing towards a target it cannot reach: hold the current pose and come to rest
            self.reference.reset(self.robot.tcp_pose(self.q, self.gripper))

    def _stalls(
        self, error: float, progress: float, finished: bool, feasible: bool, held: bool, dt: float, joint: bool = False
    ) -> bool:
        """The status of a move not at its target; True on the tick it stops (blocked or unreachable).

        ``error``: how far it is from the target (m, or rad for a joint move); it must shrink by
        ``progress`` within ``stall_time`` once the reference is ``finished``; ``held``: resyncing
        without measured progress too long. A ``joint`` move (its target within the joint limits)
        that stalls in the QP is held by a collision row: blocked, wherever the arm stopped.
        """
        timed_out = self.intent is not None and self.elapsed > self.intent.timeout
        if not feasible and not timed_out:
            self.status = Status.INFEASIBLE
            return False
        if error < self._best_error - progress:
            self._best_error = error
            self._since_progress = 0.0
        else:
            self._since_progress += dt
        if self.status in (Status.BLOCKED, Status.UNREACHABLE):
            return False  # holding where it stopped until the next intent
        stalled = finished and self._since_progress > self.config.stall_time
        if stalled or held or timed_out:
            blocked = timed_out or (joint and stalled and not held) or self._near_obstacle()
            if blocked and not joint:  # short of a pose no configuration reaches, whatever it brushed
                blocked = reachable(self.robot, self._probe_data, self.waypoints[self.index].T_world_tcp, self.q)
            self.status = Status.BLOCKED if blocked else Status.UNREACHABLE
            return True
        self.status = Status.TRACKING
        return False
