"""``clapmpc robot import``: a working robot spec from a URDF it has never seen.

The analysis follows what an engineer would do by hand:

* the arm is the longest serial chain of actuated joints from the root, minus trailing gripper
  joints (a branch into two or more fingers, or names with gripper/finger/jaw/claw);
* the TCP is the first link fixed to the wrist whose name says tcp/tool/ee/hand, else the
  chain's last link;
* gripper joints are the actuated and mimic joints after the wrist;
* disabled collision pairs are found as MoveIt's setup assistant does: adjacent links, and
  pairs that are never or always in contact over many random configurations (and pairs in
  contact at home); an SRDF beside the URDF adds its own.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clapmpc.errors import RobotSpecError
from clapmpc.robot.collision_sampling import DEFAULT_SAMPLES, CollisionSampler, disabled_pairs_by_sampling
from clapmpc.robot.gripper_swap import jaw_mount, own_tool, without
from clapmpc.robot.tool_point import ToolGeometry, finger_groups, fixed_jaw_links, propose_tool_point
from clapmpc.robot.urdf import (
    ACTUATED_TYPES,
    UrdfDoc,
    absolutize_meshes,
    attach_urdf,
    bound_continuous_joints,
    parse_urdf,
    read_srdf,
    read_urdf,
)

GRIPPER_WORDS = ("gripper", "finger", "jaw", "claw")
TCP_WORDS = ("tcp", "tool", "eef", "ee", "end_effector", "grasp", "hand")
DEFAULT_VELOCITY = 1.0  # [rad/s] where the URDF gives none


@dataclass
class ImportPlan:
    """What the analysis found; :func:`write_spec` turns it into ``robot.toml``."""

    name: str
    urdf_path: Path
    arm_joints: list[str]
    tcp_frame: str
    gripper_joints: list[str]
    home: list[float]
    velocity_limits: list[float]
    attach: list[dict[str, Any]] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)  # the arm's own tool links an attached gripper replaces
    gripper: dict[str, Any] | None = None
    disabled_pairs: list[tuple[str, str]] = field(default_factory=list)
    srdf_path: Path | None = None
    notes: list[str] = field(default_factory=list)
    tcp_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tcp_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tool: str = "gripper"  # "gripper", "fixed_jaw" or "flange"


def _is_actuated(doc: UrdfDoc, name: str) -> bool:
    j = doc.joints[name]
    return j.type in ACTUATED_TYPES and j.mimic is None


def _words(name: str) -> list[str]:
    return [w for w in re.split(r"[^a-z0-9]+", name.lower()) if w]


def _looks_like_gripper(doc: UrdfDoc, name: str) -> bool:
    return any(w in name.lower() for w in GRIPPER_WORDS)


def find_arm_chain(doc: UrdfDoc) -> tuple[list[str], list[str]]:
    """(arm joints from the base outwards, gripper joints after the wrist)."""
    leaves = [link for link in doc.links if not doc.child_joints(link)]
    best: list[str] = []
    for leaf in leaves:
        chain = [j.name for j in reversed(doc.path_to_root(leaf)) if _is_actuated(doc, j.name)]
        if len(chain) > len(best):
            best = chain
    if not best:
        raise RobotSpecError("no actuated joint: this URDF has no arm", file=doc.source)
    arm = list(best)
    while len(arm) > 1:
        last = doc.joints[arm[-1]]
        siblings = [j for j in doc.child_joints(last.parent) if j.type in ACTUATED_TYPES]
        if _looks_like_gripper(doc, last.name) or len(siblings) >= 2:
            arm.pop()
        else:
            break
    wrist = doc.joints[arm[-1]].child
    gripper = [j.name for j in _subtree_joints(doc, wrist) if j.type in ACTUATED_TYPES]
    gripper.sort(key=lambda n: (doc.joints[n].mimic is not None, list(doc.joints).index(n)))
    return arm, gripper


def _subtree_joints(doc: UrdfDoc, link: str) -> list[Any]:
    out, stack = [], [link]
    while stack:
        for j in doc.child_joints(stack.pop()):
            out.append(j)
            stack.append(j.child)
    return out


def propose_tcp(doc: UrdfDoc, wrist: str) -> str:
    """The link fixed to the wrist whose name best says 'tool centre point'."""
    fixed, stack = [wrist], [wrist]
    while stack:
        for j in doc.child_joints(stack.pop()):
            if j.type == "fixed":
                fixed.append(j.child)
                stack.append(j.child)
    for word in TCP_WORDS:
        for link in fixed:
            words = _words(link)
            if word in words or (len(word) > 2 and word in link.lower()):
                return link
    return wrist


def find_srdf(urdf_path: Path) -> Path | None:
    """An SRDF beside the URDF (same folder or ``../srdf``) with the same stem."""
    for candidate in (urdf_path.with_suffix(".srdf"), urdf_path.parent.parent / "srdf" / f"{urdf_path.stem}.srdf"):
        if candidate.is_file():
            return candidate
    return None


def _choose_home(
    doc: UrdfDoc, arm: list[str], srdf_state: dict[str, float], sampler: CollisionSampler, ignore: set[frozenset[str]]
) -> list[float]:
    """SRDF group state, else zero, else mid-range: the first free of avoidable contacts."""
    lo = np.array([doc.joints[j].lower if doc.joints[j].lower is not None else -math.pi for j in arm])
    hi = np.array([doc.joints[j].upper if doc.joints[j].upper is not None else math.pi for j in arm])
    candidates = []
    if all(j in srdf_state for j in arm):
        candidates.append(np.clip([srdf_state[j] for j in arm], lo, hi))
    candidates += [np.clip(np.zeros(len(arm)), lo, hi), (lo + hi) / 2]
    for cand in candidates:
        q = sampler.q_from(dict(zip(arm, cand, strict=True)))
        if not (sampler.colliding(q) - ignore):
            return [round(float(v), 6) for v in cand]
    return [round(float(v), 6) for v in candidates[0]]


def _gripper_spec(doc: UrdfDoc, joints: list[str]) -> dict[str, Any] | None:
    if not joints:
        return None
    driver = doc.joints[joints[0]]
    lo, hi = float(driver.lower or 0.0), float(driver.upper or 0.0)
    if driver.type == "prismatic":
        per_joint = float(sum(1 for j in joints if doc.joints[j].type == "prismatic"))
    else:
        per_joint = 1.0  # a revolute jaw: 'width' is the jaw angle [rad]
    closed_q, open_q = (lo, hi) if abs(lo) <= abs(hi) else (hi, lo)
    return {
        "joints": joints,
        "width_per_joint": per_joint,
        "open_width": round(per_joint * open_q, 6),
        "closed_width": round(per_joint * closed_q, 6),
        "force": 40.0,
    }


def _gripper_at(doc: UrdfDoc, gspec: dict[str, Any] | None, values: dict[str, float], width: str) -> dict[str, float]:
    """``values`` with the gripper's joints at its ``open_width`` or ``closed_width``."""
    if gspec is None:
        return values
    drive = gspec[width] / gspec["width_per_joint"]
    out = dict(values)
    for j in gspec["joints"]:
        mimic = doc.joints[j].mimic
        out[j] = mimic[1] * drive + mimic[2] if mimic else drive
    return out


