"""A task instance: one family, one variation, one seed → a scene, an instruction, a plan."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import ValidationError

from clapmpc.errors import TaskSpecError, UnknownNameError
from clapmpc.robot.model import RobotModel
from clapmpc.sim.cabinets import CabinetSpec, DoorSpec, DrawerSpec
from clapmpc.sim.entities import ButtonSpec, ContainerSpec, ObjectSpec, color
from clapmpc.sim.scene import Scene, SceneBuilder
from clapmpc.sim.task_spec import ButtonEntry, CabinetEntry, ContainerEntry, ObjectEntry, Step, TaskFamily

Footprint = tuple[float, float, float]  # half extents x, y of a rectangle and the radius rounding it [m]

NOUNS = {"box": "block", "cylinder": "cylinder", "sphere": "ball"}
MAX_PLACEMENT_TRIES = 2000  # candidate spots in all
PLACEMENT_RESTARTS = 20  # a dead end (no spot left for the next entity) starts the sampling over


@dataclass(frozen=True)
class TaskInstance:
    family: TaskFamily
    variation: int
    seed: int
    scene: Scene
    instruction: str
    descriptions: dict[str, str]  # entity name → "red block"
    plan: tuple[Step, ...]
    step_texts: tuple[str, ...]

    @property
    def level(self) -> str:
        return self.family.variations[self.variation].level


def _apply(entry: Any, overrides: dict[str, Any], family: TaskFamily, name: str) -> Any:
    """``entry`` with a variation's overrides, validated like the file itself."""
    if not overrides:
        return entry
    try:
        return type(entry).model_validate({**entry.model_dump(), **overrides})
    except ValidationError as exc:
        err = exc.errors()[0]
        raise TaskSpecError(
            f"override of {name!r}: {err['msg']}",
            file=family.spec_path,
            field=f"variations.{name}.{'.'.join(map(str, err['loc']))}",
        ) from None


def render(template: str, descriptions: dict[str, str]) -> str:
    out = template
    for name, text in descriptions.items():
        out = out.replace("{" + name + "}", text)
    return out


def instantiate(family: TaskFamily, robot: RobotModel, variation: int, seed: int) -> TaskInstance:
    """Sample the placements of ``variation`` with ``seed`` and build the scene.

    Raises:
        UnknownNameError: no such variation.
        TaskSpecError: an unknown colour, or a placement that cannot be sampled.
    """
    if not 0 <= variation < len(family.variations):
        raise UnknownNameError("variation", str(variation), [str(i) for i in range(len(family.variations))])
    rng = np.random.default_rng([seed, variation])
    ov = family.variations[variation].overrides
    objects: list[ObjectEntry] = [_apply(o, ov.get(o.name, {}), family, o.name) for o in family.objects]
    containers: list[ContainerEntry] = [_apply(c, ov.get(c.name, {}), family, c.name) for c in family.containers]
    buttons: list[ButtonEntry] = [_apply(b, ov.get(b.name, {}), family, b.name) for b in family.buttons]
    cabinets: list[CabinetEntry] = [_apply(c, ov.get(c.name, {}), family, c.name) for c in family.cabinets]
    for name in [
        *(e.color for e in objects),
        *(e.color for e in containers),
        *(e.color for e in buttons),
        *(e.color for e in cabinets),
    ]:
        color(name)  # unknown colours fail here, naming the palette
    jitter = np.random.default_rng([seed, variation, 1])  # its own stream: the other draws stay as they were
    cabinet_specs = [_cabinet(c, jitter) for c in cabinets]
    _check_plan_on_cabinets(family, cabinet_specs)
    # containers first: they are the largest, and the rejection sampler places them best early
    footprints = [_container_footprint(c) for c in containers]
    footprints += [_object_footprint(o) for o in objects]
    footprints += [(0.0, 0.0, 0.035) for _ in buttons]  # a button's base
    fixed = []
    for cab in cabinet_specs:
        cx, cy, hx, hy = cab.footprint()
        fixed.append(((cx, cy), (hx, hy, 0.0)))
    spots = iter(_sample_spots(family, rng, footprints, fixed))
    builder = SceneBuilder(robot)
    descriptions: dict[str, str] = {}
    for c in containers:
        builder.add_container(ContainerSpec(c.name, c.kind, next(spots), c.size, c.color))
        descriptions[c.name] = c.kind if c.kind == "bin" else f"{c.color} plate"
    for o in objects:
        yaw = float(rng.uniform(*family.placement.yaw))
        builder.add_object(ObjectSpec(o.name, o.shape, tuple(o.size), o.color, next(spots), yaw, o.mass))
        descriptions[o.name] = f"{o.color} {NOUNS[o.shape]}"
    for btn in buttons:
        builder.add_button(ButtonSpec(btn.name, next(spots), btn.color))
        descriptions[btn.name] = f"{btn.color} button"
    for spec in cabinet_specs:
        builder.add_cabinet(spec)
        descriptions[spec.name] = _cabinet_description(family, spec)
    scene = builder.build()
    instruction = render(family.instructions[int(rng.integers(len(family.instructions)))], descriptions)
    texts = tuple(render(s.text, descriptions) for s in family.plan)
    return TaskInstance(family, variation, seed, scene, instruction, descriptions, family.plan, texts)


