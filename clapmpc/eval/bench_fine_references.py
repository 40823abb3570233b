"""The reference rows of ``clapmpc bench fine``: mink or placo alone in the tick, posing our problem.

See :mod:`clapmpc.eval.bench_fine` for the rows.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from clapmpc.eval.bench_fine_loop import (
    CONFIG,
    DT,
    MINK_DAQP,
    MINK_REFERENCE,
    PLACO_DIRECT,
    Loop,
    _no_pairs,
    leads,
    obstacles,
)
from clapmpc.geometry.se3 import make_transform
from clapmpc.robot.model import RobotModel

# -- mink alone ---------------------------------------------------------------------------------


@dataclass
class MinkProblem:
    """The default backend's problem of one scenario, posed in mink (see :func:`mink_problem`)."""

    configuration: Any  # mink.Configuration
    qpos: np.ndarray  # the MuJoCo configuration loaded each tick (arm joints set per tick)
    arm_q: np.ndarray  # arm joints in qpos
    arm_v: np.ndarray  # arm joints in the velocity
    frame: Any  # mink.FrameTask on the TCP site
    tasks: list[Any]
    limits: list[Any]  # configuration, velocity, acceleration and collision limits
    constraints: list[Any]  # the fingers frozen (the default backend holds them at their width)
    acceleration: Any  # mink_backend.AccelerationLimit; its dq_prev is set per tick
    collision: Any  # mink.CollisionAvoidanceLimit


def mink_problem(robot: RobotModel, scenario: str) -> MinkProblem:
    """The default backend's problem in mink's terms, with :data:`CONFIG`.

    * costs: mink weighs a task's residual, ours its square, so each cost is √weight; mink's
      residuals are Δq = q̇·dt, which scales every term by dt² alike, so the damping is ours;
    * gains: mink's are per tick, K·dt (one per task: :data:`CONFIG`'s position and orientation
      gains are equal); the frame task aims at the target led by 1/K (:func:`leads`);
    * limits: ConfigurationLimit with the limit gain, VelocityLimit, the acceleration limit
      of the mink backend, and a DofFreezingTask constraint on the fingers;
    * collisions: every robot geom against every obstacle and the spec's self pairs, the pairs of
      the default backend (its base is a mocap body, see :func:`mink_backend.compile_scene`); mink
      bounds Δd ≤ gain·(d − d_safe)/dt on Δq, so ``gain = γ·dt²`` gives ḋ ≥ −γ (d − d_safe).
    """
    import mink

    from clapmpc.fine.backends.mink_backend import collision_geom_pairs, compile_scene, joint_limits, start_qpos
    from clapmpc.robot.mujoco_model import TCP_SITE

    cfg, obs = CONFIG, obstacles(scenario)
    model = compile_scene(robot, obs, base_as_mocap=True)
    width = robot.spec.gripper.open_width if robot.spec.gripper is not None else 0.0
    qpos = start_qpos(robot, model, robot.home, width)
    configuration = mink.Configuration(model, qpos)
    frame = mink.FrameTask(
        TCP_SITE,
        "site",
        position_cost=np.sqrt(cfg.position_weight),
        orientation_cost=np.sqrt(cfg.orientation_weight),
        gain=min(1.0, cfg.position_gain * DT),
    )
    posture = mink.PostureTask(model, cost=np.sqrt(cfg.posture_weight), gain=min(1.0, cfg.posture_gain * DT))
    nominal = qpos.copy()
    if cfg.nominal is not None:
        nominal[robot.arm.mj_qpos] = cfg.nominal
    posture.set_target(nominal)
    limits, acceleration = joint_limits(robot, model, cfg.limit_gain)
    pairs = collision_geom_pairs(robot, model, [f"obstacle/{o.name}" for o in obs], (), cfg.self_collision)
    collision = mink.CollisionAvoidanceLimit(
        model,
        geom_pairs=pairs,
        gain=cfg.collision_gain * DT * DT,
        minimum_distance_from_collisions=cfg.safety_distance,
        collision_detection_distance=cfg.influence_distance,
    )
    constraints = []
    if robot.gripper is not None:
        constraints.append(mink.DofFreezingTask(model, [int(i) for i in robot.gripper.mj_dof]))
    return MinkProblem(
        configuration, qpos, robot.arm.mj_qpos, robot.arm.mj_dof, frame, [frame, posture], [*limits, collision],
        constraints, acceleration, collision,
    )  # fmt: skip


