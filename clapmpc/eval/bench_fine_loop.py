"""The measuring loop of ``clapmpc bench fine``: its scenarios, targets, probe and per-tick statistics.

See :mod:`clapmpc.eval.bench_fine` for what the benchmark reports.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from clapmpc.fine.backends import IKBackend, IKConfig, IKTarget, make_backend
from clapmpc.fine.backends.base import lead_pose
from clapmpc.fine.collision import CollisionModel
from clapmpc.fine.obstacles import Obstacle
from clapmpc.geometry.se3 import TCP_DOWN
from clapmpc.robot.model import RobotModel

DT = 0.001  # [s]
TICKS = 3000
TURNS = 20  # a scenario's rows take turns, each running ticks / TURNS ticks a turn
SAFETY = 0.002  # [m] the same for every backend
INFLUENCE = 0.05  # [m]
CONFIG = IKConfig(safety_distance=SAFETY, influence_distance=INFLUENCE)  # every row's weights, gains and limits
MINK_REFERENCE, MINK_DAQP, PLACO_DIRECT = "mink_reference", "mink_daqp", "placo_direct"
DEFAULT = ("pinocchio", "daqp")


@dataclass
class BenchRow:
    backend: str
    solver: str
    scenario: str
    watched_pairs: int | None  # geometry pairs the row's collision constraint covers (None: not reported)
    active_pairs: float | None  # mean geometry pairs within the influence distance (None: not reported)
    constraint_rows: float | None  # mean collision rows in the QP (one per link pair)
    mean_us: float
    median_us: float
    p90_us: float
    p99_us: float
    max_us: float
    ratio_to_mink_reference: float | None  # median / the reference's median (0.25: 4× faster)
    ratio_to_placo_direct: float | None  # median / placo_direct's median
    tracking_error_mm: float  # median TCP position error vs the target
    max_penetration_mm: float
    closing_speed_mm_s_at_5mm: float | None  # fastest approach while 4–6 mm from an obstacle
    infeasible_ticks: int  # ticks whose QP had no solution (the row's fallback ran)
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


def far_obstacles(count: int) -> list[Obstacle]:
    """``count`` boxes out of the arm's reach (3 m behind it): pairs that the broad phase checks in turn and
    drops, as it does most of an episode's, to bring a scenario's pair count up to an episode's."""
    return [Obstacle.box(f"far_{k}", (0.1, 0.1, 0.1), (-3.0, 0.3 * k, 0.5)) for k in range(count)]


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


def goals(scenario: str, ticks: int) -> list[IKTarget]:
    """The target of every tick, and of the one after the last."""
    return [IKTarget(*target(scenario, k * DT)) for k in range(ticks + 1)]


def leads(scenario: str, ticks: int) -> list[np.ndarray]:
    """The targets led by ``1/K`` along their twist, for pose-only solvers (see :func:`lead_pose`)."""
    return [lead_pose(g, 1.0 / CONFIG.position_gain) for g in goals(scenario, ticks)]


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


Step = Callable[[int, np.ndarray, np.ndarray], tuple[np.ndarray, bool]]  # (tick, q, dq) → (next dq, feasible)


def _no_pairs() -> tuple[float | None, float | None]:
    return None, None


