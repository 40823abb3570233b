"""What the robot's hand measures, read off its MuJoCo model with the arm at home.

The oracle sizes its grasps with these: the open hand's footprint seen along the TCP's z (to keep
it clear of neighbours) and how far the closed fingertips reach past the TCP (to press and push).
"""

from __future__ import annotations

import mujoco
import numpy as np

from clapmpc.robot.model import RobotModel
from clapmpc.robot.mujoco_model import TCP_SITE

_UNIT_BOX = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


def _geom_boxes(robot: RobotModel, bodies: set[str], width: float) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """The TCP site's rotation and position, and the world corners (8, 3) of each colliding geom's box on ``bodies``.

    The arm is at home and the gripper open ``width`` [m]; a geom's box is its MuJoCo bounding box.
    """
    m = robot.mjmodel
    data = mujoco.MjData(m)
    data.qpos[robot.arm.mj_qpos] = robot.home
    if robot.gripper is not None:
        data.qpos[robot.gripper.mj_qpos] = robot.gripper_joint_values(width)
    mujoco.mj_kinematics(m, data)
    tcp = data.site(TCP_SITE)
    boxes = []
    for g in range(m.ngeom):
        if m.body(m.geom_bodyid[g]).name not in bodies or m.geom_contype[g] == 0:
            continue
        R = data.geom_xmat[g].reshape(3, 3)
        center = data.geom_xpos[g] + R @ m.geom_aabb[g][:3]
        boxes.append(center + (_UNIT_BOX * m.geom_aabb[g][3:]) @ R.T)
    return tcp.xmat.reshape(3, 3), tcp.xpos, boxes


def hand_half_extents(robot: RobotModel) -> tuple[float, float]:
    """Half extents of the open hand seen along the TCP's z: across (TCP x) and along the fingers (TCP y) [m]."""
    if robot.gripper is None:
        return 0.02, 0.02
    hand = {robot.urdf.joints[j].child for j in robot.gripper.names}
    hand |= {robot.urdf.joints[j].parent for j in robot.gripper.names}
    width = robot.spec.gripper.open_width if robot.spec.gripper is not None else 0.0
    R_tcp, origin, boxes = _geom_boxes(robot, hand, width)
    extent = np.zeros(2)
    for corners in boxes:
        points = (corners - origin) @ R_tcp
        extent = np.maximum(extent, np.abs(points[:, :2]).max(axis=0))
    return float(extent[0]), float(extent[1])


def _tool_links(robot: RobotModel) -> set[str]:
    """The wrist's link and the links fixed to it: a fixed-jaw tool, or a bare flange."""
    out, stack = set(), [robot.urdf.joints[robot.spec.arm.joints[-1]].child]
    while stack:
        link = stack.pop()
        out.add(link)
        stack += [j.child for j in robot.urdf.child_joints(link) if j.type == "fixed"]
    return out


def tip_below_tcp(robot: RobotModel) -> float:
    """How far the closed fingertips (without a gripper: the tool's links) reach beyond the TCP along its z [m]."""
    fingers = _tool_links(robot) if robot.gripper is None else {robot.urdf.joints[j].child for j in robot.gripper.names}
    R_tcp, origin, boxes = _geom_boxes(robot, fingers, 0.0)
    axis = R_tcp[:, 2]
    lowest = 0.0
    for points in boxes:
        lowest = max(lowest, float(((points - origin) @ axis).max()))
    return lowest


def tool_face_radius(robot: RobotModel, depth: float = 0.01) -> float:
    """How far from the TCP's axis the tool reaches within ``depth`` [m] of its tip, fingers closed [m].

    What presses a button: the closed fingertips, or a flange's whole face.
    """
    links = _tool_links(robot) if robot.gripper is None else {robot.urdf.joints[j].child for j in robot.gripper.names}
    R_tcp, origin, boxes = _geom_boxes(robot, links, 0.0)
    points = np.vstack(boxes) - origin if boxes else np.zeros((0, 3))
    along = points @ R_tcp[:, 2]
    if not len(points):
        return 0.0
    face = points[along >= along.max() - depth] @ R_tcp[:, :2]
    return float(np.linalg.norm(face, axis=1).max())
