"""Task families: ``tasks/<family>.toml`` parsed into frozen, validated specs.

A family lists its entities (objects, containers, buttons, cabinets) with default attributes,
its variations (per level, each overriding attributes of named entities), instruction
templates, the plan (one step per key frame: a primitive and the entity it acts on) and the
success predicate. ``{name}`` in a template renders as the entity's description ("red block").

Every number is a real number (never a boolean) in a physically meaningful range, named with its
unit when refused; every colour is one of the palette's. What the file means as a whole (references
of the right kind, unambiguous instructions, a success condition not already true at reset) is
checked by :mod:`clapmpc.sim.task_meaning` when the file is read.
"""

from __future__ import annotations

import itertools
import math
import os
import re
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from clapmpc.errors import TaskSpecError, UnknownNameError
from clapmpc.sim.table import PALETTE, TABLE_X, TABLE_Y
from clapmpc.specfile import Name, number, read_toml, validate, whole

LEVELS = ("L1", "L2", "L3", "L4")
TASKS_PATH_ENV = "CLAPMPC_TASKS_PATH"
# each predicate's arguments: an entity of a kind, or a number (a height [m], a fraction of a joint's range)
PREDICATES: dict[str, tuple[str, ...]] = {
    "lifted": ("object", "height"),
    "on": ("object", "object"),
    "inside": ("object", "receptacle"),  # a bin, or a cabinet's drawer
    "pressed": ("button",),
    "joint_open": ("cabinet", "fraction"),  # the joint the plan works (drawer or door) ≥ fraction of its range
    "joint_closed": ("cabinet", "fraction"),
    "drawer_open": ("drawers", "fraction"),  # older names of joint_open / joint_closed, for drawers
    "drawer_closed": ("drawers", "fraction"),
}
LIFT_RANGE = (0.01, 0.5)  # [m] a lifted() height
DRAWER_SPACING = 0.085  # [m] between drawer centres: a drawer is 0.08 m tall
Level = Literal["L1", "L2", "L3", "L4"]
Primitive = Literal["grasp", "lift", "place_on", "place_in", "press", "pull_drawer", "push_drawer", "pull_door"]


def _palette_colour(name: str) -> str:
    if name not in PALETTE:
        raise ValueError(f"unknown colour {name!r}; the palette has: {', '.join(sorted(PALETTE))}")
    return name


EntityName = Annotated[str, Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]*$", max_length=40)]
Colour = Annotated[str, AfterValidator(_palette_colour)]
TableX = Annotated[float, number(*TABLE_X, "m (on the table)")]
TableY = Annotated[float, number(*TABLE_Y, "m (on the table)")]
Yaw = Annotated[float, number(-math.pi, math.pi, "rad")]
Fraction = Annotated[float, number(0.0, 1.0, "(of the joint's range)")]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class ObjectEntry(_Frozen):
    """A free object: a box (x, y, z extents), a cylinder (radius, height) or a sphere (radius) [m], ≥ 2 cm tall."""

    name: EntityName
    shape: Literal["box", "cylinder", "sphere"] = "box"
    size: tuple[Annotated[float, number(0.005, 0.3, "m")], ...] = (0.04, 0.04, 0.04)
    color: Colour = "red"
    mass: Annotated[float, number(0.005, 5.0, "kg")] = 0.1

    @model_validator(mode="after")
    def _size_fits_shape(self) -> ObjectEntry:
        wanted = {"box": ("x", "y", "z"), "cylinder": ("radius", "height"), "sphere": ("radius",)}[self.shape]
        if len(self.size) != len(wanted):
            raise ValueError(f"'size' of a {self.shape} is ({', '.join(wanted)}) [m]: {len(wanted)} values, "
                             f"got {len(self.size)}")  # fmt: skip
        if self.height < 0.02:
            raise ValueError(f"the {self.shape} is {self.height:g} m tall; an object is at least 0.02 m tall")
        if self.shape == "box" and min(self.size[:2]) < 0.01:
            raise ValueError(f"a box is at least 0.01 m across, got 'size' {list(self.size)} m")
        return self

    @property
    def height(self) -> float:
        """[m]"""
        return self.size[-1] if self.shape != "sphere" else 2 * self.size[0]

    @property
    def reach(self) -> float:
        """Radius of the disc that holds the object's footprint whatever its yaw [m]."""
        return math.hypot(self.size[0], self.size[1]) / 2 if self.shape == "box" else self.size[0]


