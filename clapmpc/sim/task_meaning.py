"""What a task family means, checked when it is read, so that a file ``task list`` accepts also runs.

Beyond the types and ranges of :mod:`clapmpc.sim.task_spec`, a family must make sense:

* every variation's overrides validate like the entities themselves;
* every reference (plan steps, templates, the success predicate) names an entity of the right
  kind: a grasp takes an object, a press a button, a drawer step a drawer the cabinet has in that
  variation, ``inside`` a bin or a cabinet's drawer; a lift, place or second grasp follows from
  what the gripper holds;
* the plan leaves every term of the success predicate behind (a place puts what it holds where
  the predicate wants it, a press presses, the last drawer step opens or closes as wanted);
* every template renders unambiguously: an entity it names reads differently from every other
  entity of the scene ("the red block on the red block" is refused);
* cabinets (drawers out, door swung, jitter included) stand on the table, and they and the
  placement box keep 0.25 m from the origin, where the robot stands;
* the success predicate does not already hold at reset. Placement keeps every free entity's
  footprint apart from the others' (and from cabinets with their open drawers), objects are at
  least 2 cm tall and a lift asks for at least 1 cm, so ``lifted``, ``on``, ``inside`` and
  ``pressed`` are false at reset by construction; a joint predicate is judged from the spec's
  ``opened`` fractions. That makes the check exact without building a scene;
  :class:`clapmpc.sim.env.TaskEnv` still checks the built scene at reset, and ``clapmpc task
  check`` builds every variation.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, ValidationError

from clapmpc.errors import TaskSpecError
from clapmpc.sim.table import TABLE_X, TABLE_Y
from clapmpc.specfile import field_path

if TYPE_CHECKING:
    from clapmpc.sim.cabinets import CabinetSpec
    from clapmpc.sim.task_spec import ButtonEntry, CabinetEntry, ContainerEntry, ObjectEntry, Step, TaskFamily

NOUNS = {"box": "block", "cylinder": "cylinder", "sphere": "ball"}
BIN_WALL = 0.008  # [m] a bin's wall thickness: what an object must fit inside
DRAWER_INSIDE = (0.20, 0.24)  # [m] a drawer's free floor, x by y
ROBOT_KEEPOUT = 0.25  # [m] around the origin, where every robot's base stands
REF = re.compile(r"\{(\w+)\}")
OBJECT_STEPS = ("grasp", "lift", "place_on")


@dataclass(frozen=True)
class Entities:
    """A variation's entities, overrides applied, by name."""

    objects: dict[str, ObjectEntry]
    containers: dict[str, ContainerEntry]
    buttons: dict[str, ButtonEntry]
    cabinets: dict[str, CabinetEntry]

    def kind(self, name: str) -> str:
        """``object``, ``container``, ``button`` or ``cabinet``."""
        for kind, group in (("object", self.objects), ("container", self.containers), ("button", self.buttons)):
            if name in group:
                return kind
        return "cabinet"


def _fail(family: TaskFamily, field: str, message: str) -> TaskSpecError:
    return TaskSpecError(message, file=family.spec_path, field=field)


def _override(family: TaskFamily, i: int, entry: Any, overrides: dict[str, Any]) -> Any:
    field = f"variations[{i}].overrides.{entry.name}"
    if "name" in overrides:
        raise _fail(family, f"{field}.name", "an override cannot rename an entity; give the new one its own entry")
    if not overrides:
        return entry
    try:
        return type(entry).model_validate({**entry.model_dump(), **overrides})
    except ValidationError as exc:
        err = exc.errors()[0]
        where = field_path(tuple(err["loc"]))
        raise _fail(family, f"{field}.{where}" if where else field, err["msg"].removeprefix("Value error, ")) from None


def entities_of(family: TaskFamily, variation: int) -> Entities:
    """The family's entities with ``variation``'s overrides applied, each validated like the file itself.

    Raises:
        TaskSpecError: naming ``variations[i].overrides.<entity>.<field>``.
    """
    ov = family.variations[variation].overrides

    def group(entries: tuple[BaseModel, ...]) -> dict[str, Any]:
        return {e.name: _override(family, variation, e, ov.get(e.name, {})) for e in entries}  # type: ignore[attr-defined]

    return Entities(group(family.objects), group(family.containers), group(family.buttons), group(family.cabinets))


