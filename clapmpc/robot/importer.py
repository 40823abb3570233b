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
import pinocchio as pin

from clapmpc.errors import RobotSpecError
from clapmpc.robot.import_files import copy_urdf, package_reference, remove_copies, toml_value
from clapmpc.robot.pinocchio_model import build_pinocchio, colliding_link_pairs, link_of, set_collision_pairs
from clapmpc.robot.spec import SPEC_FILENAME, load_spec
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
DEFAULT_SAMPLES = 1000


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
    gripper: dict[str, Any] | None = None
    disabled_pairs: list[tuple[str, str]] = field(default_factory=list)
    srdf_path: Path | None = None
    notes: list[str] = field(default_factory=list)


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


class CollisionSampler:
    """Self-collision statistics of a URDF over random configurations."""

    def __init__(self, doc: UrdfDoc):
        self.doc = doc
        self.model, self.geom = build_pinocchio(doc.to_string(), doc.source, np.eye(4))
        self.data = self.model.createData()
        self.links = [link_of(self.model, o) for o in self.geom.geometryObjects]
        set_collision_pairs(self.model, self.geom, ())  # every pair of shapes on different joints
        self.gdata = pin.GeometryData(self.geom)

    def adjacent_pairs(self) -> set[frozenset[str]]:
        """Links on parent/child joints (skipping joints that carry no geometry)."""
        with_geom = {o.parentJoint for o in self.geom.geometryObjects}
        links_of_joint: dict[int, set[str]] = {}
        for o, link in zip(self.geom.geometryObjects, self.links, strict=True):
            links_of_joint.setdefault(o.parentJoint, set()).add(link)
        out: set[frozenset[str]] = set()
        for jid in with_geom:
            parent = self.model.parents[jid] if jid > 0 else -1
            while parent > 0 and parent not in with_geom:
                parent = self.model.parents[parent]
            if parent < 0 or parent not in with_geom:
                continue
            for a in links_of_joint[jid]:
                for b in links_of_joint[parent]:
                    if a != b:
                        out.add(frozenset((a, b)))
        return out

    def colliding(self, q: np.ndarray) -> set[frozenset[str]]:
        return {frozenset(p) for p in colliding_link_pairs(self.model, self.data, self.geom, self.gdata, q)}

    def all_pairs(self) -> set[frozenset[str]]:
        return {frozenset((self.links[p.first], self.links[p.second])) for p in self.geom.collisionPairs}

    def random_q(self, rng: np.random.Generator) -> np.ndarray:
        lo, hi = self.model.lowerPositionLimit.copy(), self.model.upperPositionLimit.copy()
        lo = np.where(np.isfinite(lo), lo, -math.pi)
        hi = np.where(np.isfinite(hi), hi, math.pi)
        return rng.uniform(lo, hi)

    def q_from(self, values: dict[str, float]) -> np.ndarray:
        q = pin.neutral(self.model)
        for name, value in values.items():
            if self.model.existJointName(name):
                q[self.model.joints[self.model.getJointId(name)].idx_q] = value
        return q


def disabled_pairs_by_sampling(
    sampler: CollisionSampler, home_q: np.ndarray, samples: int = DEFAULT_SAMPLES, seed: int = 0
) -> list[tuple[str, str]]:
    """Adjacent pairs, pairs never or always in contact over ``samples`` configurations, and
    pairs in contact at home (MoveIt's 'Default')."""
    rng = np.random.default_rng(seed)
    pairs = sampler.all_pairs()
    counts = dict.fromkeys(pairs, 0)
    for _ in range(samples):
        for pair in sampler.colliding(sampler.random_q(rng)):
            counts[pair] += 1
    disabled = sampler.adjacent_pairs() & pairs
    disabled |= {p for p, n in counts.items() if n == 0 or n == samples}
    disabled |= sampler.colliding(home_q)
    return sorted(tuple(sorted(p)) for p in disabled)  # type: ignore[misc]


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


