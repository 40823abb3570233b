"""The ``mink`` backend: mink's tasks and limits on the robot's MuJoCo model.

FrameTask on the ``tcp`` site + PostureTask, ConfigurationLimit, VelocityLimit and
CollisionAvoidanceLimit (robot geoms vs obstacle geoms, and the spec's self-collision pairs).
mink has no acceleration limit; :class:`AccelerationLimit` adds one to its QP. Its VelocityLimit
holds the gripper joints still (the fine stage sets the width), so a finger's collision bound is
met by moving the arm, not by sliding the finger. A joint-space target (``IKTarget.q_ref``)
swaps both tasks for a second PostureTask (weight 1, gain 1: the reference's step plus its
error closed within the tick), under the same limits.

The model, the joint limits and the geom pairs are built by module functions
(:func:`compile_scene`, :func:`joint_limits`, :func:`collision_geom_pairs`), which
``bench fine``'s reference loop, written against mink alone, builds its problem with too.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import replace

import mink
import mujoco
import numpy as np

from clapmpc.errors import ClapmpcError
from clapmpc.fine.backends.base import IKResult, IKTarget, WrappedSolverBackend, lead_pose
from clapmpc.fine.collision import gripper_links
from clapmpc.fine.obstacles import Obstacle, add_to_mjspec
from clapmpc.geometry.se3 import matrix_to_quat
from clapmpc.robot.model import RobotModel
from clapmpc.robot.mujoco_model import TCP_SITE
from clapmpc.robot.pinocchio_model import link_of

HELD_GEOM = "held"  # the geom of a held object, on the body carrying the TCP
GeomPairs = list[tuple[list[int | str], list[int | str]]]  # mink's CollisionAvoidanceLimit ``geom_pairs``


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


def compile_scene(
    robot: RobotModel, obstacles: Sequence[Obstacle], base_as_mocap: bool = False, held: Obstacle | None = None
) -> mujoco.MjModel:
    """The robot's MuJoCo model with ``obstacles`` as world geoms named ``obstacle/<name>``, and a ``held``
    object (its pose relative to the TCP) as a geom named :data:`HELD_GEOM` on the body carrying the TCP.

    Args:
        base_as_mocap: make the robot's root body a mocap body (it stays where the spec puts
            it). mink's CollisionAvoidanceLimit skips geoms on bodies welded to each other's
            parent; with the base welded to the world that drops every first-link ↔ obstacle
            pair and every base ↔ link pair. A mocap base is its own weld, so they are kept.
    """
    spec = robot.mjspec.copy()
    if base_as_mocap:
        for body in spec.worldbody.bodies:
            body.mocap = True
    add_to_mjspec(spec, list(obstacles))
    if held is not None:
        mj = robot.mjmodel
        site = mj.site(TCP_SITE)
        T_body_tcp, R = np.eye(4), np.zeros(9)
        mujoco.mju_quat2Mat(R, site.quat)
        T_body_tcp[:3, :3], T_body_tcp[:3, 3] = R.reshape(3, 3), site.pos
        body = spec.body(mj.body(int(site.bodyid[0])).name)
        add_to_mjspec(spec, [replace(held, name=HELD_GEOM)], body, T_body_tcp, prefix="")
    return spec.compile()


def start_qpos(robot: RobotModel, model: mujoco.MjModel, q_arm: np.ndarray, width: float) -> np.ndarray:
    """The MuJoCo configuration of arm joints ``q_arm`` [rad] and gripper width ``width`` [m]."""
    q = np.zeros(model.nq)
    q[robot.arm.mj_qpos] = q_arm
    if robot.gripper is not None:
        q[robot.gripper.mj_qpos] = robot.gripper_joint_values(width)
    return q


def joint_limits(
    robot: RobotModel, model: mujoco.MjModel, limit_gain: float, hold_gripper: bool = False
) -> tuple[list[mink.Limit], AccelerationLimit]:
    """The arm's ConfigurationLimit, VelocityLimit and :class:`AccelerationLimit`; the last also alone.

    Args:
        hold_gripper: also give the gripper joints a zero velocity limit. mink's variable spans every
            joint, so without it the QP may meet a finger's collision bound by sliding the finger
            (a motion nobody commands) instead of moving the arm.
    """
    velocities = {name: float(v) for name, v in zip(robot.spec.arm.joints, robot.velocity_limits, strict=True)}
    if hold_gripper and robot.gripper is not None:
        velocities.update({name: 0.0 for name in robot.gripper.names})
    acceleration = AccelerationLimit(model, robot.arm.mj_dof, robot.acceleration_limits)
    return [
        mink.ConfigurationLimit(model, gain=limit_gain),
        mink.VelocityLimit(model, velocities),
        acceleration,
    ], acceleration


def robot_geoms(model: mujoco.MjModel, bodies: Iterable[str] | None = None) -> list[int]:
    """Collision geoms on bodies not welded to the world (of ``bodies`` only, if given); no visual geoms."""
    names = set(bodies) if bodies is not None else None
    out = []
    for g in range(model.ngeom):
        body = model.geom_bodyid[g]
        if model.body_weldid[body] == 0 or model.geom_contype[g] == 0:
            continue  # world geoms, obstacles, visual geoms
        if names is None or model.body(body).name in names:
            out.append(g)
    return out


def self_link_pairs(robot: RobotModel) -> set[tuple[str, str]]:
    """The spec's self-collision pairs as sorted (link, link) names."""
    geom = robot.collision_model
    out = set()
    for p in geom.collisionPairs:
        a = link_of(robot.model, geom.geometryObjects[p.first])
        b = link_of(robot.model, geom.geometryObjects[p.second])
        out.add(tuple(sorted((a, b))))
    return out  # type: ignore[return-value]


