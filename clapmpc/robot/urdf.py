"""URDF reading and composition, shared by the Pinocchio and MuJoCo builders.

One spec gives one composed URDF string: attachments merged in, ``package://`` and relative
mesh paths made absolute, continuous arm joints turned into revolute joints with ±2π limits
(so that both simulators see one position coordinate per joint). Both model builders load
that same string, so they cannot disagree about the robot's structure.
"""

from __future__ import annotations

import copy
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clapmpc.errors import RobotSpecError
from clapmpc.geometry.se3 import Array, make_transform
from clapmpc.robot.mesh_convert import MUJOCO_MESH_FORMATS
from clapmpc.robot.packages import package_file, package_paths, resolve_package_path, share_dirs
from clapmpc.robot.spec import RobotSpec
from clapmpc.specfile import is_inside

__all__ = ["package_file", "package_paths", "resolve_package_path", "share_dirs"]  # re-exported

ACTUATED_TYPES = ("revolute", "prismatic", "continuous")


@dataclass(frozen=True)
class UrdfJoint:
    """One ``<joint>`` element [m, rad]."""

    name: str
    type: str
    parent: str
    child: str
    origin: Array
    axis: tuple[float, float, float]
    lower: float | None
    upper: float | None
    velocity: float | None
    effort: float | None
    mimic: tuple[str, float, float] | None  # (joint, multiplier, offset)

    @property
    def actuated(self) -> bool:
        return self.type in ACTUATED_TYPES and self.mimic is None


@dataclass(frozen=True)
class UrdfDoc:
    """A parsed URDF: the XML tree plus its kinematic tree as plain data."""

    root: ET.Element
    source: str
    links: tuple[str, ...]
    joints: dict[str, UrdfJoint]

    @property
    def root_link(self) -> str:
        children = {j.child for j in self.joints.values()}
        roots = [link for link in self.links if link not in children]
        return roots[0]

    def parent_joint(self, link: str) -> UrdfJoint | None:
        for joint in self.joints.values():
            if joint.child == link:
                return joint
        return None

    def child_joints(self, link: str) -> list[UrdfJoint]:
        return [j for j in self.joints.values() if j.parent == link]

    def subtree(self, link: str) -> list[str]:
        """``link`` and every link below it."""
        out, stack = [], [link]
        while stack:
            out.append(stack.pop())
            stack += [j.child for j in self.child_joints(out[-1])]
        return out

    def path_to_root(self, link: str) -> list[UrdfJoint]:
        """Joints from ``link`` up to the root, nearest first."""
        out = []
        joint = self.parent_joint(link)
        while joint is not None:
            out.append(joint)
            joint = self.parent_joint(joint.parent)
        return out

    def to_string(self) -> str:
        return ET.tostring(self.root, encoding="unicode")


def resolve_uri(uri: str, base_dir: Path, source: str | Path, roots: list[Path] | None = None) -> Path:
    """A mesh URI from a URDF (``package://pkg/rel``, ``file://abs``, or relative) as a path.

    With ``roots``, a path that is not a ``package://`` resource must lie inside one of them.
    """
    if uri.startswith("package://"):
        package, _, rel = uri.removeprefix("package://").partition("/")
        return resolve_package_path(package, rel, source, f"mesh {uri!r}")
    path = Path(uri.removeprefix("file://"))
    path = path if path.is_absolute() else base_dir / path
    if roots is not None and not is_inside(path, roots):
        raise RobotSpecError(
            f"mesh {uri!r} lies outside {', '.join(str(r) for r in roots)}; keep meshes beside the spec, "
            "in its package, or name them package://",
            file=source,
        )
    return path


def _floats(text: str | None, n: int, default: float, what: str, source: str) -> tuple[float, ...]:
    if text is None:
        return (default,) * n
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError:
        values = ()
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise RobotSpecError(f"expected {n} finite numbers, got {text!r}", file=source, field=what)
    return values


