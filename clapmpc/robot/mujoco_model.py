"""URDF → MuJoCo model through ``mujoco.MjSpec``.

MuJoCo's own URDF compiler reads the composed URDF; this module then adds what a URDF cannot
say: position actuators on the arm joints, a gripper actuator with coupled fingers, gravity
compensation, joint armature and damping, the TCP site, the wrist camera and the spec's
disabled collision pairs. Names later code can rely on are the constants below.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from clapmpc.errors import RobotSpecError
from clapmpc.geometry.se3 import Array, make_transform, matrix_to_quat
from clapmpc.robot.urdf import UrdfDoc, gripper_coupling, mujoco_urdf_string

if TYPE_CHECKING:
    from clapmpc.robot.spec import RobotSpec

TCP_SITE = "tcp"
GRIPPER_ACTUATOR = "gripper"
WRIST_CAMERA = "wrist_camera"
TIMESTEP = 0.002  # [s]
ARM_KP = 2000.0  # [N·m/rad] position gain of every arm joint
ARM_DAMPRATIO = 1.0  # critically damped actuators
ARM_ARMATURE = 0.1  # [kg·m²] reflected rotor inertia; keeps stiff gains stable at 2 ms
JOINT_DAMPING = 1.0  # [N·m·s/rad]
GRIPPER_KP = 2000.0  # [N/m] or [N·m/rad]


def arm_actuator(joint: str) -> str:
    """Name of the position actuator of an arm joint."""
    return f"act_{joint}"


def build_mjspec(spec: RobotSpec, doc: UrdfDoc, T_world_base: Array) -> mujoco.MjSpec:
    """The robot as an ``MjSpec``, ready to compile alone or to attach to a scene."""
    try:
        mj = mujoco.MjSpec.from_string(mujoco_urdf_string(doc))
    except ValueError as exc:
        raise RobotSpecError(f"MuJoCo cannot load the URDF: {exc}", file=spec.source) from None
    mj.option.timestep = TIMESTEP
    mj.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    mj.modelname = spec.name

    for body in mj.worldbody.bodies:
        T = T_world_base @ _body_transform(body)
        body.pos = T[:3, 3]
        body.quat = matrix_to_quat(T[:3, :3])
    for body in mj.bodies[1:]:
        body.gravcomp = 1.0

    joints = {j.name: j for j in mj.joints}
    for name in spec.arm.joints:
        urdf_joint = doc.joints[name]
        joint = joints[name]
        joint.armature = ARM_ARMATURE
        joint.damping = [JOINT_DAMPING, 0.0, 0.0]  # MuJoCo 4: polynomial coefficients
        act = mj.add_actuator(name=arm_actuator(name), target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=ARM_KP, dampratio=ARM_DAMPRATIO)
        act.ctrlrange = [urdf_joint.lower, urdf_joint.upper]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        if urdf_joint.effort:
            act.forcerange = [-urdf_joint.effort, urdf_joint.effort]
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE

    if spec.gripper is not None:
        _add_gripper(mj, spec, doc, joints)
    _add_tcp_site(mj, spec, doc)
    if spec.wrist_camera is not None:
        cam = spec.wrist_camera
        body = mj.body(cam.parent)
        if body is None:
            raise RobotSpecError(
                f"unknown link {cam.parent!r}; available: {', '.join(doc.links)}",
                file=spec.source,
                field="wrist_camera.parent",
            )
        T = make_transform(cam.xyz, cam.rpy)
        body.add_camera(name=WRIST_CAMERA, pos=T[:3, 3], quat=matrix_to_quat(T[:3, :3]), fovy=cam.fovy)
    for a, b in spec.collision.disabled_pairs:
        if mj.body(a) is not None and mj.body(b) is not None:
            mj.add_exclude(bodyname1=a, bodyname2=b)
    return mj


def _body_transform(body: mujoco.MjsBody) -> Array:
    T = np.eye(4)
    T[:3, 3] = body.pos
    quat = np.asarray(body.quat, dtype=float)
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, quat / np.linalg.norm(quat))
    T[:3, :3] = R.reshape(3, 3)
    return T


def _add_gripper(mj: mujoco.MjSpec, spec: RobotSpec, doc: UrdfDoc, joints: dict[str, mujoco.MjsJoint]) -> None:
    gripper = spec.gripper
    assert gripper is not None
    driver = doc.joints[gripper.joints[0]]
    for name in gripper.joints:
        joints[name].armature = 0.01
        joints[name].damping = [10.0 if driver.type == "prismatic" else 0.5, 0.0, 0.0]
    followers = set(gripper.joints[1:])
    for eq in list(mj.equalities):  # MuJoCo turns <mimic> into equalities; ours replace them
        if eq.type == mujoco.mjtEq.mjEQ_JOINT and eq.name1 in followers:
            mj.delete(eq)
    multipliers, offsets = gripper_coupling(spec, doc)
    for name, mult, offset in zip(gripper.joints[1:], multipliers[1:], offsets[1:], strict=True):
        mj.add_equality(
            type=mujoco.mjtEq.mjEQ_JOINT,
            name1=name,
            name2=driver.name,
            data=[offset, mult, 0, 0, 0] + [0] * 7,
            solref=[0.005, 1.0],
        )
    act = mj.add_actuator(name=GRIPPER_ACTUATOR, target=driver.name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
    act.set_to_position(kp=GRIPPER_KP, dampratio=1.0)
    lo, hi = sorted((gripper.joint_value(gripper.open_width), gripper.joint_value(gripper.closed_width)))
    act.ctrlrange = [lo, hi]
    act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    act.forcerange = [-gripper.force, gripper.force]
    act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE


def _add_tcp_site(mj: mujoco.MjSpec, spec: RobotSpec, doc: UrdfDoc) -> None:
    link = spec.tcp.frame
    if mj.body(link) is None:
        raise RobotSpecError(
            f"unknown link {link!r}; available: {', '.join(doc.links)}", file=spec.source, field="tcp.frame"
        )
    T = make_transform(spec.tcp.xyz, spec.tcp.rpy)
    mj.body(link).add_site(name=TCP_SITE, pos=T[:3, 3], quat=matrix_to_quat(T[:3, :3]), size=[0.005, 0, 0], group=4)
