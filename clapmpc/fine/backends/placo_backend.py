"""The ``placo`` backend: placo's KinematicsSolver on the robot's composed URDF.

A frame task on the TCP, a joints task for the posture, placo's joint and velocity limits, a
joint-space half-space constraint for the acceleration limits, and its avoid-collisions
constraint over the spec's self pairs plus robot ↔ obstacle pairs. Meshes are replaced by their
convex hulls, as in the default backend, so both see the same geometry. A joint-space target
(``IKTarget.q_ref``) turns the frame task off and weights the joints task at 1 towards
``q_ref`` (placo closes it within the tick), under the same limits and constraints.

:func:`build_placo_ik` sets placo up; ``bench fine``'s ``placo_direct`` row, a loop written
against placo alone, builds its solver with it too.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin
import placo

from clapmpc.errors import ClapmpcError
from clapmpc.fine.backends.base import IKConfig, IKResult, IKTarget, WrappedSolverBackend, lead_pose
from clapmpc.fine.collision import gripper_links
from clapmpc.fine.obstacles import Obstacle
from clapmpc.geometry.se3 import make_transform
from clapmpc.robot.model import RobotModel
from clapmpc.robot.pinocchio_model import link_of


@dataclass
class PlacoIK:
    """placo's robot and solver, with the tasks and constraints of the differential IK in it.

    placo's variable is Δq over its whole state (a floating base, masked, then the joints);
    ``offsets`` and ``v_offsets`` place the arm joints in ``State.q`` and in Δq.
    """

    wrapper: Any  # placo.RobotWrapper
    solver: Any  # placo.KinematicsSolver
    frame_task: Any  # on the TCP's parent frame (``spec.tcp.frame``)
    posture_task: Any  # joints task on the arm joints
    acceleration: Any  # joint-space half-spaces A q ≤ b; b is set per tick
    collisions: Any  # avoid-collisions constraint (hard)
    obstacle_ids: dict[str, int]  # obstacle name → geometry index in wrapper.collision_model
    offsets: np.ndarray  # arm joints in State.q
    v_offsets: np.ndarray  # arm joints in Δq
    gripper_offsets: np.ndarray | None
    state_q: np.ndarray  # State.q to load before each tick: arm joints set per tick, gripper at its width
    held_id: int | None = None  # a held object's geometry index in wrapper.collision_model


def build_placo_ik(
    robot: RobotModel,
    obstacles: Sequence[Obstacle],
    config: IKConfig,
    width: float,
    allowed: Iterable[str] = (),
    held: Obstacle | None = None,
) -> PlacoIK:
    """placo set up for ``robot`` among ``obstacles`` with ``config``'s weights and distances.

    Args:
        width: the gripper width [m] placo's state holds the fingers at.
        allowed: obstacles the fingers and the hand may touch (those pairs are not loaded).
        held: an object carried with the hand (its pose relative to the TCP), watched against the obstacles.
    """
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "robot.urdf")
        with open(path, "w") as fh:
            fh.write(robot.urdf.to_string())
        with _quiet_stderr():
            rw = placo.RobotWrapper(path)
    ours = {o.name: o for o in robot.collision_model.geometryObjects}
    for obj in rw.collision_model.geometryObjects:  # convex hulls, as the default backend
        obj.geometry = ours[obj.name].geometry
    obstacle_ids = {ob.name: rw.collision_model.addGeometryObject(ob.geometry_object()) for ob in obstacles}
    held_id = None if held is None else _add_held(robot, rw, held)
    load_pairs(rw, collision_pairs(robot, rw, obstacle_ids, allowed, config.self_collision, held_id))
    offsets = np.array([rw.get_joint_offset(j) for j in robot.spec.arm.joints])
    v_offsets = np.array([rw.get_joint_v_offset(j) for j in robot.spec.arm.joints])
    gripper_offsets = (
        np.array([rw.get_joint_offset(j) for j in robot.gripper.names]) if robot.gripper is not None else None
    )
    for name, v in zip(robot.spec.arm.joints, robot.velocity_limits, strict=True):
        rw.set_velocity_limit(name, float(v))
    state_q = np.array(rw.state.q)
    if gripper_offsets is not None:
        state_q[gripper_offsets] = robot.gripper_joint_values(width)
    s = placo.KinematicsSolver(rw)
    s.mask_fbase(True)
    if robot.gripper is not None:
        for j in robot.gripper.names:
            s.mask_dof(j)
    s.enable_joint_limits(True)
    s.enable_velocity_limits(True)
    frame_task = s.add_frame_task(robot.spec.tcp.frame, np.eye(4))
    frame_task.configure("tcp", "soft", config.position_weight, config.orientation_weight)
    posture_task = s.add_joints_task()
    posture_task.configure("posture", "soft", config.posture_weight)
    n = robot.dof
    A = np.zeros((2 * n, len(state_q)))
    A[np.arange(n), offsets] = 1.0
    A[n + np.arange(n), offsets] = -1.0
    acceleration = s.add_joint_space_half_spaces_constraint(A, np.zeros(2 * n))
    acceleration.configure("acceleration", "hard")
    collisions = s.add_avoid_self_collisions_constraint()
    collisions.configure("collisions", "hard")
    collisions.self_collisions_margin = config.safety_distance
    collisions.self_collisions_trigger = config.influence_distance
    return PlacoIK(
        rw, s, frame_task, posture_task, acceleration, collisions, obstacle_ids, offsets, v_offsets, gripper_offsets,
        state_q, held_id,
    )  # fmt: skip


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[None]:
    """Silence the C++ side's stderr: placo warns of every self collision at its neutral pose on every
    build, pairs the spec disables (the warning carries no error; an error is still raised)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _add_held(robot: RobotModel, rw: placo.RobotWrapper, held: Obstacle) -> int:
    """``held`` as a geometry of the link carrying the TCP, in ``rw``'s collision model; its index."""
    model = rw.model
    fid = model.getFrameId(robot.spec.tcp.frame)
    frame = model.frames[fid]
    T_frame_held = make_transform(robot.spec.tcp.xyz, robot.spec.tcp.rpy) @ held.T_world_obstacle
    placement = frame.placement * pin.SE3(T_frame_held[:3, :3].copy(), T_frame_held[:3, 3].copy())
    obj = pin.GeometryObject("held", frame.parentJoint, fid, placement, held.coal_geometry())
    return int(rw.collision_model.addGeometryObject(obj))


