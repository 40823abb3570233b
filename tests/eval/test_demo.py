"""The demo drives both robots through a motion and writes its summary and videos."""

from __future__ import annotations

import json
from pathlib import Path

from clapmpc.eval.demo import run_demo


def test_demo_writes_summary_and_video(tmp_path: Path) -> None:
    summary = run_demo(tmp_path, ["panda", "ur5"], video=True)
    assert summary["passed"]
    saved = json.loads((tmp_path / "summary.json").read_text())
    for name in ("panda", "ur5"):
        motion = saved["robots"][name]["motion"]
        assert motion["final_error"] < 5e-3
        assert motion["within_limits"]
        assert (tmp_path / f"{name}.mp4").stat().st_size > 10_000
