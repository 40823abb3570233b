"""`clapmpc task list` and `clapmpc run`, run as a user would."""

from __future__ import annotations

import json
from pathlib import Path

from tests.helpers import clapmpc


def test_task_list_and_run(tmp_path: Path) -> None:
    out = clapmpc("task", "list")
    assert out.returncode == 0 and "put_on" in out.stdout
    run = clapmpc(
        "run",
        "--task",
        "pick_and_lift",
        "--robot",
        "panda",
        "--episodes",
        "1",
        "--json",
        str(tmp_path / "run.json"),
        "--video",
        str(tmp_path / "run.mp4"),
    )
    assert run.returncode == 0, run.stdout + run.stderr
    report = json.loads((tmp_path / "run.json").read_text())
    assert report["success_rate"] == 1.0
    assert set(report["episodes"][0]) >= {"task", "variation", "seed", "success", "sim_seconds", "wall_seconds"}
    assert (tmp_path / "run.mp4").stat().st_size > 10_000
    bad = clapmpc("run", "--task", "no_such_task")
    assert bad.returncode == 2 and "available" in bad.stderr
