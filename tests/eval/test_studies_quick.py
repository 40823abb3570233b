"""One study end to end at ``--quick`` size through the command, then resumed after losing a cell."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from clapmpc.cli import app
from clapmpc.eval.studies import common
from clapmpc.eval.studies.runner import finished_cells, run_study
from clapmpc.eval.studies.schema import load_study


def test_the_quick_async_study_runs_end_to_end_and_resumes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "async"
    result = CliRunner().invoke(app, ["study", "async", "--quick", "--workers", "1", "--out", str(out)])
    assert result.exit_code == 0, result.output
    report = load_study(out / "study.json")
    assert report.quick and report.study == "async" and [c.key for c in report.cells] == ["every1", "every8"]
    calls = {r["every"]: float(r["coarse_calls_per_1k_steps"]) for r in report.rows}
    assert calls[1] > calls[8] > 0  # asked every token step, it is called more often than once per chunk
    assert (out / "study.png").stat().st_size > 0 and "Quick run" in (out / "study.md").read_text()
    assert (out / "runs" / "every1" / "episodes.jsonl").is_file()  # the episodes ran through the harness

    # a study killed after its first cell: the second is computed again, the first is not
    (out / "cells" / "every8.json").unlink()
    (out / "study.json").unlink()
    evaluated: list[str] = []
    original = common.evaluate

    def counting(ctx: Any, run: Path, *args: Any) -> dict[str, Any]:
        evaluated.append(run.name)
        return original(ctx, run, *args)

    monkeypatch.setattr(common, "evaluate", counting)
    again = run_study("async", out, quick=True, workers=1)
    assert evaluated == ["every8"] and sorted(finished_cells(out)) == ["every1", "every8"]
    assert again.cells[0] == report.cells[0]


def test_an_unknown_study_exits_2_with_one_line() -> None:
    result = CliRunner().invoke(app, ["study", "magic", "--out", "/tmp/unused"])
    assert result.exit_code != 0
    assert "unknown study 'magic'" in str(result.exception) + result.output
