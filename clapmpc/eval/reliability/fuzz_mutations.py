"""The mutations of :mod:`clapmpc.eval.reliability.fuzz`, each labelled by what it does to a spec's meaning.

A mutation takes the parsed spec (a dict) and a random generator and returns a
:class:`Mutation`: the new spec (data, or raw TOML text for what data cannot express), a
description, and a label:

* ``meaningless``: the spec no longer means anything a robot or a task could be (a NaN, a
  negative size, a reference to nothing, an empty instruction, a path out of the spec's folder,
  a success already true at reset); it must be refused when read;
* ``harmless``: the spec means the same (a consistent rename, a duplicated variation); it
  should be accepted;
* ``either``: it depends (a deleted optional key, a changed angle).

The labels come from the keys' physical meaning, written here independently of the validators.
"""

from __future__ import annotations

import copy
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

Path_ = tuple[str | int, ...]
MEANINGLESS, HARMLESS, EITHER = "meaningless", "harmless", "either"

# keys whose value is a physical quantity that must be > 0 (0, −1 and 1e-300 are nonsense)
POSITIVE = {"velocity_limits", "acceleration_limits", "jerk_limits", "linear_velocity", "linear_acceleration",
            "linear_jerk", "angular_velocity", "angular_acceleration", "angular_jerk", "force", "fovy", "open_width",
            "size", "mass", "horizon", "height", "handle_length", "handle_offset", "travel", "width", "handle_inset",
            "max_angle", "handle_height", "fraction"}  # fmt: skip
NONNEGATIVE = {"opened", "jitter", "clearance", "min_separation", "bottom", "damping", "friction", "drawer",
               "closed_width"}  # fmt: skip
# string keys that name something else in the spec, the URDF, the palette or a fixed vocabulary
REFERENCES = {"object", "frame", "parent", "joints", "color", "primitive", "kind", "shape", "level", "package",
              "path", "file", "srdf", "success", "hinge", "disabled_pairs"}  # fmt: skip
PATH_KEYS = {"file", "path", "srdf"}
ENTITY_GROUPS = ("objects", "containers", "buttons", "cabinets")
EMPTY_LIST_OK = {"disabled_pairs", "opened", "attach", "instructions_never"}
# keys a spec cannot do without (``*`` stands for any index or name)
REQUIRED = [
    ("name",), ("urdf",), ("urdf", "package"), ("urdf", "path"), ("urdf", "file"), ("arm",), ("arm", "joints"),
    ("arm", "home"), ("tcp",), ("tcp", "frame"), ("gripper",), ("gripper", "joints"), ("gripper", "open_width"),
    ("gripper", "closed_width"), ("attach",), ("attach", "*", "file"), ("attach", "*", "parent"),
    ("wrist_camera", "parent"), ("family",), ("instructions",), ("plan",), ("success",), ("variations",),
    ("plan", "*", "primitive"), ("plan", "*", "object"), ("plan", "*", "text"), ("variations", "*", "level"),
    *((g,) for g in ENTITY_GROUPS), *((g, "*", "name") for g in ENTITY_GROUPS), ("cabinets", "*", "drawers"),
    ("cabinets", "*", "door"), ("cabinets", "*", "drawers", "*", "height"),
    ("variations", "*", "overrides", "*", "drawers", "*", "height"),
]  # fmt: skip
HARMLESS_DELETES = {("description",), ("horizon",), ("arm", "velocity_limits"), ("arm", "acceleration_limits"),
                    ("arm", "jerk_limits"), ("wrist_camera",), ("base",)}  # fmt: skip
STEP_KINDS = {"grasp": "object", "lift": "object", "place_on": "object", "place_in": "receptacle", "press": "button",
              "pull_drawer": "cabinet", "push_drawer": "cabinet", "pull_door": "cabinet"}  # fmt: skip


@dataclass
class Mutation:
    """One mutated spec: ``data`` (written as TOML) or ``text`` (written as it is), what was done, its label."""

    kind: str
    what: str
    label: str
    data: dict[str, Any] | None = None
    text: str | None = None
    link_outside: bool = False  # the trial folder gets ``link.urdf``, a symbolic link to a URDF elsewhere


