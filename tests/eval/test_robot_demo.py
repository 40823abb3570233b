"""The robot demo drives both robots through a motion and writes its summary and videos."""

from __future__ import annotations

import json
from pathlib import Path

from clapmpc.eval.robot_demo import run_robot_demo


def test_robot_demo_writes_summary_and_video(tmp_path: Path) -> None:
    summary = run_robot_demo(tmp_path, ["panda", "ur5"], video=True)
    assert summary["passed"]
    saved = json.loads((tmp_path / "summary.json").read_text())
    for name in ("panda", "ur5"):
        tour = saved["robots"][name]["tour"]
        assert tour["final_error"] < 5e-3
        assert tour["within_limits"]
        pick = saved["robots"][name]["pick_and_place"]
        assert pick["success"] and pick["cube_error"] < 0.02
        assert pick["min_wall_distance"] > 0.0
        for video in ("tour", "pick_place"):
            assert (tmp_path / f"{name}_{video}.mp4").stat().st_size > 10_000