def describe(entities: Entities, plan: tuple[Step, ...]) -> dict[str, str]:
    """What each entity reads as in an instruction ("red block", "bin", "top drawer"), containers first."""
    out: dict[str, str] = {}
    for c in entities.containers.values():
        out[c.name] = c.kind if c.kind == "bin" else f"{c.color} plate"
    for o in entities.objects.values():
        out[o.name] = f"{o.color} {NOUNS[o.shape]}"
    for b in entities.buttons.values():
        out[b.name] = f"{b.color} button"
    for cab in entities.cabinets.values():
        out[cab.name] = cabinet_description(cab, plan)
    return out


def cabinet_description(cab: CabinetEntry, plan: tuple[Step, ...]) -> str:
    """ "cabinet door", or the drawer the plan works: "bottom drawer", "top drawer", "drawer"."""
    if cab.door is not None:
        return "cabinet door"
    step = next((s for s in plan if s.object == cab.name), None)
    k = step.drawer if step is not None and step.drawer < len(cab.drawers) else 0
    order = sorted(range(len(cab.drawers)), key=lambda i: cab.drawers[i].height)
    n = len(cab.drawers)
    words = ["bottom", "middle", "top"] if n == 3 else ["bottom", "top"] if n == 2 else [""]
    return f"{words[order.index(k)]} drawer".strip()


def cabinet_spec(entry: CabinetEntry, position: tuple[float, float]) -> CabinetSpec:
    """The cabinet an entry describes, standing at ``position`` [m]."""
    from clapmpc.sim.cabinets import CabinetSpec, DoorSpec, DrawerSpec

    drawers = tuple(
        DrawerSpec(d.height, handle_length=d.handle_length, handle_offset=d.handle_offset, travel=d.travel)
        for d in entry.drawers
    )
    door = DoorSpec(**entry.door.model_dump()) if entry.door is not None else None
    return CabinetSpec(entry.name, position, drawers, entry.color, tuple(entry.opened), door)


def _distance_to_base(x0: float, x1: float, y0: float, y1: float) -> float:
    """How far the rectangle [x0, x1] × [y0, y1] keeps from the origin, where the robot stands [m]."""
    return math.hypot(max(x0, 0.0, -x1), max(y0, 0.0, -y1))


def _check_layout(family: TaskFamily, entities: Entities, i: int) -> None:
    """Cabinets (drawers out, door swung, jitter included) stand on the table and clear of the robot's base."""
    for k, cab in enumerate(entities.cabinets.values()):
        cx, cy, hx, hy = cabinet_spec(cab, cab.position).footprint()
        jx, jy = cab.jitter
        x0, x1, y0, y1 = cx - hx - jx, cx + hx + jx, cy - hy - jy, cy + hy + jy
        where = f" in variations[{i}]" if family.variations[i].overrides.get(cab.name) else ""
        if not (TABLE_X[0] <= x0 and x1 <= TABLE_X[1] and TABLE_Y[0] <= y0 and y1 <= TABLE_Y[1]):
            raise _fail(family, f"cabinets[{k}].position", f"cabinet {cab.name!r}{where} takes x [{x0:.3g}, {x1:.3g}] "
                        f"m, y [{y0:.3g}, {y1:.3g}] m, beyond the table's x {TABLE_X} m, y {TABLE_Y} m")  # fmt: skip
        if _distance_to_base(x0, x1, y0, y1) < ROBOT_KEEPOUT:
            raise _fail(family, f"cabinets[{k}].position", f"cabinet {cab.name!r}{where} comes within "
                        f"{ROBOT_KEEPOUT} m of the robot's base at the origin")  # fmt: skip


