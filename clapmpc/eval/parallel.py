"""The one parallel seam: run independent jobs in workers and stream their results back.

Every many-episode command (``eval``, ``collect``, ``bench oracle``, the main job) hands its jobs
to :func:`run_jobs`, which yields ``(job, result)`` pairs as the jobs finish, so the caller can
write each result at once and an interrupted run resumes from what was written. Each worker
calls ``init(*initargs)`` once (load the robot and the planner there), then ``fn(job)`` per job.

Backends (``backend=``):
- ``process``: worker processes started with ``spawn`` (a fork of a process that has rendered
  through EGL crashes in Mesa). With one worker, or one job, everything runs in this process.

A new backend (a Ray cluster, say) is one more generator with the signature of
:func:`_process_jobs` and one entry in :data:`BACKENDS`; callers do not change.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from typing import Any, TypeVar

from clapmpc.errors import ClapmpcError, UnknownNameError

J = TypeVar("J")
R = TypeVar("R")
Init = Callable[..., None] | None


def _inline_jobs(
    fn: Callable[[J], R], jobs: Sequence[J], init: Init, initargs: tuple[Any, ...], workers: int
) -> Iterator[tuple[J, R]]:
    if init is not None:
        init(*initargs)
    for job in jobs:
        yield job, fn(job)


def _process_jobs(
    fn: Callable[[J], R], jobs: Sequence[J], init: Init, initargs: tuple[Any, ...], workers: int
) -> Iterator[tuple[J, R]]:
    spawn = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, spawn, initializer=init, initargs=initargs) as pool:
        futures: dict[Future[R], J] = {pool.submit(fn, job): job for job in jobs}
        try:
            for future in as_completed(futures):
                yield futures[future], future.result()
        finally:  # the caller stopped early (an error, Ctrl-C): drop what has not started
            for future in futures:
                future.cancel()


BACKENDS = {"process": _process_jobs}


def run_jobs(
    fn: Callable[[J], R],
    jobs: Sequence[J],
    init: Init = None,
    initargs: tuple[Any, ...] = (),
    workers: int = 1,
    backend: str = "process",
) -> Iterator[tuple[J, R]]:
    """Run ``fn`` on every job in ``workers`` workers; yield ``(job, result)`` as each finishes.

    Args:
        fn: a module-level function (it is sent to the workers by name).
        jobs: the jobs, each picklable.
        init: called once in each worker before its first job (module-level, picklable args).
        initargs: the arguments of ``init``.
        workers: how many jobs run at once.
        backend: one of :data:`BACKENDS`.

    An exception ``fn`` raises ends the run (the job function decides which errors are an
    episode's failure and which are the run's).
    """
    if backend not in BACKENDS:
        raise UnknownNameError("parallel backend", backend, BACKENDS)
    if workers < 1:
        raise ClapmpcError(f"workers must be at least 1, got {workers}")
    if not jobs:
        return iter(())
    runner = _inline_jobs if workers == 1 or len(jobs) == 1 else BACKENDS[backend]
    return runner(fn, jobs, init, initargs, min(workers, len(jobs)))
