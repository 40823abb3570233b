"""``bench scaling``: every (backend, workers) row measured on the same job list."""

from __future__ import annotations

import pytest

from clapmpc.errors import ClapmpcError, UnknownNameError
from clapmpc.eval.bench_scaling import rows_json, run_scaling, scaling_jobs


def test_rows_for_every_worker_count() -> None:
    rows = run_scaling(["process"], [1, 2], episodes=2)
    assert [(r.backend, r.workers, r.episodes) for r in rows] == [("process", 1, 2), ("process", 2, 2)]
    assert rows[0].efficiency == 1.0 and all(r.episodes_per_s > 0 and r.successes == 2 for r in rows)
    assert all(0 <= r.startup_s <= r.wall_s for r in rows)
    payload = rows_json(rows)
    assert set(payload["rows"][0]) >= {"backend", "workers", "episodes", "episodes_per_s", "efficiency"}


def test_the_job_list_is_fixed() -> None:
    assert scaling_jobs(6) == scaling_jobs(6) and len({(j.task, j.seed) for j in scaling_jobs(6)}) == 6


def test_bad_arguments() -> None:
    with pytest.raises(UnknownNameError, match="parallel backend"):
        run_scaling(["threads"], [1])
    with pytest.raises(ClapmpcError, match="at least 1"):
        run_scaling(["process"], [0])