def worked_drawer(cabinet: str, plan: tuple[Step, ...]) -> int:
    """The drawer of ``cabinet`` the plan works (its first drawer step), else 0."""
    step = next((s for s in plan if s.object == cabinet and "drawer" in s.primitive), None)
    return step.drawer if step is not None else 0


def check_family(family: TaskFamily) -> None:
    """Every check of the module docstring; the first problem is raised.

    Raises:
        TaskSpecError: naming the file, the field and what was expected.
    """
    from clapmpc.sim.task_spec import parse_predicate

    names = _check_names(family)
    _check_templates(family, names)
    try:
        terms = parse_predicate(family.success, names)
    except ValueError as exc:
        raise _fail(family, "success", str(exc)) from None
    base = Entities({e.name: e for e in family.objects}, {e.name: e for e in family.containers},
                    {e.name: e for e in family.buttons}, {e.name: e for e in family.cabinets})  # fmt: skip
    _check_plan_kinds(family, base)
    _check_term_kinds(family, base, terms)
    _check_plan_achieves(family, terms)
    p = family.placement
    if _distance_to_base(p.x[0], p.x[1], p.y[0], p.y[1]) < ROBOT_KEEPOUT:
        raise _fail(family, "placement", f"the placement box comes within {ROBOT_KEEPOUT} m of the robot's base "
                                         "at the origin")  # fmt: skip
    for i, var in enumerate(family.variations):
        for name in var.overrides:
            if name not in names:
                raise _fail(family, f"variations[{i}].overrides.{name}", f"overrides unknown entity {name!r}; "
                                                                         f"known: {names}")  # fmt: skip
        entities = entities_of(family, i)
        _check_plan_in(family, entities, i)
        _check_layout(family, entities, i)
        _check_terms_in(family, entities, terms, i)
        _check_unambiguous(family, entities, i)
        _check_not_done_at_reset(family, entities, terms, i)


def _check_names(family: TaskFamily) -> list[str]:
    names: list[str] = []
    for group in ("objects", "containers", "buttons", "cabinets"):
        for k, entry in enumerate(getattr(family, group)):
            if entry.name in names:
                raise _fail(family, f"{group}[{k}].name", f"entity name {entry.name!r} used twice")
            names.append(entry.name)
    return names


def _templates(family: TaskFamily) -> list[tuple[str, str]]:
    """(field, template) of every instruction and step text."""
    return [(f"instructions[{k}]", t) for k, t in enumerate(family.instructions)] + [
        (f"plan[{k}].text", s.text) for k, s in enumerate(family.plan)
    ]


def _check_templates(family: TaskFamily, names: list[str]) -> None:
    for field, template in _templates(family):
        for ref in REF.findall(template):
            if ref not in names:
                raise _fail(family, field, f"template {template!r} refers to unknown entity {ref!r}; known: {names}")
        if "{" in REF.sub("", template) or "}" in REF.sub("", template):
            raise _fail(family, field, f"template {template!r} has a brace that is no {{entity}} reference")


def _check_plan_kinds(family: TaskFamily, entities: Entities) -> None:
    """Each step acts on an entity of its kind; lifts and places follow a grasp of what they carry."""
    names = family.entity_names()
    held: str | None = None
    pulled: set[str] = set()
    for i, step in enumerate(family.plan):
        field, name = f"plan[{i}]", step.object
        if name not in names:
            raise _fail(family, f"{field}.object", f"refers to unknown entity {name!r}; known: {names}")
        kind = entities.kind(name)
        wanted = _step_kind(step.primitive)
        if kind not in wanted:
            raise _fail(family, f"{field}.primitive", f"{step.primitive} acts on a {' or '.join(wanted)}; "
                                                      f"{name!r} is a {kind}")  # fmt: skip
        if step.primitive == "grasp" and held is not None:
            raise _fail(family, f"{field}.primitive", f"grasps {name!r} while still holding {held!r}")
        if step.primitive in ("lift", "place_on", "place_in") and held is None:
            raise _fail(family, f"{field}.primitive", f"{step.primitive} needs an object in the gripper: grasp first")
        if step.primitive == "lift" and name != held:
            raise _fail(family, f"{field}.object", f"lifts {name!r} but the gripper holds {held!r}")
        if step.primitive == "place_on" and name == held:
            raise _fail(family, f"{field}.object", f"places {name!r} on itself")
        if step.primitive == "place_in" and kind == "cabinet" and name not in pulled:
            raise _fail(family, f"{field}.object", f"places into {name!r} before a pull_drawer opens it")
        held = name if step.primitive == "grasp" else None if step.primitive.startswith("place_") else held
        pulled |= {name} if step.primitive == "pull_drawer" else set()