def _cabinet(entry: CabinetEntry, rng: np.random.Generator) -> CabinetSpec:
    drawers = tuple(
        DrawerSpec(d.height, handle_length=d.handle_length, handle_offset=d.handle_offset, travel=d.travel)
        for d in entry.drawers
    )
    door = None
    if entry.door is not None:
        door = DoorSpec(**entry.door.model_dump())
    dx, dy = (float(rng.uniform(-j, j)) if j else 0.0 for j in entry.jitter)
    position = (entry.position[0] + dx, entry.position[1] + dy)
    return CabinetSpec(entry.name, position, drawers, entry.color, tuple(entry.opened), door)


def _check_plan_on_cabinets(family: TaskFamily, cabinets: list[CabinetSpec]) -> None:
    """Drawer steps name a drawer the cabinet has; door steps a cabinet with a door."""
    by_name = {c.name: c for c in cabinets}
    for i, step in enumerate(family.plan):
        cab = by_name.get(step.object)
        if cab is None or not step.primitive.endswith(("_drawer", "_door")):
            continue
        if step.primitive.endswith("_door") and cab.door is None:
            raise TaskSpecError(f"{step.primitive} needs a cabinet with a door; {cab.name!r} has drawers",
                                file=family.spec_path, field=f"plan[{i}].primitive")  # fmt: skip
        if step.primitive.endswith("_drawer") and not step.drawer < len(cab.drawers):
            raise TaskSpecError(
                f"cabinet {cab.name!r} has {len(cab.drawers)} drawer(s); there is no drawer {step.drawer}",
                file=family.spec_path,
                field=f"plan[{i}].drawer",
            )


def _cabinet_description(family: TaskFamily, cab: CabinetSpec) -> str:
    """ "cabinet door", or the drawer the plan works: "bottom drawer", "top drawer", "drawer"."""
    if cab.door is not None:
        return "cabinet door"
    step = next((s for s in family.plan if s.object == cab.name), None)
    k = step.drawer if step is not None else 0
    order = sorted(range(len(cab.drawers)), key=lambda i: cab.drawers[i].height)
    n = len(cab.drawers)
    words = ["bottom", "middle", "top"] if n == 3 else ["bottom", "top"] if n == 2 else [""]
    return f"{words[order.index(k)]} drawer".strip()


def _container_footprint(c: ContainerEntry) -> Footprint:
    return (c.size[0] / 2, c.size[1] / 2, 0.0) if c.kind == "bin" else (0.0, 0.0, c.size[0])


def _object_footprint(o: ObjectEntry) -> Footprint:
    """A disc that holds the object whatever its yaw."""
    return (0.0, 0.0, float(np.hypot(o.size[0], o.size[1]) / 2) if o.shape == "box" else float(o.size[0]))


def footprint_gap(a: tuple[float, float], fa: Footprint, b: tuple[float, float], fb: Footprint) -> float:
    """Free distance between two axis-aligned rounded rectangles on the table [m] (negative: overlap)."""
    dx = max(abs(a[0] - b[0]) - fa[0] - fb[0], 0.0)
    dy = max(abs(a[1] - b[1]) - fa[1] - fb[1], 0.0)
    inside = min(max(abs(a[0] - b[0]) - fa[0] - fb[0], abs(a[1] - b[1]) - fa[1] - fb[1]), 0.0)
    return float(np.hypot(dx, dy)) + inside - fa[2] - fb[2]


def _sample_spots(
    family: TaskFamily,
    rng: np.random.Generator,
    footprints: list[Footprint],
    fixed: list[tuple[tuple[float, float], Footprint]],
) -> list[tuple[float, float]]:
    """Spots for entities with these footprints, uniform in the placement box, apart and clear of each other.

    Every pair keeps ``min_separation`` between centres and ``clearance`` between footprints.
    """
    p = family.placement
    n = len(footprints)
    per_restart = max(1, MAX_PLACEMENT_TRIES // PLACEMENT_RESTARTS)
    for _ in range(PLACEMENT_RESTARTS):
        placed: list[tuple[tuple[float, float], Footprint]] = []
        tries = 0
        while len(placed) < n and tries < per_restart:
            tries += 1
            cand = (float(rng.uniform(*p.x)), float(rng.uniform(*p.y)))
            mine = footprints[len(placed)]
            if all(
                np.hypot(cand[0] - s[0], cand[1] - s[1]) >= p.min_separation
                and footprint_gap(cand, mine, s, f) >= p.clearance
                for s, f in [*placed, *fixed]
            ):
                placed.append((cand, mine))
        if len(placed) == n:
            return [s for s, _ in placed]
    raise TaskSpecError(
        f"cannot place {n} entities {p.min_separation} m apart (footprints {p.clearance} m clear) in x {p.x}, "
        f"y {p.y} after {MAX_PLACEMENT_TRIES} tries",
        file=family.spec_path,
        field="placement",
    )
