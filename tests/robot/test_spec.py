"""Robot spec files: good ones parse into frozen objects, bad ones name file and field."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from clapmpc.errors import RobotSpecError, UnknownNameError
from clapmpc.robot.spec import available_robots, find_spec, load_spec

GOOD = """
name = "arm"
[urdf]
file = "arm.urdf"
[arm]
joints = ["j1", "j2"]
home = [0.0, 0.5]
[tcp]
frame = "tool"
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


def test_builtin_specs_parse() -> None:
    assert {"panda", "ur5"} <= set(available_robots())
    panda = find_spec("panda")
    assert panda.arm.joints[0] == "panda_joint1" and len(panda.arm.home) == 7
    assert panda.gripper is not None and panda.gripper.width(0.04) == pytest.approx(0.08)
    assert panda.gripper.joint_value(0.08) == pytest.approx(0.04)
    ur5 = find_spec("ur5")
    assert ur5.attach[0].parent == "tool0"


def test_good_spec_is_frozen(tmp_path: Path) -> None:
    spec = load_spec(write(tmp_path, GOOD))
    assert spec.tcp.xyz == (0.0, 0.0, 0.0)
    assert spec.spec_dir == tmp_path.resolve()
    with pytest.raises(ValidationError):
        spec.name = "other"  # type: ignore[misc]


def test_spec_by_path(tmp_path: Path) -> None:
    write(tmp_path, GOOD)
    assert find_spec(str(tmp_path / "robot.toml")).name == "arm"
    assert load_spec(tmp_path).name == "arm"


@pytest.mark.parametrize(
    ("text", "field", "words"),
    [
        (GOOD.replace("home = [0.0, 0.5]", "home = [0.0]"), "arm", "'home' has 1 values"),
        (GOOD.replace('joints = ["j1", "j2"]', 'joints = ["j1", "j1"]'), "arm.joints", "listed twice"),
        (GOOD.replace('frame = "tool"', 'frame = "tool"\nxyz = [0.1, 0.2]'), "tcp.xyz[2]", "required"),
        (GOOD.replace('name = "arm"', 'name = "arm"\ncolour = "red"'), "colour", "Extra inputs"),
        (GOOD.replace('file = "arm.urdf"', 'file = "arm.urdf"\npackage = "x"'), "urdf", "exactly one"),
        (GOOD.replace('[tcp]\nframe = "tool"', ""), "tcp", "required"),
        (GOOD + '[gripper]\njoints = ["f"]\nopen_width = 0.1\nclosed_width = 0.1\n', "gripper", "must differ"),
        (
            GOOD.replace("home = [0.0, 0.5]", "home = [0.0, 0.5]\nvelocity_limits = [1.0, -1.0]"),
            "arm.velocity_limits[1]",
            "rad/s",
        ),
        (GOOD.replace("home = [0.0, 0.5]", "home = [true, 0.5]"), "arm.home[0]", "got true (a boolean)"),
        (GOOD.replace("home = [0.0, 0.5]", 'home = ["0.0", 0.5]'), "arm.home[0]", "expected a number"),
        (
            GOOD.replace("home = [0.0, 0.5]", "home = [0.0, 0.5]\nvelocity_limits = [1.0, 1e-300]"),
            "arm.velocity_limits[1]",
            "[0.001, 100] rad/s",
        ),
        (
            GOOD.replace("home = [0.0, 0.5]", "home = [0.0, 0.5]\njerk_limits = [1e300, 1.0]"),
            "arm.jerk_limits[0]",
            "rad/s³",
        ),
        (GOOD + "[base]\nxyz = [1e6, 0.0, 0.0]\n", "base.xyz[0]", "[-2, 2] m"),
        (GOOD.replace('frame = "tool"', 'frame = "tool"\nxyz = [0.0, 0.0, 100.0]'), "tcp.xyz[2]", "[-0.5, 0.5] m"),
        (GOOD.replace('frame = "tool"', 'frame = "tool"\nlinear_velocity = 0'), "tcp.linear_velocity", "m/s"),
        (GOOD + '[gripper]\njoints = ["f"]\nopen_width = 0.1\nclosed_width = 0.0\nforce = -5\n', "gripper.force", "N"),
        (GOOD.replace('frame = "tool"', 'frame = ""'), "tcp.frame", "non-empty"),
        (GOOD + '[collision]\ndisabled_pairs = [["a", "a"]]\n', "collision", "names one link twice"),
        (GOOD.replace('file = "arm.urdf"', 'file = "../arm.urdf"'), "urdf.file", "leaves it"),
        (GOOD.replace('file = "arm.urdf"', 'file = "/etc/arm.urdf"'), "urdf.file", "absolute path"),
        (
            GOOD.replace('file = "arm.urdf"', 'package = "example-robot-data"\npath = "../../../etc/passwd"'),
            "urdf.path",
            "leaves it",
        ),
        (GOOD.replace('file = "arm.urdf"', 'file = "arm.urdf"\nsrdf = "../../x.srdf"'), "urdf.srdf", "leaves it"),
        (GOOD + '[[attach]]\nfile = "/tmp/g.urdf"\nparent = "tool"\n', "attach[0].file", "absolute path"),
        (GOOD.replace('name = "arm"', 'name = "a b"'), "name", "pattern"),
    ],
)
def test_bad_fields_are_named(tmp_path: Path, text: str, field: str, words: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(RobotSpecError) as info:
        load_spec(path)
    assert info.value.file == str(path.resolve())
    assert info.value.field == field
    assert words in str(info.value)
    assert str(path.resolve()) in str(info.value)


@pytest.mark.parametrize(
    "text",
    ["x = " + "[" * 5000 + "]" * 5000, "x = " + "{ a = " * 3000 + "1" + " }" * 3000, "x = " + "[" * 40 + "]" * 40],
)
def test_deeply_nested_file_is_a_clean_error(tmp_path: Path, text: str) -> None:
    with pytest.raises(RobotSpecError, match="nested") as info:
        load_spec(write(tmp_path, text))
    assert info.value.file is not None


def test_oversized_and_binary_files(tmp_path: Path) -> None:
    with pytest.raises(RobotSpecError, match="at most"):
        load_spec(write(tmp_path, "# " + "x" * (2 << 20)))
    path = tmp_path / "robot.toml"
    path.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(RobotSpecError, match="UTF-8"):
        load_spec(path)


def test_malformed_toml(tmp_path: Path) -> None:
    path = write(tmp_path, "name = [unclosed")
    with pytest.raises(RobotSpecError, match="malformed TOML"):
        load_spec(path)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(RobotSpecError, match="file not found"):
        load_spec(tmp_path / "nope.toml")


def test_unknown_robot_lists_available() -> None:
    with pytest.raises(UnknownNameError) as info:
        find_spec("no_such_robot")
    assert "panda" in str(info.value) and "ur5" in str(info.value)
