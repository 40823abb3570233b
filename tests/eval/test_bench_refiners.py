"""``bench refiners``: every refiner with one planner on the very same episodes, its JSON, overlay and report."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from clapmpc.errors import ClapmpcError, UnknownNameError
from clapmpc.eval.bench_refiners import REFINER_NAMES, bench_command, bench_refiners, refiner_row
from clapmpc.eval.harness import read_records
from clapmpc.eval.report import write_report
from tests.helpers import clapmpc

TINY = {"tasks": ["press_button"], "levels": ["L1"], "episodes": 1, "seeds": 1, "workers": 1, "backend": "process"}


def _keys(folder: Path) -> list[tuple[str, str, int, int]]:
    return sorted((r["task"], r["level"], r["eval_seed"], r["index"]) for r in read_records(folder))


@pytest.fixture(scope="session")
def refiner_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Tiny residual and diffusion refiners trained on a few oracle demonstrations (no coarse checkpoint)."""
    from clapmpc.coarse.train import TrainSettings
    from clapmpc.eval.collect import collect
    from clapmpc.policy.refiner_training import train_refiner

    folder = tmp_path_factory.mktemp("refiners")
    demos = folder / "press_button.h5"
    collect("press_button", "panda", "L1", 3, demos)
    for kind in ("residual", "diffusion"):
        train_refiner(demos, kind, None, folder / "refiner", TrainSettings(steps=4, batch_size=4))
    return folder / "refiner"


def test_rows_aggregate_the_episodes() -> None:
    records: list[dict[str, Any]] = [
        {"eval_seed": 0, "success": True, "failure": None, "ticks": 10, "refiner_calls": 2, "refiner_ms_per_call": 3.0,
         "fine_us_per_tick": 100.0, "jerk_rms": 4.0, "min_clearance_mm": 12.0, "penetrations_over_1mm": 1},
        {"eval_seed": 0, "success": False, "failure": "timeout", "ticks": 10, "refiner_calls": 0,
         "refiner_ms_per_call": 0.0, "fine_us_per_tick": 200.0, "jerk_rms": 6.0, "min_clearance_mm": None,
         "penetrations_over_1mm": 2},
        {"eval_seed": 1, "success": True, "failure": None, "ticks": 10, "refiner_calls": 1, "refiner_ms_per_call": 5.0,
         "fine_us_per_tick": 300.0, "jerk_rms": 8.0, "min_clearance_mm": 7.5, "penetrations_over_1mm": 0},
    ]  # fmt: skip
    row = refiner_row("residual", "L1", records)
    assert row["success_mean"] == 0.75 and row["success_std"] == 0.25 and row["episodes"] == 3
    assert row["failures"] == {"timeout": 1} and row["penetrations_over_1mm"] == 3
    assert row["min_clearance_mm"] == 7.5  # the smallest of those measured
    assert row["refiner_ms_per_call"] == 4.0  # over the episodes that called the refiner
    assert row["fine_us_per_tick"] == 200.0 and row["jerk_rms"] == 6.0 and row["refiner_calls"] == 3


def test_qp_bench_writes_rows_overlay_and_report(tmp_path: Path) -> None:
    result = bench_refiners("", "", out=tmp_path, planner="oracle", refiners=("qp",), **TINY)  # type: ignore[arg-type]
    saved = json.loads((tmp_path / "refiners.json").read_text())
    assert saved == result and saved["world"] == "privileged" and saved["planner"] == "oracle"
    assert [(r["refiner"], r["level"]) for r in saved["rows"]] == [("qp", "L1")]
    assert saved["rows"][0]["success_mean"] == 1.0 and saved["episodes_per_level"] == {"L1": 1}
    assert saved["command"].startswith("clapmpc bench refiners --planner oracle")
    overlay = json.loads((tmp_path / "overlay.json").read_text())
    assert overlay["episode"] == {"task": "press_button", "level": "L1", "variation": 0, "seed": 1000}
    assert overlay["world"] == "privileged"  # the oracle's default
    assert len(overlay["refiners"]["qp"]["tcp_path"]) > 50 and overlay["refiners"]["qp"]["success"]
    for name in ("refiners.md", "refiners.html", "refiners_success.png", "refiners_latency.png",
                 "refiners_overlay.png"):  # fmt: skip
        assert (tmp_path / name).stat().st_size > 0, name
    assert "| qp | L1 | 100.0 ± 0.0 |" in (tmp_path / "refiners.md").read_text()
    md, _ = write_report(tmp_path)  # `clapmpc report` on a bench folder alone: the refiner report
    assert md == tmp_path / "refiners.md"
    again = bench_refiners("", "", out=tmp_path, planner="oracle", refiners=("qp",), **TINY)  # type: ignore[arg-type]
    assert again["rows"] == result["rows"] and len(read_records(tmp_path / "qp")) == 1  # resumed: nothing rerun