def _opt_float(elem: ET.Element | None, key: str, what: str, source: str) -> float | None:
    if elem is None or elem.get(key) is None:
        return None
    return _floats(elem.get(key), 1, 0.0, what, source)[0]


def _parse_joint(elem: ET.Element, source: str) -> UrdfJoint:
    name = elem.get("name")
    jtype = elem.get("type")
    if not name or not jtype:
        raise RobotSpecError("a <joint> lacks its 'name' or 'type'", file=source)
    where = f"joint {name!r}"
    parent, child = elem.find("parent"), elem.find("child")
    if parent is None or child is None or not parent.get("link") or not child.get("link"):
        raise RobotSpecError("needs <parent link=...> and <child link=...>", file=source, field=where)
    origin = elem.find("origin")
    xyz = _floats(origin.get("xyz") if origin is not None else None, 3, 0.0, f"{where} origin xyz", source)
    rpy = _floats(origin.get("rpy") if origin is not None else None, 3, 0.0, f"{where} origin rpy", source)
    axis_elem = elem.find("axis")
    axis = _floats(axis_elem.get("xyz") if axis_elem is not None else None, 3, 0.0, f"{where} axis", source)
    if axis_elem is None:
        axis = (1.0, 0.0, 0.0)
    limit = elem.find("limit")
    mimic_elem = elem.find("mimic")
    mimic = None
    if mimic_elem is not None:
        mimic = (
            mimic_elem.get("joint", ""),
            _opt_float(mimic_elem, "multiplier", f"{where} mimic", source) or 1.0,
            _opt_float(mimic_elem, "offset", f"{where} mimic", source) or 0.0,
        )
    joint = UrdfJoint(
        name=name,
        type=jtype,
        parent=parent.get("link", ""),
        child=child.get("link", ""),
        origin=make_transform(xyz, rpy),
        axis=(axis[0], axis[1], axis[2]),
        lower=_opt_float(limit, "lower", f"{where} limit", source),
        upper=_opt_float(limit, "upper", f"{where} limit", source),
        velocity=_opt_float(limit, "velocity", f"{where} limit", source),
        effort=_opt_float(limit, "effort", f"{where} limit", source),
        mimic=mimic,
    )
    if jtype in ACTUATED_TYPES and np.linalg.norm(joint.axis) < 1e-9:
        raise RobotSpecError(f"axis {joint.axis} has zero length", file=source, field=where)
    if jtype in ("revolute", "prismatic"):
        if joint.lower is None or joint.upper is None:
            raise RobotSpecError("a revolute or prismatic joint needs <limit lower upper>", file=source, field=where)
        if joint.effort is None or joint.velocity is None:
            raise RobotSpecError("<limit> needs 'effort' and 'velocity' (URDF requires both)", file=source, field=where)
        if joint.lower > joint.upper:
            raise RobotSpecError(
                f"inconsistent limits: lower {joint.lower} > upper {joint.upper}", file=source, field=where
            )
    return joint


