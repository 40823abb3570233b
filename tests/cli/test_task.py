"""`clapmpc task …`, listings with bad files beside good ones, and argument checks, run as a user would."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests.helpers import clapmpc

ROOT = Path(__file__).parents[2]


def _invalid_lines(stdout: str) -> list[str]:
    return [line for line in stdout.splitlines() if line.startswith("invalid: ")]


def test_task_list_reports_bad_files_and_lists_the_others(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "zz_deep.toml").write_text("x = " + "[" * 5000 + "]" * 5000)
    good = (ROOT / "tasks" / "put_on.toml").read_text()
    (tmp_path / "zz_empty.toml").write_text(good.replace('"put the {item} on the {base}"', '""'))
    (tmp_path / "zz_markup.toml").write_text(good.replace('"put the {item} on the {base}"', '"[/red] {item} [bold]"'))
    monkeypatch.setenv("CLAPMPC_TASKS_PATH", str(tmp_path))
    out = clapmpc("task", "list")
    assert out.returncode == 0, out.stderr
    assert "put_on" in out.stdout and "zz_markup" in out.stdout and "Traceback" not in out.stdout + out.stderr
    bad = _invalid_lines(out.stdout)
    assert len(bad) == 2
    assert any("zz_deep.toml" in line and "nested" in line for line in bad)
    assert any("zz_empty.toml: instructions[0]" in line for line in bad)


def test_robot_list_reports_bad_files_and_lists_the_others(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for name, text in (("deep", "x = " + "{ a = " * 3000 + "1" + " }" * 3000), ("far", "name = 'far'\n")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "robot.toml").write_text(text)
    (tmp_path / "copy").mkdir()
    shutil.copy(ROOT / "robots" / "panda" / "robot.toml", tmp_path / "copy" / "robot.toml")
    monkeypatch.setenv("CLAPMPC_ROBOTS_PATH", str(tmp_path))
    out = clapmpc("robot", "list")
    assert out.returncode == 0, out.stderr
    assert "panda" in out.stdout and "ur5" in out.stdout and "copy" in out.stdout
    bad = _invalid_lines(out.stdout)
    assert len(bad) == 2 and all("robot.toml" in line for line in bad)


def test_task_check_builds_every_variation() -> None:
    out = clapmpc("task", "check", "put_on", "open_drawer", "--seeds", "1")
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.count("pass") == 2


@pytest.mark.parametrize(
    "args",
    [
        ("run", "--task", "put_on", "--seed", "-1"),
        ("views", "--seed", "-3"),
        ("eval", "--out", "OUT", "--episodes", "0"),
        ("train", "coarse", "--data", "OUT", "--model", "planner", "--out", "OUT", "--lr", "nan"),
        ("train", "coarse", "--data", "OUT", "--model", "planner", "--out", "OUT", "--lr", "-0.1"),
        ("train", "refiner", "--kind", "residual", "--data", "OUT", "--out", "OUT", "--seed", "-1"),
        ("train", "refiner", "--kind", "residual", "--data", "OUT", "--out", "OUT", "--curriculum-max", "nan"),
        ("collect", "--task", "put_on", "--out", "OUT", "--episodes", "0"),
    ],
)
def test_numeric_options_are_range_checked(tmp_path: Path, args: tuple[str, ...]) -> None:
    out = clapmpc(*(str(tmp_path / "out") if a == "OUT" else a for a in args))
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "Invalid value" in out.stderr
    assert not (tmp_path / "out").exists()


def test_eval_checks_before_writing_and_reports_a_damaged_folder(tmp_path: Path) -> None:
    out = tmp_path / "run"
    typo = clapmpc("eval", "--out", str(out), "--tasks", "press_buton", "--levels", "L1", "--episodes", "1")
    assert typo.returncode == 2 and "available" in typo.stderr and not out.exists()
    out.mkdir()
    (out / "config.json").write_text("{ torn")
    damaged = clapmpc("eval", "--out", str(out), "--tasks", "press_button", "--levels", "L1", "--episodes", "1")
    assert damaged.returncode == 2 and len(damaged.stderr.strip().splitlines()) == 1
    assert "config.json: damaged" in damaged.stderr and "another --out" in damaged.stderr
    (out / "config.json").unlink()
    (out / "episodes.jsonl").write_text("[1]\n{}\n")
    bad = clapmpc("eval", "--out", str(out), "--tasks", "press_button", "--levels", "L1", "--episodes", "1")
    assert bad.returncode == 2 and "episodes.jsonl:1: no episode record" in bad.stderr
    assert not (out / "config.json").exists()
