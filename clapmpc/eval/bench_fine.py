"""``clapmpc bench fine``: per-tick cost and behaviour of every IK backend and QP solver.

Two scenarios on the Panda, 1 kHz, the same moving targets for every row:

* ``free``: the TCP follows a vertical circle in free space (0 active collision pairs);
* ``contact``: the TCP circles low between two blocks on the table and is commanded 1 cm below
  the table top, so the hand, fingers and link 7 keep ≥ 15 pairs within the influence distance.

Each row reports the median and 90th percentile of the time one backend takes per tick, the
TCP tracking error, the deepest penetration (measured independently with coal on every pair),
and the closing speed at 5 mm from an obstacle. The reference row is a loop written directly
against mink (FrameTask + PostureTask + ConfigurationLimit + VelocityLimit +
CollisionAvoidanceLimit, daqp).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import pinocchio as pin

from clapmpc.fine.backends import IKConfig, IKTarget, make_backend
from clapmpc.fine.collision import CollisionModel
from clapmpc.fine.obstacles import Obstacle
from clapmpc.geometry.se3 import TCP_DOWN
from clapmpc.robot.model import RobotModel

DT = 0.001  # [s]
TICKS = 3000
SAFETY = 0.002  # [m] the same for every backend
INFLUENCE = 0.05  # [m]


@dataclass
class BenchRow:
    backend: str
    solver: str
    scenario: str
    active_pairs: float  # mean geometry pairs within the influence distance (-1: not reported)
    constraint_rows: float  # mean collision rows in the QP (one per link pair)
    median_us: float
    p90_us: float
    ratio_to_mink_reference: float | None  # median / the reference's median (0.25: 4× faster)
    tracking_error_mm: float  # median TCP position error vs the target
    max_penetration_mm: float
    closing_speed_mm_s_at_5mm: float | None  # fastest approach while 4–6 mm from an obstacle
    ticks: int


def obstacles(scenario: str) -> list[Obstacle]:
    table = Obstacle.box("table", (1.2, 1.2, 0.04), (0.5, 0.0, -0.02))
    if scenario == "free":
        return [table]
    return [
        table,
        Obstacle.box("block_left", (0.04, 0.04, 0.04), (0.5, 0.09, 0.02)),
        Obstacle.box("block_right", (0.04, 0.04, 0.04), (0.5, -0.09, 0.02)),
    ]


def target(scenario: str, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Target pose and twist [v; ω] at time ``t``."""
    T = np.eye(4)
    T[:3, :3] = TCP_DOWN
    w = 2.0  # [rad/s]
    if scenario == "free":
        r, c = 0.10, np.array([0.45, 0.0, 0.45])
        T[:3, 3] = c + r * np.array([0.0, np.cos(w * t), np.sin(w * t)])
        v = r * w * np.array([0.0, -np.sin(w * t), np.cos(w * t)])
    else:
        r, c = 0.03, np.array([0.5, 0.0, 0.0])
        T[:3, 3] = c + np.array([r * np.cos(w * t), r * np.sin(w * t), 0.0])  # tips 1 cm into the table
        v = np.array([-r * w * np.sin(w * t), r * w * np.cos(w * t), 0.0])
    return T, np.concatenate((v, np.zeros(3)))


class DistanceProbe:
    """Independent coal distances of every robot–obstacle and self pair (not timed)."""

    def __init__(self, robot: RobotModel, obs: list[Obstacle]):
        self.robot = robot
        self.cm = CollisionModel(robot, obs, influence_distance=1.0, safety_distance=0.0)
        self.data = robot.model.createData()
        self.gd = pin.GeometryData(self.cm.geom)
        self.results = [self.gd.distanceResults[k] for k in range(self.cm.n_pairs)]

    def min_distance(self, q_arm: np.ndarray) -> float:
        pin.computeDistances(self.robot.model, self.data, self.cm.geom, self.gd, self.robot.full_q(q_arm))
        return min(r.min_distance for r in self.results)


