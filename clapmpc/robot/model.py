"""One robot, two simulators: the Pinocchio model, the MuJoCo model, and the map between them.

``RobotModel.from_spec`` checks the spec against the URDF (joints, frames, a serial arm chain,
limits, home within limits) and builds both models from the same composed URDF.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import mujoco
import numpy as np
import pinocchio as pin

from clapmpc.errors import RobotSpecError
from clapmpc.geometry.se3 import Array, make_transform, matrix_to_rpy
from clapmpc.robot import mujoco_model
from clapmpc.robot.pinocchio_model import add_tcp_frame, build_pinocchio, set_collision_pairs
from clapmpc.robot.sources import compose_urdf, spec_srdf_path
from clapmpc.robot.spec import BasePose, RobotSpec, find_spec
from clapmpc.robot.urdf import UrdfDoc, gripper_coupling, read_srdf

DEFAULT_ACCELERATION_PER_VELOCITY = 4.0  # [1/s]: a_max = 4 · v_max unless the spec says
DEFAULT_JERK_PER_ACCELERATION = 25.0  # [1/s]: j_max = 25 · a_max unless the spec says


@dataclass(frozen=True)
class JointMap:
    """Where each named joint sits in Pinocchio's q/v vectors and MuJoCo's qpos/qvel."""

    names: tuple[str, ...]
    pin_q: np.ndarray
    pin_v: np.ndarray
    mj_qpos: np.ndarray
    mj_dof: np.ndarray


@dataclass
class RobotModel:
    """A robot built from its spec: kinematics, collision geometry, MuJoCo model, limits."""

    spec: RobotSpec
    urdf: UrdfDoc
    model: pin.Model
    collision_model: pin.GeometryModel
    mjspec: mujoco.MjSpec
    mjmodel: mujoco.MjModel
    arm: JointMap
    gripper: JointMap | None
    gripper_multipliers: np.ndarray  # q_i = multiplier_i · q_driver + offset_i
    gripper_offsets: np.ndarray
    tcp_frame_id: int
    lower: np.ndarray  # arm position limits [rad | m]
    upper: np.ndarray
    velocity_limits: np.ndarray  # [rad/s | m/s]
    acceleration_limits: np.ndarray
    jerk_limits: np.ndarray
    home: np.ndarray
    T_world_base: Array = field(default_factory=lambda: np.eye(4))
    _last_gripper: tuple[float, np.ndarray] | None = field(default=None, init=False, repr=False, compare=False)

    @classmethod
    def from_name(cls, name: str) -> RobotModel:
        """Build a robot by name (``robots/<name>``) or from a spec path."""
        return cls.from_spec(find_spec(name))

    @classmethod
    def from_spec(cls, spec: RobotSpec) -> RobotModel:
        """Check ``spec`` against its URDF and build both models.

        Raises:
            RobotSpecError: naming the spec file and field, listing what is available.
        """
        doc = compose_urdf(spec)
        _check_arm_chain(spec, doc)
        wrist = doc.joints[spec.arm.joints[-1]].child
        gripper_joints = _check_gripper_joints(spec, doc, wrist)
        _check_tcp(spec, doc, wrist)
        _check_every_joint_driven(spec, doc)
        _check_gripper_widths(spec, doc)
        disabled = _disabled_pairs(spec, doc)
        lower, upper, home = _arm_limits(spec, doc)
        vel = _velocity_limits(spec, doc)
        acc = np.array(spec.arm.acceleration_limits or DEFAULT_ACCELERATION_PER_VELOCITY * vel, dtype=float)
        jerk = np.array(spec.arm.jerk_limits or DEFAULT_JERK_PER_ACCELERATION * acc, dtype=float)
        T_world_base = make_transform(spec.base.xyz, spec.base.rpy)

        urdf_text = doc.to_string()
        model, geom = build_pinocchio(urdf_text, spec.source, T_world_base)
        _check_disabled_links(spec, doc)
        set_collision_pairs(model, geom, disabled)
        tcp_id = add_tcp_frame(model, spec.tcp.frame, make_transform(spec.tcp.xyz, spec.tcp.rpy), spec.source)

        mjspec = mujoco_model.build_mjspec(spec, doc, T_world_base)
        try:
            mjmodel = mjspec.compile()
        except ValueError as exc:
            raise RobotSpecError(f"MuJoCo cannot compile the robot: {exc}", file=spec.source, field="urdf") from None
        arm = _joint_map(spec, model, mjmodel, spec.arm.joints)
        gripper = _joint_map(spec, model, mjmodel, gripper_joints) if gripper_joints else None
        mults, offsets = (np.array(v, dtype=float) for v in gripper_coupling(spec, doc))
        return cls(
            spec=spec,
            urdf=doc,
            model=model,
            collision_model=geom,
            mjspec=mjspec,
            mjmodel=mjmodel,
            arm=arm,
            gripper=gripper,
            gripper_multipliers=mults,
            gripper_offsets=offsets,
            tcp_frame_id=tcp_id,
            lower=lower,
            upper=upper,
            velocity_limits=vel,
            acceleration_limits=acc,
            jerk_limits=jerk,
            home=home,
            T_world_base=T_world_base,
        )

    def mounted(self, T_world_base: Array | None = None, T_flange_tcp: Array | None = None) -> RobotModel:
        """The same robot standing at ``T_world_base`` and/or with its TCP at ``T_flange_tcp`` in the
        spec's TCP frame (4×4 each; None keeps the spec's): a robot measured in its own cell."""
        update: dict[str, object] = {}
        if T_world_base is not None:
            update["base"] = BasePose(
                xyz=_floats3(T_world_base[:3, 3]), rpy=_floats3(matrix_to_rpy(T_world_base[:3, :3]))
            )
        if T_flange_tcp is not None:
            xyz, rpy = _floats3(T_flange_tcp[:3, 3]), _floats3(matrix_to_rpy(T_flange_tcp[:3, :3]))
            update["tcp"] = self.spec.tcp.model_copy(update={"xyz": xyz, "rpy": rpy})
        spec = RobotSpec.model_validate({**self.spec.model_dump(), **update, "spec_path": self.spec.spec_path})
        return RobotModel.from_spec(spec)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def dof(self) -> int:
        """Number of arm joints."""
        return len(self.spec.arm.joints)

    @cached_property
    def data(self) -> pin.Data:
        """A Pinocchio data owned by this model, for one-off queries (not thread-safe)."""
        return self.model.createData()

    @cached_property
    def _neutral(self) -> np.ndarray:
        return pin.neutral(self.model)

    def full_q(self, q_arm: np.ndarray, gripper_width: float | None = None) -> np.ndarray:
        """Pinocchio configuration from arm joints and a gripper width [m] (default: open)."""
        q = self._neutral.copy()
        q[self.arm.pin_q] = q_arm
        if self.gripper is not None and self.spec.gripper is not None:
            width = self.spec.gripper.open_width if gripper_width is None else gripper_width
            q[self.gripper.pin_q] = self.gripper_joint_values(width)
        return q

    def gripper_joint_values(self, width: float) -> np.ndarray:
        """Every gripper joint's position for a width [m] (mimic offsets included)."""
        assert self.spec.gripper is not None
        last = self._last_gripper
        if last is not None and last[0] == width:  # asked again and again for the same width each tick
            return last[1].copy()
        values = self.gripper_multipliers * self.spec.gripper.joint_value(width) + self.gripper_offsets
        self._last_gripper = (width, values)
        return values.copy()

    def tcp_pose(self, q_arm: np.ndarray, gripper_width: float | None = None) -> Array:
        """World pose of the TCP (4×4) at arm configuration ``q_arm``."""
        pin.forwardKinematics(self.model, self.data, self.full_q(q_arm, gripper_width))
        return np.asarray(pin.updateFramePlacement(self.model, self.data, self.tcp_frame_id).homogeneous)

    def random_configuration(self, rng: np.random.Generator) -> np.ndarray:
        """Uniform arm configuration within the position limits."""
        return rng.uniform(self.lower, self.upper)