def collision_pairs(
    robot: RobotModel,
    rw: placo.RobotWrapper,
    obstacle_ids: dict[str, int],
    allowed: Iterable[str] = (),
    self_collision: bool = True,
    held_id: int | None = None,
) -> list[list[int]]:
    """Geometry index pairs in ``rw``'s collision model: the spec's self pairs, then every moving geometry × obstacle.

    ``allowed``: obstacles the fingers, the hand and a held object (``held_id``) may touch; their pairs are left out.
    """
    geom = rw.collision_model
    pairs = []
    index = {o.name: i for i, o in enumerate(geom.geometryObjects)}
    ours = robot.collision_model.geometryObjects
    if self_collision:
        pairs += [[index[ours[p.first].name], index[ours[p.second].name]] for p in robot.collision_model.collisionPairs]
    fingers = set(gripper_links(robot))  # what the default backend lets touch an allowed obstacle
    allowed = set(allowed)
    by_name = {o.name: o for o in ours}
    moving = {o.name for o in ours if o.parentJoint != 0}  # placo's model has a floating base
    for name, oid in obstacle_ids.items():
        for i, obj in enumerate(geom.geometryObjects):
            if obj.name not in moving:
                continue
            if name in allowed and link_of(robot.model, by_name[obj.name]) in fingers:
                continue
            pairs.append([i, oid])
        if held_id is not None and name not in allowed:
            pairs.append([held_id, oid])
    return pairs


