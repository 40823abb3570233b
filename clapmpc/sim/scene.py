"""Tabletop scenes composed with ``mujoco.MjSpec``: the robot, a table, objects, cameras.

The table top is the plane z = 0 and the robot stands on it at its spec's base pose. Every
entity owns the MuJoCo names it creates (``obj/<name>``, ``cam/<name>``…), so tasks, the
oracle and the renderer look things up by name. Objects are free bodies with contact
parameters that let a parallel gripper hold them (torsional friction, soft contacts).

The entities and their builders are in :mod:`clapmpc.sim.entities` (objects, containers,
buttons) and :mod:`clapmpc.sim.cabinets` (drawers and doors); this module adds the table, the
lights and the cameras, and compiles the whole.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from clapmpc.errors import TaskSpecError
from clapmpc.geometry.se3 import matrix_to_quat
from clapmpc.robot.model import RobotModel
from clapmpc.robot.sources import spec_srdf_path
from clapmpc.robot.urdf import read_srdf
from clapmpc.sim.cabinets import CabinetSpec, build_cabinet
from clapmpc.sim.entities import ButtonSpec, ContainerSpec, ObjectSpec, build_button, build_container, build_object
from clapmpc.sim.table import TABLE_CENTER_X, TABLE_SIZE

CAMERA_TARGET = np.array([0.5, 0.0, 0.05])
CAMERAS: dict[str, tuple[tuple[float, float, float], float]] = {  # name: (eye, fovy [deg])
    "front": ((1.35, 0.0, 0.65), 45.0),
    "left": ((0.55, 0.85, 0.6), 50.0),
    "right": ((0.55, -0.85, 0.6), 50.0),
}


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
        build_object(self.spec.worldbody, obj)
        self.scene_objects[obj.name] = obj

    def add_container(self, c: ContainerSpec) -> None:
        build_container(self.spec.worldbody, c)
        self.containers[c.name] = c

    def add_button(self, b: ButtonSpec) -> None:
        build_button(self.spec.worldbody, b)
        self.buttons[b.name] = b

    def add_cabinet(self, cab: CabinetSpec) -> None:
        self._initial_qpos.update(build_cabinet(self.spec.worldbody, cab))
        self.cabinets[cab.name] = cab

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
