"""The ``mink`` backend: mink's tasks and limits on the robot's MuJoCo model.

FrameTask on the ``tcp`` site + PostureTask, ConfigurationLimit, VelocityLimit and
CollisionAvoidanceLimit (robot geoms vs obstacle geoms, and the spec's self-collision pairs).
mink has no acceleration limit; :class:`AccelerationLimit` adds one to its QP.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import mink
import mujoco
import numpy as np

from clapmpc.errors import ClapmpcError
from clapmpc.fine.backends.base import IKResult, IKTarget, WrappedSolverBackend, lead_pose
from clapmpc.fine.obstacles import Obstacle, add_to_mjspec
from clapmpc.geometry.se3 import matrix_to_quat
from clapmpc.robot.mujoco_model import TCP_SITE
from clapmpc.robot.pinocchio_model import link_of


class AccelerationLimit(mink.Limit):
    """|q̇ − q̇_prev| ≤ a_max · dt on the arm joints, as mink inequalities on Δq = q̇ · dt."""

    def __init__(self, model: mujoco.MjModel, dofs: np.ndarray, a_max: np.ndarray):
        n = len(dofs)
        self._G = np.zeros((2 * n, model.nv))
        self._G[np.arange(n), dofs] = 1.0
        self._G[n + np.arange(n), dofs] = -1.0
        self.a_max = np.asarray(a_max, dtype=float)
        self.dq_prev = np.zeros(n)

    def __repr__(self) -> str:
        return f"AccelerationLimit(a_max={self.a_max.tolist()})"

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> mink.Constraint:
        da = self.a_max * dt
        h = np.concatenate(((self.dq_prev + da) * dt, -(self.dq_prev - da) * dt))
        return mink.Constraint(G=self._G, h=h)


class MinkBackend(WrappedSolverBackend):
    """Differential IK by mink (see the module docstring)."""

    name = "mink"

    def _build(self, obstacles: Sequence[Obstacle]) -> None:
        self.set_obstacles(obstacles)

    def __repr__(self) -> str:
        return f"MinkBackend(robot={self.robot.name!r}, solver={self.solver_name!r}, obstacles={self._obstacle_names})"

    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        spec = self.robot.mjspec.copy()
        add_to_mjspec(spec, list(obstacles))
        self.model = spec.compile()
        self._obstacle_names = [f"obstacle/{o.name}" for o in obstacles]
        q0 = np.zeros(self.model.nq)
        q0[self.robot.arm.mj_qpos] = self.robot.home
        if self.robot.gripper is not None:
            q0[self.robot.gripper.mj_qpos] = self.robot.gripper_joint_values(self._width)
        self._q = q0
        self.configuration = mink.Configuration(self.model, q0)
        cfg = self.config
        self.frame_task = mink.FrameTask(
            TCP_SITE, "site", position_cost=cfg.position_weight, orientation_cost=cfg.orientation_weight, gain=1.0
        )
        self.posture_task = mink.PostureTask(self.model, cost=cfg.posture_weight)
        nominal = q0.copy()
        if cfg.nominal is not None:
            nominal[self.robot.arm.mj_qpos] = cfg.nominal
        self.posture_task.set_target(nominal)
        self.tasks = [self.frame_task, self.posture_task]
        velocities = dict(zip(self.robot.spec.arm.joints, self.robot.velocity_limits, strict=True))
        self._acceleration = AccelerationLimit(self.model, self.robot.arm.mj_dof, self.robot.acceleration_limits)
        self._base_limits = [
            mink.ConfigurationLimit(self.model, gain=cfg.limit_gain),
            mink.VelocityLimit(self.model, velocities),
            self._acceleration,
        ]
        self._build_collision_limit()

    def _robot_geoms(self, bodies: Iterable[str] | None = None) -> list[int]:
        m = self.model
        names = set(bodies) if bodies is not None else None
        out = []
        for g in range(m.ngeom):
            body = m.geom_bodyid[g]
            if m.body_weldid[body] == 0 or m.geom_contype[g] == 0:
                continue  # world geoms, obstacles, visual geoms
            if names is None or m.body(body).name in names:
                out.append(g)
        return out

    def _build_collision_limit(self) -> None:
        cfg = self.config
        fingers = set()
        if self.robot.gripper is not None:
            for j in self.robot.gripper.names:
                fingers.add(self.robot.urdf.joints[j].child)
        finger_geoms = set(self._robot_geoms(fingers))
        pairs: list[tuple[list[int | str], list[int | str]]] = []
        for obstacle in self._obstacle_names:
            geoms = self._robot_geoms()
            if obstacle.removeprefix("obstacle/") in self._allowed:  # the fingers may touch it
                geoms = [g for g in geoms if g not in finger_geoms]
            pairs.append((list(geoms), [obstacle]))
        if cfg.self_collision:
            for a, b in (tuple(sorted(p)) for p in self._self_link_pairs()):
                ga, gb = self._robot_geoms([a]), self._robot_geoms([b])
                if ga and gb:
                    pairs.append((list(ga), list(gb)))
        self._limits = list(self._base_limits)
        self._collision_limit = None
        if pairs:
            self._collision_limit = mink.CollisionAvoidanceLimit(
                self.model,
                geom_pairs=pairs,
                gain=cfg.collision_gain * 1e-6,  # set per tick, see solve()
                minimum_distance_from_collisions=cfg.safety_distance,
                collision_detection_distance=cfg.influence_distance,
            )
            self._limits.append(self._collision_limit)

    def _self_link_pairs(self) -> set[tuple[str, str]]:
        geom = self.robot.collision_model
        out = set()
        for p in geom.collisionPairs:
            a = link_of(self.robot.model, geom.geometryObjects[p.first])
            b = link_of(self.robot.model, geom.geometryObjects[p.second])
            out.add(tuple(sorted((a, b))))
        return out  # type: ignore[return-value]

    def move_obstacle(self, name: str, T_world_obstacle: np.ndarray) -> None:
        gid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"obstacle/{name}")
        if gid < 0:
            raise ClapmpcError(f"unknown obstacle {name!r}; known: {', '.join(self._obstacle_names)}")
        T = np.asarray(T_world_obstacle, dtype=float)
        self.model.geom_pos[gid] = T[:3, 3]
        self.model.geom_quat[gid] = matrix_to_quat(T[:3, :3])

    def allow_contacts(self, obstacles: Iterable[str]) -> None:
        self._allowed = set(obstacles)
        self._build_collision_limit()

    def set_gripper(self, width: float) -> None:
        self._width = width
        if self.robot.gripper is not None:
            self._q[self.robot.gripper.mj_qpos] = self.robot.gripper_joint_values(width)

    def solve(self, q: np.ndarray, dq: np.ndarray, target: IKTarget, dt: float) -> IKResult:
        self._q[self.robot.arm.mj_qpos] = q
        self.configuration.update(self._q)
        self._acceleration.dq_prev = dq
        cfg = self.config
        self.frame_task.set_target(mink.SE3.from_matrix(lead_pose(target, 1.0 / cfg.position_gain)))
        self.frame_task.gain = min(1.0, cfg.position_gain * dt)  # mink's gains are per tick: K·dt
        self.posture_task.gain = min(1.0, cfg.posture_gain * dt)
        if self._collision_limit is not None:
            # mink bounds Δd ≤ gain·(d − d_safe)/dt on Δq = q̇·dt: gain = γ·dt² gives ḋ ≥ −γ (d − d_safe)
            self._collision_limit.gain = self.config.collision_gain * dt * dt
        try:
            v = mink.solve_ik(
                self.configuration, self.tasks, dt, self.solver_name, self.config.damping, limits=self._limits
            )
            feasible = True
            v_arm = v[self.robot.arm.mj_dof]
        except mink.NoSolutionFound:  # keep the collision limit, drop the acceleration limit, brake
            feasible = False
            self.frame_task.set_target_from_configuration(self.configuration)
            limits = [lim for lim in self._limits if lim is not self._acceleration]
            try:
                v = mink.solve_ik(self.configuration, [self.frame_task], dt, self.solver_name, 1.0, limits=limits)
                v_arm = v[self.robot.arm.mj_dof]
            except mink.NoSolutionFound:
                lb, ub = self._bounds(q, dq, dt)
                v_arm = np.clip(np.zeros(self.robot.dof), lb, ub)
        return IKResult(v_arm, feasible, float("nan"), 0)  # mink keeps its distances to itself
