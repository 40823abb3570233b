"""Cabinets: drawers on slide joints or a door on a hinge, with bar handles; each spec and its builder.

A cabinet owns the names under ``cabinet/<name>``: its shell panels, ``drawer<k>`` bodies and
joints (``panel<i>``, ``handle``, ``handle_post±1`` geoms), or its ``door`` body and joint.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np

from clapmpc.errors import TaskSpecError
from clapmpc.geometry.se3 import matrix_to_quat
from clapmpc.sim.entities import palette_rgba

HANDLE_RADIUS = 0.008  # [m] of the bar handles of drawers and doors


@dataclass(frozen=True)
class DrawerSpec:
    """One drawer of a cabinet: a box on a slide joint along the cabinet's −x, with a bar handle."""

    height: float  # [m] of the drawer's centre above the table
    depth: float = 0.22
    width: float = 0.26
    drawer_height: float = 0.08
    travel: float = 0.18  # [m] full opening
    handle_length: float = 0.10
    handle_offset: float = 0.05  # [m] handle bar in front of the drawer face


@dataclass(frozen=True)
class DoorSpec:
    """A door across a cabinet's front on a vertical hinge, with a vertical bar handle near its free edge.

    ``hinge`` is the side of the hinge seen from the robot (``left``: +y). The joint angle is 0
    when closed and grows as the door swings open towards the robot.
    """

    hinge: Literal["left", "right"] = "left"
    width: float = 0.30  # [m] along y
    height: float = 0.30  # [m]
    bottom: float = 0.04  # [m] of its lower edge above the table
    thickness: float = 0.015  # [m]
    handle_length: float = 0.12  # [m]
    handle_offset: float = 0.05  # [m] bar in front of the door's face
    handle_inset: float = 0.04  # [m] bar from the door's free edge
    handle_height: float | None = None  # [m] of the bar's centre above the table; None: the door's middle
    max_angle: float = 1.75  # [rad] fully open
    mass: float = 0.6  # [kg] of the panel
    damping: float = 0.2  # [N·m·s/rad] of the hinge
    friction: float = 0.05  # [N·m] dry friction of the hinge

    @property
    def handle_z(self) -> float:
        return self.bottom + self.height / 2 if self.handle_height is None else self.handle_height


@dataclass(frozen=True)
class CabinetSpec:
    """A cabinet whose front faces the robot (−x): drawers on slide joints, or one hinged door."""

    name: str
    position: tuple[float, float]  # [m] centre of the cabinet's footprint
    drawers: tuple[DrawerSpec, ...] = ()
    color: str = "brown"
    opened: tuple[float, ...] = ()  # initial opening fraction of each drawer (or of the door)
    door: DoorSpec | None = None
    depth: float = 0.26  # [m] along x, of a cabinet with a door (drawer cabinets fit their drawers)

    @property
    def size(self) -> tuple[float, float, float]:
        """Outer depth (x), width (y) and height of the shell [m]."""
        if self.door is not None:
            return self.depth, self.door.width, self.door.bottom + self.door.height
        depth = max(d.depth for d in self.drawers) + 0.02
        width = max(d.width for d in self.drawers) + 0.04
        top = max(d.height + d.drawer_height / 2 for d in self.drawers) + 0.02
        return depth, width, top

    def footprint(self) -> tuple[float, float, float, float]:
        """Centre x, y and half extents of the table area it takes, open drawers and a swung door included."""
        depth, width, _ = self.size
        if self.door is not None:
            reach = self.door.width + self.door.thickness  # the swept quarter circle in front
        else:
            reach = max(d.travel + d.handle_offset + 0.01 for d in self.drawers)
        front, back = self.position[0] - depth / 2 - reach, self.position[0] + depth / 2
        return (front + back) / 2, self.position[1], (back - front) / 2, width / 2


def build_cabinet(world: mujoco.MjsBody, cab: CabinetSpec) -> dict[str, float]:
    """A fixed shell ``cabinet/<name>`` with its drawers on slide joints, or its door on a hinge.

    Returns:
        The initial position of each joint the spec opens (joint name → m or rad).

    Raises:
        TaskSpecError: a cabinet with both drawers and a door, or neither.
    """
    if (cab.door is None) == (not cab.drawers):
        raise TaskSpecError(f"cabinet {cab.name!r} needs either drawers or a door")
    depth, width, top = cab.size
    rgba = palette_rgba(cab.color)
    initial_qpos: dict[str, float] = {}
    body = world.add_body(name=f"cabinet/{cab.name}", pos=[cab.position[0], cab.position[1], 0.0])
    t = 0.01
    panels = [
        ([0, 0, top - t / 2], [depth / 2, width / 2, t / 2]),  # top
        ([0, width / 2 - t / 2, top / 2], [depth / 2, t / 2, top / 2]),  # sides
        ([0, -width / 2 + t / 2, top / 2], [depth / 2, t / 2, top / 2]),
        ([depth / 2 - t / 2, 0, top / 2], [t / 2, width / 2, top / 2]),  # back
    ]
    if cab.door is not None:  # a plinth under the door, so the cabinet is a closed box
        panels.append(([0, 0, cab.door.bottom / 2], [depth / 2, width / 2, cab.door.bottom / 2]))
    for i, (pos, size) in enumerate(panels):
        body.add_geom(
            name=f"cabinet/{cab.name}/shell{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=size, pos=pos, rgba=rgba
        )
    if cab.door is not None:
        initial_qpos.update(_build_door(body, cab, cab.door, depth))
    for k, d in enumerate(cab.drawers):
        opened = cab.opened[k] if k < len(cab.opened) else 0.0
        name = f"cabinet/{cab.name}/drawer{k}"
        _build_drawer(body, name, d, rgba)
        if opened:
            initial_qpos[name] = opened * d.travel
    return initial_qpos