def tick_stats(seconds: list[float]) -> dict[str, float]:
    """Mean, median, 90th and 99th percentile and maximum [µs] of every tick's time (no outlier dropped)."""
    us = np.asarray(seconds) * 1e6
    return {
        "mean_us": float(np.mean(us)),
        "median_us": float(np.median(us)),
        "p90_us": float(np.percentile(us, 90)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(np.max(us)),
    }


def _mean(values: list[float | None]) -> float | None:
    """The mean, or None when the row does not report the figure."""
    known = [v for v in values if v is not None]
    return float(np.mean(known)) if known and len(known) == len(values) else None


class Loop:
    """One row's closed loop: ``step`` drives the robot from ``q0`` for ``ticks`` ticks.

    Only ``step`` is timed; the tracking error and the distances (an independent coal probe on
    every pair) are measured after it. :meth:`advance` runs a block of ticks, so the rows of a
    scenario can take turns and a change in the machine's load falls on all of them alike.
    """

    def __init__(
        self,
        backend: str,
        solver: str,
        scenario: str,
        watched_pairs: int | None,
        robot: RobotModel,
        q0: np.ndarray,
        step: Step,
        active: Callable[[], tuple[float | None, float | None]],
        ticks: int,
    ):
        self.backend, self.solver, self.scenario, self.watched_pairs = backend, solver, scenario, watched_pairs
        self.robot, self.step, self.active, self.ticks = robot, step, active, ticks
        self.probe = DistanceProbe(robot, obstacles(scenario))
        self.refs = goals(scenario, ticks)  # built outside the timing
        self.q, self.dq = q0.copy(), np.zeros(robot.dof)
        self.k = 0
        self.times: list[float] = []
        self.errors: list[float] = []
        self.closing: list[float] = []
        self.pairs: list[float | None] = []
        self.rows: list[float | None] = []
        self.infeasible = 0
        self.d_prev = self.probe.min_distance(self.q)
        self.worst = self.d_prev

    @property
    def done(self) -> bool:
        return self.k >= self.ticks

    def advance(self, n: int) -> None:
        """Run the next ``n`` ticks (fewer at the end)."""
        robot, step, probe = self.robot, self.step, self.probe
        q, dq = self.q, self.dq
        for k in range(self.k, min(self.k + n, self.ticks)):
            t0 = time.perf_counter()
            dq, feasible = step(k, q, dq)
            self.times.append(time.perf_counter() - t0)
            self.infeasible += not feasible
            q = np.clip(q + dq * DT, robot.lower, robot.upper)
            self.errors.append(float(np.linalg.norm(robot.tcp_pose(q)[:3, 3] - self.refs[k + 1].T_world_tcp[:3, 3])))
            d = probe.min_distance(q)
            self.worst = min(self.worst, d)
            if 0.004 <= d <= 0.006:
                self.closing.append((self.d_prev - d) / DT)
            self.d_prev = d
            near, n_rows = self.active()
            self.pairs.append(near)
            self.rows.append(n_rows)
            self.k = k + 1
        self.q, self.dq = q, dq

    def row(self) -> BenchRow:
        """The figures of the ticks run so far."""
        return BenchRow(
            self.backend,
            self.solver,
            self.scenario,
            self.watched_pairs,
            active_pairs=_mean(self.pairs),
            constraint_rows=_mean(self.rows),
            **tick_stats(self.times),
            ratio_to_mink_reference=None,
            ratio_to_placo_direct=None,
            tracking_error_mm=float(np.median(self.errors) * 1e3),
            max_penetration_mm=float(max(0.0, -self.worst) * 1e3),
            closing_speed_mm_s_at_5mm=float(max(self.closing) * 1e3) if self.closing else None,
            infeasible_ticks=self.infeasible,
            ticks=self.k,
        )

    def run(self) -> BenchRow:
        """Every remaining tick, then the row."""
        self.advance(self.ticks)
        return self.row()


def watched_pairs(backend: IKBackend) -> int | None:
    """Geometry pairs the backend's collision constraint covers."""
    collision = getattr(backend, "collision", None)
    if isinstance(collision, CollisionModel):
        return collision.n_pairs
    n = getattr(backend, "watched_pairs", None)
    return n if isinstance(n, int) else None


def _backend_row(
    robot: RobotModel, name: str, solver: str, scenario: str, q0: np.ndarray, ticks: int, far: int = 0
) -> BenchRow:
    """One of our backends alone, with ``far`` boxes out of reach added (``bench tick`` compares its own
    ticks with this row)."""
    return _backend_loop(robot, name, solver, scenario, q0, ticks, far).run()


def _backend_loop(
    robot: RobotModel, name: str, solver: str, scenario: str, q0: np.ndarray, ticks: int, far: int = 0
) -> Loop:
    backend = make_backend(name, robot, obstacles(scenario) + far_obstacles(far), CONFIG, solver)
    refs = goals(scenario, ticks)

    def step(k: int, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, bool]:
        result = backend.solve(q, dq, refs[k], DT)
        return result.dq, result.feasible

    def active() -> tuple[float | None, float | None]:
        rows = getattr(backend, "last_rows", None)
        return (rows.near, rows.G.shape[0]) if rows is not None else (None, None)

    return Loop(name, solver, scenario, watched_pairs(backend), robot, q0, step, active, ticks)
