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
PREDICATES = {
    "lifted": 2,
    "on": 2,
    "inside": 2,
    "pressed": 1,
    "joint_open": 2,  # joint_open(cabinet, f): the joint the plan works (drawer or door) ≥ f of its range
    "joint_closed": 2,
    "drawer_open": 2,  # older names of joint_open / joint_closed
    "drawer_closed": 2,
}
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


class DoorEntry(_Frozen):
    """A hinged door across the cabinet's front (see :class:`clapmpc.sim.cabinets.DoorSpec`); lengths in m."""

    hinge: Literal["left", "right"] = "left"
    width: float = Field(default=0.30, gt=0.1, le=0.5)
    height: float = Field(default=0.30, gt=0.1, le=0.6)
    bottom: float = Field(default=0.04, ge=0.0)
    handle_length: float = Field(default=0.12, gt=0.02)
    handle_offset: float = Field(default=0.05, gt=0.02)
    handle_inset: float = Field(default=0.04, gt=0.0)
    handle_height: float | None = None  # [m] above the table; None: the door's middle
    max_angle: float = Field(default=1.75, gt=0.5, le=2.6)  # [rad]
    mass: float = Field(default=0.6, gt=0)  # [kg]
    damping: float = Field(default=0.2, ge=0)  # [N·m·s/rad]
    friction: float = Field(default=0.05, ge=0)  # [N·m]

    @model_validator(mode="after")
    def _handle_on_the_door(self) -> DoorEntry:
        if self.handle_inset >= self.width / 2:
            raise ValueError(f"handle_inset {self.handle_inset} must be less than half the door's width {self.width}")
        z = self.bottom + self.height / 2 if self.handle_height is None else self.handle_height
        if not self.bottom + self.handle_length / 2 <= z <= self.bottom + self.height - self.handle_length / 2:
            raise ValueError(f"the handle (centre {z} m, length {self.handle_length} m) does not fit on the door")
        return self


class CabinetEntry(_Frozen):
    """A cabinet with drawers, or with one hinged door (exactly one of the two)."""

    name: str
    drawers: tuple[DrawerEntry, ...] = ()
    door: DoorEntry | None = None
    color: str = "brown"
    opened: tuple[float, ...] = ()  # initial opening fraction of each drawer, or of the door
    position: tuple[float, float] = (0.72, 0.0)
    jitter: tuple[float, float] = (0.0, 0.0)  # [m] the position varies per seed by up to ± this in x and y

    @model_validator(mode="after")
    def _jitter(self) -> CabinetEntry:
        if min(self.jitter) < 0:
            raise ValueError(f"'jitter' must be ≥ 0, got {list(self.jitter)}")
        return self

    @model_validator(mode="after")
    def _drawers_or_door(self) -> CabinetEntry:
        if (self.door is None) == (not self.drawers):
            raise ValueError(f"cabinet {self.name!r} needs either 'drawers' (at least one) or a 'door', not both")
        if any(not 0.0 <= f <= 1.0 for f in self.opened):
            raise ValueError(f"'opened' fractions must lie in [0, 1], got {list(self.opened)}")
        return self


class Placement(_Frozen):
    """Where free entities are placed: uniform in a box on the table, apart from each other."""

    x: tuple[float, float] = (0.40, 0.60)  # [m]
    y: tuple[float, float] = (-0.22, 0.22)
    yaw: tuple[float, float] = (-0.6, 0.6)  # [rad]
    min_separation: float = 0.10  # [m] between footprint centres
    clearance: float = Field(default=0.04, ge=0.0)  # [m] free gap between footprints (room for the fingers)

    @model_validator(mode="after")
    def _ranges(self) -> Placement:
        for name in ("x", "y", "yaw"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"'{name}' range [{lo}, {hi}] is empty")
        return self


class Step(_Frozen):
    """One key frame of the plan."""

    primitive: Literal["grasp", "lift", "place_on", "place_in", "press", "pull_drawer", "push_drawer", "pull_door"]
    object: str  # the entity acted on (the held object for lift; the target for place_*)
    text: str  # step instruction template
    drawer: int = Field(default=0, ge=0)  # which drawer of a cabinet
    fraction: float = Field(default=0.8, ge=0.0, le=1.0)  # how far to open a drawer or a door (of its range)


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
        cabinets = [c.name for c in self.cabinets]
        for fn, args in parse_predicate(self.success, names):
            if fn.startswith(("joint_", "drawer_")) and args[0] not in cabinets:
                raise ValueError(f"{fn} needs a cabinet, got {args[0]!r}; cabinets: {cabinets}")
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