# -- TOML out ---------------------------------------------------------------------------------
def toml_text(data: dict[str, Any]) -> str:
    """``data`` as TOML: one ``key = value`` line per top-level key, tables inline."""
    return "".join(f"{_key(k)} = {_value(v)}\n" for k, v in data.items())


def _key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else json.dumps(key)


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, list):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    return "{ " + ", ".join(f"{_key(k)} = {_value(v)}" for k, v in value.items()) + " }"


# -- where things are -------------------------------------------------------------------------
def walk(value: Any, path: Path_ = ()) -> list[tuple[Path_, Any]]:
    """Every (path, value) in ``value``, containers before their contents."""
    out = [(path, value)]
    children = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for k, child in children:
        out += walk(child, (*path, k))
    return out


def get(data: Any, path: Path_) -> Any:
    for part in path:
        data = data[part]
    return data


def last_key(path: Path_) -> str:
    return next((p for p in reversed(path) if isinstance(p, str)), "")


def _matches(path: Path_, pattern: tuple[str, ...]) -> bool:
    return len(path) == len(pattern) and all(q == "*" or p == q for p, q in zip(path, pattern, strict=True))


def required(path: Path_) -> bool:
    return any(_matches(path, pattern) for pattern in REQUIRED)


def pick(rng: np.random.Generator, items: list[Any]) -> Any:
    return items[int(rng.integers(len(items)))] if items else None


def _leaves(data: dict[str, Any], kind: type | tuple[type, ...]) -> list[tuple[Path_, Any]]:
    return [(p, v) for p, v in walk(data) if p and isinstance(v, kind) and not isinstance(v, bool)]


