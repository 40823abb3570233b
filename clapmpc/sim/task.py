"""A task instance: one family, one variation, one seed → a scene, an instruction, a plan."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clapmpc.errors import TaskSpecError, UnknownNameError, UsageError
from clapmpc.robot.model import RobotModel
from clapmpc.sim.cabinets import CabinetSpec
from clapmpc.sim.entities import ButtonSpec, ContainerSpec, ObjectSpec
from clapmpc.sim.scene import Scene, SceneBuilder
from clapmpc.sim.task_meaning import cabinet_spec, describe, entities_of
from clapmpc.sim.task_spec import ButtonEntry, CabinetEntry, ContainerEntry, ObjectEntry, Step, TaskFamily

Footprint = tuple[float, float, float]  # half extents x, y of a rectangle and the radius rounding it [m]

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


def render(template: str, descriptions: dict[str, str]) -> str:
    out = template
    for name, text in descriptions.items():
        out = out.replace("{" + name + "}", text)
    return out


def instantiate(family: TaskFamily, robot: RobotModel, variation: int, seed: int) -> TaskInstance:
    """Sample the placements of ``variation`` with ``seed`` and build the scene.

    Raises:
        UnknownNameError: no such variation.
        UsageError: a seed that is not a whole number ≥ 0.
        TaskSpecError: a placement that cannot be sampled (the file itself was checked when read).
    """
    if not 0 <= variation < len(family.variations):
        raise UnknownNameError("variation", str(variation), [str(i) for i in range(len(family.variations))])
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise UsageError(f"a seed is a whole number ≥ 0, got {seed!r}")
    rng = np.random.default_rng([seed, variation])
    entities = entities_of(family, variation)
    objects: list[ObjectEntry] = list(entities.objects.values())
    containers: list[ContainerEntry] = list(entities.containers.values())
    buttons: list[ButtonEntry] = list(entities.buttons.values())
    cabinets: list[CabinetEntry] = list(entities.cabinets.values())
    jitter = np.random.default_rng([seed, variation, 1])  # its own stream: the other draws stay as they were
    cabinet_specs = [_cabinet(c, jitter) for c in cabinets]
    # containers first: they are the largest, and the rejection sampler places them best early
    footprints = [_container_footprint(c) for c in containers]
    footprints += [_object_footprint(o) for o in objects]
    footprints += [(0.0, 0.0, 0.035) for _ in buttons]  # a button's base
    fixed = []
    for cab in cabinet_specs:  # the footprint holds the drawers fully out and the door's swing
        cx, cy, hx, hy = cab.footprint()
        fixed.append(((cx, cy), (hx, hy, 0.0)))
    spots = iter(_sample_spots(family, rng, footprints, fixed))
    builder = SceneBuilder(robot)
    for c in containers:
        builder.add_container(ContainerSpec(c.name, c.kind, next(spots), (c.size[0], c.size[1], c.size[2]), c.color))
    for o in objects:
        yaw = float(rng.uniform(*family.placement.yaw))
        builder.add_object(ObjectSpec(o.name, o.shape, tuple(o.size), o.color, next(spots), yaw, o.mass))
    for btn in buttons:
        builder.add_button(ButtonSpec(btn.name, next(spots), btn.color))
    for spec in cabinet_specs:
        builder.add_cabinet(spec)
    descriptions = describe(entities, family.plan)
    scene = builder.build()
    instruction = render(family.instructions[int(rng.integers(len(family.instructions)))], descriptions)
    texts = tuple(render(s.text, descriptions) for s in family.plan)
    return TaskInstance(family, variation, seed, scene, instruction, descriptions, family.plan, texts)


def _cabinet(entry: CabinetEntry, rng: np.random.Generator) -> CabinetSpec:
    dx, dy = (float(rng.uniform(-j, j)) if j else 0.0 for j in entry.jitter)
    return cabinet_spec(entry, (entry.position[0] + dx, entry.position[1] + dy))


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