def _require_joint(spec: RobotSpec, doc: UrdfDoc, name: str, field: str) -> None:
    if name not in doc.joints:
        movable = [j.name for j in doc.joints.values() if j.type != "fixed"]
        raise RobotSpecError(f"unknown joint {name!r}; available: {', '.join(movable)}", file=spec.source, field=field)
    if doc.joints[name].type not in ("revolute", "prismatic"):
        raise RobotSpecError(
            f"joint {name!r} is {doc.joints[name].type}, expected revolute or prismatic", file=spec.source, field=field
        )


def _check_gripper_joints(spec: RobotSpec, doc: UrdfDoc, wrist: str) -> tuple[str, ...]:
    """The gripper joints, each a movable joint after the wrist that is not an arm joint."""
    gripper_joints = spec.gripper.joints if spec.gripper else ()
    for i, name in enumerate(gripper_joints):
        _require_joint(spec, doc, name, f"gripper.joints[{i}]")
        if name in spec.arm.joints:
            raise RobotSpecError(f"joint {name!r} is also an arm joint", file=spec.source, field=f"gripper.joints[{i}]")
        if wrist not in {j.parent for j in doc.path_to_root(doc.joints[name].child)}:
            raise RobotSpecError(
                f"joint {name!r} is not after the wrist ({wrist!r})", file=spec.source, field=f"gripper.joints[{i}]"
            )
    return gripper_joints


