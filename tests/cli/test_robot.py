"""`clapmpc robot …`, run as a user would: exit codes, one-line errors, JSON output."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.helpers import clapmpc
from tests.robot.toy import write_toy


def test_robot_list() -> None:
    out = clapmpc("robot", "list")
    assert out.returncode == 0
    assert "panda" in out.stdout and "ur5" in out.stdout


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_robot_check_passes(name: str, tmp_path: Path) -> None:
    out = clapmpc("robot", "check", name, "--json", str(tmp_path / "check.json"))
    assert out.returncode == 0, out.stdout + out.stderr
    assert "fk_position" in out.stdout
    report = json.loads((tmp_path / "check.json").read_text())
    assert report["passed"] and report["robot"] == name
    assert {c["name"] for c in report["checks"]} >= {"fk_position", "joint_limits", "home_hold", "gripper_open"}


def test_robot_check_failure_exits_1(tmp_path: Path) -> None:
    from tests.robot.toy import SPEC

    path = write_toy(tmp_path, spec=SPEC.split("[collision]")[0])
    out = clapmpc("robot", "check", str(path))
    assert out.returncode == 1
    assert "FAIL" in out.stdout


def test_unknown_robot_is_one_line_exit_2() -> None:
    out = clapmpc("robot", "check", "no_such_robot")
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "panda" in lines[0] and "ur5" in lines[0] and "Traceback" not in out.stderr


@pytest.mark.parametrize(
    ("content", "words"),
    [("name = [", "malformed TOML"), ('name = "x"', "urdf: Field required")],
)
def test_bad_spec_file_is_one_line_exit_2(tmp_path: Path, content: str, words: str) -> None:
    path = tmp_path / "robot.toml"
    path.write_text(content)
    out = clapmpc("robot", "check", str(path))
    assert out.returncode == 2
    assert words in out.stderr and str(path) in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_bad_urdf_via_cli(tmp_path: Path) -> None:
    path = write_toy(tmp_path, urdf="<robot><link")
    out = clapmpc("robot", "check", str(path))
    assert out.returncode == 2 and "malformed XML" in out.stderr and "Traceback" not in out.stderr


def test_robot_import_then_check(erd_robots: Path, tmp_path: Path) -> None:
    urdf = erd_robots / "z1_description/urdf/z1.urdf"
    out = clapmpc("robot", "import", str(urdf), "--name", "z1", "--out", str(tmp_path), "--samples", "200")
    assert out.returncode == 0, out.stdout + out.stderr
    assert (tmp_path / "z1" / "robot.toml").is_file()
    again = clapmpc("robot", "check", str(tmp_path / "z1" / "robot.toml"))
    assert again.returncode == 0


def test_robot_import_missing_urdf(tmp_path: Path) -> None:
    out = clapmpc("robot", "import", str(tmp_path / "none.urdf"), "--name", "x", "--out", str(tmp_path))
    assert out.returncode == 2 and "URDF file not found" in out.stderr


def test_unwritable_json_is_one_line_exit_2(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    out = clapmpc("robot", "check", "panda", "--json", str(blocker / "x.json"))
    assert out.returncode == 2
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr
