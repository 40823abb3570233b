"""A gripper URDF fitted in place of the arm's own jaws (``clapmpc robot import --gripper FILE``).

The arm's own tool (the links of its gripper joints, or jaws fixed to the wrist) is cut from the
model (the spec's ``[urdf] remove``), and the new gripper is mounted where the jaws were and
pointing where they pointed: at the middle of the jaws' joints on their parent link, its TCP's z
along the line from that link's origin to them (snapped to one of the link's axes) and its TCP's
y along the line between the jaws (their closing axis). A tool frame such as the Kinova's sits at
the old fingertips and is turned its own way; mounting there would leave the new gripper
floating beyond the hand and pointing sideways. Without jaws to replace, the gripper goes on
the flange frame as it stands.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from clapmpc.geometry.se3 import Array, matrix_to_rpy
from clapmpc.robot.tool_point import fixed_jaw_links, snap_to_axis, unit_or_none
from clapmpc.robot.urdf import UrdfDoc, parse_urdf, remove_links

Mount = tuple[str, tuple[float, float, float], tuple[float, float, float]]  # parent link, xyz, rpy


def own_tool(doc: UrdfDoc, wrist: str, gripper_joints: list[str]) -> list[str]:
    """The topmost links of the arm's own gripper or fixed jaws (what a fitted gripper replaces)."""
    own = [doc.joints[j].child for j in gripper_joints if j in doc.joints] + fixed_jaw_links(doc, wrist)
    inside = {link for link in own for j in doc.path_to_root(link)[1:] if j.child in own}
    return [link for link in dict.fromkeys(own) if link not in inside]


def without(doc: UrdfDoc, links: list[str]) -> UrdfDoc:
    """``doc`` with ``links`` and everything below them cut."""
    root = ET.fromstring(doc.to_string())
    remove_links(root, links)
    return parse_urdf(ET.tostring(root, encoding="unicode"), doc.source)


def fixed_pose(doc: UrdfDoc, parent: str, link: str) -> Array | None:
    """``link``'s pose in ``parent``'s frame through fixed joints only; None if it does not hang from it so."""
    T = np.eye(4)
    for joint in doc.path_to_root(link):
        if link == parent:
            break
        if joint.type != "fixed":
            return None
        T, link = joint.origin @ T, joint.parent
    return T if link == parent else None


def jaw_mount(doc: UrdfDoc, removed: list[str], part: UrdfDoc, part_tcp: str) -> Mount | None:
    """Where ``part`` (whose TCP frame is ``part_tcp``) goes in place of the ``removed`` jaws (see the module
    docstring); None when the jaws do not hang from one link."""
    joints = [doc.parent_joint(link) for link in removed]
    if any(j is None for j in joints) or len({j.parent for j in joints if j is not None}) != 1:
        return None
    origins = np.array([j.origin[:3, 3] for j in joints if j is not None])
    parent = joints[0].parent  # type: ignore[union-attr]
    centre = origins.mean(axis=0)
    z = unit_or_none(centre)
    T_root_tcp = fixed_pose(part, part.root_link, part_tcp)
    if z is None or T_root_tcp is None:
        return None
    z = snap_to_axis(z)
    across = origins[-1] - origins[0] if len(origins) >= 2 else np.cross(z, [1.0, 0.0, 0.0])
    y = unit_or_none(across - (across @ z) * z)
    y = (
        snap_to_axis(y, exclude=z)
        if y is not None
        else unit_or_none(np.cross(z, [0.0, 1.0, 0.0]) + np.cross(z, [1.0, 0.0, 0.0]))
    )
    assert y is not None
    R_tcp = np.column_stack([np.cross(y, z), y, z])  # the new TCP's axes in the parent frame
    R_mount = R_tcp @ T_root_tcp[:3, :3].T
    xyz = tuple(round(float(v), 6) for v in centre)
    rpy = tuple(round(float(v), 6) for v in matrix_to_rpy(R_mount))
    return parent, xyz, rpy  # type: ignore[return-value]