def plan_import(
    urdf_path: Path,
    name: str,
    tcp: str | None = None,
    gripper: str = "auto",
    samples: int = DEFAULT_SAMPLES,
    tcp_offset: tuple[float, ...] | None = None,
) -> ImportPlan:
    """Analyse a URDF (and an optional gripper URDF) into an :class:`ImportPlan`.

    ``tcp_offset`` (x y z [roll pitch yaw], in the TCP frame) places the TCP by hand; without it
    and without ``tcp``, the TCP is proposed between the fingertips (:mod:`clapmpc.robot.tool_point`).
    """
    urdf_path = Path(urdf_path).resolve()
    doc = read_urdf(urdf_path)
    notes: list[str] = []
    arm, gripper_joints = find_arm_chain(doc)
    wrist = doc.joints[arm[-1]].child
    attach: list[dict[str, Any]] = []
    work, removed = doc, list[str]()  # the arm's own jaws, when a fitted gripper replaces them
    if gripper not in ("auto", "none"):
        work, removed, gripper_joints, part_tcp = _with_gripper(doc, wrist, gripper_joints, Path(gripper), attach,
                                                                notes)  # fmt: skip
        tcp = part_tcp if tcp is None else tcp
    elif gripper == "none":
        gripper_joints = []
    tcp_frame = tcp if tcp is not None else propose_tcp(doc, wrist)
    if tcp_frame not in work.links:
        raise RobotSpecError(
            f"unknown frame {tcp_frame!r}; available: {', '.join(work.links)}", file=urdf_path, field="--tcp"
        )
    gripper_joints = [j for j in gripper_joints if work.joints[j].type in ("revolute", "prismatic")]
    # followers without a <mimic> tag move with the driver: keep only joints we can couple
    srdf = find_srdf(urdf_path)
    srdf_pairs, srdf_state = read_srdf(srdf) if srdf else ([], {})
    if srdf:
        notes.append(f"read {srdf}")
    sampler = CollisionSampler(_bounded(work))
    adjacent = sampler.adjacent_pairs()
    home = _choose_home(work, arm, srdf_state, sampler, adjacent | {frozenset(p) for p in srdf_pairs})
    gspec = _gripper_spec(work, gripper_joints)
    home_values = _gripper_at(work, gspec, dict(zip(arm, home, strict=True)), "open_width")  # sampled open
    swinging = gspec is not None and work.joints[gripper_joints[0]].type == "revolute"
    tool_values = _gripper_at(work, gspec, home_values, "closed_width") if swinging else home_values  # tips meet
    propose = tcp is None and tcp_offset is None  # a named frame (the attached gripper's own TCP) is kept
    tool = _tool_point(work, wrist, gripper_joints, tcp_frame, sampler.q_from(tool_values), sampler, notes, propose)
    if tcp_offset is not None:
        xyz, rpy = _offset(tcp_offset)
        tool = ("gripper" if gripper_joints else tool[0], xyz, rpy)
    pairs = set(disabled_pairs_by_sampling(sampler, sampler.q_from(home_values), samples))
    pairs |= {tuple(sorted(p)) for p in srdf_pairs if p[0] in work.links and p[1] in work.links}  # type: ignore[misc]
    vel = [work.joints[j].velocity or DEFAULT_VELOCITY for j in arm]
    if any(work.joints[j].velocity is None for j in arm):
        notes.append(f"no URDF velocity limit on some joints: {DEFAULT_VELOCITY} rad/s used")
    return ImportPlan(
        name=name,
        urdf_path=urdf_path,
        arm_joints=arm,
        tcp_frame=tcp_frame,
        gripper_joints=gripper_joints,
        home=home,
        velocity_limits=[float(v) for v in vel],
        attach=attach,
        removed=removed,
        gripper=gspec,
        disabled_pairs=sorted(pairs),
        srdf_path=srdf,
        notes=notes,
        tool=tool[0],
        tcp_xyz=tool[1],
        tcp_rpy=tool[2],
    )


