"""The robot in MuJoCo, driven as a real arm is: joint targets to its position actuators, a gripper width."""

from __future__ import annotations

import mujoco
import numpy as np

from clapmpc.robot.model import RobotModel
from clapmpc.robot.mujoco_model import GRIPPER_ACTUATOR, TCP_SITE, arm_actuator


class MujocoRobot:
    """The robot alone in MuJoCo, commanded through its position actuators."""

    def __init__(self, robot: RobotModel, model: mujoco.MjModel | None = None):
        self.robot = robot
        self.model = robot.mjmodel if model is None else model
        self.data = mujoco.MjData(self.model)
        self.arm_act = np.array([self.model.actuator(arm_actuator(j)).id for j in robot.spec.arm.joints])
        self.gripper_act = self.model.actuator(GRIPPER_ACTUATOR).id if robot.gripper is not None else -1
        self.tcp_site = self.model.site(TCP_SITE).id
        kp = self.model.actuator_gainprm[self.arm_act, 0]
        self._kv_over_kp = -self.model.actuator_biasprm[self.arm_act, 2] / kp

    def command_arm(self, q: np.ndarray, dq: np.ndarray | None = None) -> None:
        """Joint targets [rad], with the target velocity [rad/s] fed forward.

        A position actuator applies ``kp (ctrl − q) − kv q̇``; shifting ``ctrl`` by
        ``kv/kp · q̇_ref`` turns that into ``kp (q_ref − q) + kv (q̇_ref − q̇)``, which
        removes the lag of a damped servo following a moving reference.
        """
        self.data.ctrl[self.arm_act] = q if dq is None else q + self._kv_over_kp * dq

    def set_state(self, q_arm: np.ndarray, gripper_width: float | None = None) -> None:
        """Teleport to a configuration at rest, with the actuators holding it."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.robot.arm.mj_qpos] = q_arm
        self.data.ctrl[self.arm_act] = q_arm
        if self.robot.gripper is not None and self.robot.spec.gripper is not None:
            width = self.robot.spec.gripper.open_width if gripper_width is None else gripper_width
            self.data.qpos[self.robot.gripper.mj_qpos] = self.robot.gripper_joint_values(width)
            self.data.ctrl[self.gripper_act] = self.robot.spec.gripper.joint_value(width)
        mujoco.mj_forward(self.model, self.data)

    def command_gripper(self, width: float) -> None:
        assert self.robot.spec.gripper is not None
        self.data.ctrl[self.gripper_act] = self.robot.spec.gripper.joint_value(width)

    def simulate(self, seconds: float) -> None:
        mujoco.mj_step(self.model, self.data, nstep=round(seconds / self.model.opt.timestep))

    @property
    def q_arm(self) -> np.ndarray:
        return self.data.qpos[self.robot.arm.mj_qpos].copy()

    @property
    def gripper_width(self) -> float:
        assert self.robot.gripper is not None and self.robot.spec.gripper is not None
        return self.robot.spec.gripper.width(float(self.data.qpos[self.robot.gripper.mj_qpos[0]]))

    def tcp_pose(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.data.site_xmat[self.tcp_site].reshape(3, 3)
        T[:3, 3] = self.data.site_xpos[self.tcp_site]
        return T
