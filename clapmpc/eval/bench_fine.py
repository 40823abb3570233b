"""``clapmpc bench fine``: per-tick cost and behaviour of every IK backend and QP solver.

Two scenarios on the Panda, 1 kHz, the same moving targets for every row:

* ``free``: the TCP follows a vertical circle in free space (0 active collision pairs);
* ``contact``: the TCP circles low between two blocks on the table and is commanded 1 cm below
  the table top, so the hand, fingers and link 7 keep ≥ 15 pairs within the influence distance.

Each row reports the mean, median, 90th and 99th percentile and maximum of the time one backend
takes per tick (every tick counts, the broad-phase refreshes included), the TCP tracking error,
the deepest penetration (measured independently with coal on every pair), and the closing speed
at 5 mm from an obstacle. The rows of a scenario take :data:`TURNS` turns each, so a change in
the machine's load falls on all of them alike and their ratios stay comparable (the first tick
of a turn starts with cold caches: 20 ticks a row, fewer than the 1 % above the p99).

Three rows use another library alone in the tick, each posing the default backend's problem:

* ``mink_reference``: a loop written against mink (FrameTask, PostureTask, ConfigurationLimit,
  VelocityLimit, CollisionAvoidanceLimit, ``mink.solve_ik`` with daqp through qpsolvers), with
  :data:`CONFIG`'s weights and gains, every pair the default backend watches, its barrier, an
  acceleration limit and the same feed-forward (see :func:`mink_problem`);
* ``mink_daqp``: the same problem built by ``mink.build_ik`` and solved by daqp's own API, so
  the ratio to the default backend is about the formulation, not qpsolvers;
* ``placo_direct``: placo's KinematicsSolver set up as the ``placo`` backend sets it up (frame
  task, joints task, joint, velocity and acceleration limits, avoid-collisions over the same
  pairs and distances), driven by placo and pinocchio calls alone.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass

import numpy as np

from clapmpc.eval.bench_fine_loop import (
    DEFAULT,
    DT,
    INFLUENCE,
    MINK_REFERENCE,
    PLACO_DIRECT,
    SAFETY,
    TICKS,
    TURNS,
    BenchRow,
    _backend_loop,
    start_configuration,
)
from clapmpc.eval.bench_fine_references import _mink_loop, _placo_direct_loop
from clapmpc.robot.model import RobotModel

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
        out += _scenario_rows(robot, scenario, ticks, rows, progress or (lambda _: None))
    return out


def _scenario_rows(
    robot: RobotModel, scenario: str, ticks: int, rows: tuple[tuple[str, str], ...], progress: Callable[[str], None]
) -> list[BenchRow]:
    """The rows of one scenario, taking :data:`TURNS` turns each."""
    q0 = start_configuration(robot, scenario)
    progress(f"{scenario}: setting up")
    loops = [
        _mink_loop(robot, scenario, q0, ticks, direct_daqp=False),
        _mink_loop(robot, scenario, q0, ticks, direct_daqp=True),
        _placo_direct_loop(robot, scenario, q0, ticks),
    ]
    for name, solver in rows:
        n = ticks if solver != "osqp" else min(ticks, max(200, ticks // 5))
        loops.append(_backend_loop(robot, name, solver, scenario, q0, n))
    block = -(-ticks // TURNS)
    while not all(loop.done for loop in loops):
        progress(f"{scenario}: tick {loops[0].k}/{ticks}")  # between turns, not timed
        for loop in loops:
            loop.advance(block)
    done = [loop.row() for loop in loops]
    ref = next(r for r in done if r.backend == MINK_REFERENCE)
    placo = next(r for r in done if r.backend == PLACO_DIRECT)
    for r in done:
        r.ratio_to_mink_reference = r.median_us / ref.median_us
        r.ratio_to_placo_direct = r.median_us / placo.median_us
    return done


# -- targets ------------------------------------------------------------------------------------

Rows = Mapping[tuple[str, str], BenchRow]  # the contact scenario's rows by (backend, solver)


def _field(key: tuple[str, str], name: str) -> Callable[[Rows], float | None]:
    def measure(rows: Rows) -> float | None:
        row = rows.get(key)
        return None if row is None else getattr(row, name)

    return measure


def _ratio(key: tuple[str, str], reference: str, name: str) -> Callable[[Rows], float | None]:
    def measure(rows: Rows) -> float | None:
        row, ref = rows.get(key), next((r for (b, _), r in rows.items() if b == reference), None)
        if row is None or ref is None:
            return None
        return float(getattr(row, name) / getattr(ref, name))

    return measure


@dataclass(frozen=True)
class Target:
    """A goal on one figure of the contact scenario: ``measure(rows) ≤ bound`` (``≥`` if ``at_least``)."""

    name: str
    measure: Callable[[Rows], float | None]
    bound: float
    at_least: bool = False

    def met(self, rows: Rows) -> bool:
        """False also when the figure was not measured (no such row, or None)."""
        value = self.measure(rows)
        if value is None or not np.isfinite(value):
            return False
        return value >= self.bound if self.at_least else value <= self.bound


TARGETS: tuple[Target, ...] = (  # the default backend (pinocchio + daqp) unless named
    Target(">= 15 pairs within the influence distance", _field(DEFAULT, "active_pairs"), 15.0, at_least=True),
    Target("median >= 3x faster than the mink reference", _ratio(DEFAULT, MINK_REFERENCE, "median_us"), 1 / 3),
    Target("p99 >= 3x faster than the mink reference", _ratio(DEFAULT, MINK_REFERENCE, "p99_us"), 1 / 3),
    Target("median <= 1.5x placo direct", _ratio(DEFAULT, PLACO_DIRECT, "median_us"), 1.5),
    Target("p99 <= 1.5x placo direct", _ratio(DEFAULT, PLACO_DIRECT, "p99_us"), 1.5),
    Target("no penetration", _field(DEFAULT, "max_penetration_mm"), 0.0),
    Target("closing speed at 5 mm <= 150 mm/s", _field(DEFAULT, "closing_speed_mm_s_at_5mm"), 150.0),
    Target("placo backend median <= 1.5x placo direct", _ratio(("placo", "daqp"), PLACO_DIRECT, "median_us"), 1.5),
)


def _contact(rows: list[BenchRow]) -> dict[tuple[str, str], BenchRow]:
    return {(r.backend, r.solver): r for r in rows if r.scenario == "contact"}


def check_targets(rows: list[BenchRow]) -> dict[str, bool]:
    """Which targets the contact scenario's rows meet (one not measured is missed)."""
    contact = _contact(rows)
    return {t.name: t.met(contact) for t in TARGETS}


def target_values(rows: list[BenchRow]) -> dict[str, float | None]:
    """Each target's measured figure (None: not measured)."""
    contact = _contact(rows)
    return {t.name: t.measure(contact) for t in TARGETS}


def rows_json(rows: list[BenchRow]) -> dict[str, object]:
    return {
        "dt": DT,
        "safety_distance": SAFETY,
        "influence_distance": INFLUENCE,
        "rows": [asdict(r) for r in rows],
        "targets": check_targets(rows),
        "target_values": target_values(rows),
    }