def _mink_loop(robot: RobotModel, scenario: str, q0: np.ndarray, ticks: int, direct_daqp: bool) -> Loop:
    """A loop written against mink alone (``solve_ik``, or ``build_ik`` + daqp); nothing of ours in the tick."""
    import daqp
    import mink

    p = mink_problem(robot, scenario)
    configuration, qpos, arm_q, arm_v, frame = p.configuration, p.qpos, p.arm_q, p.arm_v, p.frame
    tasks, limits, constraints, acceleration = p.tasks, p.limits, p.constraints, p.acceleration
    without_acceleration = [lim for lim in limits if lim is not acceleration]
    targets = [mink.SE3.from_matrix(T) for T in leads(scenario, ticks)]  # built outside the timing
    damping = CONFIG.damping
    sense, lower = np.zeros(0, dtype=np.intc), np.zeros(0)

    def solve_daqp(limits: list[Any]) -> np.ndarray | None:
        nonlocal sense, lower
        qp = mink.build_ik(configuration, tasks, DT, damping, limits, constraints)
        A = np.vstack([M for M in (qp.G, qp.A) if M is not None])  # inequality rows, then equality rows
        upper = np.concatenate([v for v in (qp.h, qp.b) if v is not None])
        m = 0 if qp.G is None else qp.G.shape[0]
        if sense.size != upper.size:  # the first tick (mink's rows are the same every tick)
            sense, lower = np.zeros(upper.size, dtype=np.intc), np.full(upper.size, -np.inf)
            sense[m:] = 5
        lower[m:] = upper[m:]
        x, _, flag, _ = daqp.solve(qp.P, qp.q, A, upper, lower, sense)
        return np.asarray(x) / DT if flag >= 1 else None

    def solve_mink(limits: list[Any]) -> np.ndarray | None:
        try:
            return mink.solve_ik(configuration, tasks, DT, "daqp", damping, limits=limits, constraints=constraints)
        except mink.NoSolutionFound:
            return None

    solve = solve_daqp if direct_daqp else solve_mink

    def step(k: int, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, bool]:
        qpos[arm_q] = q
        configuration.update(qpos)
        acceleration.dq_prev = dq
        frame.set_target(targets[k])
        v = solve(limits)
        if v is not None:
            return v[arm_v], True
        v = solve(without_acceleration)  # infeasible: drop the acceleration limit, else stop
        return (v[arm_v] if v is not None else np.zeros(len(arm_v))), False

    name, solver = (MINK_DAQP, "daqp") if direct_daqp else (MINK_REFERENCE, "qpsolvers/daqp")
    return Loop(name, solver, scenario, p.collision.max_num_contacts, robot, q0, step, _no_pairs, ticks)


# -- placo alone --------------------------------------------------------------------------------


def _placo_direct_loop(robot: RobotModel, scenario: str, q0: np.ndarray, ticks: int) -> Loop:
    """placo's solver set up as the placo backend does, driven by placo and pinocchio alone in the tick.

    placo closes a task's whole error in one tick, so the frame target is the fraction ``K·dt``
    of the way to the led target (in the flange frame, which moves the TCP the same way), and
    the joints target the fraction ``k_p·dt`` of the way to the nominal posture. The acceleration
    half-spaces bound q + Δq by q + (q̇_prev ± a_max·dt)·dt; placo's own limits do the rest.
    """
    from clapmpc.fine.backends.placo_backend import build_placo_ik

    width = robot.spec.gripper.open_width if robot.spec.gripper is not None else 0.0
    ik = build_placo_ik(robot, obstacles(scenario), CONFIG, width)
    rw, solver, frame_task, posture_task, acceleration = (
        ik.wrapper, ik.solver, ik.frame_task, ik.posture_task, ik.acceleration
    )  # fmt: skip
    state_q, offsets, v_offsets = ik.state_q, ik.offsets, ik.v_offsets
    frame, joints = robot.spec.tcp.frame, tuple(robot.spec.arm.joints)
    T_tcp_link = np.linalg.inv(make_transform(robot.spec.tcp.xyz, robot.spec.tcp.rpy))
    targets = [pin.SE3(T @ T_tcp_link) for T in leads(scenario, ticks)]  # the flange's, built outside the timing
    alpha, alpha_p = min(1.0, CONFIG.position_gain * DT), min(1.0, CONFIG.posture_gain * DT)
    nominal = np.array(CONFIG.nominal if CONFIG.nominal is not None else robot.home, dtype=float)
    da = robot.acceleration_limits * DT
    no_acceleration = np.full(2 * robot.dof, 1e3)
    solver.dt = DT

    def step(k: int, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, bool]:
        state_q[offsets] = q
        rw.state.q = state_q
        rw.update_kinematics()
        T_now = pin.SE3(rw.get_T_world_frame(frame))
        frame_task.T_world_frame = (T_now * pin.exp6(alpha * pin.log6(T_now.actInv(targets[k])))).homogeneous
        posture_task.set_joints(dict(zip(joints, (q + alpha_p * (nominal - q)).tolist(), strict=True)))
        acceleration.b = np.concatenate((q + (dq + da) * DT, -(q + (dq - da) * DT)))
        try:
            return solver.solve(False)[v_offsets] / DT, True
        except RuntimeError:  # infeasible: hold the pose without the acceleration limit, else stop
            frame_task.T_world_frame = T_now.homogeneous
            acceleration.b = no_acceleration
            try:
                return solver.solve(False)[v_offsets] / DT, False
            except RuntimeError:
                return np.zeros(len(q)), False

    pairs = len(rw.collision_model.collisionPairs)
    return Loop(PLACO_DIRECT, "placo", scenario, pairs, robot, q0, step, _no_pairs, ticks)


# -- the benchmark ------------------------------------------------------------------------------