def _check_every_joint_driven(spec: RobotSpec, doc: UrdfDoc) -> None:
    """Every movable joint that mimics none is an arm or a gripper joint: nothing is left to flop."""
    driven = set(spec.arm.joints) | set(spec.gripper.joints if spec.gripper else ())
    loose = [j.name for j in doc.joints.values() if j.actuated and j.name not in driven]
    if loose:
        raise RobotSpecError(
            f"movable joints {loose} are neither arm nor gripper joints and nothing would drive them; "
            "list them in arm.joints or gripper.joints",
            file=spec.source,
            field="arm.joints",
        )


def _check_gripper_widths(spec: RobotSpec, doc: UrdfDoc) -> None:
    """Open and closed widths map into the driver joint's range; a prismatic gripper opens wider than it closes."""
    g = spec.gripper
    if g is None or g.joints[0] not in doc.joints:
        return  # an unknown driver is reported by _check_gripper_joints
    driver = doc.joints[g.joints[0]]
    if driver.type == "prismatic" and not g.open_width > g.closed_width >= 0.0:
        raise RobotSpecError(
            f"a parallel gripper needs open_width > closed_width ≥ 0 m, got open {g.open_width} m and "
            f"closed {g.closed_width} m",
            file=spec.source,
            field="gripper.open_width",
        )
    lo, hi = driver.lower, driver.upper
    if lo is None or hi is None:
        return
    for name in ("open_width", "closed_width"):
        q = g.joint_value(getattr(g, name))
        if not lo - 1e-6 <= q <= hi + 1e-6:
            raise RobotSpecError(
                f"{getattr(g, name)} puts joint {driver.name!r} at {q:.4g}, outside its range [{lo:g}, {hi:g}]",
                file=spec.source,
                field=f"gripper.{name}",
            )


def _disabled_pairs(spec: RobotSpec, doc: UrdfDoc) -> list[tuple[str, str]]:
    """Link pairs left out of self-collision: the spec's, then those of the SRDF (if any) between URDF links."""
    disabled = list(spec.collision.disabled_pairs)
    srdf = spec_srdf_path(spec)
    if srdf is not None:
        if not srdf.is_file():
            raise RobotSpecError(f"SRDF file not found: {srdf}", file=spec.source, field="urdf.srdf")
        disabled += [p for p in read_srdf(srdf)[0] if p[0] in doc.links and p[1] in doc.links]
    return disabled


def _check_disabled_links(spec: RobotSpec, doc: UrdfDoc) -> None:
    """Every link of the spec's disabled pairs is a link of the URDF."""
    for i, (a, b) in enumerate(spec.collision.disabled_pairs):
        for link in (a, b):
            if link not in doc.links:
                raise RobotSpecError(f"unknown link {link!r}", file=spec.source, field=f"collision.disabled_pairs[{i}]")


def _arm_limits(spec: RobotSpec, doc: UrdfDoc) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The arm's lower and upper position limits and its home [rad | m], the home within the limits."""
    lower = np.array([doc.joints[j].lower for j in spec.arm.joints], dtype=float)
    upper = np.array([doc.joints[j].upper for j in spec.arm.joints], dtype=float)
    home = np.array(spec.arm.home, dtype=float)
    bad = np.flatnonzero((home < lower - 1e-9) | (home > upper + 1e-9))
    if bad.size:
        i = int(bad[0])
        raise RobotSpecError(
            f"{home[i]} is outside the limits [{lower[i]}, {upper[i]}] of {spec.arm.joints[i]!r}",
            file=spec.source,
            field=f"arm.home[{i}]",
        )
    return lower, upper, home