class ContainerEntry(_Frozen):
    """A bin (outer x, y and wall height: 5–60 cm across, 1–30 cm tall) or a plate (radius, ·, thickness) [m]."""

    name: EntityName
    kind: Literal["bin", "plate"] = "bin"
    size: tuple[Annotated[float, number(0.002, 0.6, "m")], ...] = Field(default=(0.16, 0.16, 0.06), min_length=3,
                                                                         max_length=3)  # fmt: skip
    color: Colour = "gray"

    @model_validator(mode="after")
    def _size_fits_kind(self) -> ContainerEntry:
        x, y, h = self.size
        if self.kind == "bin" and not (min(x, y) >= 0.05 and 0.01 <= h <= 0.3):
            raise ValueError(f"a bin's 'size' is x, y in [0.05, 0.6] m and a wall of [0.01, 0.3] m, got {[x, y, h]}")
        if self.kind == "plate" and not (x >= 0.03 and 0.002 <= h <= 0.05):
            raise ValueError(
                f"a plate's 'size' is a radius ≥ 0.03 m, ·, a thickness of [0.002, 0.05] m, got {[x, y, h]}"
            )
        return self


class ButtonEntry(_Frozen):
    name: EntityName
    color: Colour = "red"


class DrawerEntry(_Frozen):
    """One drawer (22 cm deep, 26 cm wide, 8 cm tall): its centre's height and its handle [m]."""

    height: Annotated[float, number(0.06, 0.8, "m")]
    handle_length: Annotated[float, number(0.02, 0.24, "m")] = 0.10
    handle_offset: Annotated[float, number(0.02, 0.15, "m")] = 0.05
    travel: Annotated[float, number(0.05, 0.21, "m")] = 0.18


class DoorEntry(_Frozen):
    """A hinged door across the cabinet's front (see :class:`clapmpc.sim.cabinets.DoorSpec`); lengths in m."""

    hinge: Literal["left", "right"] = "left"
    width: Annotated[float, number(0.1, 0.5, "m", lo_open=True)] = 0.30
    height: Annotated[float, number(0.1, 0.6, "m", lo_open=True)] = 0.30
    bottom: Annotated[float, number(0.0, 0.5, "m")] = 0.04
    handle_length: Annotated[float, number(0.02, 0.5, "m", lo_open=True)] = 0.12
    handle_offset: Annotated[float, number(0.02, 0.2, "m", lo_open=True)] = 0.05
    handle_inset: Annotated[float, number(0.0, 0.25, "m", lo_open=True)] = 0.04
    handle_height: Annotated[float, number(0.02, 1.1, "m")] | None = None  # above the table; None: the door's middle
    max_angle: Annotated[float, number(0.5, 2.6, "rad", lo_open=True)] = 1.75
    mass: Annotated[float, number(0.01, 20.0, "kg")] = 0.6
    damping: Annotated[float, number(0.0, 100.0, "N·m·s/rad")] = 0.2
    friction: Annotated[float, number(0.0, 100.0, "N·m")] = 0.05

    @model_validator(mode="after")
    def _handle_on_the_door(self) -> DoorEntry:
        if self.handle_inset >= self.width / 2:
            raise ValueError(f"handle_inset {self.handle_inset} must be less than half the door's width {self.width}")
        z = self.bottom + self.height / 2 if self.handle_height is None else self.handle_height
        if not self.bottom + self.handle_length / 2 <= z <= self.bottom + self.height - self.handle_length / 2:
            raise ValueError(f"the handle (centre {z} m, length {self.handle_length} m) does not fit on the door")
        return self


class CabinetEntry(_Frozen):
    """A cabinet with one to three drawers, or with one hinged door (exactly one of the two)."""

    name: EntityName
    drawers: tuple[DrawerEntry, ...] = Field(default=(), max_length=3)
    door: DoorEntry | None = None
    color: Colour = "brown"
    opened: tuple[Fraction, ...] = ()  # initial opening fraction of each drawer, or of the door
    position: tuple[TableX, TableY] = (0.72, 0.0)
    jitter: tuple[Annotated[float, number(-0.1, 0.1, "m")], Annotated[float, number(-0.1, 0.1, "m")]] = (0.0, 0.0)

    @model_validator(mode="after")
    def _jitter(self) -> CabinetEntry:
        if min(self.jitter) < 0:
            raise ValueError(f"'jitter' must be ≥ 0 m (the position varies by up to ± it), got {list(self.jitter)}")
        return self

    @model_validator(mode="after")
    def _drawers_or_door(self) -> CabinetEntry:
        if (self.door is None) == (not self.drawers):
            raise ValueError(f"cabinet {self.name!r} needs either 'drawers' (at least one) or a 'door', not both")
        joints = len(self.drawers) or 1
        if len(self.opened) > joints:
            raise ValueError(f"'opened' has {len(self.opened)} fractions for {joints} drawer(s) or door")
        heights = sorted(d.height for d in self.drawers)
        if any(b - a < DRAWER_SPACING for a, b in itertools.pairwise(heights)):
            raise ValueError(f"drawer heights {heights} m overlap; drawers sit at least {DRAWER_SPACING} m apart")
        return self


