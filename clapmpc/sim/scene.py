"""Tabletop scenes composed with ``mujoco.MjSpec``: the robot, a table, objects, cameras.

The table top is the plane z = 0 and the robot stands on it at its spec's base pose. Every
entity owns the MuJoCo names it creates (``obj/<name>``, ``cam/<name>``…), so tasks, the
oracle and the renderer look things up by name. Objects are free bodies with contact
parameters that let a parallel gripper hold them (torsional friction, soft contacts).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import mujoco
import numpy as np

from clapmpc.errors import TaskSpecError
from clapmpc.geometry.se3 import matrix_to_quat, rz
from clapmpc.robot.model import RobotModel
from clapmpc.robot.urdf import read_srdf, spec_srdf_path

PALETTE: dict[str, tuple[float, float, float]] = {
    "red": (0.85, 0.12, 0.10), "green": (0.15, 0.65, 0.20), "blue": (0.12, 0.30, 0.85),
    "yellow": (0.95, 0.85, 0.10), "orange": (0.95, 0.50, 0.05), "purple": (0.55, 0.20, 0.70),
    "cyan": (0.10, 0.75, 0.80), "pink": (0.95, 0.45, 0.70), "white": (0.92, 0.92, 0.92),
    "black": (0.08, 0.08, 0.08), "brown": (0.50, 0.30, 0.12), "gray": (0.50, 0.50, 0.50),
}  # fmt: skip
TABLE_SIZE = (1.6, 1.4)  # [m] x, y
TABLE_CENTER_X = 0.45  # [m]
OBJECT_FRICTION = (1.5, 0.01, 0.0005)  # sliding, torsional, rolling
HANDLE_RADIUS = 0.008  # [m] of the bar handles of drawers and doors
CAMERA_TARGET = np.array([0.5, 0.0, 0.05])
CAMERAS: dict[str, tuple[tuple[float, float, float], float]] = {  # name: (eye, fovy [deg])
    "front": ((1.35, 0.0, 0.65), 45.0),
    "left": ((0.55, 0.85, 0.6), 50.0),
    "right": ((0.55, -0.85, 0.6), 50.0),
}
Shape = Literal["box", "cylinder", "sphere"]


def color(name: str) -> tuple[float, float, float, float]:
    """RGBA of a palette colour."""
    if name not in PALETTE:
        raise TaskSpecError(f"unknown colour {name!r}; the palette has: {', '.join(sorted(PALETTE))}")
    return (*PALETTE[name], 1.0)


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


@dataclass
class Scene:
    """A compiled scene and where its entities are."""

    model: mujoco.MjModel
    robot: RobotModel
    objects: dict[str, ObjectSpec] = field(default_factory=dict)
    containers: dict[str, ContainerSpec] = field(default_factory=dict)
    buttons: dict[str, ButtonSpec] = field(default_factory=dict)
    cabinets: dict[str, CabinetSpec] = field(default_factory=dict)
    cameras: tuple[str, ...] = ()
    initial_qpos: dict[str, float] = field(default_factory=dict)  # joint → value at reset (open drawers)

    def body(self, name: str) -> int:
        return int(self.model.body(name).id)

    def joint(self, name: str) -> int:
        return int(self.model.joint(name).id)


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return matrix_to_quat(np.column_stack([right, up, -forward]))


def _rgba(name: str) -> list[float]:
    return list(color(name))


class SceneBuilder:
    """Compose a scene around a robot; call the ``add_*`` methods, then :meth:`build`."""

    def __init__(self, robot: RobotModel):
        self.robot = robot
        self.spec = robot.mjspec.copy()
        self.scene_objects: dict[str, ObjectSpec] = {}
        self.containers: dict[str, ContainerSpec] = {}
        self.buttons: dict[str, ButtonSpec] = {}
        self.cabinets: dict[str, CabinetSpec] = {}
        self._initial_qpos: dict[str, float] = {}
        self._table_and_lights()
        self._grippy_fingers()
        self._srdf_excludes()

    def _table_and_lights(self) -> None:
        world = self.spec.worldbody
        sx, sy = TABLE_SIZE
        world.add_geom(
            name="table",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[sx / 2, sy / 2, 0.02],
            pos=[TABLE_CENTER_X, 0.0, -0.02],
            rgba=[0.78, 0.68, 0.55, 1.0],
        )
        world.add_geom(
            name="floor",
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[3, 3, 0.1],
            pos=[0, 0, -0.75],
            rgba=[0.3, 0.3, 0.32, 1.0],
        )
        world.add_light(pos=[0.5, 0.0, 2.0], dir=[0, 0, -1], diffuse=[0.7, 0.7, 0.7])
        world.add_light(pos=[1.5, 1.0, 1.5], dir=[-1, -0.6, -1], diffuse=[0.3, 0.3, 0.3])
        for name, (eye, fovy) in CAMERAS.items():
            e = np.array(eye)
            world.add_camera(name=f"cam/{name}", pos=e, quat=_look_at(e, CAMERA_TARGET), fovy=fovy)

    def _grippy_fingers(self) -> None:
        """Finger pads with high friction and torsional friction, so grasps hold."""
        if self.robot.gripper is None:
            return
        fingers = {self.robot.urdf.joints[j].child for j in self.robot.gripper.names}
        for geom in self.spec.geoms:
            body = geom.parent
            if body is not None and body.name in fingers and geom.contype:
                geom.friction = [2.0, 0.02, 0.001]
                geom.condim = 4
                geom.solref = [0.005, 1.0]

    def _srdf_excludes(self) -> None:
        """No contacts between link pairs the robot's SRDF says never collide.

        The fine stage leaves these pairs out of its self-collision model; MuJoCo collides the
        meshes' convex hulls, which for some pairs (the UR5's forearm and wrist 2) touch where the
        real links do not, and would jam a joint the fine stage believes free.
        """
        srdf = spec_srdf_path(self.robot.spec)
        if srdf is None or not srdf.is_file():
            return
        names = {b.name for b in self.spec.bodies}
        for a, b in read_srdf(srdf)[0]:
            if a in names and b in names:
                self.spec.add_exclude(bodyname1=a, bodyname2=b)

    def add_object(self, obj: ObjectSpec) -> None:
        if obj.name in self.scene_objects:
            raise TaskSpecError(f"two objects are named {obj.name!r}")
        body = self.spec.worldbody.add_body(
            name=f"obj/{obj.name}",
            pos=[obj.position[0], obj.position[1], obj.height / 2 + 1e-4],
            quat=matrix_to_quat(rz(obj.yaw)),
        )
        body.add_freejoint(name=f"obj/{obj.name}")
        kw = dict(
            name=f"obj/{obj.name}",
            rgba=_rgba(obj.color),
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
        self.scene_objects[obj.name] = obj

    def add_container(self, c: ContainerSpec) -> None:
        body = self.spec.worldbody.add_body(name=f"container/{c.name}", pos=[c.position[0], c.position[1], 0.0])
        rgba = _rgba(c.color)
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
        self.containers[c.name] = c

    def add_button(self, b: ButtonSpec) -> None:
        base = self.spec.worldbody.add_body(name=f"button/{b.name}/base", pos=[b.position[0], b.position[1], 0.0])
        base.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[b.radius * 1.4, 0.01, 0],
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
            rgba=_rgba(b.color),
            mass=0.02,
        )
        self.buttons[b.name] = b

    def add_cabinet(self, cab: CabinetSpec) -> None:
        if (cab.door is None) == (not cab.drawers):
            raise TaskSpecError(f"cabinet {cab.name!r} needs either drawers or a door")
        depth, width, top = cab.size
        rgba = _rgba(cab.color)
        body = self.spec.worldbody.add_body(name=f"cabinet/{cab.name}", pos=[cab.position[0], cab.position[1], 0.0])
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
            self._add_door(body, cab, cab.door, depth)
        for k, d in enumerate(cab.drawers):
            opened = cab.opened[k] if k < len(cab.opened) else 0.0
            name = f"cabinet/{cab.name}/drawer{k}"
            drawer = body.add_body(name=name, pos=[-0.01, 0.0, d.height])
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
            if opened:
                self._initial_qpos[name] = opened * d.travel
        self.cabinets[cab.name] = cab

    def _add_door(self, cabinet: mujoco.MjsBody, cab: CabinetSpec, door: DoorSpec, depth: float) -> None:
        """The door body hangs on a hinge at the outer front corner of its hinge side, so it swings clear."""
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
        rgba = [c * 0.85 for c in _rgba(cab.color)[:3]] + [1.0]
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
            self._initial_qpos[name] = cab.opened[0] * door.max_angle

    def build(self) -> Scene:
        try:
            model = self.spec.compile()
        except ValueError as exc:
            raise TaskSpecError(f"MuJoCo cannot compile the scene: {exc}") from None
        cameras = tuple(f"cam/{c}" for c in CAMERAS)
        return Scene(
            model,
            self.robot,
            dict(self.scene_objects),
            dict(self.containers),
            dict(self.buttons),
            dict(self.cabinets),
            cameras,
            dict(self._initial_qpos),
        )