def load_pairs(rw: placo.RobotWrapper, pairs: list[list[int]]) -> None:
    """Replace ``rw``'s collision pairs (placo reads them from a JSON file)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "pairs.json")
        with open(path, "w") as fh:
            json.dump(pairs, fh)
        rw.load_collision_pairs(path)


class PlacoBackend(WrappedSolverBackend):
    """Differential IK by placo (see the module docstring); placo uses its own QP solver, not ``solver_name``."""

    name = "placo"

    def _build(self, obstacles: Sequence[Obstacle]) -> None:
        robot = self.robot
        self._X_tcp_link = pin.SE3(make_transform(robot.spec.tcp.xyz, robot.spec.tcp.rpy)).inverse()
        self._obstacles: list[Obstacle] = list(obstacles)
        n = robot.dof
        self._joints = tuple(robot.spec.arm.joints)
        self._frame = robot.spec.tcp.frame
        self._nominal = np.array(self.config.nominal if self.config.nominal is not None else robot.home, dtype=float)
        self._lb, self._ub = np.empty(n), np.empty(n)
        self._b = np.empty(2 * n)
        self._joint_mode = False
        self._held: Obstacle | None = None
        self._build_solver()

    def attach(self, held: Obstacle | None) -> None:
        """Carry ``held`` as a geometry of the hand (rebuilds placo's solver), or nothing."""
        self._held = held
        self._build_solver()

    def __repr__(self) -> str:
        return f"PlacoBackend(robot={self.robot.name!r}, obstacles={[o.name for o in self._obstacles]})"

    def _build_solver(self) -> None:
        self.ik = ik = build_placo_ik(self.robot, self._obstacles, self.config, self._width, self._allowed, self._held)
        self._joint_mode = False
        v = ik.v_offsets  # a slice where the arm's Δq is contiguous (it is on every robot so far)
        contiguous = np.array_equal(v, np.arange(v[0], v[0] + len(v)))
        self._v_cols: slice | np.ndarray = slice(int(v[0]), int(v[0]) + len(v)) if contiguous else v

    @property
    def watched_pairs(self) -> int:
        """Geometry pairs placo's avoid-collisions constraint covers."""
        return len(self.ik.wrapper.collision_model.collisionPairs)

    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        self._obstacles = list(obstacles)
        self._build_solver()

    def move_obstacle(self, name: str, T_world_obstacle: np.ndarray) -> None:
        ids = self.ik.obstacle_ids
        if name not in ids:
            raise ClapmpcError(f"unknown obstacle {name!r}; known: {', '.join(sorted(ids))}")
        T = np.asarray(T_world_obstacle, dtype=float)
        obj = self.ik.wrapper.collision_model.geometryObjects[ids[name]]
        obj.placement = pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())
        self._obstacles = [
            o if o.name != name else Obstacle(o.name, o.kind, o.size, T, o.vertices) for o in self._obstacles
        ]

    def allow_contacts(self, obstacles: Iterable[str]) -> None:
        allowed = set(obstacles)
        if allowed == self._allowed:
            return
        self._allowed = allowed
        ik = self.ik  # only the pair list changes: no new robot or solver
        pairs = collision_pairs(
            self.robot, ik.wrapper, ik.obstacle_ids, allowed, self.config.self_collision, ik.held_id
        )
        load_pairs(ik.wrapper, pairs)

    def set_gripper(self, width: float) -> None:
        self._width = width
        if self.ik.gripper_offsets is not None:
            self.ik.state_q[self.ik.gripper_offsets] = self.robot.gripper_joint_values(width)

    def _set_joint_mode(self, joint: bool) -> None:
        """Swap the task weights between a Cartesian target (frame task + light posture) and a joint one."""
        ik, cfg = self.ik, self.config
        if joint:
            ik.frame_task.configure("tcp", "soft", 0.0, 0.0)
            ik.posture_task.configure("posture", "soft", 1.0)
        else:
            ik.frame_task.configure("tcp", "soft", cfg.position_weight, cfg.orientation_weight)
            ik.posture_task.configure("posture", "soft", cfg.posture_weight)
        self._joint_mode = joint

    def solve(self, q: np.ndarray, dq: np.ndarray, target: IKTarget, dt: float) -> IKResult:
        ik, cfg = self.ik, self.config
        rw, s = ik.wrapper, ik.solver
        ik.state_q[ik.offsets] = q
        rw.state.q = ik.state_q
        rw.update_kinematics()
        s.dt = dt
        T_now = pin.SE3(rw.get_T_world_frame(self._frame))
        if (target.q_ref is not None) is not self._joint_mode:
            self._set_joint_mode(target.q_ref is not None)
        if target.q_ref is not None:
            posture = np.asarray(target.q_ref, dtype=float)
            ik.frame_task.T_world_frame = T_now.homogeneous  # weight 0: unused
        else:
            # placo closes the whole task error in one tick: aim at the fraction K·dt of the way to the
            # (led) reference, which gives its feedback the gain K [1/s] of the other backends. Done on the
            # flange (the task's frame): T_f·exp(α·log(T_f⁻¹ T_g)) is the TCP's step followed by T_tcp_link.
            T_goal = pin.SE3(lead_pose(target, 1.0 / cfg.position_gain)) * self._X_tcp_link
            step = pin.exp6(min(1.0, cfg.position_gain * dt) * pin.log6(T_now.actInv(T_goal)))
            ik.frame_task.T_world_frame = (T_now * step).homogeneous
            posture = q + min(1.0, cfg.posture_gain * dt) * (self._nominal - q)  # the same fraction rule
        ik.posture_task.set_joints(dict(zip(self._joints, posture.tolist(), strict=True)))
        lb, ub, b = self._lb, self._ub, self._b
        self._bounds.into(q, dq, dt, lb, ub)
        n = len(q)
        np.multiply(ub, dt, out=b[:n])  # b = (q + ub·dt, −(q + lb·dt)), without temporaries
        b[:n] += q
        np.multiply(lb, dt, out=b[n:])
        b[n:] += q
        np.negative(b[n:], out=b[n:])
        ik.acceleration.b = b
        try:
            delta = s.solve(False)
        except RuntimeError:  # infeasible: hold the pose, keep the collision constraint, drop acceleration
            return self._brake(q, T_now, lb, ub, dt)
        return IKResult(np.asarray(delta)[self._v_cols] / dt, True, float("nan"), 0)

    def _brake(self, q: np.ndarray, T_now: pin.SE3, lb: np.ndarray, ub: np.ndarray, dt: float) -> IKResult:
        """Hold the pose (a joint move: the joints) with the collision constraint and no acceleration limit."""
        ik = self.ik
        ik.frame_task.T_world_frame = T_now.homogeneous
        if self._joint_mode:
            ik.posture_task.set_joints(dict(zip(self._joints, q.tolist(), strict=True)))
        ik.acceleration.b = np.full(2 * self.robot.dof, 1e3)
        try:
            delta = ik.solver.solve(False)
        except RuntimeError:
            return IKResult(np.clip(np.zeros(self.robot.dof), lb, ub), False, float("nan"), 0)
        return IKResult(np.asarray(delta)[self._v_cols] / dt, False, float("nan"), 0)