def _check_plan_achieves(family: TaskFamily, terms: list[tuple[str, tuple[str, ...]]]) -> None:
    """Each term of the success predicate is what some step of the plan leaves behind."""
    held: str | None = None
    placed: set[tuple[str, str, str]] = set()  # (on | inside, object, target)
    joints: dict[str, str] = {}  # cabinet → open | closed, after its last step
    for step in family.plan:
        name = step.object
        if step.primitive == "grasp":
            held = name
            placed = {p for p in placed if p[1] != name}
        elif step.primitive in ("place_on", "place_in") and held is not None:
            placed.add(("on" if step.primitive == "place_on" else "inside", held, name))
            held = None
        elif step.primitive.endswith(("_drawer", "_door")):
            joints[name] = "closed" if step.primitive.startswith("push") else "open"
    pressed = {s.object for s in family.plan if s.primitive == "press"}
    for fn, args in terms:
        if fn in ("on", "inside"):
            done = (fn, args[0], args[1]) in placed
        elif fn == "lifted":
            done = held == args[0]
        elif fn == "pressed":
            done = args[0] in pressed
        else:
            done = joints.get(args[0]) == fn.split("_")[1]
        if not done:
            raise _fail(family, "success", f"the plan never leaves {fn}({', '.join(args)}) holding: no step "
                                           "(grasp, place, press, pull or push) brings it about")  # fmt: skip


def _step_kind(primitive: str) -> tuple[str, ...]:
    if primitive in OBJECT_STEPS:
        return ("object",)
    if primitive == "place_in":
        return ("container", "cabinet")
    return ("button",) if primitive == "press" else ("cabinet",)


def _check_plan_in(family: TaskFamily, entities: Entities, i: int) -> None:
    """Drawer steps name a drawer the cabinet has in variation ``i``; door steps a cabinet with a door."""
    for k, step in enumerate(family.plan):
        container = entities.containers.get(step.object)
        if step.primitive == "place_in" and container is not None and container.kind != "bin":
            raise _fail(family, f"plan[{k}].object", f"place_in needs a bin or a drawer; {container.name!r} is a "
                                                     f"plate in variations[{i}]")  # fmt: skip
        cab = entities.cabinets.get(step.object)
        if cab is None:
            continue
        where = f" (in variations[{i}])" if family.variations[i].overrides.get(cab.name) else ""
        if step.primitive.endswith("_door") and cab.door is None:
            raise _fail(family, f"plan[{k}].primitive", f"{step.primitive} needs a cabinet with a door; "
                                                        f"{cab.name!r} has drawers{where}")  # fmt: skip
        if (step.primitive.endswith("_drawer") or step.primitive == "place_in") and not cab.drawers:
            raise _fail(family, f"plan[{k}].primitive", f"{step.primitive} needs a cabinet with drawers; "
                                                        f"{cab.name!r} has a door{where}")  # fmt: skip
        if step.primitive.endswith("_drawer") and not step.drawer < len(cab.drawers):
            raise _fail(family, f"plan[{k}].drawer", f"cabinet {cab.name!r} has {len(cab.drawers)} drawer(s)"
                                                     f"{where}; there is no drawer {step.drawer}")  # fmt: skip


