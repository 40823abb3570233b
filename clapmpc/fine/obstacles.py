"""Environment obstacles for collision avoidance: boxes, cylinders, spheres, convex meshes.

Poses are world-frame 4×4 transforms; sizes in metres. A box's ``size`` is its full extent
along x, y, z; a cylinder's axis is its local z.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import coal
import mujoco
import numpy as np
import pinocchio as pin

from clapmpc.errors import ClapmpcError
from clapmpc.geometry.se3 import UNIT_CUBE, Array, matrix_to_quat

ShapeKind = Literal["box", "cylinder", "sphere", "convex"]


@dataclass(frozen=True)
class Obstacle:
    """A rigid obstacle the robot must keep away from.

    Attributes:
        name: unique name; intents refer to it in ``allowed_contacts``.
        kind: ``box`` (size = [x, y, z]), ``cylinder`` (size = [radius, height]),
            ``sphere`` (size = [radius]) or ``convex`` (the hull of ``vertices``, N×3, local frame).
        T_world_obstacle: pose (4×4).
    """

    name: str
    kind: ShapeKind
    size: tuple[float, ...] = ()
    T_world_obstacle: Array = field(default_factory=lambda: np.eye(4))
    vertices: Array | None = None

    def __post_init__(self) -> None:
        expected = {"box": 3, "cylinder": 2, "sphere": 1, "convex": 0}
        if self.kind not in expected:
            raise ClapmpcError(
                f"obstacle {self.name!r}: unknown kind {self.kind!r}; expected one of {sorted(expected)}"
            )
        if len(self.size) != expected[self.kind] or any(not np.isfinite(s) or s <= 0 for s in self.size):
            raise ClapmpcError(
                f"obstacle {self.name!r}: a {self.kind} needs {expected[self.kind]} positive sizes, got {self.size}"
            )
        if self.kind == "convex" and (self.vertices is None or np.asarray(self.vertices).shape[0] < 4):
            raise ClapmpcError(f"obstacle {self.name!r}: a convex obstacle needs at least 4 vertices")
        T = np.asarray(self.T_world_obstacle)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ClapmpcError(f"obstacle {self.name!r}: pose must be a finite 4×4 matrix")

    @classmethod
    def box(cls, name: str, size: tuple[float, float, float], center: tuple[float, float, float]) -> Obstacle:
        """An axis-aligned box of full ``size`` centred at ``center``."""
        T = np.eye(4)
        T[:3, 3] = center
        return cls(name, "box", tuple(float(s) for s in size), T)

    @classmethod
    def from_points(cls, name: str, points: np.ndarray) -> Obstacle:
        """The convex hull of world points (one convex piece of a point cloud, say)."""
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
            raise ClapmpcError(f"obstacle {name!r}: points must be a finite N×3 array, got shape {pts.shape}")
        center = pts.mean(axis=0)
        T = np.eye(4)
        T[:3, 3] = center
        return cls(name, "convex", (), T, pts - center)

    def world_box(self) -> tuple[Array, Array]:
        """The axis-aligned bounding box in the world (lo, hi) [m]."""
        T = np.asarray(self.T_world_obstacle, dtype=float)
        if self.kind == "convex":
            local = np.asarray(self.vertices, dtype=float)
        else:
            if self.kind == "box":
                half = np.asarray(self.size) / 2
            elif self.kind == "cylinder":
                half = np.array([self.size[0], self.size[0], self.size[1] / 2])
            else:
                half = np.full(3, self.size[0])
            local = half * UNIT_CUBE
        world = local @ T[:3, :3].T + T[:3, 3]
        return world.min(0), world.max(0)

    def geometry_object(self) -> pin.GeometryObject:
        """The obstacle as a Pinocchio geometry object fixed to the world (``obstacle/<name>``)."""
        T = self.T_world_obstacle
        return pin.GeometryObject(
            f"obstacle/{self.name}", 0, 0, pin.SE3(T[:3, :3].copy(), T[:3, 3].copy()), self.coal_geometry()
        )

    def coal_geometry(self) -> coal.CollisionGeometry:
        """The shape as a coal collision geometry."""
        if self.kind == "box":
            return coal.Box(*self.size)
        if self.kind == "cylinder":
            return coal.Cylinder(self.size[0], self.size[1])
        if self.kind == "sphere":
            return coal.Sphere(self.size[0])
        points = coal.StdVec_Vec3s()
        for p in np.asarray(self.vertices, dtype=float):
            points.append(p)
        return coal.Convex.convexHull(points, False, "Qt")

    def __repr__(self) -> str:
        at = np.round(self.T_world_obstacle[:3, 3], 4).tolist()
        return f"Obstacle({self.name!r}, {self.kind}, size={self.size}, at={at})"


def add_to_mjspec(
    spec: object,
    obstacles: list[Obstacle] | tuple[Obstacle, ...],
    body: object | None = None,
    T_body_frame: np.ndarray | None = None,
    prefix: str = "obstacle/",
) -> None:
    """Add obstacles as MuJoCo geoms named ``<prefix><name>`` to an ``MjSpec``: static ones on the world body,
    or on ``body`` with their poses given in a frame ``T_body_frame`` of that body (a held object in the TCP's)."""
    world: Any = spec.worldbody if body is None else body  # type: ignore[attr-defined]
    for ob in obstacles:
        T = ob.T_world_obstacle if T_body_frame is None else T_body_frame @ ob.T_world_obstacle
        kw: dict[str, object] = {"name": f"{prefix}{ob.name}", "pos": T[:3, 3], "quat": matrix_to_quat(T[:3, :3])}
        if ob.kind == "box":
            world.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[s / 2 for s in ob.size], **kw)
        elif ob.kind == "cylinder":
            world.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[ob.size[0], ob.size[1] / 2, 0], **kw)
        elif ob.kind == "sphere":
            world.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[ob.size[0], 0, 0], **kw)
        else:
            vertices = np.asarray(ob.vertices, float).ravel()
            mesh = spec.add_mesh(name=f"mesh/{prefix}{ob.name}", uservert=vertices)  # type: ignore[attr-defined]
            world.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh.name, **kw)
