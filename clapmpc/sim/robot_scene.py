"""The robot alone on a floor, with a light and a camera: for checks, demos and videos."""

from __future__ import annotations

import mujoco
import numpy as np

from clapmpc.geometry.se3 import matrix_to_quat
from clapmpc.robot.model import RobotModel

OVERVIEW_CAMERA = "overview"


def robot_on_floor(robot: RobotModel) -> mujoco.MjModel:
    """Compile the robot with a floor, a light and an overview camera."""
    spec = robot.mjspec.copy()
    spec.worldbody.add_geom(
        type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.1], rgba=[0.8, 0.8, 0.8, 1], pos=[0, 0, -0.001]
    )
    spec.worldbody.add_light(pos=[0, 0, 3], dir=[0, 0, -1])
    base = robot.T_world_base[:3, 3]
    eye = base + np.array([1.3, 0.9, 0.9])
    target = base + np.array([0.35, 0.0, 0.2])
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0, 0, 1])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    R = np.column_stack([right, up, -forward])  # a MuJoCo camera looks along its −z
    spec.worldbody.add_camera(name=OVERVIEW_CAMERA, pos=eye, quat=matrix_to_quat(R), fovy=45)
    return spec.compile()