def _check_term_kinds(family: TaskFamily, entities: Entities, terms: list[tuple[str, tuple[str, ...]]]) -> None:
    from clapmpc.sim.task_spec import PREDICATES

    wanted = {"object": ("object",), "button": ("button",), "cabinet": ("cabinet",), "drawers": ("cabinet",),
              "receptacle": ("container", "cabinet")}  # fmt: skip
    limits: dict[str, list[tuple[str, float]]] = {}
    for fn, args in terms:
        for arg, kind in zip(args, PREDICATES[fn], strict=True):
            if kind in wanted and entities.kind(arg) not in wanted[kind]:
                what = " or ".join(wanted[kind])
                raise _fail(family, "success", f"{fn} needs a {what} as {arg!r}, which is a {entities.kind(arg)}")
        if fn == "on" and args[0] == args[1]:
            raise _fail(family, "success", f"on({args[0]}, {args[1]}) puts an object on itself")
        if fn.startswith(("joint_", "drawer_")):
            limits.setdefault(args[0], []).append((fn.split("_")[1], float(args[1])))
    for cab, bounds in limits.items():
        low = max((f for side, f in bounds if side == "open"), default=0.0)
        high = min((f for side, f in bounds if side == "closed"), default=1.0)
        if low > high:
            raise _fail(family, "success", f"{cab!r} cannot be open ≥ {low} and closed ≤ {high} at once")


def _check_terms_in(family: TaskFamily, entities: Entities, terms: list[tuple[str, tuple[str, ...]]], i: int) -> None:
    """Drawer predicates name cabinets with drawers; what goes inside a bin or drawer fits in it."""
    for fn, args in terms:
        cab = entities.cabinets.get(args[0] if fn != "inside" else args[1])
        if (fn.startswith("drawer_") or fn == "inside") and cab is not None and not cab.drawers:
            raise _fail(family, "success", f"{fn} needs a cabinet with drawers; {cab.name!r} has a door "
                                           f"in variations[{i}]")  # fmt: skip
        if fn != "inside":
            continue
        obj = entities.objects[args[0]]
        bin_ = entities.containers.get(args[1])
        if bin_ is not None and bin_.kind != "bin":
            raise _fail(family, "success", f"inside needs a bin or a drawer; {bin_.name!r} is a plate "
                                           f"in variations[{i}]")  # fmt: skip
        room = (bin_.size[0] - 2 * BIN_WALL, bin_.size[1] - 2 * BIN_WALL) if bin_ is not None else DRAWER_INSIDE
        if 2 * obj.reach >= min(room):
            raise _fail(family, "success", f"in variations[{i}], {obj.name!r} ({2 * obj.reach:.3g} m across) does "
                                           f"not fit inside {args[1]!r} ({min(room):.3g} m inside)")  # fmt: skip


def _check_unambiguous(family: TaskFamily, entities: Entities, i: int) -> None:
    """Every entity a template names reads differently from every other entity of the scene."""
    descriptions = describe(entities, family.plan)
    for field, template in _templates(family):
        for ref in dict.fromkeys(REF.findall(template)):
            twins = [n for n, d in descriptions.items() if d == descriptions[ref] and n != ref]
            if twins:
                raise _fail(family, field, f"in variations[{i}], {ref!r} and {twins[0]!r} both read "
                                           f"{descriptions[ref]!r}: {template!r} cannot tell them apart")  # fmt: skip


def reset_fraction(cab: CabinetEntry, plan: tuple[Step, ...]) -> float:
    """How far the joint the task is about (the door, or the drawer the plan works) is open at reset."""
    k = 0 if cab.door is not None else worked_drawer(cab.name, plan)
    return cab.opened[k] if k < len(cab.opened) else 0.0


def _check_not_done_at_reset(
    family: TaskFamily, entities: Entities, terms: list[tuple[str, tuple[str, ...]]], i: int
) -> None:
    for fn, args in terms:
        if not fn.startswith(("joint_", "drawer_")):
            return  # false at reset by construction (see the module docstring)
        fraction = reset_fraction(entities.cabinets[args[0]], family.plan)
        if (fraction < float(args[1])) if fn.endswith("_open") else (fraction > float(args[1])):
            return
    raise _fail(family, "success", f"{family.success!r} already holds at reset in variations[{i}] "
                                   "(see the cabinets' 'opened'): nothing would be left to do")  # fmt: skip
