"""Where a tool works: the TCP between the fingertips, and tools whose jaws are fixed links.

``clapmpc robot import`` places the TCP where the fingers meet an object, not on the flange:
from the collision geometry of the finger links (at the gripper's open width) it finds the
approach axis (from the flange towards the fingers, snapped to one of the flange's axes), the
fingertips' depth along it and their lateral centre. The TCP's z is the approach axis and its
y the closing axis (the direction the jaws move), the convention every primitive uses. A
two-finger gripper's TCP sits 1 cm inside the tips (the pads' centre); a fixed-jaw tool's sits
at the jaw tips, where it presses and pushes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from clapmpc.geometry.se3 import Array, matrix_to_rpy
from clapmpc.robot.pinocchio_model import geometry_vertices, link_of
from clapmpc.robot.urdf import UrdfDoc

JAW_WORDS = ("gripper", "finger", "jaw", "claw", "pad", "tip")
PAD_INSET = 0.01  # [m] the TCP inside a two-finger gripper's tips
NEAR_TIP = 0.02  # [m] finger geometry this close to the tips gives their lateral centre
SNAP_COS = 0.94  # within ~20° of one of the flange's axes: that axis


@dataclass(frozen=True)
class ToolPoint:
    """A TCP proposed on ``frame``, at ``xyz`` / ``rpy`` in it [m, rad]."""

    frame: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    approach: Array  # in the flange frame
    closing: Array

    def near(self, frame_pose: Array, tol: float = 0.015) -> bool:
        """True when a frame at ``frame_pose`` (in the flange frame) already is this TCP."""
        return bool(np.linalg.norm(frame_pose[:3, 3] - self.xyz) <= tol and frame_pose[:3, 2] @ self.approach > 0.9)


def fixed_jaw_links(doc: UrdfDoc, wrist: str) -> list[str]:
    """Links fixed to the wrist (no joint between) whose names say jaw, finger or gripper."""
    out, stack = [], [wrist]
    while stack:
        for joint in doc.child_joints(stack.pop()):
            if joint.type == "fixed":
                stack.append(joint.child)
                if any(w in joint.child.lower() for w in JAW_WORDS):
                    out.append(joint.child)
    return out


def finger_groups(doc: UrdfDoc, gripper_joints: list[str]) -> list[list[str]]:
    """The links that move with each gripper joint (one group per joint, its whole subtree)."""
    return [doc.subtree(doc.joints[name].child) for name in gripper_joints]


def snap_to_axis(v: Array, exclude: Array | None = None) -> Array:
    """``v`` (unit) replaced by the nearest ±axis when within ~20° of it."""
    axes = np.vstack([np.eye(3), -np.eye(3)])
    if exclude is not None:
        axes = axes[np.abs(axes @ exclude) < 1e-6]
    best = axes[int(np.argmax(axes @ v))]
    return best if best @ v >= SNAP_COS else v


def unit_or_none(v: np.ndarray) -> Array | None:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-6 else None


class ToolGeometry:
    """Collision vertices of named links in a flange frame, at one configuration."""

    def __init__(self, model: pin.Model, geom: pin.GeometryModel, q: Array, flange: str):
        data, gdata = model.createData(), pin.GeometryData(geom)
        pin.framesForwardKinematics(model, data, q)
        pin.updateGeometryPlacements(model, data, geom, gdata, q)
        self.model, self.data, self.flange = model, data, flange
        self.T_world_flange = data.oMf[model.getFrameId(flange, pin.FrameType.BODY)]
        inv = self.T_world_flange.inverse()
        self.points: dict[str, list[Array]] = {}
        for i, obj in enumerate(geom.geometryObjects):
            local = (inv * gdata.oMg[i]).homogeneous
            pts = geometry_vertices(obj.geometry) @ local[:3, :3].T + local[:3, 3]
            self.points.setdefault(link_of(model, obj), []).append(pts)

    def of(self, links: list[str]) -> Array:
        pts = [p for link in links for p in self.points.get(link, [])]
        return np.vstack(pts) if pts else np.zeros((0, 3))

    def frame_pose(self, frame: str) -> Array:
        """A link's pose in the flange frame (4×4)."""
        T = self.T_world_flange.inverse() * self.data.oMf[self.model.getFrameId(frame, pin.FrameType.BODY)]
        return np.asarray(T.homogeneous)

    def joint_axis(self, doc: UrdfDoc, joint: str) -> Array:
        """A joint's axis in the flange frame."""
        child = self.frame_pose(doc.joints[joint].child)
        return child[:3, :3] @ np.asarray(doc.joints[joint].axis, dtype=float)


def propose_tool_point(
    tool: ToolGeometry,
    doc: UrdfDoc,
    wrist: str,
    groups: list[list[str]],
    prismatic_driver: str | None,
    fixed: bool,
) -> ToolPoint | None:
    """The TCP between the fingertips (see the module docstring); None without finger geometry.

    The approach axis points from the wrist (the last arm joint's link) to the fingers' centre.
    """
    pts = tool.of([link for g in groups for link in g])
    if len(pts) < 4:
        return None
    approach = unit_or_none(pts.mean(axis=0) - tool.frame_pose(wrist)[:3, 3])
    approach = snap_to_axis(approach) if approach is not None else np.array([0.0, 0.0, 1.0])
    depth = pts @ approach
    tip = float(depth.max())
    near = pts[depth >= tip - NEAR_TIP]
    centre = near.mean(axis=0)
    centre = centre - (centre @ approach) * approach
    closing = None
    if prismatic_driver is not None:
        closing = tool.joint_axis(doc, prismatic_driver)
    elif len(groups) >= 2:
        tips = [g_pts[g_pts @ approach >= tip - NEAR_TIP] for g_pts in (tool.of(g) for g in groups)]
        if all(len(t) for t in tips[:2]):
            closing = tips[1].mean(axis=0) - tips[0].mean(axis=0)
    if closing is None:  # the widest lateral spread of the tips
        lateral = near - np.outer(near @ approach, approach)
        closing = np.linalg.svd(lateral - lateral.mean(axis=0), full_matrices=False)[2][0]
    closing = closing - (closing @ approach) * approach
    y = unit_or_none(np.asarray(closing, dtype=float))
    for other in ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]):  # no closing direction: any axis across the approach
        y = y if y is not None else unit_or_none(np.cross(approach, other))
    assert y is not None
    y = snap_to_axis(y, exclude=approach)
    inset = 0.0 if fixed else min(PAD_INSET, 0.3 * (tip - float(depth.min())))
    xyz = centre + (tip - inset) * approach
    R = np.column_stack([np.cross(y, approach), y, approach])
    rpy = matrix_to_rpy(R)
    return ToolPoint(
        frame=tool.flange,
        xyz=(round(float(xyz[0]), 5), round(float(xyz[1]), 5), round(float(xyz[2]), 5)),
        rpy=(round(float(rpy[0]), 6), round(float(rpy[1]), 6), round(float(rpy[2]), 6)),
        approach=approach,
        closing=y,
    )