def _build_drawer(cabinet: mujoco.MjsBody, name: str, d: DrawerSpec, rgba: list[float]) -> None:
    """A drawer body ``name`` in the cabinet's shell: a slide joint, five panels and a bar handle on posts."""
    drawer = cabinet.add_body(name=name, pos=[-0.01, 0.0, d.height])
    drawer.add_joint(
        name=name,
        type=mujoco.mjtJoint.mjJNT_SLIDE,
        axis=[-1, 0, 0],
        range=[0.0, d.travel],
        damping=[8.0, 0.0, 0.0],
        frictionloss=0.5,
        ref=0.0,
        armature=0.05,
    )
    hx, hy, hz = d.depth / 2, d.width / 2, d.drawer_height / 2
    w = 0.006
    for i, (pos, size) in enumerate((
        ([0, 0, -hz + w / 2], [hx, hy, w / 2]),  # bottom
        ([-hx + w / 2, 0, 0], [w / 2, hy, hz]),  # front face
        ([hx - w / 2, 0, 0], [w / 2, hy, hz]),  # back
        ([0, hy - w / 2, 0], [hx, w / 2, hz]),
        ([0, -hy + w / 2, 0], [hx, w / 2, hz]),
    )):  # fmt: skip
        drawer.add_geom(
            name=f"{name}/panel{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=size,
            pos=pos,
            rgba=[c * 0.85 for c in rgba[:3]] + [1.0],
            mass=0.1,
        )
    bar_x = -hx - d.handle_offset
    drawer.add_geom(
        name=f"{name}/handle",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        size=[HANDLE_RADIUS, d.handle_length / 2, 0],
        pos=[bar_x, 0, 0],
        quat=matrix_to_quat(np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])),
        rgba=[0.75, 0.75, 0.78, 1.0],
        mass=0.05,
        friction=[2.0, 0.02, 0.001],
        condim=4,
    )
    for side in (-1, 1):
        drawer.add_geom(
            name=f"{name}/handle_post{side}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[d.handle_offset / 2, 0.006, 0.006],
            pos=[-hx - d.handle_offset / 2, side * d.handle_length / 2, 0],
            rgba=[0.75, 0.75, 0.78, 1.0],
            mass=0.01,
        )


def _build_door(cabinet: mujoco.MjsBody, cab: CabinetSpec, door: DoorSpec, depth: float) -> dict[str, float]:
    """The door body hangs on a hinge at the outer front corner of its hinge side, so it swings clear.

    Returns:
        The door joint's initial angle [rad], if the spec opens it.
    """
    side = 1.0 if door.hinge == "left" else -1.0  # the hinge's y side
    name = f"cabinet/{cab.name}/door"
    body = cabinet.add_body(name=name, pos=[-depth / 2 - door.thickness, side * door.width / 2, 0.0])
    body.add_joint(
        name=name,
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0.0, 0.0, -side],  # positive angles swing the free edge towards −x
        range=[0.0, door.max_angle],
        damping=[door.damping, 0.0, 0.0],
        frictionloss=door.friction,
        armature=0.01,
    )
    rgba = [c * 0.85 for c in palette_rgba(cab.color)[:3]] + [1.0]
    free_y = -side * door.width  # the free edge, in the door's frame
    body.add_geom(
        name=f"{name}/panel",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[door.thickness / 2, door.width / 2 - 0.002, door.height / 2],
        pos=[door.thickness / 2, free_y / 2, door.bottom + door.height / 2],
        rgba=rgba,
        mass=door.mass,
    )
    metal = [0.75, 0.75, 0.78, 1.0]
    bar_y = free_y + side * door.handle_inset
    body.add_geom(
        name=f"{name}/handle",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        size=[HANDLE_RADIUS, door.handle_length / 2, 0],
        pos=[-door.handle_offset, bar_y, door.handle_z],
        rgba=metal,
        mass=0.05,
        friction=[2.0, 0.02, 0.001],
        condim=4,
    )
    for k, dz in enumerate((-1, 1)):
        body.add_geom(
            name=f"{name}/handle_post{k}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[door.handle_offset / 2, 0.006, 0.006],
            pos=[-door.handle_offset / 2, bar_y, door.handle_z + dz * door.handle_length / 2],
            rgba=metal,
            mass=0.01,
        )
    if cab.opened and cab.opened[0]:
        return {name: cab.opened[0] * door.max_angle}
    return {}
