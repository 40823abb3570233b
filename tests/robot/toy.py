"""A small URDF arm written by the tests: 3 revolute joints, two prismatic fingers."""

from __future__ import annotations

from pathlib import Path

LINK = """  <link name="{name}">
    <collision><origin xyz="0 0 {half}"/><geometry><box size="0.04 0.04 {length}"/></geometry></collision>
    <inertial><origin xyz="0 0 {half}"/><mass value="0.5"/>
      <inertia ixx="1e-3" iyy="1e-3" izz="1e-3" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
"""
JOINT = """  <joint name="{name}" type="{type}">
    <parent link="{parent}"/><child link="{child}"/>
    <origin xyz="{xyz}" rpy="0 0 0"/><axis xyz="{axis}"/>
    <limit lower="{lower}" upper="{upper}" velocity="2.0" effort="50"/>{extra}
  </joint>
"""


def toy_urdf(lower: float = -2.0, upper: float = 2.0, extra_links: str = "") -> str:
    parts = ['<?xml version="1.0"?>\n<robot name="toy">\n']
    for name, length in (("base", 0.1), ("link1", 0.3), ("link2", 0.3), ("link3", 0.1)):
        parts.append(LINK.format(name=name, length=length, half=length / 2))
    for name, parent, child, xyz, axis in (
        ("j1", "base", "link1", "0 0 0.1", "0 0 1"),
        ("j2", "link1", "link2", "0 0 0.3", "0 1 0"),
        ("j3", "link2", "link3", "0 0 0.3", "0 1 0"),
    ):
        parts.append(
            JOINT.format(
                name=name,
                type="revolute",
                parent=parent,
                child=child,
                xyz=xyz,
                axis=axis,
                lower=lower,
                upper=upper,
                extra="",
            )
        )
    parts.append(
        '  <link name="tool_tcp"/>\n  <joint name="tcp_joint" type="fixed"><parent link="link3"/>'
        '<child link="tool_tcp"/><origin xyz="0 0 0.15"/></joint>\n'
    )
    for side, sign in (("left", 1), ("right", -1)):
        parts.append(
            LINK.format(name=f"{side}_finger", length=0.04, half=0.02).replace("0.04 0.04 0.04", "0.01 0.01 0.04")
        )
        mimic = '\n    <mimic joint="left_finger_joint"/>' if side == "right" else ""
        parts.append(
            JOINT.format(
                name=f"{side}_finger_joint",
                type="prismatic",
                parent="link3",
                child=f"{side}_finger",
                xyz=f"0 {sign * 0.01} 0.1",
                axis=f"0 {sign} 0",
                lower=0.0,
                upper=0.03,
                extra=mimic,
            )
        )
    parts.append(extra_links)
    parts.append("</robot>\n")
    return "".join(parts)


SPEC = """
name = "toy"
[urdf]
file = "toy.urdf"
[arm]
joints = ["j1", "j2", "j3"]
home = [0.0, 0.3, 0.3]
[tcp]
frame = "tool_tcp"
[gripper]
joints = ["left_finger_joint", "right_finger_joint"]
width_per_joint = 2.0
open_width = 0.06
closed_width = 0.0
[collision]
disabled_pairs = [["base", "link1"], ["link1", "link2"], ["link2", "link3"], ["link3", "left_finger"],
                  ["link3", "right_finger"], ["left_finger", "right_finger"]]
"""


def write_toy(folder: Path, urdf: str | None = None, spec: str = SPEC) -> Path:
    (folder / "toy.urdf").write_text(toy_urdf() if urdf is None else urdf)
    path = folder / "robot.toml"
    path.write_text(spec)
    return path
