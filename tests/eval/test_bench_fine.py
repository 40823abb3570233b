"""``bench fine``: every row of both scenarios in a short run, a like-for-like reference, strict targets."""

from __future__ import annotations

import dataclasses
import json
from collections import Counter

import pytest

from clapmpc.eval.bench_fine import ROWS, TARGETS, Target, check_targets, rows_json, run_bench
from clapmpc.eval.bench_fine_loop import CONFIG, DEFAULT, MINK_DAQP, MINK_REFERENCE, PLACO_DIRECT, BenchRow, obstacles
from clapmpc.eval.bench_fine_references import mink_problem
from clapmpc.fine.backends.pinocchio_qp import PinocchioQPBackend
from clapmpc.robot.model import RobotModel

TICKS = 100
TIMES = ("mean_us", "median_us", "p90_us", "p99_us", "max_us")


@pytest.fixture(scope="module")
def rows() -> list[BenchRow]:
    return run_bench(TICKS)


def test_every_row_of_both_scenarios(rows: list[BenchRow]) -> None:
    expected = [(MINK_REFERENCE, "qpsolvers/daqp"), (MINK_DAQP, "daqp"), (PLACO_DIRECT, "placo"), *ROWS]
    for scenario in ("free", "contact"):
        assert [(r.backend, r.solver) for r in rows if r.scenario == scenario] == expected
    for r in rows:
        assert r.ticks == TICKS
        assert all(getattr(r, name) > 0 for name in TIMES), r
        assert r.median_us <= r.p90_us <= r.p99_us <= r.max_us, r
        assert r.mean_us <= r.max_us
        assert r.ratio_to_mink_reference is not None and r.ratio_to_placo_direct is not None
        assert r.tracking_error_mm >= 0 and r.max_penetration_mm >= 0 and 0 <= r.infeasible_ticks <= r.ticks
    for r in rows:
        if r.backend == MINK_REFERENCE:
            assert r.ratio_to_mink_reference == 1.0
        if r.backend == PLACO_DIRECT:
            assert r.ratio_to_placo_direct == 1.0
    payload = json.loads(json.dumps(rows_json(rows)))
    assert set(payload["targets"]) == {t.name for t in TARGETS} == set(payload["target_values"])
    assert set(payload["rows"][0]) >= {*TIMES, "ratio_to_mink_reference", "ratio_to_placo_direct"}


def test_the_references_watch_the_default_backends_pairs(rows: list[BenchRow]) -> None:
    contact = {(r.backend, r.solver): r for r in rows if r.scenario == "contact"}
    n = contact[DEFAULT].watched_pairs
    assert n is not None and n > 0
    assert contact[(MINK_REFERENCE, "qpsolvers/daqp")].watched_pairs == n
    assert contact[(MINK_DAQP, "daqp")].watched_pairs == n
    assert contact[(PLACO_DIRECT, "placo")].watched_pairs == n


def test_the_mink_reference_has_every_pair_of_the_default_backend(panda: RobotModel) -> None:
    """Robot ↔ obstacle and self link pairs: the same geometry pairs, grouped by the same link pairs."""
    backend = PinocchioQPBackend(panda, obstacles("contact"), CONFIG)
    ours = Counter(tuple(sorted(p)) for p in backend.collision.pair_names)
    problem = mink_problem(panda, "contact")
    model = problem.configuration.model

    def label(g: int) -> str:
        name = model.geom(g).name
        return name if name.startswith("obstacle/") else model.body(model.geom_bodyid[g]).name

    theirs = Counter(tuple(sorted((label(a), label(b)))) for a, b in problem.collision.geom_id_pairs)
    assert problem.collision.max_num_contacts == backend.collision.n_pairs
    assert theirs == ours
    assert any("obstacle/" in a or "obstacle/" in b for a, b in ours) and any("obstacle/" not in a + b for a, b in ours)
    assert problem.collision.gain == pytest.approx(CONFIG.collision_gain * 0.001**2)  # γ·dt² on Δq


def test_a_target_not_measured_fails(rows: list[BenchRow]) -> None:
    closing = "closing speed at 5 mm <= 150 mm/s"
    edited = [
        dataclasses.replace(r, closing_speed_mm_s_at_5mm=None) if (r.backend, r.solver) == DEFAULT else r for r in rows
    ]
    assert check_targets(edited)[closing] is False
    without_placo_direct = [r for r in rows if r.backend != PLACO_DIRECT]
    met = check_targets(without_placo_direct)
    assert not any(ok for name, ok in met.items() if "placo direct" in name)
    assert all(ok is False for ok in check_targets([]).values())
    assert Target("x", lambda _: None, 1.0).met({}) is False
    assert Target("x", lambda _: 2.0, 1.0, at_least=True).met({}) is True
