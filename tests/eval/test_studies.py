"""Studies: the flat baseline through the policy runtime, resuming a killed study, the study.json schema."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from clapmpc.errors import CheckpointError, ClapmpcError, UnknownNameError
from clapmpc.eval.studies.runner import STUDIES, Cell, Context, finished_cells, run_study
from clapmpc.eval.studies.schema import CellResult, LevelResult, load_study
from clapmpc.intent import Intent, Primitive
from clapmpc.robot.model import RobotModel


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three L1 oracle demonstrations of press_button (one per variation), with dense tracks."""
    from clapmpc.eval.collect import collect

    folder = tmp_path_factory.mktemp("flat_demos")
    collect("press_button", "panda", "L1", 3, folder / "press_button.h5")
    return folder


def test_the_flat_policy_trains_and_acts_through_the_policy_runtime(demos: Path, tmp_path: Path,
                                                                    panda: RobotModel) -> None:  # fmt: skip
    from clapmpc.coarse.train import TrainSettings
    from clapmpc.coarse.train_flat import train_flat
    from clapmpc.eval.episode import run_episode
    from clapmpc.policy.flat import FlatPlanner
    from clapmpc.sim.task_spec import find_family

    settings = TrainSettings(steps=4, batch_size=8, image_size=48, text_encoder="trainable", eval_every=4)
    result = train_flat(demos, tmp_path / "flat", settings)
    assert result["finished"] and np.isfinite(result["metrics"]["loss"])
    planner = FlatPlanner.load(tmp_path / "flat", panda)
    plans: list[list[Intent]] = []
    original = planner.plan

    def spy(obs: Any) -> list[Intent]:
        assert obs.cameras, "the runtime renders the cameras on the flat planner's planning ticks"
        plans.append(original(obs))
        return plans[-1]

    planner.plan = spy  # type: ignore[method-assign]
    family = find_family("press_button").model_copy(update={"horizon": 2.0})  # 2 s: 1000 control ticks
    record = run_episode(family, panda, 0, 0, lambda env: planner)
    assert record.error is None and record.planner == "flat"
    assert 0 < record.ticks <= 1000 and record.fine_us_per_tick > 0  # the QP fine stage ran the ticks
    assert record.coarse_calls == len(plans) >= 1  # every planning call came from the runtime
    for chunk in plans:
        assert len(chunk) == planner.horizon
        assert all(i.primitive is Primitive.REACH and 0.0 <= (i.gripper_width or 0.0) <= 0.08 for i in chunk)


def test_a_folder_without_a_flat_policy_is_refused(tmp_path: Path, panda: RobotModel) -> None:
    from clapmpc.policy.flat import FlatPlanner

    with pytest.raises(CheckpointError, match=r"flat\.json"):
        FlatPlanner.load(tmp_path, panda)
    (tmp_path / "flat.json").write_text("{not json")
    with pytest.raises(CheckpointError, match=r"flat\.json"):
        FlatPlanner.load(tmp_path, panda)


class _Killed(Exception):
    """The study's process is killed (raised inside a cell)."""


class _Counting:
    """A three-cell study whose cells are computed from their parameters; it can fail at one cell."""

    name = "bins"
    title = "counting"

    def __init__(self, fail_at: str | None = None):
        self.fail_at = fail_at
        self.computed: list[str] = []

    def settings(self, quick: bool) -> dict[str, Any]:
        return {"values": [8, 16, 32], "levels": ["L1"]}

    def cells(self, settings: dict[str, Any]) -> list[Cell]:
        return [Cell(f"bins{v}", {"bins": v}) for v in settings["values"]]

    def run_cell(self, cell: Cell, ctx: Context) -> CellResult:
        if cell.key == self.fail_at:
            raise _Killed  # the study is killed while computing this cell
        self.computed.append(cell.key)
        rate = 1.0 / int(cell.params["bins"])
        level = LevelResult(success_mean=rate, success_std=0.0, episodes=1)
        return CellResult(key=cell.key, params=cell.params, levels={"L1": level}, seconds=0.0)

    def rows(self, cells: list[CellResult], settings: dict[str, Any]) -> list[dict[str, int | float | str]]:
        return [{"bins": c.params["bins"], "success_mean": c.levels["L1"].success_mean} for c in cells]

    def plot(self, rows: list[dict[str, int | float | str]], path: Path | None = None) -> Any:
        assert path is not None
        path.write_bytes(b"plot")


def test_a_killed_study_resumes_without_recomputing_finished_cells(tmp_path: Path) -> None:
    first = _Counting(fail_at="bins16")
    with pytest.raises(_Killed):
        run_study("bins", tmp_path, study=first)
    assert first.computed == ["bins8"]
    assert sorted(finished_cells(tmp_path)) == ["bins8"] and not (tmp_path / "study.json").exists()
    second = _Counting()
    report = run_study("bins", tmp_path, study=second)
    assert second.computed == ["bins16", "bins32"]  # bins8 was not computed again
    assert [c.key for c in report.cells] == ["bins8", "bins16", "bins32"]
    loaded = load_study(tmp_path / "study.json")
    assert loaded == report and loaded.rows[0]["success_mean"] == pytest.approx(1 / 8)
    assert "| bins | success_mean |" in (tmp_path / "study.md").read_text()


def test_a_study_folder_of_other_settings_or_a_damaged_cell_is_refused(tmp_path: Path) -> None:
    run_study("bins", tmp_path, study=_Counting())
    other = _Counting()
    other.settings = lambda quick: {"values": [8], "levels": ["L1"]}  # type: ignore[method-assign]
    with pytest.raises(ClapmpcError, match=r"other settings.*values"):
        run_study("bins", tmp_path, study=other)
    (tmp_path / "cells" / "bins16.json").write_text(json.dumps({"key": "bins16", "params": {}, "seconds": -1}))
    with pytest.raises(ClapmpcError, match=r"bins16.json.*field seconds"):
        run_study("bins", tmp_path, study=_Counting())


def test_study_json_is_validated_against_its_schema(tmp_path: Path) -> None:
    report = run_study("bins", tmp_path, study=_Counting())
    path = tmp_path / "study.json"
    data = json.loads(path.read_text())
    data["cells"][0]["levels"]["L1"]["success_mean"] = 1.5
    path.write_text(json.dumps(data))
    with pytest.raises(ClapmpcError, match=r"study.json.*field cells\.0\.levels\.L1\.success_mean"):
        load_study(path)
    data["cells"][0]["levels"]["L1"]["success_mean"] = 0.5
    data["surprise"] = 1
    path.write_text(json.dumps(data))
    with pytest.raises(ClapmpcError, match="field surprise"):
        load_study(path)
    path.write_text("{")
    with pytest.raises(ClapmpcError, match="not readable JSON"):
        load_study(path)
    with pytest.raises(ClapmpcError, match="no such file"):
        load_study(tmp_path / "missing.json")
    assert report.study == "bins"


def test_an_unknown_study_is_refused_with_the_known_ones(tmp_path: Path) -> None:
    with pytest.raises(UnknownNameError, match="async, bins, efficiency, grasp"):
        run_study("magic", tmp_path)
    assert sorted(STUDIES) == ["async", "bins", "efficiency", "grasp"]
