"""Helpers shared by tests of several packages."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from clapmpc.errors import TaskSpecError
from clapmpc.eval.episode import EpisodeRecord, run_episode
from clapmpc.eval.planners import planner_factory
from clapmpc.robot.model import RobotModel
from clapmpc.sim.task_spec import TaskFamily, load_family


def oracle_episode(family: TaskFamily, robot: RobotModel, variation: int, seed: int, **kw: Any) -> EpisodeRecord:
    """One episode of the one episode loop with the oracle planner."""
    return run_episode(family, robot, variation, seed, planner_factory("oracle", "", robot), **kw)


def clapmpc(*args: str) -> subprocess.CompletedProcess[str]:
    """The ``clapmpc`` command, run as a user would (``python -m clapmpc.cli``)."""
    return subprocess.run([sys.executable, "-m", "clapmpc.cli", *args], capture_output=True, text=True, timeout=300)


def assert_bad_task_files(folder: Path, cases: dict[str, str]) -> None:
    """Each task file text of ``cases`` is refused with an error naming the file and matching its words."""
    for text, words in cases.items():
        path = folder / "bad.toml"
        path.write_text(text)
        with pytest.raises(TaskSpecError, match=words) as info:
            load_family(path)
        assert str(path) in str(info.value)


TIMINGS = ("wall_seconds", "coarse_ms_per_call", "fine_us_per_tick", "loop_us_per_tick")


def strip_timings(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Evaluation records without their timings, in a fixed order: what two runs of the same episodes share."""
    return sorted(
        ({k: v for k, v in r.items() if k not in TIMINGS} for r in records),
        key=lambda r: (r["level"], r["eval_seed"], r["index"]),
    )
