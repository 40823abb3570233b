"""A task instance: one family, one variation, one seed → a scene, an instruction, a plan."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import ValidationError

from clapmpc.errors import TaskSpecError, UnknownNameError
from clapmpc.robot.model import RobotModel
from clapmpc.sim.scene import (
    ButtonSpec,
    CabinetSpec,
    ContainerSpec,
    DrawerSpec,
    ObjectSpec,
    Scene,
    SceneBuilder,
    color,
)
from clapmpc.sim.task_spec import ButtonEntry, CabinetEntry, ContainerEntry, ObjectEntry, Step, TaskFamily

NOUNS = {"box": "block", "cylinder": "cylinder", "sphere": "ball"}
MAX_PLACEMENT_TRIES = 2000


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
    # containers first: they are the largest, and the rejection sampler places them best early
    n_free = len(containers) + len(objects) + len(buttons)
    cabinet_spots = [c.position for c in cabinets]
    spots = iter(_sample_spots(family, rng, n_free, cabinet_spots))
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
    for cab in cabinets:
        drawers = tuple(
            DrawerSpec(d.height, handle_length=d.handle_length, handle_offset=d.handle_offset, travel=d.travel)
            for d in cab.drawers
        )
        builder.add_cabinet(CabinetSpec(cab.name, cab.position, drawers, cab.color, tuple(cab.opened)))
        step = next((s for s in family.plan if s.object == cab.name), None)
        k = step.drawer if step is not None else 0
        order = sorted(range(len(drawers)), key=lambda i: drawers[i].height)
        words = ["bottom", "middle", "top"] if len(drawers) == 3 else ["bottom", "top"] if len(drawers) == 2 else [""]
        descriptions[cab.name] = f"{words[order.index(k)]} drawer".strip()
    scene = builder.build()
    instruction = render(family.instructions[int(rng.integers(len(family.instructions)))], descriptions)
    texts = tuple(render(s.text, descriptions) for s in family.plan)
    return TaskInstance(family, variation, seed, scene, instruction, descriptions, family.plan, texts)


def _sample_spots(
    family: TaskFamily, rng: np.random.Generator, n: int, fixed: list[tuple[float, float]]
) -> list[tuple[float, float]]:
    p = family.placement
    spots: list[tuple[float, float]] = []
    for _ in range(MAX_PLACEMENT_TRIES):
        if len(spots) == n:
            return spots
        cand = (float(rng.uniform(*p.x)), float(rng.uniform(*p.y)))
        if all(np.hypot(cand[0] - s[0], cand[1] - s[1]) >= p.min_separation for s in [*spots, *fixed]):
            spots.append(cand)
    if len(spots) == n:
        return spots
    raise TaskSpecError(
        f"cannot place {n} entities {p.min_separation} m apart in x {p.x}, y {p.y} after {MAX_PLACEMENT_TRIES} tries",
        file=family.spec_path,
        field="placement",
    )