def _offset(values: tuple[float, ...]) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    if len(values) not in (3, 6) or not all(math.isfinite(v) for v in values):
        raise RobotSpecError(f"expected 3 or 6 finite numbers (x y z [roll pitch yaw]), got {list(values)}",
                             field="--tcp-offset")  # fmt: skip
    v = [float(x) for x in values] + [0.0] * (6 - len(values))
    return (v[0], v[1], v[2]), (v[3], v[4], v[5])


def _tool_point(
    doc: UrdfDoc, wrist: str, gripper_joints: list[str], flange: str, q: np.ndarray, sampler: CollisionSampler,
    notes: list[str], propose: bool,
) -> tuple[str, tuple[float, float, float], tuple[float, float, float]]:  # fmt: skip
    """(tool kind, TCP xyz, rpy on ``flange``): between the fingertips, at fixed jaws' tips, or the flange itself.

    Without ``propose`` the TCP stays on ``flange`` itself (a frame the user or the gripper named).
    """
    jaws = [] if gripper_joints else fixed_jaw_links(doc, wrist)
    kind = "gripper" if gripper_joints else "fixed_jaw" if jaws else "flange"
    groups = finger_groups(doc, gripper_joints) if gripper_joints else [jaws]
    if len(groups) == 1 and gripper_joints:  # one moving jaw: it closes on a fixed one
        groups.insert(0, [link for link in fixed_jaw_links(doc, wrist) if link not in groups[0]])
    if kind == "fixed_jaw":
        tips = "; the TCP is at the jaw tips" if propose else ""
        notes.append(f"a fixed-jaw tool ({', '.join(jaws)}): no gripper{tips}")
    if kind == "flange" or not propose:
        return kind, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    geometry = ToolGeometry(sampler.model, sampler.geom, q, flange)
    driver = gripper_joints[0] if gripper_joints and doc.joints[gripper_joints[0]].type == "prismatic" else None
    point = propose_tool_point(geometry, doc, wrist, groups, driver, fixed=kind == "fixed_jaw")
    if point is None or point.near(geometry.frame_pose(flange), tol=0.005 if kind == "fixed_jaw" else 0.015):
        return kind, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    notes.append(f"TCP proposed between the {'jaw' if kind == 'fixed_jaw' else 'finger'}tips: "
                 f"xyz {list(point.xyz)} rpy {list(point.rpy)} on {flange}")  # fmt: skip
    return kind, point.xyz, point.rpy