class Placement(_Frozen):
    """Where free entities are placed: uniform in a box on the table, apart from each other."""

    x: tuple[TableX, TableX] = (0.40, 0.60)  # [m]
    y: tuple[TableY, TableY] = (-0.22, 0.22)
    yaw: tuple[Yaw, Yaw] = (-0.6, 0.6)  # [rad]
    min_separation: Annotated[float, number(0.0, 1.0, "m")] = 0.10  # between footprint centres
    clearance: Annotated[float, number(0.0, 0.3, "m")] = 0.04  # free gap between footprints (room for the fingers)

    @model_validator(mode="after")
    def _ranges(self) -> Placement:
        for name in ("x", "y", "yaw"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"'{name}' range [{lo}, {hi}] is empty")
        return self


class Step(_Frozen):
    """One key frame of the plan."""

    primitive: Primitive
    object: Name  # the entity acted on (the held object for lift; the target for place_*)
    text: Name  # step instruction template
    drawer: Annotated[int, whole(0, 2, "(which drawer of the cabinet)")] = 0
    fraction: Annotated[float, number(0.05, 1.0, "(of the joint's range)")] = 0.8  # how far to open


class Variation(_Frozen):
    level: Level
    overrides: dict[EntityName, dict[str, Any]] = {}


class TaskFamily(_Frozen):
    family: str = Field(pattern=r"^[a-z0-9_]+$")
    description: str = ""
    horizon: Annotated[float, number(1.0, 600.0, "s")] = 30.0
    objects: tuple[ObjectEntry, ...] = Field(default=(), max_length=8)
    containers: tuple[ContainerEntry, ...] = Field(default=(), max_length=4)
    buttons: tuple[ButtonEntry, ...] = Field(default=(), max_length=6)
    cabinets: tuple[CabinetEntry, ...] = Field(default=(), max_length=2)
    placement: Placement = Placement()
    instructions: tuple[Name, ...] = Field(min_length=1, max_length=32)
    plan: tuple[Step, ...] = Field(min_length=1, max_length=16)
    success: Name
    variations: tuple[Variation, ...] = Field(min_length=1, max_length=200)
    spec_path: Path | None = Field(default=None, exclude=True)

    @model_validator(mode="after")
    def _meaning(self) -> TaskFamily:
        from clapmpc.sim.task_meaning import check_family  # its checks need this module's entries

        check_family(self)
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
    """``on(a, b) and lifted(c, 0.1)`` → [("on", ("a", "b")), ("lifted", ("c", "0.1"))].

    Every entity argument is one of ``names``; every number is finite and in its range.

    Raises:
        ValueError: what is wrong, and what was expected.
    """
    terms = []
    for part in (p.strip() for p in text.split(" and ")):
        m = re.fullmatch(r"(\w+)\(([^()]*)\)", part)
        if not m:
            raise ValueError(f"cannot read predicate {part!r}; expected name(arg, ...) joined by ' and '")
        fn, args = m.group(1), tuple(a.strip() for a in m.group(2).split(","))
        if fn not in PREDICATES:
            raise ValueError(f"unknown predicate {fn!r}; available: {', '.join(sorted(PREDICATES))}")
        kinds = PREDICATES[fn]
        if len(args) != len(kinds):
            raise ValueError(f"{fn} takes {len(kinds)} arguments, got {len(args)}")
        for arg, kind in zip(args, kinds, strict=True):
            if kind in ("height", "fraction"):
                _check_number(fn, arg, *(LIFT_RANGE if kind == "height" else (0.0, 1.0)), kind)
            elif arg not in names:
                raise ValueError(f"{fn} refers to unknown entity {arg!r}; known: {names}")
        terms.append((fn, args))
    return terms


def _check_number(fn: str, arg: str, lo: float, hi: float, kind: str) -> None:
    unit = "m" if kind == "height" else "of the joint's range"
    try:
        value = float(arg)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"{fn} takes a {kind} in [{lo:g}, {hi:g}] {unit}, got {arg!r}")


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
