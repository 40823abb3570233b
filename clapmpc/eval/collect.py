"""``clapmpc collect``: record oracle demonstrations through the episode loop, resumably.

Each demonstration is an episode of :func:`clapmpc.eval.episode.run_episode` with the oracle
planner, its key frames (observation with the cameras, the oracle's intent as the label, the
memory of completed steps), its dense tracks at :data:`~clapmpc.schema.demo.PROPRIO_HZ` and the wrist
camera at :data:`~clapmpc.schema.demo.WRIST_HZ` during approach segments.
Episodes run on the parallel seam; only this process writes, one whole episode at a time.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from clapmpc.data.writer import DemoWriter
from clapmpc.errors import DatasetError
from clapmpc.eval.episode import EpisodeRecord, Recording
from clapmpc.eval.planners import init_worker, worker
from clapmpc.schema import demo as S

DEMO_PLANNER = "oracle"


@dataclass(frozen=True)
class DemoJob:
    """Episode ``index`` of a collection: a variation and a seed."""

    index: int
    task: str
    level: str
    variation: int
    seed: int


def _record(job: DemoJob) -> EpisodeRecord:
    from clapmpc.sim.task_spec import find_family

    recording = Recording(keyframes=True, proprio_hz=S.PROPRIO_HZ, wrist_hz=S.WRIST_HZ)
    return worker().episode(find_family(job.task), job.variation, job.seed, recording=recording)


def collect(
    family_name: str,
    robot_name: str,
    level: str,
    episodes: int,
    out: str | Path,
    progress: Callable[[int, int, bool], None] | None = None,
    stop_after: int | None = None,
    workers: int = 1,
    backend: str = "process",
) -> dict[str, int]:
    """Record ``episodes`` oracle demonstrations of a family's level; resumes an existing file.

    Episode ``i`` is variation ``i mod V`` with seed ``i div V``, so a resumed collection repeats
    nothing and skips nothing. ``stop_after`` stops after that many new episodes (for tests).
    An episode that an error ended is written as a failed demonstration (its ``error`` attribute
    says why), so a collection never stops on one bad scene and never retries it forever.
    """
    from clapmpc.eval.parallel import run_jobs
    from clapmpc.robot.spec import find_spec
    from clapmpc.sim.task_spec import find_family

    if workers < 1:
        raise DatasetError(f"workers must be at least 1, got {workers}")
    family = find_family(family_name)
    variations = family.variations_at(level)
    find_spec(robot_name)  # an unknown robot fails here, before any file is touched
    writer = DemoWriter(out, robot_name, family.family, level)
    done = writer.done()
    todo = [i for i in range(episodes) if i not in done]
    if stop_after is not None:
        todo = todo[:stop_after]
    jobs = [DemoJob(i, family_name, level, variations[i % len(variations)], i // len(variations)) for i in todo]
    successes = 0
    try:
        for job, rec in run_jobs(_record, jobs, init_worker, (robot_name, DEMO_PLANNER), workers, backend):
            attrs = {
                "task": family.family,
                "variation": job.variation,
                "level": level,
                "seed": job.seed,
                "instruction": rec.instruction,
                "success": rec.success,
                "segments": json.dumps(rec.segments),
            }
            if rec.error:
                attrs["error"] = rec.error
            writer.write(job.index, attrs, rec.keyframes, rec.proprio, rec.waypoint_labels, rec.wrist)
            successes += rec.success
            if progress:
                progress(job.index + 1, episodes, rec.success)
    finally:
        writer.close()
    return {"written": len(jobs), "successes": successes, "already": len(done)}
