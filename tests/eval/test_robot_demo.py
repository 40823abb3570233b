"""The robot demo drives each robot through a motion and writes its summary and videos."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from clapmpc.eval.robot_demo import run_robot_demo


def _check(out: Path, robots: list[str]) -> None:
    summary = run_robot_demo(out, robots, video=True)
    assert summary["passed"]
    saved = json.loads((out / "summary.json").read_text())
    for name in robots:
        tour = saved["robots"][name]["tour"]
        assert tour["final_error"] < 5e-3
        assert tour["within_limits"]
        pick = saved["robots"][name]["pick_and_place"]
        assert pick["success"] and pick["cube_error"] < 0.02
        assert pick["min_wall_distance"] > 0.0
        for video in ("tour", "pick_place"):
            assert (out / f"{name}_{video}.mp4").stat().st_size > 10_000
    assert set(saved["tasks"]) and all(set(cells) == set(robots) for cells in saved["tasks"].values())


def test_robot_demo_writes_summary_and_video(tmp_path: Path) -> None:
    _check(tmp_path, ["panda"])


@pytest.mark.slow
def test_robot_demo_of_every_builtin_robot(tmp_path: Path) -> None:
    _check(tmp_path, ["panda", "ur5"])