def _with_gripper(
    doc: UrdfDoc, wrist: str, own_joints: list[str], gripper: Path, attach: list[dict[str, Any]], notes: list[str]
) -> tuple[UrdfDoc, list[str], list[str], str]:
    """``doc`` with ``gripper`` fitted: on the flange, or where the arm's own jaws were, which are cut
    (:mod:`clapmpc.robot.gripper_swap`).

    Returns (the merged URDF, the links removed, the gripper's joints, its TCP frame); appends to ``attach``.
    """
    gpath = gripper.resolve()
    part = read_urdf(gpath)
    work, removed = doc, own_tool(doc, wrist, own_joints)
    if removed:
        notes.append(f"the arm's own jaws ({', '.join(removed)}) are removed: {gpath.name} replaces them")
        work = without(doc, removed)
    parent, xyz, rpy = propose_tcp(work, wrist), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)  # the flange
    mount = jaw_mount(doc, removed, part, propose_tcp(part, part.root_link)) if removed else None
    if mount is not None:
        parent, xyz, rpy = mount
        notes.append(
            f"{gpath.name} is mounted where the removed jaws were: xyz {list(xyz)} rpy {list(rpy)} on {parent}"
        )
    attach.append({"file": str(gpath), "parent": parent, "xyz": xyz, "rpy": rpy})
    work = _merged(work, part, parent, xyz, rpy)
    joints = [j.name for j in _subtree_joints(work, part.root_link) if j.type in ACTUATED_TYPES]
    joints.sort(key=lambda n: work.joints[n].mimic is not None)
    return work, removed, joints, propose_tcp(work, part.root_link)


def _merged(
    doc: UrdfDoc,
    part: UrdfDoc,
    parent: str,
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0),
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> UrdfDoc:
    root = ET.fromstring(doc.to_string())
    attach_urdf(root, part, parent, xyz, rpy)
    return parse_urdf(ET.tostring(root, encoding="unicode"), doc.source)


def _bounded(doc: UrdfDoc) -> UrdfDoc:
    """Meshes made absolute and continuous joints bounded, as :func:`compose_urdf` does."""
    root = ET.fromstring(doc.to_string())
    absolutize_meshes(root, Path(doc.source).parent, doc.source)
    bound_continuous_joints(root)
    return parse_urdf(ET.tostring(root, encoding="unicode"), doc.source)


__all__ = ["ImportPlan", "find_arm_chain", "plan_import", "propose_tcp"]
