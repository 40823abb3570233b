"""Evaluation: deterministic per seed, resumable, summarized and reported."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from clapmpc.errors import ClapmpcError, UnknownNameError
from clapmpc.eval.harness import EPISODES_FILE, EvalConfig, read_records, run_eval
from clapmpc.eval.report import write_report
from tests.helpers import strip_timings

CONFIG = EvalConfig(tasks=("press_button",), levels=("L1", "L2"), episodes=2, seeds=2, workers=1, videos=0)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("eval")
    run_eval(CONFIG, out)
    return out


def test_summary_levels_and_latency(run_dir: Path) -> None:
    summary = json.loads((run_dir / "summary.json").read_text())
    assert set(summary["levels"]) == {"L1", "L2"}
    for cell in summary["levels"].values():
        assert cell["episodes"] == 4 and 0.0 <= cell["success_mean"] <= 1.0 and cell["success_std"] >= 0.0
    assert summary["tasks"]["press_button"]["L1"]["episodes"] == 4
    assert summary["latency"]["fine_us_per_tick"] > 0 and summary["latency"]["coarse_ms_per_call"] > 0
    assert summary["realtime_factor"] > 0
    records = read_records(run_dir)
    assert {(r["level"], r["eval_seed"], r["index"]) for r in records} == {
        (lv, s, i) for lv in ("L1", "L2") for s in (0, 1) for i in (0, 1)
    }
    assert all(r["failure"] is None if r["success"] else r["failure"] for r in records)


def test_same_seed_same_records(run_dir: Path, tmp_path: Path) -> None:
    config = EvalConfig(tasks=("press_button",), levels=("L1", "L2"), episodes=2, seeds=2, workers=2, videos=0)
    run_eval(config, tmp_path)  # other processes, other order of completion
    assert strip_timings(read_records(tmp_path)) == strip_timings(read_records(run_dir))


def test_resume_runs_only_what_is_missing(run_dir: Path, tmp_path: Path) -> None:
    lines = (run_dir / EPISODES_FILE).read_text().splitlines()
    (tmp_path / EPISODES_FILE).write_text(lines[0] + "\n" + lines[1][: len(lines[1]) // 2])  # killed mid-write
    (tmp_path / "config.json").write_text((run_dir / "config.json").read_text())
    seen: list[dict] = []
    run_eval(CONFIG, tmp_path, lambda k, n, rec: seen.append(rec))
    records = read_records(tmp_path)
    assert len(seen) == 7 and len(records) == 8  # one kept, the torn one and six others run
    assert records[0] == json.loads(lines[0])
    assert strip_timings(records) == strip_timings(read_records(run_dir))


def test_other_settings_in_the_same_folder_are_refused(run_dir: Path) -> None:
    with pytest.raises(ClapmpcError, match="other settings"):
        run_eval(EvalConfig(tasks=("press_button",), levels=("L1",), episodes=3, workers=1), run_dir)


def test_bad_configuration() -> None:
    with pytest.raises(UnknownNameError, match="qp"):
        EvalConfig(refiner="magic")
    with pytest.raises(UnknownNameError, match="L4"):
        EvalConfig(levels=("L9",))
    with pytest.raises(ClapmpcError, match="checkpoint"):
        EvalConfig(planner="learned")
    with pytest.raises(ClapmpcError, match="--refiner-checkpoint"):
        EvalConfig(refiner="residual")


def test_report_has_the_tables_and_plots(run_dir: Path) -> None:
    md, page = write_report(run_dir)
    text = md.read_text()
    assert "| L1 |" in text and "| L2 |" in text and "press_button" in text
    assert "<table>" in page.read_text()
    for name in ("success_levels.png", "success_tasks.png", "latency.png"):
        assert (run_dir / name).stat().st_size > 1000


def test_report_of_a_folder_without_summary(tmp_path: Path) -> None:
    with pytest.raises(ClapmpcError, match=r"summary\.json"):
        write_report(tmp_path)