def start_configuration(robot: RobotModel, scenario: str) -> np.ndarray:
    """A configuration at the first target (solved offline, without obstacles)."""
    backend = make_backend("pinocchio", robot, [], IKConfig())
    q, dq = robot.home.copy(), np.zeros(robot.dof)
    T0, _ = target(scenario, 0.0)
    if scenario == "contact":
        T0 = T0.copy()
        T0[2, 3] = 0.02
    for _ in range(4000):
        dq = backend.solve(q, dq, IKTarget(T0), DT).dq
        q = q + dq * DT
    return q


Step = Callable[[np.ndarray, np.ndarray, IKTarget], np.ndarray]


def _run(
    robot: RobotModel, scenario: str, q0: np.ndarray, step: Step, active: Callable[[], tuple[int, int]], ticks: int
) -> dict[str, float | None]:
    probe = DistanceProbe(robot, obstacles(scenario))
    goals = [IKTarget(*target(scenario, k * DT)) for k in range(ticks + 1)]  # built outside the timing
    q, dq = q0.copy(), np.zeros(robot.dof)
    times, errors, closing, pairs, rows = [], [], [], [], []
    d_prev = probe.min_distance(q)
    worst = d_prev
    for k in range(ticks):
        t0 = time.perf_counter()
        dq = step(q, dq, goals[k])
        times.append(time.perf_counter() - t0)
        q = np.clip(q + dq * DT, robot.lower, robot.upper)
        errors.append(np.linalg.norm(robot.tcp_pose(q)[:3, 3] - goals[k + 1].T_world_tcp[:3, 3]))
        d = probe.min_distance(q)
        worst = min(worst, d)
        if 0.004 <= d <= 0.006:
            closing.append((d_prev - d) / DT)
        d_prev = d
        near, n_rows = active()
        pairs.append(near)
        rows.append(n_rows)
    us = np.array(times) * 1e6
    return {
        "active_pairs": float(np.mean(pairs)),
        "constraint_rows": float(np.mean(rows)),
        "median_us": float(np.median(us)),
        "p90_us": float(np.percentile(us, 90)),
        "tracking_error_mm": float(np.median(errors) * 1e3),
        "max_penetration_mm": float(max(0.0, -worst) * 1e3),
        "closing_speed_mm_s_at_5mm": float(max(closing) * 1e3) if closing else None,
    }


def _backend_row(robot: RobotModel, name: str, solver: str, scenario: str, q0: np.ndarray, ticks: int) -> BenchRow:
    config = IKConfig(safety_distance=SAFETY, influence_distance=INFLUENCE)
    backend = make_backend(name, robot, obstacles(scenario), config, solver)

    def step(q: np.ndarray, dq: np.ndarray, goal: IKTarget) -> np.ndarray:
        return backend.solve(q, dq, goal, DT).dq

    def active() -> tuple[int, int]:
        rows = getattr(backend, "last_rows", None)
        return (rows.near, rows.G.shape[0]) if rows is not None else (-1, -1)

    stats = _run(robot, scenario, q0, step, active, ticks)
    return BenchRow(name, solver, scenario, ticks=ticks, ratio_to_mink_reference=None, **stats)  # type: ignore[arg-type]