def test_a_learned_refiner_without_a_checkpoint_fails_before_running(tmp_path: Path) -> None:
    with pytest.raises(ClapmpcError, match="--refiner-checkpoint"):
        bench_refiners("", "", out=tmp_path / "b", planner="oracle", **TINY)  # type: ignore[arg-type]
    assert not (tmp_path / "b").exists()


def test_the_world_reaches_every_episode(tmp_path: Path) -> None:
    result = bench_refiners("", "", out=tmp_path, planner="oracle", refiners=("qp",), world="table", **TINY)  # type: ignore[arg-type]
    assert result["world"] == "table" and "--world table" in result["command"]
    assert [r["world"] for r in read_records(tmp_path / "qp")] == ["table"]
    assert json.loads((tmp_path / "qp" / "config.json").read_text())["world"] == "table"
    assert json.loads((tmp_path / "overlay.json").read_text())["world"] == "table"
    report = (tmp_path / "refiners.md").read_text()  # the report says what the fine stage avoided
    assert "world table (the fine stage's collision rows from the calibrated fixtures only)" in report
    assert "simulator" not in report


def test_an_unknown_world_fails_before_running(tmp_path: Path) -> None:
    with pytest.raises(UnknownNameError, match="world"):
        bench_refiners("", "", out=tmp_path / "b", planner="oracle", refiners=("qp",), world="imagined", **TINY)  # type: ignore[arg-type]
    assert not (tmp_path / "b").exists()
    args = ("", "", ("press_button",), ("L1",), 1, 1, tmp_path, 1, "process", "oracle", "panda", ("qp",))
    assert "--world" not in bench_command(*args)  # None: the planner's default


def test_cli_refuses_a_missing_refiner_checkpoint(tmp_path: Path) -> None:
    missing = tmp_path / "no_such_folder"
    out = clapmpc("bench", "refiners", "--planner", "oracle", "--refiner-checkpoint", str(missing), "--tasks",
                  "press_button", "--levels", "L1", "--episodes", "1", "--out", str(tmp_path / "bench"))  # fmt: skip
    assert out.returncode == 2, out.stdout + out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and str(missing) in out.stderr
    assert not (tmp_path / "bench").exists()


def test_every_refiner_runs_the_same_episodes(tmp_path: Path, refiner_checkpoint: Path) -> None:
    result = bench_refiners("", str(refiner_checkpoint), out=tmp_path, planner="oracle", **TINY)  # type: ignore[arg-type]
    assert [(r["refiner"], r["level"]) for r in result["rows"]] == [(name, "L1") for name in REFINER_NAMES]
    keys = {name: _keys(tmp_path / name) for name in REFINER_NAMES}
    assert all(k == keys["qp"] for k in keys.values()) and len(keys["qp"]) == 1
    configs = {name: json.loads((tmp_path / name / "config.json").read_text()) for name in REFINER_NAMES}
    assert {name: c["refiner"] for name, c in configs.items()} == {name: name for name in REFINER_NAMES}
    assert {c["refiner_checkpoint"] for n, c in configs.items() if n != "qp"} == {str(refiner_checkpoint)}
    overlay = json.loads((tmp_path / "overlay.json").read_text())
    assert list(overlay["refiners"]) == list(REFINER_NAMES) and len(overlay["refiners"]["qp"]["tcp_path"]) > 10
    assert all(isinstance(e["tcp_path"], list) for e in overlay["refiners"].values())  # empty if an error ended it
    text = (tmp_path / "refiners.md").read_text()
    assert all(f"| {name} | L1 |" in text for name in REFINER_NAMES)
    assert (tmp_path / "refiners.html").is_file() and (tmp_path / "refiners_overlay.png").is_file()
