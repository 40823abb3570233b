"""``clapmpc robot check``: does the robot behave the same in Pinocchio and MuJoCo?

Each check measures one number and compares it with a threshold; the robot passes when all do.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import mujoco
import numpy as np
import pinocchio as pin

from clapmpc.geometry.se3 import rotation_angle
from clapmpc.robot.model import RobotModel
from clapmpc.robot.mujoco_robot import MujocoRobot
from clapmpc.robot.pinocchio_model import colliding_link_pairs

FK_SAMPLES = 200
FK_TOLERANCE = 1e-6  # [m] and [rad]
LIMIT_TOLERANCE = 1e-9
HOLD_SECONDS = 2.0
HOLD_TOLERANCE = 1e-3  # [rad]
GRIPPER_SECONDS = 1.5
GRIPPER_TOLERANCE = 2e-3  # [m] (or [rad] for a revolute jaw)


@dataclass(frozen=True)
class CheckResult:
    """One measured quantity and whether it is within its threshold."""

    name: str
    value: float
    threshold: float
    passed: bool
    unit: str = ""
    detail: str = ""


def check_fk(robot: RobotModel, samples: int = FK_SAMPLES, seed: int = 0) -> list[CheckResult]:
    """TCP pose in Pinocchio vs MuJoCo at random configurations within the limits."""
    rng = np.random.default_rng(seed)
    sim = MujocoRobot(robot)
    dp, dr = 0.0, 0.0
    for _ in range(samples):
        q = robot.random_configuration(rng)
        width = None
        if robot.spec.gripper is not None:
            g = robot.spec.gripper
            width = float(rng.uniform(min(g.open_width, g.closed_width), max(g.open_width, g.closed_width)))
        sim.data.qpos[robot.arm.mj_qpos] = q
        if robot.gripper is not None and width is not None:
            sim.data.qpos[robot.gripper.mj_qpos] = robot.gripper_joint_values(width)
        mujoco.mj_kinematics(sim.model, sim.data)
        T_mj = sim.tcp_pose()
        T_pin = robot.tcp_pose(q, width)
        dp = float(np.fmax(dp, np.linalg.norm(T_mj[:3, 3] - T_pin[:3, 3])))
        dr = float(np.fmax(dr, rotation_angle(T_mj[:3, :3].T @ T_pin[:3, :3])))
        if not (np.all(np.isfinite(T_mj)) and np.all(np.isfinite(T_pin))):
            dp = dr = float("inf")
    detail = f"{samples} random configurations"
    return [
        CheckResult("fk_position", dp, FK_TOLERANCE, dp <= FK_TOLERANCE, "m", detail),
        CheckResult("fk_rotation", dr, FK_TOLERANCE, dr <= FK_TOLERANCE, "rad", detail),
    ]


def check_limits(robot: RobotModel) -> CheckResult:
    """Joint position limits: spec/URDF, Pinocchio and MuJoCo agree."""
    names = robot.arm.names + (robot.gripper.names if robot.gripper else ())
    worst, where = 0.0, ""
    for name in names:
        jid = robot.model.getJointId(name)
        idx = robot.model.joints[jid].idx_q
        pin_lim = np.array([robot.model.lowerPositionLimit[idx], robot.model.upperPositionLimit[idx]])
        mj_lim = robot.mjmodel.jnt_range[robot.mjmodel.joint(name).id]
        urdf = robot.urdf.joints[name]
        ref = np.array([urdf.lower, urdf.upper], dtype=float)
        err = float(max(np.abs(pin_lim - ref).max(), np.abs(mj_lim - ref).max()))
        if not robot.mjmodel.jnt_limited[robot.mjmodel.joint(name).id]:
            err = float("inf")
        if err > worst:
            worst, where = err, name
    detail = f"worst: {where}" if where else f"{len(names)} joints"
    return CheckResult("joint_limits", worst, LIMIT_TOLERANCE, worst <= LIMIT_TOLERANCE, "rad", detail)


def check_home_hold(robot: RobotModel) -> CheckResult:
    """Home configuration held by the position actuators for two seconds."""
    sim = MujocoRobot(robot)
    sim.set_state(robot.home)
    sim.simulate(HOLD_SECONDS)
    drift = float(np.abs(sim.q_arm - robot.home).max())
    return CheckResult(
        "home_hold", drift, HOLD_TOLERANCE, drift <= HOLD_TOLERANCE, "rad", f"{HOLD_SECONDS:.0f} s in MuJoCo"
    )


def check_gripper(robot: RobotModel) -> list[CheckResult]:
    """The gripper reaches its open and closed widths (with nothing between the fingers)."""
    if robot.spec.gripper is None:
        return []
    g = robot.spec.gripper
    sim = MujocoRobot(robot)
    sim.set_state(robot.home, g.open_width)
    out = []
    for label, width in (("closed", g.closed_width), ("open", g.open_width)):
        sim.command_gripper(width)
        sim.simulate(GRIPPER_SECONDS)
        err = abs(sim.gripper_width - width)
        out.append(
            CheckResult(
                f"gripper_{label}", err, GRIPPER_TOLERANCE, err <= GRIPPER_TOLERANCE, "m", f"target {width:.4f}"
            )
        )
    return out


def check_self_collision(robot: RobotModel) -> list[CheckResult]:
    """No self-collision at home: coal on the active pairs, and MuJoCo's contacts."""
    data = robot.model.createData()
    gdata = pin.GeometryData(robot.collision_model)
    hits = colliding_link_pairs(robot.model, data, robot.collision_model, gdata, robot.full_q(robot.home))
    sim = MujocoRobot(robot)
    sim.set_state(robot.home)
    contacts = set()
    for c in sim.data.contact[: sim.data.ncon]:
        a, b = sim.model.geom_bodyid[c.geom[0]], sim.model.geom_bodyid[c.geom[1]]
        if a and b:  # the world (a floor, say) is not the robot
            contacts.add(tuple(sorted((sim.model.body(a).name, sim.model.body(b).name))))
    return [
        CheckResult(
            "self_collision_coal",
            len(hits),
            0,
            not hits,
            "pairs",
            ", ".join("-".join(p) for p in hits) or f"{len(robot.collision_model.collisionPairs)} pairs checked",
        ),
        CheckResult(
            "self_collision_mujoco",
            len(contacts),
            0,
            not contacts,
            "contacts",
            ", ".join("-".join(p) for p in sorted(contacts)),
        ),
    ]


def run_checks(robot: RobotModel) -> list[CheckResult]:
    """Every check of ``clapmpc robot check``."""
    return [
        *check_fk(robot),
        check_limits(robot),
        check_home_hold(robot),
        *check_gripper(robot),
        *check_self_collision(robot),
    ]


def results_json(robot: RobotModel, results: list[CheckResult]) -> dict[str, object]:
    return {
        "robot": robot.name,
        "passed": all(r.passed for r in results),
        "checks": [{**asdict(r), "value": r.value if np.isfinite(r.value) else None} for r in results],
    }