def _mink_reference_row(robot: RobotModel, scenario: str, q0: np.ndarray, ticks: int) -> BenchRow:
    """The reference: a loop written directly against mink, nothing of ours in the tick."""
    import mink

    from clapmpc.fine.obstacles import add_to_mjspec
    from clapmpc.robot.mujoco_model import TCP_SITE

    spec = robot.mjspec.copy()
    obs = obstacles(scenario)
    add_to_mjspec(spec, obs)
    model = spec.compile()
    qpos = np.zeros(model.nq)
    qpos[robot.arm.mj_qpos] = q0
    if robot.gripper is not None:
        qpos[robot.gripper.mj_qpos] = robot.gripper_joint_values(0.08)
    configuration = mink.Configuration(model, qpos)
    frame = mink.FrameTask(TCP_SITE, "site", position_cost=1.0, orientation_cost=0.1, gain=1.0)
    posture = mink.PostureTask(model, cost=1e-3)
    posture.set_target(qpos)
    hand = [b for b in ("panda_link7", "panda_hand", "panda_leftfinger", "panda_rightfinger")]
    robot_geoms: list[int | str] = [
        g for b in hand for g in mink.get_body_geom_ids(model, model.body(b).id) if model.geom_contype[g]
    ]
    limits = [
        mink.ConfigurationLimit(model),
        mink.VelocityLimit(model, dict(zip(robot.spec.arm.joints, robot.velocity_limits, strict=True))),
        mink.CollisionAvoidanceLimit(
            model,
            [(robot_geoms, [f"obstacle/{o.name}" for o in obs])],
            minimum_distance_from_collisions=SAFETY,
            collision_detection_distance=INFLUENCE,
        ),
    ]
    arm_q, arm_v = robot.arm.mj_qpos, robot.arm.mj_dof

    def step(q: np.ndarray, dq: np.ndarray, goal: IKTarget) -> np.ndarray:
        configuration.data.qpos[arm_q] = q
        configuration.update()
        frame.set_target(mink.SE3.from_matrix(goal.T_world_tcp))
        v = mink.solve_ik(configuration, [frame, posture], DT, "daqp", 1e-12, limits=limits)
        return np.asarray(v[arm_v])

    stats = _run(robot, scenario, q0, step, lambda: (-1, -1), ticks)
    return BenchRow("mink_reference", "daqp", scenario, ticks=ticks, ratio_to_mink_reference=1.0, **stats)  # type: ignore[arg-type]


ROWS: tuple[tuple[str, str], ...] = (
    ("pinocchio", "daqp"),
    ("pinocchio", "quadprog"),
    ("pinocchio", "proxqp"),
    ("pinocchio", "osqp"),
    ("mink", "daqp"),
    ("placo", "daqp"),
)


def run_bench(
    ticks: int = TICKS, rows: tuple[tuple[str, str], ...] = ROWS, progress: Callable[[str], None] | None = None
) -> list[BenchRow]:
    """Every row of the benchmark, in one process (same machine state for all)."""
    robot = RobotModel.from_name("panda")
    out: list[BenchRow] = []
    for scenario in ("free", "contact"):
        q0 = start_configuration(robot, scenario)
        if progress:
            progress(f"{scenario}: mink_reference")
        ref = _mink_reference_row(robot, scenario, q0, ticks)
        out.append(ref)
        for name, solver in rows:
            if progress:
                progress(f"{scenario}: {name}/{solver}")
            n = ticks if solver != "osqp" else max(200, ticks // 5)
            row = _backend_row(robot, name, solver, scenario, q0, n)
            row.ratio_to_mink_reference = row.median_us / ref.median_us
            out.append(row)
    return out


TARGETS = {  # the default backend with ≥ 15 pairs within the influence distance
    "median_us <= 50": lambda r: r.median_us <= 50.0,
    "3x faster than the mink reference": lambda r: (
        r.ratio_to_mink_reference is not None and r.ratio_to_mink_reference <= 1 / 3
    ),
    "no penetration": lambda r: r.max_penetration_mm == 0.0,
    "closing speed at 5 mm <= 150 mm/s": lambda r: (r.closing_speed_mm_s_at_5mm or 0.0) <= 150.0,
    ">= 15 pairs within the influence distance": lambda r: r.active_pairs >= 15,
}


def check_targets(rows: list[BenchRow]) -> dict[str, bool]:
    """Which targets the default backend (pinocchio + daqp) meets in the contact scenario."""
    row = next(r for r in rows if r.backend == "pinocchio" and r.solver == "daqp" and r.scenario == "contact")
    return {name: bool(test(row)) for name, test in TARGETS.items()}


def rows_json(rows: list[BenchRow]) -> dict[str, object]:
    return {
        "dt": DT,
        "safety_distance": SAFETY,
        "influence_distance": INFLUENCE,
        "rows": [asdict(r) for r in rows],
        "targets": check_targets(rows),
    }
