"""URDF → Pinocchio model and coal collision model.

The robot's base pose is baked into the model (into everything attached to the universe), so
every frame placement Pinocchio computes is already in the world frame.
"""

from __future__ import annotations

from collections.abc import Iterable

import coal
import numpy as np
import pinocchio as pin

from clapmpc.errors import RobotSpecError
from clapmpc.geometry.se3 import UNIT_CUBE, Array

TCP_FRAME = "tcp"


def build_pinocchio(urdf: str, source: str, T_world_base: Array) -> tuple[pin.Model, pin.GeometryModel]:
    """Kinematic model and collision geometry (meshes as convex hulls) from URDF text."""
    try:
        model = pin.buildModelFromXML(urdf)
        geom = pin.buildGeomFromUrdfString(model, urdf, pin.GeometryType.COLLISION)
    except (RuntimeError, ValueError) as exc:
        raise RobotSpecError(f"Pinocchio cannot load the URDF: {exc}", file=source) from None
    base = pin.SE3(T_world_base[:3, :3].copy(), T_world_base[:3, 3].copy())
    for jid in range(1, model.njoints):
        if model.parents[jid] == 0:
            model.jointPlacements[jid] = base * model.jointPlacements[jid]
    for fid in range(1, len(model.frames)):  # index: iterating model.frames yields copies
        frame = model.frames[fid]
        if frame.parentJoint == 0:
            frame.placement = base * frame.placement
    for obj in geom.geometryObjects:
        if obj.parentJoint == 0:
            obj.placement = base * obj.placement
        _make_convex(obj)
    return model, geom


def _make_convex(obj: pin.GeometryObject) -> None:
    """Replace a triangle mesh by its convex hull: what MuJoCo collides, and fast in coal."""
    shape = obj.geometry
    if isinstance(shape, coal.BVHModelBase):
        shape.buildConvexHull(True, "Qt")
        obj.geometry = shape.convex


def geometry_vertices(geometry: coal.CollisionGeometry) -> np.ndarray:
    """Vertices whose hull contains a coal geometry, in its own frame."""
    if isinstance(geometry, coal.ConvexBase) and geometry.num_points >= 4:
        return np.asarray(geometry.points(), dtype=float)
    geometry.computeLocalAABB()
    lo, hi = np.asarray(geometry.aabb_local.min_), np.asarray(geometry.aabb_local.max_)
    return lo + (UNIT_CUBE + 1.0) / 2.0 * (hi - lo)


def add_tcp_frame(model: pin.Model, frame_name: str, T_frame_tcp: Array, source: str) -> int:
    """Add the operational frame ``tcp`` at a fixed offset from an existing frame."""
    if not model.existFrame(frame_name, pin.FrameType.BODY):  # a link's frame: a joint may share its name
        names = sorted({f.name for f in model.frames if f.type == pin.FrameType.BODY})
        raise RobotSpecError(
            f"unknown frame {frame_name!r}; available links: {', '.join(names)}", file=source, field="tcp.frame"
        )
    parent_id = model.getFrameId(frame_name, pin.FrameType.BODY)
    parent = model.frames[parent_id]
    offset = pin.SE3(T_frame_tcp[:3, :3].copy(), T_frame_tcp[:3, 3].copy())
    frame = pin.Frame(TCP_FRAME, parent.parentJoint, parent_id, parent.placement * offset, pin.FrameType.OP_FRAME)
    return int(model.addFrame(frame))


def link_of(model: pin.Model, geom: pin.GeometryObject) -> str:
    """Name of the link (body frame) a collision object belongs to."""
    return str(model.frames[geom.parentFrame].name)


def set_collision_pairs(model: pin.Model, geom: pin.GeometryModel, disabled: Iterable[tuple[str, str]]) -> None:
    """All pairs of objects on different joints, minus the disabled link pairs."""
    off = {frozenset(p) for p in disabled}
    geom.removeAllCollisionPairs()
    objs = geom.geometryObjects
    for i in range(len(objs)):
        for j in range(i + 1, len(objs)):
            if objs[i].parentJoint == objs[j].parentJoint:
                continue
            pair = frozenset((link_of(model, objs[i]), link_of(model, objs[j])))
            if len(pair) == 2 and pair not in off:
                geom.addCollisionPair(pin.CollisionPair(i, j))


def colliding_link_pairs(
    model: pin.Model, data: pin.Data, geom: pin.GeometryModel, gdata: pin.GeometryData, q: np.ndarray
) -> list[tuple[str, str]]:
    """Link pairs in contact at ``q`` among the model's active collision pairs."""
    pin.computeCollisions(model, data, geom, gdata, q, False)
    hits = set()
    for k, res in enumerate(gdata.collisionResults):
        if res.isCollision():
            pair = geom.collisionPairs[k]
            a = link_of(model, geom.geometryObjects[pair.first])
            b = link_of(model, geom.geometryObjects[pair.second])
            hits.add(tuple(sorted((a, b))))
    return sorted(hits)  # type: ignore[arg-type]