# -- generic mutations ------------------------------------------------------------------------
def delete_key(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    keys = [p for p, _ in walk(data) if p and isinstance(p[-1], str)]
    path = pick(rng, keys)
    if path is None:
        return None
    out = copy.deepcopy(data)
    del get(out, path[:-1])[path[-1]]
    harmless = path in HARMLESS_DELETES
    return Mutation("delete_key", f"delete {path}", MEANINGLESS if required(path) else HARMLESS if harmless else EITHER,
                    out)  # fmt: skip


NUMBER_SWAPS: list[Any] = [0, -1, 1e300, -1e300, math.nan, math.inf, 1e-300, 1e6, "text", True]


def change_number(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    found = pick(rng, _leaves(data, (int, float)))
    if found is None:
        return None
    path, old = found
    new = NUMBER_SWAPS[int(rng.integers(len(NUMBER_SWAPS)))]
    key = last_key(path)
    if isinstance(new, str | bool) or (isinstance(new, float) and not math.isfinite(new)) or abs(new) == 1e300:
        label = MEANINGLESS  # no number of a spec may be a text, a boolean, non-finite or astronomic
    elif new == 1e6:
        label = EITHER if key == "jerk_limits" else MEANINGLESS
    elif key in POSITIVE or (new == -1 and key in NONNEGATIVE):
        label = MEANINGLESS if key != "width_per_joint" else EITHER
    else:
        label = EITHER
    if key == "width_per_joint" and new in (0, 1e-300):
        label = MEANINGLESS
    out = copy.deepcopy(data)
    get(out, path[:-1])[path[-1]] = new
    return Mutation("change_number", f"{path}: {old!r} -> {new!r}", label, out)


def change_string(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    found = pick(rng, _leaves(data, str))
    if found is None:
        return None
    path, old = found
    new = pick(rng, ["", "   ", 42, True, "ghost_name"])
    key = last_key(path)
    entity_name = len(path) == 3 and path[0] in ENTITY_GROUPS and path[2] == "name"
    if new == "ghost_name":
        label = MEANINGLESS if key in REFERENCES or entity_name else EITHER if key in ("instructions", "text") else (
            HARMLESS)  # fmt: skip
    else:
        label = HARMLESS if key == "description" and isinstance(new, str) else MEANINGLESS
    out = copy.deepcopy(data)
    get(out, path[:-1])[path[-1]] = new
    return Mutation("change_string", f"{path}: {old!r} -> {new!r}", label, out)


def _category(value: Any) -> str:
    return "number" if isinstance(value, int | float) and not isinstance(value, bool) else type(value).__name__


def swap_values(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    tables = [(p, v) for p, v in walk(data) if isinstance(v, dict) and len(v) >= 2]
    found = pick(rng, tables)
    if found is None:
        return None
    path, table = found
    a, b = (list(table)[int(i)] for i in rng.choice(len(table), size=2, replace=False))
    out = copy.deepcopy(data)
    t = get(out, path)
    t[a], t[b] = t[b], t[a]
    differ = _category(table[a]) != _category(table[b])
    widths = {a, b} == {"open_width", "closed_width"}
    return Mutation("swap_values", f"{path}: swap {a!r} and {b!r}", MEANINGLESS if differ or widths else EITHER, out)


def swap_items(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    lists = [(p, v) for p, v in walk(data) if isinstance(v, list) and len(v) >= 2 and len(set(map(repr, v))) > 1]
    found = pick(rng, lists)
    if found is None:
        return None
    path, items = found
    i, j = (int(k) for k in rng.choice(len(items), size=2, replace=False))
    if items[i] == items[j]:
        return None
    out = copy.deepcopy(data)
    seq = get(out, path)
    seq[i], seq[j] = seq[j], seq[i]
    label = MEANINGLESS if path == ("arm", "joints") else HARMLESS if path == ("instructions",) else EITHER
    return Mutation("swap_items", f"{path}: swap items {i} and {j}", label, out)


def empty_container(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    found = pick(rng, [(p, v) for p, v in walk(data) if p and isinstance(v, list | dict) and v])
    if found is None:
        return None
    path, value = found
    out = copy.deepcopy(data)
    get(out, path[:-1])[path[-1]] = [] if isinstance(value, list) else {}
    if isinstance(value, list):
        label = EITHER if last_key(path) in EMPTY_LIST_OK else MEANINGLESS
    else:
        label = MEANINGLESS if any(required((*path, k)) for k in value) else EITHER
    return Mutation("empty", f"{path}: emptied", label, out)


def duplicate_entry(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    found = pick(rng, [(p, v) for p, v in walk(data) if p and isinstance(v, list) and v])
    if found is None:
        return None
    path, items = found
    k = int(rng.integers(len(items)))
    out = copy.deepcopy(data)
    get(out, path).append(copy.deepcopy(items[k]))
    key = path[-1] if isinstance(path[-1], str) else ""  # a list inside a list (a pair) has no name of its own
    if key in (*ENTITY_GROUPS, "attach", "drawers", "joints"):
        label = MEANINGLESS  # two entities, attachments, drawers or joints of one name or place
    elif key in ("variations", "instructions", "disabled_pairs"):
        label = HARMLESS
    else:
        label = EITHER
    return Mutation("duplicate_entry", f"{path}: item {k} twice", label, out)


def add_unknown_key(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    path = pick(rng, [p for p, v in walk(data) if isinstance(v, dict)])
    out = copy.deepcopy(data)
    get(out, path)["colour_typo"] = "red"
    return Mutation("unknown_key", f"{path}: add 'colour_typo'", MEANINGLESS, out)


def nest_deeply(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    depth = int(pick(rng, [20, 200, 3000, 60000]))
    path = pick(rng, [p for p, _ in walk(data) if p and isinstance(p[-1], str) and len(p) == 1])
    nested = "[" * depth + "1" + "]" * depth if rng.random() < 0.5 else "{ a = " * depth + "1" + " }" * depth
    lines = [line if not line.startswith(f"{_key(str(path[0]))} = ") else f"{_key(str(path[0]))} = {nested}"
             for line in toml_text(data).splitlines()]  # fmt: skip
    return Mutation("nest_deeply", f"{path} nested {depth} deep", MEANINGLESS, text="\n".join(lines) + "\n")


def duplicate_table(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    key = str(pick(rng, list(data)))
    text = toml_text(data) + f"{_key(key)} = {_value(data[key])}\n"
    return Mutation("duplicate_table", f"{key!r} defined twice", MEANINGLESS, text=text)


def add_comment(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    return Mutation("add_comment", "a comment and blank lines", HARMLESS, text="# a comment\n\n" + toml_text(data))


GENERIC: list[Callable[[dict[str, Any], np.random.Generator], Mutation | None]] = [
    delete_key, change_number, change_number, change_string, swap_values, swap_items, empty_container,
    duplicate_entry, add_unknown_key, nest_deeply, duplicate_table, add_comment,
]  # fmt: skip