def parse_urdf(text: str, source: str | Path) -> UrdfDoc:
    """Parse URDF text.

    Raises:
        RobotSpecError: malformed XML, a missing name or link, a cycle, or bad limits.
    """
    source = str(source)
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise RobotSpecError(f"malformed XML: {exc}", file=source) from None
    except RecursionError:
        raise RobotSpecError("malformed XML: elements nested too deeply", file=source) from None
    if root.tag != "robot":
        raise RobotSpecError(f"the root element is <{root.tag}>, expected <robot>", file=source)
    links = tuple(link.get("name", "") for link in root.findall("link"))
    if "" in links:
        raise RobotSpecError("a <link> has no name", file=source)
    twice = sorted({n for n in links if links.count(n) > 1})
    if twice:
        raise RobotSpecError(f"link names used twice: {twice}", file=source)
    joint_names = [j.get("name") for j in root.findall("joint")]
    twice = sorted({str(n) for n in joint_names if joint_names.count(n) > 1})
    if twice:
        raise RobotSpecError(f"joint names used twice: {twice}", file=source)
    joints: dict[str, UrdfJoint] = {}
    for elem in root.findall("joint"):  # direct children only: <transmission> also has <joint>
        joint = _parse_joint(elem, source)
        for link in (joint.parent, joint.child):
            if link not in links:
                raise RobotSpecError(f"refers to unknown link {link!r}", file=source, field=f"joint {joint.name!r}")
        joints[joint.name] = joint
    children = [j.child for j in joints.values()]
    if len(children) != len(set(children)):
        raise RobotSpecError("a link has two parent joints: not a tree", file=source)
    doc = UrdfDoc(root=root, source=source, links=links, joints=joints)
    if len([link for link in links if link not in set(children)]) != 1:
        raise RobotSpecError("expected exactly one root link (the kinematic graph is not a tree)", file=source)
    for joint in joints.values():
        if joint.mimic is not None and joint.mimic[0] not in joints:
            raise RobotSpecError(f"mimics unknown joint {joint.mimic[0]!r}", file=source, field=f"joint {joint.name!r}")
    return doc


def read_urdf(path: Path, source: str | Path | None = None) -> UrdfDoc:
    """Read and parse a URDF file."""
    if not path.is_file():
        raise RobotSpecError("URDF file not found", file=path)
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise RobotSpecError("not a UTF-8 text file", file=path) from None
    except OSError as exc:
        raise RobotSpecError(f"cannot read the URDF: {exc.strerror or exc}", file=path) from None
    return parse_urdf(text, source or path)


def absolutize_meshes(root: ET.Element, base_dir: Path, source: str, roots: list[Path] | None = None) -> None:
    """Every ``<mesh filename>`` made an absolute path (inside ``roots``, if given); a missing file is an error."""
    for mesh in root.iter("mesh"):
        uri = mesh.get("filename")
        if not uri:
            raise RobotSpecError("a <mesh> has no filename", file=source)
        path = resolve_uri(uri, base_dir, source, roots)
        if not path.is_file():
            raise RobotSpecError(f"mesh file not found: {path}", file=source, field=f"mesh {uri!r}")
        mesh.set("filename", str(path.resolve()))


def bound_continuous_joints(root: ET.Element, names: set[str] | None = None) -> None:
    """Turn continuous joints (all, or those in ``names``) into revolute joints within ±2π."""
    for elem in root.findall("joint"):
        if elem.get("type") == "continuous" and (names is None or elem.get("name") in names):
            elem.set("type", "revolute")
            limit = elem.find("limit")
            if limit is None:
                limit = ET.SubElement(elem, "limit", effort="100", velocity="3.14")
            limit.set("lower", str(-2 * math.pi))
            limit.set("upper", str(2 * math.pi))


def remove_links(root: ET.Element, names: list[str] | tuple[str, ...]) -> list[str]:
    """Cut ``names`` and every link below them (with their joints) from the URDF tree ``root``.

    Returns the links removed, ``names`` first.
    """
    joints = root.findall("joint")
    below: dict[str, list[str]] = {}
    for j in joints:
        parent, child = j.find("parent"), j.find("child")
        if parent is not None and child is not None:
            below.setdefault(parent.get("link", ""), []).append(child.get("link", ""))
    cut, stack = [], list(names)
    while stack:
        link = stack.pop(0)
        if link not in cut:
            cut.append(link)
            stack += below.get(link, [])
    gone = set(cut)
    for elem in list(root):
        if elem.tag == "link" and elem.get("name") in gone:
            root.remove(elem)
        elif elem.tag == "joint":
            ends = {e.get("link") for e in (elem.find("parent"), elem.find("child")) if e is not None}
            if ends & gone:
                root.remove(elem)
    return cut


