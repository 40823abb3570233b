"""The ``placo`` backend: placo's KinematicsSolver on the robot's composed URDF.

A frame task on the TCP, a joints task for the posture, placo's joint and velocity limits, a
joint-space half-space constraint for the acceleration limits, and its avoid-collisions
constraint over the spec's self pairs plus robot ↔ obstacle pairs. Meshes are replaced by their
convex hulls, as in the default backend, so both see the same geometry.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterable, Sequence

import numpy as np
import pinocchio as pin
import placo

from clapmpc.errors import ClapmpcError
from clapmpc.fine.backends.base import IKResult, IKTarget, WrappedSolverBackend, lead_pose
from clapmpc.fine.obstacles import Obstacle
from clapmpc.geometry.se3 import make_transform
from clapmpc.robot.pinocchio_model import link_of


class PlacoBackend(WrappedSolverBackend):
    """Differential IK by placo (see the module docstring); placo uses its own QP solver, not ``solver_name``."""

    name = "placo"

    def _build(self, obstacles: Sequence[Obstacle]) -> None:
        robot = self.robot
        T_link_tcp = make_transform(robot.spec.tcp.xyz, robot.spec.tcp.rpy)
        self._T_link_tcp = T_link_tcp
        self._T_tcp_link = np.linalg.inv(T_link_tcp)
        self._obstacles: list[Obstacle] = list(obstacles)
        self._build_solver()

    def __repr__(self) -> str:
        return f"PlacoBackend(robot={self.robot.name!r}, obstacles={[o.name for o in self._obstacles]})"

    def _build_solver(self) -> None:
        robot, cfg = self.robot, self.config
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "robot.urdf")
            with open(path, "w") as fh:
                fh.write(robot.urdf.to_string())
            self.wrapper = rw = placo.RobotWrapper(path)
            ours = {o.name: o for o in robot.collision_model.geometryObjects}
            for obj in rw.collision_model.geometryObjects:  # convex hulls, as the default backend
                obj.geometry = ours[obj.name].geometry
            self._add_obstacles(rw)
            self._load_pairs(rw)
        self._offsets = np.array([rw.get_joint_offset(j) for j in robot.spec.arm.joints])
        self._v_offsets = np.array([rw.get_joint_v_offset(j) for j in robot.spec.arm.joints])
        self._gripper_offsets = (
            np.array([rw.get_joint_offset(j) for j in robot.gripper.names]) if robot.gripper is not None else None
        )
        for name, v in zip(robot.spec.arm.joints, robot.velocity_limits, strict=True):
            rw.set_velocity_limit(name, float(v))
        self._state_q = np.array(rw.state.q)
        if self._gripper_offsets is not None:
            self._state_q[self._gripper_offsets] = robot.gripper_joint_values(self._width)
        self.solver = s = placo.KinematicsSolver(rw)
        s.mask_fbase(True)
        if robot.gripper is not None:
            for j in robot.gripper.names:
                s.mask_dof(j)
        s.enable_joint_limits(True)
        s.enable_velocity_limits(True)
        self.frame_task = s.add_frame_task(robot.spec.tcp.frame, np.eye(4))
        self.frame_task.configure("tcp", "soft", cfg.position_weight, cfg.orientation_weight)
        self.posture_task = s.add_joints_task()
        self._nominal = np.array(cfg.nominal if cfg.nominal is not None else robot.home, dtype=float)
        self.posture_task.configure("posture", "soft", cfg.posture_weight)
        n = robot.dof
        A = np.zeros((2 * n, len(self._state_q)))
        A[np.arange(n), self._offsets] = 1.0
        A[n + np.arange(n), self._offsets] = -1.0
        self.acceleration = s.add_joint_space_half_spaces_constraint(A, np.zeros(2 * n))
        self.acceleration.configure("acceleration", "hard")
        self.collisions = s.add_avoid_self_collisions_constraint()
        self.collisions.configure("collisions", "hard")
        self.collisions.self_collisions_margin = cfg.safety_distance
        self.collisions.self_collisions_trigger = cfg.influence_distance

    def _add_obstacles(self, rw: placo.RobotWrapper) -> None:
        self._obstacle_ids: dict[str, int] = {}
        for ob in self._obstacles:
            self._obstacle_ids[ob.name] = rw.collision_model.addGeometryObject(ob.geometry_object())

    def _pairs(self, rw: placo.RobotWrapper) -> list[list[int]]:
        geom = rw.collision_model
        pairs = []
        index = {o.name: i for i, o in enumerate(geom.geometryObjects)}
        ours = self.robot.collision_model.geometryObjects
        if self.config.self_collision:
            pairs += [
                [index[ours[p.first].name], index[ours[p.second].name]]
                for p in self.robot.collision_model.collisionPairs
            ]
        fingers = set()
        if self.robot.gripper is not None:
            fingers = {self.robot.urdf.joints[j].child for j in self.robot.gripper.names}
        by_name = {o.name: o for o in ours}
        moving = {o.name for o in ours if o.parentJoint != 0}  # placo's model has a floating base
        for name, oid in self._obstacle_ids.items():
            for i, obj in enumerate(geom.geometryObjects):
                if obj.name not in moving:
                    continue
                if name in self._allowed and link_of(self.robot.model, by_name[obj.name]) in fingers:
                    continue
                pairs.append([i, oid])
        return pairs

    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        self._obstacles = list(obstacles)
        self._build_solver()

    def move_obstacle(self, name: str, T_world_obstacle: np.ndarray) -> None:
        if name not in self._obstacle_ids:
            raise ClapmpcError(f"unknown obstacle {name!r}; known: {', '.join(sorted(self._obstacle_ids))}")
        T = np.asarray(T_world_obstacle, dtype=float)
        obj = self.wrapper.collision_model.geometryObjects[self._obstacle_ids[name]]
        obj.placement = pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())
        self._obstacles = [
            o if o.name != name else Obstacle(o.name, o.kind, o.size, T, o.vertices) for o in self._obstacles
        ]

    def allow_contacts(self, obstacles: Iterable[str]) -> None:
        allowed = set(obstacles)
        if allowed == self._allowed:
            return
        self._allowed = allowed
        self._load_pairs(self.wrapper)  # only the pair list changes: no new robot or solver

    def _load_pairs(self, rw: placo.RobotWrapper) -> None:
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "pairs.json")
            with open(path, "w") as fh:
                json.dump(self._pairs(rw), fh)
            rw.load_collision_pairs(path)

    def set_gripper(self, width: float) -> None:
        self._width = width
        if self._gripper_offsets is not None:
            self._state_q[self._gripper_offsets] = self.robot.gripper_joint_values(width)

    def solve(self, q: np.ndarray, dq: np.ndarray, target: IKTarget, dt: float) -> IKResult:
        rw, s = self.wrapper, self.solver
        self._state_q[self._offsets] = q
        rw.state.q = self._state_q
        rw.update_kinematics()
        s.dt = dt
        # placo closes the whole task error in one tick: aim at the fraction K·dt of the way to the
        # (led) reference, which gives its feedback the gain K [1/s] of the other backends
        T_now = pin.SE3(rw.get_T_world_frame(self.robot.spec.tcp.frame) @ self._T_link_tcp)
        T_goal = pin.SE3(lead_pose(target, 1.0 / self.config.position_gain))
        step = pin.exp6(min(1.0, self.config.position_gain * dt) * pin.log6(T_now.actInv(T_goal)))
        self.frame_task.T_world_frame = (T_now * step).homogeneous @ self._T_tcp_link
        posture = q + min(1.0, self.config.posture_gain * dt) * (self._nominal - q)  # the same fraction rule
        self.posture_task.set_joints(dict(zip(self.robot.spec.arm.joints, posture.tolist(), strict=True)))
        lb, ub = self._bounds(q, dq, dt)
        self.acceleration.b = np.concatenate((q + ub * dt, -(q + lb * dt)))
        try:
            delta = s.solve(False)
        except RuntimeError:  # infeasible: hold the pose, keep the collision constraint, drop acceleration
            self.frame_task.T_world_frame = T_now.homogeneous @ self._T_tcp_link
            self.acceleration.b = np.full(2 * self.robot.dof, 1e3)
            try:
                delta = s.solve(False)
            except RuntimeError:
                return IKResult(np.clip(np.zeros(self.robot.dof), lb, ub), False, float("nan"), 0)
            return IKResult(np.asarray(delta)[self._v_offsets] / dt, False, float("nan"), 0)
        return IKResult(np.asarray(delta)[self._v_offsets] / dt, True, float("nan"), 0)