def collision_geom_pairs(
    robot: RobotModel,
    model: mujoco.MjModel,
    obstacle_names: Sequence[str],
    allowed: Iterable[str] = (),
    self_collision: bool = True,
) -> GeomPairs:
    """mink geom pairs: every robot geom against each obstacle geom, and the spec's self pairs.

    Args:
        obstacle_names: the obstacles' MuJoCo geom names (``obstacle/<name>``).
        allowed: obstacles (without the prefix) the fingers and the hand may touch: their pairs are left out.
        self_collision: also the spec's self-collision link pairs.
    """
    allowed = set(allowed)
    finger_geoms = set(robot_geoms(model, gripper_links(robot)))  # the default backend's, fingers and hand
    held = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, HELD_GEOM)
    if held >= 0:  # a held object may touch what the fingers may
        finger_geoms.add(held)
    pairs: GeomPairs = []
    for obstacle in obstacle_names:
        geoms = robot_geoms(model)
        if obstacle.removeprefix("obstacle/") in allowed:  # the fingers may touch it
            geoms = [g for g in geoms if g not in finger_geoms]
        pairs.append((list(geoms), [obstacle]))
    if self_collision:
        for a, b in (tuple(sorted(p)) for p in self_link_pairs(robot)):
            ga, gb = robot_geoms(model, [a]), robot_geoms(model, [b])
            if ga and gb:
                pairs.append((list(ga), list(gb)))
    return pairs


class MinkBackend(WrappedSolverBackend):
    """Differential IK by mink (see the module docstring)."""

    name = "mink"

    def _build(self, obstacles: Sequence[Obstacle]) -> None:
        self._held: Obstacle | None = None
        self.set_obstacles(obstacles)

    def attach(self, held: Obstacle | None) -> None:
        """Carry ``held`` as a geom of the hand (rebuilds the model), or nothing."""
        self._held = held
        self.set_obstacles(self._obstacles)

    def __repr__(self) -> str:
        return f"MinkBackend(robot={self.robot.name!r}, solver={self.solver_name!r}, obstacles={self._obstacle_names})"

    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        self._obstacles = list(obstacles)
        self.model = compile_scene(self.robot, obstacles, held=self._held)
        self._obstacle_names = [f"obstacle/{o.name}" for o in obstacles]
        q0 = start_qpos(self.robot, self.model, self.robot.home, self._width)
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
        self.joint_task = mink.PostureTask(self.model, cost=1.0, gain=1.0)
        self._joint_tasks: list[mink.Task] = [self.joint_task]
        self._joint_goal = q0.copy()
        self._base_limits, self._acceleration = joint_limits(self.robot, self.model, cfg.limit_gain, True)
        self._build_collision_limit()

    @property
    def watched_pairs(self) -> int:
        """Geometry pairs in the collision limit."""
        return 0 if self._collision_limit is None else int(self._collision_limit.max_num_contacts)

    def _build_collision_limit(self) -> None:
        cfg = self.config
        pairs = collision_geom_pairs(self.robot, self.model, self._obstacle_names, self._allowed, cfg.self_collision)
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
        if self._collision_limit is not None:
            # mink bounds Δd ≤ gain·(d − d_safe)/dt on Δq = q̇·dt: gain = γ·dt² gives ḋ ≥ −γ (d − d_safe)
            self._collision_limit.gain = self.config.collision_gain * dt * dt
        if target.q_ref is not None:
            self._joint_goal[:] = self._q
            self._joint_goal[self.robot.arm.mj_qpos] = target.q_ref
            self.joint_task.set_target(self._joint_goal)
            tasks = self._joint_tasks
        else:
            self.frame_task.set_target(mink.SE3.from_matrix(lead_pose(target, 1.0 / cfg.position_gain)))
            self.frame_task.gain = min(1.0, cfg.position_gain * dt)  # mink's gains are per tick: K·dt
            self.posture_task.gain = min(1.0, cfg.posture_gain * dt)
            tasks = self.tasks
        try:
            v = mink.solve_ik(self.configuration, tasks, dt, self.solver_name, self.config.damping, limits=self._limits)
            v_arm, feasible = v[self.robot.arm.mj_dof], True
        except mink.NoSolutionFound:
            v_arm, feasible = self._brake(q, dq, dt, joint=target.q_ref is not None), False
        # mink meets its velocity limit to the QP solver's tolerance (10⁻⁴ over, at times): clip to the exact limit
        v_max = self.robot.velocity_limits
        return IKResult(np.clip(v_arm, -v_max, v_max), feasible, float("nan"), 0)  # mink keeps its distances to itself

    def _brake(self, q: np.ndarray, dq: np.ndarray, dt: float, joint: bool) -> np.ndarray:
        """Hold the pose (a joint move: the joints), keep the collision limit, drop the acceleration limit."""
        task: mink.Task = self.joint_task if joint else self.frame_task
        if joint:
            self.joint_task.set_target_from_configuration(self.configuration)
        else:
            self.frame_task.set_target_from_configuration(self.configuration)
        limits = [lim for lim in self._limits if lim is not self._acceleration]
        try:
            v = mink.solve_ik(self.configuration, [task], dt, self.solver_name, 1.0, limits=limits)
            return np.asarray(v[self.robot.arm.mj_dof])
        except mink.NoSolutionFound:
            lb, ub = self._bounds(q, dq, dt)
            return np.clip(np.zeros(self.robot.dof), lb, ub)
