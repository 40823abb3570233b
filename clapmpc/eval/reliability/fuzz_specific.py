"""The robot- and task-specific mutations of :mod:`clapmpc.eval.reliability.fuzz` (labels as in
:mod:`clapmpc.eval.reliability.fuzz_mutations`): swapped gripper widths, a joint left out of the
arm, a TCP 100 m from its link, paths out of the spec's folder; ambiguous instructions, a success
already true at reset, predicates and primitives that do not fit their entities, consistent renames.
"""

from __future__ import annotations

import copy
import re
from collections.abc import Callable
from typing import Any

import numpy as np

from clapmpc.eval.reliability.fuzz_mutations import (
    EITHER,
    ENTITY_GROUPS,
    HARMLESS,
    MEANINGLESS,
    STEP_KINDS,
    Mutation,
    get,
    pick,
)


# -- robot mutations --------------------------------------------------------------------------
def swap_gripper_widths(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    if "gripper" not in data:
        return None
    out = copy.deepcopy(data)
    g = out["gripper"]
    g["open_width"], g["closed_width"] = g["closed_width"], g["open_width"]
    return Mutation("swap_gripper_widths", "open and closed widths swapped", MEANINGLESS, out)


def leave_joint_unactuated(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    out = copy.deepcopy(data)
    for key in ("joints", "home", "velocity_limits", "acceleration_limits", "jerk_limits"):
        if key in out["arm"]:
            out["arm"][key] = out["arm"][key][:-1]
    return Mutation("unactuated_joint", "the last arm joint dropped from the arm", MEANINGLESS, out)


def far_away(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    out = copy.deepcopy(data)
    table, xyz = pick(rng, [("tcp", [0.0, 0.0, 100.0]), ("base", [1e6, 0.0, 0.0]), ("wrist_camera", [0.0, 50.0, 0.0])])
    if table not in out:
        return None
    out[table]["xyz"] = xyz
    return Mutation("far_away", f"{table}.xyz = {xyz}", MEANINGLESS, out)


def path_outside(data: dict[str, Any], rng: np.random.Generator, outside: dict[str, str]) -> Mutation | None:
    """A path that leaves the spec's folder: ``..``, absolute (to a real file), or through a symbolic link."""
    out = copy.deepcopy(data)
    choice = pick(rng, ["dotdot", "absolute", "link", "srdf"])
    if choice == "srdf":
        out["urdf"]["srdf"] = pick(rng, ["../../../../../etc/hosts", "/etc/hosts"])
        return Mutation("path_outside", f"urdf.srdf = {out['urdf']['srdf']!r}", MEANINGLESS, out)
    target = ("attach", 0, "file") if data.get("attach") and rng.random() < 0.5 else ("urdf", "file")
    if target == ("urdf", "file"):
        out["urdf"] = {}
    value = {"dotdot": "../../../../../../etc/passwd", "absolute": outside["urdf" if target[0] == "urdf" else "attach"],
             "link": "link.urdf"}[choice]  # fmt: skip
    get(out, target[:-1])[target[-1]] = value
    return Mutation("path_outside", f"{target} = {value!r}", MEANINGLESS, out, link_outside=choice == "link")


def rename_robot(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    return Mutation("rename", "the robot renamed", HARMLESS, {**copy.deepcopy(data), "name": "renamed-robot"})


ROBOT: list[Callable[[dict[str, Any], np.random.Generator], Mutation | None]] = [
    swap_gripper_widths, leave_joint_unactuated, far_away, rename_robot,
]  # fmt: skip


# -- task mutations ---------------------------------------------------------------------------
def _entities(data: dict[str, Any], group: str) -> list[str]:
    return [e["name"] for e in data.get(group, [])]


def make_ambiguous(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    group = "objects" if len(_entities(data, "objects")) >= 2 else "buttons"
    names = _entities(data, group)
    if len(names) < 2:
        return None
    a, b = (names[int(i)] for i in rng.choice(len(names), size=2, replace=False))
    out = copy.deepcopy(data)
    var = out["variations"][int(rng.integers(len(out["variations"])))]
    twin = {"color": "red"} if group == "buttons" else {"color": "red", "shape": "box", "size": [0.04, 0.04, 0.04]}
    var.setdefault("overrides", {}).update({a: dict(twin), b: dict(twin)})
    return Mutation("ambiguous", f"{a} and {b} made identical in a variation", MEANINGLESS, out)


def done_at_reset(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    cabinets = _entities(data, "cabinets")
    if not cabinets:
        return None
    success = pick(rng, [f"joint_open({cabinets[0]}, 0.0)", f"joint_closed({cabinets[0]}, 1.0)"])
    return Mutation("done_at_reset", f"success = {success!r}", MEANINGLESS, {**copy.deepcopy(data), "success": success})


def bad_success(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    objects = _entities(data, "objects")
    first = re.match(r"\s*(\w+)\(([^()]*)\)", data["success"])
    if first is None:
        return None
    fn, args = first.group(1), [a.strip() for a in first.group(2).split(",")]
    ghost = list(args)
    ghost[1 if fn in ("on", "inside") else 0] = "ghost"
    options = [f"{fn}({', '.join(ghost)})", f"{fn}()", f"{fn}({args[0]}) or x", f"{fn}({', '.join(args)}) and",
               "lifted(" + (objects[0] if objects else args[0]) + ", tall)"]  # fmt: skip
    if len(objects) >= 2:
        options += [f"inside({objects[0]}, {objects[1]})", f"on({objects[0]}, {objects[0]})"]
    if fn in ("lifted", "joint_open", "joint_closed"):
        options += [f"{fn}({args[0]}, {v})" for v in ("nan", "-1", "1e300", "true")]
    success = pick(rng, options)
    return Mutation("bad_success", f"success = {success!r}", MEANINGLESS, {**copy.deepcopy(data), "success": success})


def _kind(data: dict[str, Any], name: str) -> str:
    for group, kind in (("objects", "object"), ("containers", "receptacle"), ("buttons", "button")):
        if name in _entities(data, group):
            return kind
    return "cabinet"


def wrong_primitive(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    out = copy.deepcopy(data)
    k = int(rng.integers(len(out["plan"])))
    step = out["plan"][k]
    new = pick(rng, [p for p in STEP_KINDS if p != step["primitive"]])
    kind = _kind(data, step["object"])
    fits = STEP_KINDS[new] == kind or (new == "place_in" and kind == "cabinet")
    step["primitive"] = new
    return Mutation("wrong_primitive", f"plan[{k}]: {new} on {step['object']!r}", EITHER if fits else MEANINGLESS, out)


def bad_template(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    out = copy.deepcopy(data)
    k = int(rng.integers(len(out["instructions"])))
    new = pick(rng, ["", " ", "put the {item", "grab the {nobody}", "the {} block"])
    out["instructions"][k] = new
    return Mutation("bad_template", f"instructions[{k}] = {new!r}", MEANINGLESS, out)


def rename_everywhere(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    group = pick(rng, [g for g in ENTITY_GROUPS if data.get(g)])
    old = pick(rng, _entities(data, group))
    new = f"renamed_{old}"
    out = copy.deepcopy(data)
    for entry in out[group]:
        entry["name"] = new if entry["name"] == old else entry["name"]
    for step in out["plan"]:
        step["object"] = new if step["object"] == old else step["object"]
        step["text"] = step["text"].replace("{" + old + "}", "{" + new + "}")
    out["instructions"] = [t.replace("{" + old + "}", "{" + new + "}") for t in out["instructions"]]
    out["success"] = re.sub(rf"\b{old}\b", new, out["success"])
    for var in out["variations"]:
        var["overrides"] = {new if k == old else k: v for k, v in var.get("overrides", {}).items()}
    return Mutation("rename_everywhere", f"{old!r} renamed {new!r} everywhere", HARMLESS, out)


def duplicate_variation(data: dict[str, Any], rng: np.random.Generator) -> Mutation | None:
    out = copy.deepcopy(data)
    out["variations"].append(copy.deepcopy(pick(rng, out["variations"])))
    return Mutation("duplicate_variation", "a variation twice", HARMLESS, out)


TASK: list[Callable[[dict[str, Any], np.random.Generator], Mutation | None]] = [
    make_ambiguous, done_at_reset, bad_success, wrong_primitive, bad_template, rename_everywhere, duplicate_variation,
]  # fmt: skip