def plan_import(
    urdf_path: Path,
    name: str,
    tcp: str | None = None,
    gripper: str = "auto",
    samples: int = DEFAULT_SAMPLES,
) -> ImportPlan:
    """Analyse a URDF (and an optional gripper URDF) into an :class:`ImportPlan`."""
    urdf_path = Path(urdf_path).resolve()
    doc = read_urdf(urdf_path)
    notes: list[str] = []
    arm, gripper_joints = find_arm_chain(doc)
    wrist = doc.joints[arm[-1]].child
    attach: list[dict[str, Any]] = []
    work = doc
    if gripper not in ("auto", "none"):
        gpath = Path(gripper).resolve()
        part = read_urdf(gpath)
        parent = propose_tcp(doc, wrist)  # the flange
        attach.append({"file": str(gpath), "parent": parent})
        work = _merged(doc, part, parent)
        gripper_joints = [j.name for j in _subtree_joints(work, part.root_link) if j.type in ACTUATED_TYPES]
        gripper_joints.sort(key=lambda n: work.joints[n].mimic is not None)
        tcp = propose_tcp(work, part.root_link) if tcp is None else tcp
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
    home_values = dict(zip(arm, home, strict=True))
    gspec = _gripper_spec(work, gripper_joints)
    if gspec is not None:  # sample self-collisions with the gripper open
        drive = gspec["open_width"] / gspec["width_per_joint"]
        for j in gripper_joints:
            mimic = work.joints[j].mimic
            home_values[j] = mimic[1] * drive + mimic[2] if mimic else drive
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
        gripper=gspec,
        disabled_pairs=sorted(pairs),
        srdf_path=srdf,
        notes=notes,  # type: ignore[arg-type]
    )


def _merged(doc: UrdfDoc, part: UrdfDoc, parent: str) -> UrdfDoc:
    root = ET.fromstring(doc.to_string())
    attach_urdf(root, part, parent)
    return parse_urdf(ET.tostring(root, encoding="unicode"), doc.source)


def _bounded(doc: UrdfDoc) -> UrdfDoc:
    """Meshes made absolute and continuous joints bounded, as :func:`compose_urdf` does."""
    root = ET.fromstring(doc.to_string())
    absolutize_meshes(root, Path(doc.source).parent, doc.source)
    bound_continuous_joints(root)
    return parse_urdf(ET.tostring(root, encoding="unicode"), doc.source)


def write_spec(plan: ImportPlan, out_dir: Path) -> Path:
    """Write ``out_dir/<name>/robot.toml`` and return its path; nothing is left behind on error.

    A URDF outside an installed package, and every attached URDF, is copied into the new folder
    with its meshes: a spec names only paths inside its folder or a package.
    """
    if not re.fullmatch(r"[A-Za-z0-9_\-]+", plan.name):
        raise RobotSpecError("a robot name may hold only letters, digits, '_' and '-'", field="--name")
    folder = Path(out_dir) / plan.name
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RobotSpecError(f"cannot create {folder}: {exc.strerror}", field="--out") from None
    copied: list[Path] = []
    try:
        lines = _spec_lines(plan, folder, copied)
        path = folder / SPEC_FILENAME
        tmp = path.with_suffix(".toml.tmp")
        tmp.write_text("\n".join(lines))
        copied.append(tmp)
        load_spec(tmp)  # what we write must parse
    except RobotSpecError:
        remove_copies(copied)
        raise
    tmp.replace(path)
    return path


def _spec_lines(plan: ImportPlan, folder: Path, copied: list[Path]) -> list[str]:
    lines = [f"# Imported by `clapmpc robot import` from {plan.urdf_path.name}.", f"name = {toml_value(plan.name)}", ""]
    lines.append("[urdf]")
    ref = package_reference(plan.urdf_path)
    if ref is not None:
        lines += [f"package = {toml_value(ref[0])}", f"path = {toml_value(ref[1])}"]
        srdf_ref = package_reference(plan.srdf_path) if plan.srdf_path else None
        if srdf_ref is not None and srdf_ref[0] == ref[0]:
            lines.append(f"srdf = {toml_value(srdf_ref[1])}")
    else:
        lines.append(f"file = {toml_value(copy_urdf(plan.urdf_path, folder, copied))}")
    for att in plan.attach:
        rel = copy_urdf(Path(att["file"]).resolve(), folder, copied)
        lines += ["", "[[attach]]", f"file = {toml_value(rel)}", f"parent = {toml_value(att['parent'])}"]
    lines += [
        "",
        "[arm]",
        f"joints = {toml_value(plan.arm_joints)}",
        f"home = {toml_value(plan.home)}",
        f"velocity_limits = {toml_value(plan.velocity_limits)}",
        "",
        "[tcp]",
        f"frame = {toml_value(plan.tcp_frame)}",
    ]
    if plan.gripper is not None:
        lines += ["", "[gripper]"] + [f"{k} = {toml_value(v)}" for k, v in plan.gripper.items()]
    lines += ["", "[collision]", "disabled_pairs = ["]
    lines += [f"  {toml_value(list(p))}," for p in plan.disabled_pairs]
    return [*lines, "]", ""]


__all__ = ["ImportPlan", "find_arm_chain", "plan_import", "propose_tcp", "write_spec"]