def _check_arm_chain(spec: RobotSpec, doc: UrdfDoc) -> None:
    """The arm joints must be one serial chain, in order, from the base outwards."""
    for i, name in enumerate(spec.arm.joints):
        _require_joint(spec, doc, name, f"arm.joints[{i}]")
        if doc.joints[name].mimic is not None:
            raise RobotSpecError(
                f"joint {name!r} is a mimic joint; it cannot be an arm joint",
                file=spec.source,
                field=f"arm.joints[{i}]",
            )
    for i in range(1, len(spec.arm.joints)):
        prev, cur = doc.joints[spec.arm.joints[i - 1]], doc.joints[spec.arm.joints[i]]
        between = [j for j in doc.path_to_root(cur.parent)]
        names = [j.name for j in between]
        if prev.name not in names:
            raise RobotSpecError(
                f"joint {cur.name!r} does not follow {prev.name!r} in the kinematic tree: not a serial chain in order",
                file=spec.source,
                field=f"arm.joints[{i}]",
            )
        moving = [j.name for j in between[: names.index(prev.name)] if j.type != "fixed"]
        if moving:
            raise RobotSpecError(
                f"movable joints {moving} lie between {prev.name!r} and {cur.name!r} but are not in the arm",
                file=spec.source,
                field=f"arm.joints[{i}]",
            )


def _check_tcp(spec: RobotSpec, doc: UrdfDoc, wrist: str) -> None:
    """The TCP must ride on the last arm joint: only fixed joints between the wrist and it."""
    if spec.tcp.frame not in doc.links:
        return  # reported with the available frames when the models are built
    between = []
    for joint in doc.path_to_root(spec.tcp.frame):
        if joint.child == wrist:
            break
        between.append(joint)
    else:
        if spec.tcp.frame != wrist:
            raise RobotSpecError(
                f"frame {spec.tcp.frame!r} does not follow the last arm joint", file=spec.source, field="tcp.frame"
            )
    moving = [j.name for j in between if j.type != "fixed"]
    if moving:
        raise RobotSpecError(
            f"movable joints {moving} lie between the last arm joint and {spec.tcp.frame!r}",
            file=spec.source,
            field="tcp.frame",
        )


def _velocity_limits(spec: RobotSpec, doc: UrdfDoc) -> np.ndarray:
    if spec.arm.velocity_limits is not None:
        for i, (name, limit) in enumerate(zip(spec.arm.joints, spec.arm.velocity_limits, strict=True)):
            urdf_v = doc.joints[name].velocity
            if urdf_v is not None and urdf_v > 0 and limit > urdf_v * (1 + 1e-6):
                raise RobotSpecError(
                    f"{limit} exceeds the URDF's velocity limit {urdf_v} of {name!r} "
                    "(rad/s, m/s for a prismatic joint)",
                    file=spec.source,
                    field=f"arm.velocity_limits[{i}]",
                )
        return np.array(spec.arm.velocity_limits, dtype=float)
    vel = []
    for i, name in enumerate(spec.arm.joints):
        v = doc.joints[name].velocity
        if v is None or v <= 0:
            raise RobotSpecError(
                f"joint {name!r} has no positive URDF velocity limit; give arm.velocity_limits",
                file=spec.source,
                field=f"arm.joints[{i}]",
            )
        vel.append(v)
    return np.array(vel)


def _joint_map(spec: RobotSpec, model: pin.Model, mjmodel: mujoco.MjModel, names: tuple[str, ...]) -> JointMap:
    pin_q, pin_v, mj_q, mj_v = [], [], [], []
    expected = {"JointModelRX": 0, "JointModelRY": 0, "JointModelRZ": 0, "JointModelRevoluteUnaligned": 0}
    for name in names:
        if not model.existJointName(name):
            raise RobotSpecError(f"joint-order map: Pinocchio has no joint {name!r}", file=spec.source)
        joint = model.joints[model.getJointId(name)]
        mj_id = mujoco.mj_name2id(mjmodel, mujoco.mjtObj.mjOBJ_JOINT, name)
        if mj_id < 0:
            raise RobotSpecError(f"joint-order map: MuJoCo has no joint {name!r}", file=spec.source)
        revolute = joint.shortname() in expected
        mj_type = mjmodel.jnt_type[mj_id]
        if joint.nq != 1 or (mj_type == mujoco.mjtJoint.mjJNT_HINGE) != revolute:
            raise RobotSpecError(
                f"joint-order map: {name!r} is {joint.shortname()} in Pinocchio but type {int(mj_type)} in MuJoCo",
                file=spec.source,
            )
        pin_q.append(joint.idx_q)
        pin_v.append(joint.idx_v)
        mj_q.append(mjmodel.jnt_qposadr[mj_id])
        mj_v.append(mjmodel.jnt_dofadr[mj_id])
    return JointMap(tuple(names), np.array(pin_q), np.array(pin_v), np.array(mj_q), np.array(mj_v))


def _floats3(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))
