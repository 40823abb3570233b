"""The main job's quick version runs the whole pipeline: collect, train, evaluate, compare refiners, report."""

from __future__ import annotations

import json
from pathlib import Path

from clapmpc.eval.demo import run_demo


def test_quick_demo_writes_summary_and_report(tmp_path: Path) -> None:
    summary = run_demo(tmp_path, quick=True, workers=1)
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["config"]["planner"] == "learned" and set(saved["levels"]) == {"L1", "L2"}
    assert set(saved["oracle_levels"]) == {"L1", "L2"} and saved["oracle_levels"]["L1"]["success_mean"] == 1.0
    assert summary["timings"]["train_s"] > 0 and saved["demonstrations"]["press_button"]["written"] == 6
    report = (tmp_path / "report.md").read_text()
    assert "| L1 |" in report and "Against the oracle planner" in report
    assert (tmp_path / "report.html").is_file() and saved["videos"]
    assert all(Path(v).stat().st_size > 10_000 for v in saved["videos"])
    for model in ("planner", "keypoint", "mask"):
        assert (tmp_path / "checkpoint" / f"{model}.safetensors").is_file()
    for kind in ("residual", "diffusion"):
        assert (tmp_path / "refiner" / f"{kind}.safetensors").is_file()
    names = ("qp", "residual", "diffusion")
    assert [(r["refiner"], r["level"]) for r in saved["refiners"]] == [(n, lv) for n in names for lv in ("L1", "L2")]
    assert all(r["episodes"] == 1 for r in saved["refiners"]) and summary["timings"]["refiner_bench_s"] > 0
    assert json.loads((tmp_path / "refiners.json").read_text())["planner"] == "learned"
    assert "## Refiners (same episodes)" in report and "| diffusion | L2 |" in report
    assert (tmp_path / "refiners.html").is_file() and (tmp_path / "refiners_overlay.png").is_file()
