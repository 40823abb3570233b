"""The cell's calibrated fixtures: the table top and the robot's mount, from a TOML file.

A real cell measures these once; everything else the fine stage avoids is perceived. The
project's cell is ``tasks/cells/tabletop.toml``; another cell passes its own file.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, field_validator

from clapmpc.errors import CellSpecError
from clapmpc.fine.obstacles import Obstacle
from clapmpc.specfile import read_toml, validate

DEFAULT_CELL = Path(__file__).resolve().parents[2] / "tasks" / "cells" / "tabletop.toml"


class _Box(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
    center: tuple[float, float, float]
    size: tuple[float, float, float]

    @field_validator("size")
    @classmethod
    def _positive(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if min(v) <= 0 or max(v) > 10.0:
            raise ValueError(f"box sizes must lie in (0, 10] m, got {list(v)}")
        return v

    @field_validator("center")
    @classmethod
    def _near(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if max(abs(c) for c in v) > 10.0:
            raise ValueError(f"a fixture more than 10 m from the world origin is not part of the cell: {list(v)}")
        return v


class CellSpec(BaseModel):
    """A cell calibration file: the table slab and any mount boxes (world frame, metres)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
    name: str = Field(min_length=1)
    table: _Box
    mounts: tuple[_Box, ...] = ()
    spec_path: Path | None = Field(default=None, exclude=True)

    @property
    def table_top(self) -> float:
        """Height of the table's top face [m]."""
        return self.table.center[2] + self.table.size[2] / 2

    def fixtures(self) -> list[Obstacle]:
        """The calibrated fixtures as obstacles (``fixture/table``, ``fixture/mount<k>``)."""
        out = [Obstacle.box("fixture/table", self.table.size, self.table.center)]
        out += [Obstacle.box(f"fixture/mount{k}", m.size, m.center) for k, m in enumerate(self.mounts)]
        return out


def load_cell(path: str | Path | None = None) -> CellSpec:
    """The cell calibration at ``path`` (default: the project's tabletop cell).

    Raises:
        CellSpecError: a missing or malformed file, naming the file and the field.
    """
    p = DEFAULT_CELL if path is None else Path(path)
    return validate(CellSpec, read_toml(p, CellSpecError), p, CellSpecError)
