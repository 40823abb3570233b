"""The schema of a study's results: each cell's file (``cells/<key>.json``) and ``study.json``.

Both are pydantic models with unknown fields forbidden, so a file another version or a hand edit
changed is refused with the field that is wrong (:func:`load_study`, :func:`load_cell`) instead of
being half read.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from clapmpc.errors import ClapmpcError

SCHEMA_VERSION = 1
STUDY_NAMES = ("efficiency", "bins", "async", "grasp")
LEVELS = ("L1", "L2", "L3", "L4")
Value = int | float | str


class LevelResult(BaseModel):
    """Success of one cell's episodes at one level (mean and std over the evaluation seeds)."""

    model_config = ConfigDict(extra="forbid")

    success_mean: float = Field(ge=0.0, le=1.0)
    success_std: float = Field(ge=0.0)
    episodes: int = Field(ge=0)
    failures: dict[str, int] = Field(default_factory=dict)


class CellResult(BaseModel):
    """One finished cell: its parameters, scalar metrics and success per level.

    Attributes:
        key: the cell's name, unique in its study (also its file name).
        params: what defines the cell (method, demonstrations, bins, K, seed …).
        metrics: scalar results (token accuracy, coarse calls per control step …).
        levels: success per level of the cell's episodes.
        seconds: wall time the cell took [s] (this machine).
    """

    model_config = ConfigDict(extra="forbid")

    key: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.=-]+$")
    params: dict[str, Value]
    metrics: dict[str, float] = Field(default_factory=dict)
    levels: dict[str, LevelResult] = Field(default_factory=dict)
    seconds: float = Field(ge=0.0)

    @field_validator("levels")
    @classmethod
    def _known_levels(cls, levels: dict[str, LevelResult]) -> dict[str, LevelResult]:
        unknown = sorted(set(levels) - set(LEVELS))
        if unknown:
            raise ValueError(f"unknown levels {unknown}; expected some of {list(LEVELS)}")
        return levels


class StudyFile(BaseModel):
    """``study.json``: the settings, the machine, every cell and the table rows aggregated from them."""

    model_config = ConfigDict(extra="forbid")

    schema_version: Literal[1] = 1
    study: Literal["efficiency", "bins", "async", "grasp"]
    quick: bool
    settings: dict[str, Any]
    machine: dict[str, Value]
    cells: list[CellResult] = Field(min_length=1)
    rows: list[dict[str, Value]] = Field(min_length=1)


def _why(exc: ValidationError) -> str:
    first = exc.errors()[0]
    where = ".".join(str(p) for p in first["loc"]) or "(top level)"
    return f"field {where}: {first['msg']}"


def _read_json(path: Path, what: str) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ClapmpcError(f"{path}: no such file (expected {what})") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ClapmpcError(f"{path}: not readable JSON ({' '.join(str(exc).split())}); expected {what}") from None


def load_study(path: str | Path) -> StudyFile:
    """``study.json`` at ``path``, validated.

    Raises:
        ClapmpcError: missing, not JSON, or not the schema (the message names the file and the field).
    """
    path = Path(path)
    try:
        return StudyFile.model_validate(_read_json(path, "a study.json written by `clapmpc study`"))
    except ValidationError as exc:
        raise ClapmpcError(f"{path}: not a study.json of schema {SCHEMA_VERSION} ({_why(exc)})") from None


def load_cell(path: Path) -> CellResult:
    """One cell's result file, validated.

    Raises:
        ClapmpcError: not JSON or not the schema (the message names the file and the field).
    """
    try:
        return CellResult.model_validate(_read_json(path, "a cell result of `clapmpc study`"))
    except ValidationError as exc:
        raise ClapmpcError(f"{path}: not a study cell result ({_why(exc)}); delete it to run the cell again") from None


def write_model(path: Path, model: BaseModel) -> None:
    """``model`` as JSON at ``path``, through a temporary file renamed over it (atomic)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(model.model_dump_json(indent=2))
    tmp.replace(path)
