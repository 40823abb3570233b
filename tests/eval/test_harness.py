"""Evaluation: deterministic per seed, resumable, summarized and reported."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from clapmpc.errors import ClapmpcError, UnknownNameError
from clapmpc.eval.harness import EPISODES_FILE, EvalConfig, read_records, run_eval, summarize
from clapmpc.eval.report import success_table_markdown, write_report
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
        assert cell["unintended_contacts_total"] >= 0 and cell["largest_contact_force_n_max"] >= 0.0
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
    with pytest.raises(UnknownNameError, match=r"IK backend 'magic'.*mink"):
        EvalConfig(ik="magic")


def test_the_ik_backend_reaches_every_episode(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``--ik`` runs the fine stage on that backend in the workers, and the records say which."""
    from clapmpc.fine.stage import FineStage

    built: list[str] = []
    original = FineStage.__init__

    def spy(self: FineStage, *args: object, **kw: object) -> None:
        original(self, *args, **kw)  # type: ignore[arg-type]
        built.append(self.config.backend)

    monkeypatch.setattr(FineStage, "__init__", spy)
    config = EvalConfig(tasks=("press_button",), levels=("L1",), episodes=1, workers=1, videos=0, ik="placo")
    run_eval(config, tmp_path)  # one worker: in this process
    (record,) = read_records(tmp_path)
    assert record["ik"] == "placo" and record["success"] and set(built) == {"placo"}
    assert json.loads((tmp_path / "config.json").read_text())["ik"] == "placo"
    old = json.loads((tmp_path / "config.json").read_text())
    del old["ik"]  # a folder written before the option: read as the default backend
    (tmp_path / "config.json").write_text(json.dumps(old))
    with pytest.raises(ClapmpcError, match=r"other settings \(ik\)"):
        run_eval(config, tmp_path)


def _record(index: int, level: str, **kw: object) -> dict[str, object]:
    base = {"task": "t", "level": level, "eval_seed": 0, "index": index, "success": True, "failure": None,
            "coarse_calls": 1, "coarse_ms_per_call": 1.0, "fine_us_per_tick": 10.0, "ticks": 10,
            "wall_seconds": 1.0, "sim_seconds": 1.0}  # fmt: skip
    return {**base, **kw}


def test_unintended_contacts_per_level_and_the_world_line() -> None:
    records = [
        _record(0, "L1", unintended_contacts=3, deepest_penetration_mm=2.5, largest_contact_force_n=4.0),
        _record(1, "L1", unintended_contacts=0, deepest_penetration_mm=0.0, largest_contact_force_n=0.0),
        _record(2, "L1", unintended_contacts=1, deepest_penetration_mm=7.26, largest_contact_force_n=1.5),
        _record(0, "L2"),  # a record from before contacts were recorded
    ]
    summary = summarize(records, CONFIG)  # type: ignore[arg-type]
    l1, l2 = summary["levels"]["L1"], summary["levels"]["L2"]
    assert l1["unintended_contacts_mean"] == pytest.approx(4 / 3, abs=1e-3) and l1["unintended_contacts_total"] == 4
    assert l1["deepest_penetration_mm_max"] == 7.26 and l1["largest_contact_force_n_max"] == 4.0
    assert l2["unintended_contacts_total"] == 0 and l2["largest_contact_force_n_max"] == 0.0
    table = success_table_markdown(summary)
    assert "| L1 | 100.0 ± 0.0 | 3 | – | 1.33 / 4 | 7.3 | 4.0 |" in table
    assert summary["world"] == "privileged" and table.startswith("world: privileged\n")  # records from before worlds
    assert success_table_markdown({**summary, "world": "perceived"}).startswith("world: perceived\n")
    mixed = summarize([_record(0, "L1", world="perceived"), _record(1, "L1", world="table")], CONFIG)  # type: ignore[arg-type]
    assert mixed["world"] == "perceived,table"


def test_report_has_the_tables_and_plots(run_dir: Path) -> None:
    md, page = write_report(run_dir)
    text = md.read_text()
    assert "| L1 |" in text and "| L2 |" in text and "press_button" in text
    assert "unintended contacts (mean / total)" in text and "world: " in text
    assert "<table>" in page.read_text()
    for name in ("success_levels.png", "success_tasks.png", "latency.png"):
        assert (run_dir / name).stat().st_size > 1000


def test_report_of_a_folder_without_summary(tmp_path: Path) -> None:
    with pytest.raises(ClapmpcError, match=r"summary\.json"):
        write_report(tmp_path)


@pytest.mark.parametrize(
    "config",
    [
        EvalConfig(tasks=("press_buton",), levels=("L1",), episodes=1, workers=1, videos=0),
        EvalConfig(tasks=("press_button",), levels=("L1",), episodes=1, workers=1, videos=0, robot="pandaa"),
        EvalConfig(tasks=("press_button",), levels=("L3",), episodes=1, workers=1, videos=0),
    ],
)
def test_a_mistyped_argument_writes_nothing(tmp_path: Path, config: EvalConfig) -> None:
    out = tmp_path / "run"
    with pytest.raises(ClapmpcError):
        run_eval(config, out)
    assert not out.exists()  # the corrected command then runs in this folder


def test_bad_counts_are_refused() -> None:
    for kw in ({"episodes": 0}, {"seeds": -1}, {"workers": True}, {"videos": -1}, {"episodes": 1.5}):
        with pytest.raises(ClapmpcError, match="whole number"):
            EvalConfig(**kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("content", "words"),
    [("{not json", "damaged, not the JSON"), ("[1, 2]", "a JSON list"), ("\xff", "damaged")],
)
def test_a_damaged_config_is_one_line_with_the_fix(tmp_path: Path, content: str, words: str) -> None:
    (tmp_path / "config.json").write_text(content, encoding="latin-1")
    with pytest.raises(ClapmpcError, match=words) as info:
        run_eval(CONFIG, tmp_path)
    assert "delete the folder or pass another --out" in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("line", "words"),
    [
        ('"a string"', "a JSON str"),
        ('{"task": "t"}', "'level' is missing"),
        ("{torn", "not JSON"),
        (
            '{"task": "t", "level": "L1", "eval_seed": -1, "index": 0, "success": true, "coarse_calls": 0, '
            '"coarse_ms_per_call": 0, "fine_us_per_tick": 0, "ticks": 0, "wall_seconds": 0, "sim_seconds": 0}',
            "range",
        ),
    ],
)
def test_a_non_record_line_is_one_line_with_the_fix(run_dir: Path, tmp_path: Path, line: str, words: str) -> None:
    good = (run_dir / EPISODES_FILE).read_text().splitlines()
    (tmp_path / EPISODES_FILE).write_text("\n".join([good[0], line, good[1]]) + "\n")
    with pytest.raises(ClapmpcError, match=words) as info:
        read_records(tmp_path)
    assert f"{EPISODES_FILE}:2:" in str(info.value) and "another --out" in str(info.value)


def test_an_unknown_phrasing_is_refused_before_anything_runs() -> None:
    with pytest.raises(UnknownNameError, match="held_out"):
        EvalConfig(tasks=("put_on",), phrasing="casual")
    assert EvalConfig(tasks=("put_on",), phrasing="held_out").phrasing == "held_out"
