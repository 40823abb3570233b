"""The one parallel seam: run independent jobs in workers and stream their results back.

Every many-episode command (``eval``, ``collect``, ``bench oracle``, the main job) hands its jobs
to :func:`run_jobs`, which yields ``(job, result)`` pairs as the jobs finish, so the caller can
write each result at once and an interrupted run resumes from what was written. Each worker
calls ``init(*initargs)`` once (load the robot and the planner there), then ``fn(job)`` per job.

Backends (``backend=``):
- ``process``: worker processes started with ``spawn`` (a fork of a process that has rendered
  through EGL crashes in Mesa).
- ``ray``: one Ray actor per worker (each initialized once, so the robot and the planner load
  once per worker), on the cluster ``RAY_ADDRESS`` names (``auto`` or ``HOST:PORT``; the
  commands' ``--address`` sets it), else on a local Ray started with ``workers`` CPUs.

With one worker, or one job, everything runs in this process whatever the backend. A new backend
is one more generator with the signature of :func:`_process_jobs` and one entry in
:data:`BACKENDS`; callers do not change.
"""

from __future__ import annotations

import functools
import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from typing import Any, TypeVar

from clapmpc.errors import ClapmpcError, MissingExtraError, UnknownNameError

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


@functools.cache
def _ray_worker_class() -> Any:
    import ray

    @ray.remote(num_cpus=1)
    class RayWorker:
        """One worker: ``init(*initargs)`` once, then jobs one at a time."""

        def __init__(self, init: Init, initargs: tuple[Any, ...]):
            if init is not None:
                init(*initargs)

        def run(self, fn: Callable[[Any], Any], item: tuple[int, Any]) -> tuple[int, Any]:
            k, job = item
            return k, fn(job)

    return RayWorker


def _ray_jobs(
    fn: Callable[[J], R], jobs: Sequence[J], init: Init, initargs: tuple[Any, ...], workers: int
) -> Iterator[tuple[J, R]]:
    try:
        import ray
        from ray.util import ActorPool
    except ImportError:  # ray is a pinned dependency; a hand-made environment may lack it
        raise MissingExtraError("--backend ray needs the ray package (pip install -c constraints.txt ray)") from None
    started = not ray.is_initialized()
    if started:  # a local Ray of `workers` CPUs, or the cluster RAY_ADDRESS names
        local = not os.environ.get("RAY_ADDRESS")
        ray.init(num_cpus=workers if local else None, include_dashboard=False, log_to_driver=False)
    actors = [_ray_worker_class().remote(init, initargs) for _ in range(workers)]
    try:
        pool = ActorPool(actors)
        for item in enumerate(jobs):
            pool.submit(lambda actor, it: actor.run.remote(fn, it), item)
        while pool.has_next():
            try:
                k, result = pool.get_next_unordered()
            except ray.exceptions.RayTaskError as exc:  # the job's own error, as the process backend raises it
                raise (exc.cause if isinstance(exc.cause, BaseException) else exc) from None
            yield jobs[k], result
    finally:  # done, or the caller stopped early: no actor outlives the run
        for actor in actors:
            ray.kill(actor)
        if started:
            ray.shutdown()


BACKENDS = {"process": _process_jobs, "ray": _ray_jobs}


def check_backend(name: str) -> str:
    """``name``, if it is one of :data:`BACKENDS`.

    Raises:
        UnknownNameError: it is not (the message lists the backends).
    """
    if name not in BACKENDS:
        raise UnknownNameError("parallel backend", name, BACKENDS)
    return name


def run_jobs(
    fn: Callable[[J], R],
    jobs: Sequence[J],
    init: Init = None,
    initargs: tuple[Any, ...] = (),
    workers: int = 1,
    backend: str = "process",
    inline: bool = True,
) -> Iterator[tuple[J, R]]:
    """Run ``fn`` on every job in ``workers`` workers; yield ``(job, result)`` as each finishes.

    Args:
        fn: a module-level function (it is sent to the workers by name).
        jobs: the jobs, each picklable.
        init: called once in each worker before its first job (module-level, picklable args).
        initargs: the arguments of ``init``.
        workers: how many jobs run at once.
        backend: one of :data:`BACKENDS`.
        inline: run in this process when there is one worker or one job (False: always on the
            backend, as a benchmark comparing worker counts needs).

    An exception ``fn`` raises ends the run (the job function decides which errors are an
    episode's failure and which are the run's).
    """
    check_backend(backend)
    if workers < 1:
        raise ClapmpcError(f"workers must be at least 1, got {workers}")
    if not jobs:
        return iter(())
    runner = _inline_jobs if inline and (workers == 1 or len(jobs) == 1) else BACKENDS[backend]
    return runner(fn, jobs, init, initargs, min(workers, len(jobs)))
