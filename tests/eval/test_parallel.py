"""The parallel seam: every job's result comes back once, in any order, from spawned workers."""

from __future__ import annotations

import os

import pytest

from clapmpc.errors import ClapmpcError, UnknownNameError
from clapmpc.eval.parallel import run_jobs

_state: dict[str, int] = {}


def _init(offset: int) -> None:
    _state["offset"] = offset


def _square(x: int) -> tuple[int, int]:
    return x * x + _state["offset"], os.getpid()


def _fail(x: int) -> int:
    raise RuntimeError(f"job {x}")


@pytest.mark.parametrize("workers", [1, 2])
def test_every_job_once_with_the_worker_initialized(workers: int) -> None:
    jobs = list(range(7))
    results = dict((job, out[0]) for job, out in run_jobs(_square, jobs, _init, (100,), workers=workers))
    assert results == {x: x * x + 100 for x in jobs}


def test_workers_are_other_processes() -> None:
    pids = {out[1] for _, out in run_jobs(_square, list(range(4)), _init, (0,), workers=2)}
    assert os.getpid() not in pids


def test_results_stream_before_the_last_job_ends() -> None:
    stream = run_jobs(_square, list(range(6)), _init, (0,), workers=2)
    first = next(stream)
    assert first[0] in range(6)
    stream.close()  # the caller stops early: pending jobs are dropped, nothing hangs


def test_an_error_in_a_job_ends_the_run() -> None:
    with pytest.raises(RuntimeError, match="job"):
        list(run_jobs(_fail, [1, 2], workers=2))


def test_bad_arguments() -> None:
    with pytest.raises(UnknownNameError, match="available: process"):
        run_jobs(_square, [1], backend="carrier-pigeon")
    with pytest.raises(ClapmpcError, match="at least 1"):
        run_jobs(_square, [1], workers=0)
    assert list(run_jobs(_square, [])) == []
