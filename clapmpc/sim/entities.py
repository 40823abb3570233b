"""The free entities of a scene: the palette, objects, containers and buttons, each spec with its builder.

Each builder adds one entity's bodies, joints and geoms to the world body of a ``mujoco.MjSpec``,
under the names the entity owns (``obj/<name>``, ``container/<name>``, ``button/<name>``).
Cabinets, with their drawers and doors, are in :mod:`clapmpc.sim.cabinets`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import mujoco

from clapmpc.errors import TaskSpecError
from clapmpc.geometry.se3 import matrix_to_quat, rz
from clapmpc.sim.table import PALETTE

OBJECT_FRICTION = (1.5, 0.01, 0.0005)  # sliding, torsional, rolling
Shape = Literal["box", "cylinder", "sphere"]


def color(name: str) -> tuple[float, float, float, float]:
    """RGBA of a palette colour."""
    if name not in PALETTE:
        raise TaskSpecError(f"unknown colour {name!r}; the palette has: {', '.join(sorted(PALETTE))}")
    return (*PALETTE[name], 1.0)


def palette_rgba(name: str) -> list[float]:
    """RGBA of a palette colour, as the list ``MjSpec`` takes."""
    return list(color(name))


@dataclass(frozen=True)
class ObjectSpec:
    """A free rigid object on the table. ``size``: box full extents; cylinder (radius, height)."""

    name: str
    shape: Shape
    size: tuple[float, ...]
    color: str
    position: tuple[float, float]  # [m] on the table
    yaw: float = 0.0  # [rad]
    mass: float = 0.1  # [kg]

    @property
    def height(self) -> float:
        return self.size[2] if self.shape == "box" else self.size[1] if self.shape == "cylinder" else 2 * self.size[0]


@dataclass(frozen=True)
class ContainerSpec:
    """A bin (open box) or a plate (a thin disc) fixed to the table."""

    name: str
    kind: Literal["bin", "plate"]
    position: tuple[float, float]
    size: tuple[float, float, float] = (0.16, 0.16, 0.06)  # bin: outer x, y, wall height; plate: r, ·, h
    color: str = "gray"


@dataclass(frozen=True)
class ButtonSpec:
    """A spring-loaded push button: a cap on a vertical slide joint, pressed when pushed down."""

    name: str
    position: tuple[float, float]
    color: str = "red"
    radius: float = 0.025  # [m]
    travel: float = 0.012  # [m]


def build_object(world: mujoco.MjsBody, obj: ObjectSpec) -> None:
    """A free body ``obj/<name>`` standing on the table, with one geom of the object's shape."""
    body = world.add_body(
        name=f"obj/{obj.name}",
        pos=[obj.position[0], obj.position[1], obj.height / 2 + 1e-4],
        quat=matrix_to_quat(rz(obj.yaw)),
    )
    body.add_freejoint(name=f"obj/{obj.name}")
    kw = dict(
        name=f"obj/{obj.name}",
        rgba=palette_rgba(obj.color),
        mass=obj.mass,
        friction=list(OBJECT_FRICTION),
        condim=4,
        solref=[0.005, 1.0],
        solimp=[0.95, 0.99, 0.001, 0.5, 2.0],
    )
    if obj.shape == "box":
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[s / 2 for s in obj.size], **kw)
    elif obj.shape == "cylinder":
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[obj.size[0], obj.size[1] / 2, 0], **kw)
    else:
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[obj.size[0], 0, 0], **kw)


def build_container(world: mujoco.MjsBody, c: ContainerSpec) -> None:
    """A fixed body ``container/<name>``: a plate (one disc) or a bin (a floor and four walls)."""
    body = world.add_body(name=f"container/{c.name}", pos=[c.position[0], c.position[1], 0.0])
    rgba = palette_rgba(c.color)
    if c.kind == "plate":
        body.add_geom(
            name=f"container/{c.name}",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[c.size[0], c.size[2] / 2, 0],
            pos=[0, 0, c.size[2] / 2],
            rgba=rgba,
        )
    else:
        sx, sy, h = c.size
        t = 0.008  # wall thickness
        body.add_geom(
            name=f"container/{c.name}/floor",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[sx / 2, sy / 2, t / 2],
            pos=[0, 0, t / 2],
            rgba=rgba,
        )
        for i, (dx, dy, hx, hy) in enumerate(
            (
                (sx / 2, 0, t / 2, sy / 2),
                (-sx / 2, 0, t / 2, sy / 2),
                (0, sy / 2, sx / 2, t / 2),
                (0, -sy / 2, sx / 2, t / 2),
            )
        ):
            body.add_geom(
                name=f"container/{c.name}/wall{i}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[hx, hy, h / 2],
                pos=[dx, dy, h / 2],
                rgba=rgba,
            )


BUTTON_BASE = 1.4  # a button's base radius per cap radius


def build_button(world: mujoco.MjsBody, b: ButtonSpec) -> None:
    """A fixed base ``button/<name>/base`` and its cap ``button/<name>`` on a sprung slide joint."""
    base = world.add_body(name=f"button/{b.name}/base", pos=[b.position[0], b.position[1], 0.0])
    base.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[b.radius * BUTTON_BASE, 0.01, 0],
        pos=[0, 0, 0.01],
        rgba=[0.2, 0.2, 0.2, 1],
    )
    cap = base.add_body(name=f"button/{b.name}", pos=[0, 0, 0.02 + b.travel])
    cap.add_joint(
        name=f"button/{b.name}",
        type=mujoco.mjtJoint.mjJNT_SLIDE,
        axis=[0, 0, 1],
        range=[-b.travel, 0.0],
        stiffness=[120.0, 0.0, 0.0],
        damping=[2.0, 0.0, 0.0],
        springref=0.0,
    )
    cap.add_geom(
        name=f"button/{b.name}",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[b.radius, 0.008, 0],
        rgba=palette_rgba(b.color),
        mass=0.02,
    )
