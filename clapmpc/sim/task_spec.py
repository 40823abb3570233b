"""Task families: ``tasks/<family>.toml`` parsed into frozen, validated specs.

A family lists its entities (objects, containers, buttons, cabinets) with default attributes,
its variations (per level, each overriding attributes of named entities), instruction
templates, the plan (one step per key frame: a primitive and the entity it acts on) and the
success predicate. ``{name}`` in a template renders as the entity's description ("red block").
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from clapmpc.errors import TaskSpecError, UnknownNameError
from clapmpc.specfile import read_toml, validate

LEVELS = ("L1", "L2", "L3", "L4")
TASKS_PATH_ENV = "CLAPMPC_TASKS_PATH"
PREDICATES = {"lifted": 2, "on": 2, "inside": 2, "pressed": 1, "drawer_open": 2, "drawer_closed": 2}
Level = Literal["L1", "L2", "L3", "L4"]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class ObjectEntry(_Frozen):
    name: str
    shape: Literal["box", "cylinder", "sphere"] = "box"
    size: tuple[float, ...] = (0.04, 0.04, 0.04)
    color: str = "red"
    mass: float = Field(default=0.1, gt=0)


class ContainerEntry(_Frozen):
    name: str
    kind: Literal["bin", "plate"] = "bin"
    size: tuple[float, float, float] = (0.16, 0.16, 0.06)
    color: str = "gray"


class ButtonEntry(_Frozen):
    name: str
    color: str = "red"


class DrawerEntry(_Frozen):
    height: float = Field(gt=0)
    handle_length: float = 0.10
    handle_offset: float = 0.05
    travel: float = 0.18


class CabinetEntry(_Frozen):
    name: str
    drawers: tuple[DrawerEntry, ...] = Field(min_length=1)
    color: str = "brown"
    opened: tuple[float, ...] = ()
    position: tuple[float, float] = (0.72, 0.0)


class Placement(_Frozen):
    """Where free entities are placed: uniform in a box on the table, apart from each other."""

    x: tuple[float, float] = (0.40, 0.60)  # [m]
    y: tuple[float, float] = (-0.22, 0.22)
    yaw: tuple[float, float] = (-0.6, 0.6)  # [rad]
    min_separation: float = 0.10  # [m] between footprint centres

    @model_validator(mode="after")
    def _ranges(self) -> Placement:
        for name in ("x", "y", "yaw"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"'{name}' range [{lo}, {hi}] is empty")
        return self


class Step(_Frozen):
    """One key frame of the plan."""

    primitive: Literal["grasp", "lift", "place_on", "place_in", "press", "pull_drawer", "push_drawer"]
    object: str  # the entity acted on (the held object for lift; the target for place_*)
    text: str  # step instruction template
    drawer: int = Field(default=0, ge=0)  # which drawer of a cabinet
    fraction: float = Field(default=0.8, ge=0.0, le=1.0)  # how far to open a drawer


class Variation(_Frozen):
    level: Level
    overrides: dict[str, dict[str, Any]] = {}


class TaskFamily(_Frozen):
    family: str = Field(pattern=r"^[a-z0-9_]+$")
    description: str = ""
    horizon: float = Field(default=30.0, gt=0)  # [s]
    objects: tuple[ObjectEntry, ...] = ()
    containers: tuple[ContainerEntry, ...] = ()
    buttons: tuple[ButtonEntry, ...] = ()
    cabinets: tuple[CabinetEntry, ...] = ()
    placement: Placement = Placement()
    instructions: tuple[str, ...] = Field(min_length=1)
    plan: tuple[Step, ...] = Field(min_length=1)
    success: str
    variations: tuple[Variation, ...] = Field(min_length=1)
    spec_path: Path | None = Field(default=None, exclude=True)

    @model_validator(mode="after")
    def _references(self) -> TaskFamily:
        names = self.entity_names()
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"entity names used twice: {dup}")
        for i, step in enumerate(self.plan):
            if step.object not in names:
                raise ValueError(f"plan[{i}] refers to unknown entity {step.object!r}; known: {names}")
        for i, var in enumerate(self.variations):
            for name in var.overrides:
                if name not in names:
                    raise ValueError(f"variations[{i}] overrides unknown entity {name!r}; known: {names}")
        for template in (*self.instructions, *(s.text for s in self.plan)):
            for ref in re.findall(r"\{(\w+)\}", template):
                if ref not in names:
                    raise ValueError(f"template {template!r} refers to unknown entity {ref!r}; known: {names}")
        parse_predicate(self.success, names)
        return self

    def entity_names(self) -> list[str]:
        return [e.name for group in (self.objects, self.containers, self.buttons, self.cabinets) for e in group]

    def levels(self) -> list[str]:
        return sorted({v.level for v in self.variations})

    def variations_of(self, level: str) -> list[int]:
        return [i for i, v in enumerate(self.variations) if v.level == level]

    def variations_at(self, level: str) -> list[int]:
        """The variations of ``level``; an unknown level, or one this family lacks, is an error."""
        check_level(level)
        found = self.variations_of(level)
        if not found:
            raise UnknownNameError(f"level of task {self.family!r}", level, self.levels())
        return found


def parse_predicate(text: str, names: list[str]) -> list[tuple[str, tuple[str, ...]]]:
    """``on(a, b) and lifted(c, 0.1)`` → [("on", ("a", "b")), ("lifted", ("c", "0.1"))]."""
    terms = []
    for part in (p.strip() for p in text.split(" and ")):
        m = re.fullmatch(r"(\w+)\(([^()]*)\)", part)
        if not m:
            raise ValueError(f"cannot read predicate {part!r}; expected name(arg, ...)")
        fn, args = m.group(1), tuple(a.strip() for a in m.group(2).split(","))
        if fn not in PREDICATES:
            raise ValueError(f"unknown predicate {fn!r}; available: {', '.join(sorted(PREDICATES))}")
        if len(args) != PREDICATES[fn]:
            raise ValueError(f"{fn} takes {PREDICATES[fn]} arguments, got {len(args)}")
        if args[0] not in names:
            raise ValueError(f"{fn} refers to unknown entity {args[0]!r}; known: {names}")
        terms.append((fn, args))
    return terms


def load_family(path: str | Path) -> TaskFamily:
    """Read and validate a task family file."""
    path = Path(path)
    return validate(TaskFamily, read_toml(path, TaskSpecError), path.resolve(), TaskSpecError)


def tasks_dirs() -> list[Path]:
    dirs = [Path(p) for p in os.environ.get(TASKS_PATH_ENV, "").split(os.pathsep) if p]
    dirs.append(Path(__file__).resolve().parents[2] / "tasks")
    return [d for d in dirs if d.is_dir()]


def available_families() -> dict[str, Path]:
    out: dict[str, Path] = {}
    for d in tasks_dirs():
        for f in sorted(d.glob("*.toml")):
            out.setdefault(f.stem, f)
    return out


def find_family(name: str) -> TaskFamily:
    families = available_families()
    if name not in families:
        raise UnknownNameError("task", name, families)
    return load_family(families[name])


def check_level(level: str) -> str:
    if level not in LEVELS:
        raise UnknownNameError("level", level, LEVELS)
    return level
