from __future__ import annotations

from pathlib import Path

import pytest

from clapmpc.errors import CellSpecError
from clapmpc.sim.scene import TABLE_CENTER_X, TABLE_SIZE
from clapmpc.world.calibration import load_cell


def test_the_project_cell_matches_the_simulated_table() -> None:
    cell = load_cell()
    table = cell.fixtures()[0]
    assert table.name == "fixture/table"
    assert table.size[:2] == pytest.approx(TABLE_SIZE)
    assert table.T_world_obstacle[0, 3] == pytest.approx(TABLE_CENTER_X)
    assert cell.table_top == pytest.approx(0.0)


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ('name = "c"\n[table]\ncenter = [0, 0, 0]\nsize = [1, 1, -1]\n', "table.size"),
        ('name = "c"\n[table]\ncenter = [0, 0, 0]\n', "table.size"),
        ('name = "c"\n[table]\ncenter = [1e6, 0, 0]\nsize = [1, 1, 1]\n', "table.center"),
        ('name = "c"\n[table]\ncenter = [0, 0, 0]\nsize = [1, 1, 1]\nextra = 1\n', "table.extra"),
    ],
)
def test_a_bad_cell_file_names_the_file_and_the_field(tmp_path: Path, text: str, field: str) -> None:
    path = tmp_path / "cell.toml"
    path.write_text(text)
    with pytest.raises(CellSpecError) as err:
        load_cell(path)
    assert str(path) in str(err.value) and field in str(err.value)


def test_a_missing_or_malformed_cell_file_is_one_clear_error(tmp_path: Path) -> None:
    with pytest.raises(CellSpecError, match="file not found"):
        load_cell(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[table\n")
    with pytest.raises(CellSpecError, match="malformed TOML"):
        load_cell(bad)