def attach_urdf(
    root: ET.Element,
    part: UrdfDoc,
    parent: str,
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0),
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0),
    roots: list[Path] | None = None,
) -> None:
    """Merge ``part`` into the URDF tree ``root``, its root link fixed to ``parent`` (meshes inside ``roots``).

    Raises:
        RobotSpecError: ``part`` uses link or joint names the robot already has.
    """
    clash = (set(part.links) & {e.get("name") for e in root.findall("link")}) | (
        set(part.joints) & {e.get("name") for e in root.findall("joint")}
    )
    if clash:
        raise RobotSpecError(f"names already in the robot: {sorted(clash)}", file=part.source)
    part_root = copy.deepcopy(part.root)
    absolutize_meshes(part_root, Path(part.source).parent, part.source, roots)
    for elem in part_root:
        if elem.tag in ("link", "joint", "material"):
            root.append(elem)
    fixed = ET.SubElement(root, "joint", name=f"{parent}_to_{part.root_link}", type="fixed")
    ET.SubElement(fixed, "parent", link=parent)
    ET.SubElement(fixed, "child", link=part.root_link)
    ET.SubElement(fixed, "origin", xyz=" ".join(map(str, xyz)), rpy=" ".join(map(str, rpy)))


def read_srdf(path: Path) -> tuple[list[tuple[str, str]], dict[str, float]]:
    """(disabled collision pairs, joint values of the first group state) from an SRDF."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise RobotSpecError(f"malformed XML: {exc}", file=path) from None
    except OSError as exc:
        raise RobotSpecError(f"cannot read the SRDF: {exc.strerror or exc}", file=path) from None
    pairs = [(e.get("link1", ""), e.get("link2", "")) for e in root.findall("disable_collisions")]
    state: dict[str, float] = {}
    group_state = root.find("group_state")
    if group_state is not None:
        for j in group_state.findall("joint"):
            try:
                state[j.get("name", "")] = float(j.get("value", "nan"))
            except ValueError:
                continue
    return [p for p in pairs if all(p)], state


def mujoco_urdf_string(doc: UrdfDoc) -> str:
    """URDF text for MuJoCo's compiler: unreadable visual meshes swapped for collision geometry.

    Also keeps every link as a body (``fusestatic="false"``), so that link names stay stable.
    """
    root = copy.deepcopy(doc.root)
    for link in root.findall("link"):
        collisions = link.findall("collision")
        for visual in link.findall("visual"):
            mesh = visual.find("geometry/mesh")
            if mesh is None or Path(mesh.get("filename", "")).suffix.lower() in MUJOCO_MESH_FORMATS:
                continue
            link.remove(visual)
            for col in collisions:
                replacement = copy.deepcopy(col)
                replacement.tag = "visual"
                replacement.attrib.pop("name", None)
                link.append(replacement)
                collisions = []  # one copy of the collision geometry is enough per link
    for old in root.findall("mujoco"):
        root.remove(old)
    ext = ET.SubElement(root, "mujoco")
    ET.SubElement(ext, "compiler", strippath="false", fusestatic="false", discardvisual="false", balanceinertia="true")
    return ET.tostring(root, encoding="unicode")


def gripper_coupling(spec: RobotSpec, doc: UrdfDoc) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(multiplier, offset) of each gripper joint on the driver: ``q_i = m_i · q_0 + o_i``.

    From the spec's ``gripper.multipliers`` if given, else from the URDF's ``<mimic>`` tags,
    else 1 and 0. The driver (first joint) is (1, 0).
    """
    if spec.gripper is None:
        return (), ()
    mults, offsets = [1.0], [0.0]
    for name in spec.gripper.joints[1:]:
        mimic = doc.joints[name].mimic
        mults.append(mimic[1] if mimic is not None else 1.0)
        offsets.append(mimic[2] if mimic is not None else 0.0)
    if spec.gripper.multipliers is not None:
        mults = list(spec.gripper.multipliers)
    return tuple(mults), tuple(offsets)
