"""Robot specs: ``robots/<name>/robot.toml`` parsed into frozen, validated objects.

This module checks everything that can be checked from the file alone (types, shapes, ranges,
unknown keys). Checks that need the URDF (do the joints and frames exist?) happen when the
model is built, in :mod:`clapmpc.robot.model`, and raise the same :class:`RobotSpecError`.

A minimal spec::

    name = "panda"
    [urdf]
    package = "example-robot-data"          # or: file = "arm.urdf" (relative to this spec)
    path = "robots/panda_description/urdf/panda.urdf"
    [arm]
    joints = ["panda_joint1", ..., "panda_joint7"]
    home = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]      # [rad]
    [tcp]
    frame = "panda_hand_tcp"
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from clapmpc.errors import RobotSpecError, UnknownNameError
from clapmpc.specfile import Name, inside_path, number, read_toml, unique, validate

SPEC_FILENAME = "robot.toml"
ROBOTS_PATH_ENV = "CLAPMPC_ROBOTS_PATH"
TAU = 2 * math.pi

# the physically meaningful ranges of a spec's numbers (a tabletop arm, its hand and its camera)
Angle = Annotated[float, number(-TAU, TAU, "rad")]
Offset = Annotated[float, number(-2.0, 2.0, "m")]  # an attachment or the base, from its parent
NearOffset = Annotated[float, number(-0.5, 0.5, "m")]  # a TCP or a camera, from its link
JointValue = Annotated[float, number(-2 * TAU, 2 * TAU, "rad (m for a prismatic joint)")]
JointVelocity = Annotated[float, number(1e-3, 100.0, "rad/s (m/s for a prismatic joint)")]
JointAcceleration = Annotated[float, number(1e-2, 1e4, "rad/s² (m/s²)")]
JointJerk = Annotated[float, number(1e-1, 1e7, "rad/s³ (m/s³)")]
GripperWidth = Annotated[float, number(-TAU, TAU, "m (rad for a revolute jaw)")]
Multiplier = Annotated[float, number(-100.0, 100.0, "")]
PackageName = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.\-]+$")]
SpecPath = Annotated[str, inside_path()]
Vec3 = tuple[Offset, Offset, Offset]
NearVec3 = tuple[NearOffset, NearOffset, NearOffset]
Rpy = tuple[Angle, Angle, Angle]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class UrdfSource(_Frozen):
    """Where the URDF lives: a file inside the spec's folder, or a resource inside an installed package.

    Paths are relative and never leave the folder (or package) they are resolved against.
    """

    file: SpecPath | None = None
    package: PackageName | None = None
    path: SpecPath | None = None
    srdf: SpecPath | None = None  # same convention as the URDF: relative to the spec, or in the package
    # links cut from the URDF with everything below them, before attachments (the arm's own jaws an
    # attached gripper replaces)
    remove: tuple[Name, ...] = Field(default=(), max_length=32)

    @model_validator(mode="after")
    def _one_source(self) -> UrdfSource:
        if (self.file is None) == (self.package is None):
            raise ValueError("give exactly one of 'file' (relative to the spec) or 'package' + 'path'")
        if self.package is not None and self.path is None:
            raise ValueError("'package' needs 'path', the resource inside that package")
        if self.file is not None and self.path is not None:
            raise ValueError("'path' goes with 'package'; a URDF beside the spec needs only 'file'")
        return self


class Attachment(_Frozen):
    """A second URDF (a gripper, a tool) inside the spec's folder, fixed to a link of the first one [m, rad]."""

    file: SpecPath
    parent: Name
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Rpy = (0.0, 0.0, 0.0)


class ArmSpec(_Frozen):
    """The arm's joints in order, its home configuration and its motion limits.

    Velocity limits default to the URDF's; acceleration and jerk limits to multiples of them.
    Units: rad (or m for prismatic joints), per second, per second², per second³.
    """

    joints: Annotated[tuple[Name, ...], Field(min_length=1, max_length=12), AfterValidator(unique("joints"))]
    home: tuple[JointValue, ...]
    velocity_limits: tuple[JointVelocity, ...] | None = None
    acceleration_limits: tuple[JointAcceleration, ...] | None = None
    jerk_limits: tuple[JointJerk, ...] | None = None

    @model_validator(mode="after")
    def _lengths(self) -> ArmSpec:
        n = len(self.joints)
        for name in ("home", "velocity_limits", "acceleration_limits", "jerk_limits"):
            value = getattr(self, name)
            if value is not None and len(value) != n:
                raise ValueError(f"'{name}' has {len(value)} values but 'joints' has {n}")
        return self


class TcpSpec(_Frozen):
    """The tool centre point: a URDF frame plus an optional fixed offset in that frame (at most 0.5 m per axis).

    The limits bound the fine stage's Cartesian references [m/s, m/s², m/s³; rad/s, …].
    """

    frame: Name
    xyz: NearVec3 = (0.0, 0.0, 0.0)
    rpy: Rpy = (0.0, 0.0, 0.0)
    linear_velocity: Annotated[float, number(1e-3, 5.0, "m/s")] = 0.5
    linear_acceleration: Annotated[float, number(1e-3, 100.0, "m/s²")] = 2.0
    linear_jerk: Annotated[float, number(1e-2, 1e4, "m/s³")] = 20.0
    angular_velocity: Annotated[float, number(1e-3, 20.0, "rad/s")] = 1.5
    angular_acceleration: Annotated[float, number(1e-3, 500.0, "rad/s²")] = 6.0
    angular_jerk: Annotated[float, number(1e-2, 1e5, "rad/s³")] = 60.0


class GripperSpec(_Frozen):
    """A gripper driven by one joint (the first); the others follow it as mimic joints.

    ``width = width_per_joint * q_driver + width_offset`` [m] (for a revolute jaw: its angle
    [rad]). Multipliers of the followers default to the URDF's ``<mimic>`` tags, else 1. Where
    the driver is prismatic, the model also checks ``open_width > closed_width ≥ 0``.
    """

    joints: Annotated[tuple[Name, ...], Field(min_length=1, max_length=8), AfterValidator(unique("gripper joints"))]
    multipliers: tuple[Multiplier, ...] | None = None
    width_per_joint: Annotated[float, number(-100.0, 100.0, "m per joint unit")] = 1.0
    width_offset: Annotated[float, number(-1.0, 1.0, "m")] = 0.0
    open_width: GripperWidth
    closed_width: GripperWidth
    force: Annotated[float, number(0.1, 1e4, "N")] = 70.0

    @model_validator(mode="after")
    def _check(self) -> GripperSpec:
        if self.multipliers is not None and len(self.multipliers) != len(self.joints):
            raise ValueError(f"'multipliers' has {len(self.multipliers)} values, 'joints' has {len(self.joints)}")
        if abs(self.width_per_joint) < 1e-3:
            raise ValueError(f"'width_per_joint' must be at least 0.001 in size, got {self.width_per_joint}")
        if abs(self.open_width - self.closed_width) < 1e-4:
            raise ValueError("'open_width' and 'closed_width' must differ (by 0.1 mm at least)")
        return self

    def joint_value(self, width: float) -> float:
        """Driver joint position for a gripper width [m]."""
        return (width - self.width_offset) / self.width_per_joint

    def width(self, q_driver: float) -> float:
        """Gripper width [m] for a driver joint position."""
        return self.width_per_joint * q_driver + self.width_offset


class CameraMount(_Frozen):
    """A camera fixed to a link; it looks along its −z axis with +y up (MuJoCo's convention)."""

    parent: Name
    xyz: NearVec3 = (0.0, 0.0, 0.0)
    rpy: Rpy = (0.0, 0.0, 0.0)
    fovy: Annotated[float, number(1.0, 179.0, "deg")] = 60.0


class BasePose(_Frozen):
    """Pose of the robot's root link in the world [m, rad]: on the table, within 2 m of the origin."""

    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Rpy = (0.0, 0.0, 0.0)


class CollisionSpec(_Frozen):
    """Link pairs never checked for self-collision (adjacent, or never/always in contact)."""

    disabled_pairs: tuple[tuple[Name, Name], ...] = ()

    @model_validator(mode="after")
    def _pairs(self) -> CollisionSpec:
        for a, b in self.disabled_pairs:
            if a == b:
                raise ValueError(f"pair ({a!r}, {b!r}) names one link twice; a pair is two different links")
        return self


class RobotSpec(_Frozen):
    """A robot: its URDF and everything the rest of clapmpc needs to know about it."""

    name: str = Field(pattern=r"^[A-Za-z0-9_\-]+$")
    description: str = ""
    tool: Literal["gripper", "fixed_jaw", "flange"] | None = None  # None: a gripper if [gripper] is given
    urdf: UrdfSource
    attach: tuple[Attachment, ...] = Field(default=(), max_length=8)
    arm: ArmSpec
    tcp: TcpSpec
    gripper: GripperSpec | None = None
    wrist_camera: CameraMount | None = None
    base: BasePose = BasePose()
    collision: CollisionSpec = CollisionSpec()
    spec_path: Path | None = Field(default=None, exclude=True)

    @model_validator(mode="after")
    def _tool(self) -> RobotSpec:
        if self.tool is not None and (self.tool == "gripper") != (self.gripper is not None):
            raise ValueError(
                f"'tool = \"{self.tool}\"' needs {'a' if self.tool == 'gripper' else 'no'} [gripper] section"
            )
        return self

    @property
    def tool_kind(self) -> str:
        """What the arm carries: ``gripper``, ``fixed_jaw`` (jaws that do not move) or ``flange`` (nothing)."""
        return self.tool or ("gripper" if self.gripper is not None else "flange")

    @property
    def spec_dir(self) -> Path:
        """Folder that relative paths in the spec are resolved against."""
        return self.spec_path.parent if self.spec_path is not None else Path.cwd()

    @property
    def source(self) -> str:
        """The spec file, for error messages."""
        return str(self.spec_path) if self.spec_path is not None else f"<robot {self.name}>"


def parse_spec(data: dict[str, Any], path: Path | None = None) -> RobotSpec:
    """Validate a spec given as a dict (the parsed TOML).

    Raises:
        RobotSpecError: naming the file, the first offending field and what was expected.
    """
    return validate(RobotSpec, data, path, RobotSpecError)


def load_spec(path: str | Path) -> RobotSpec:
    """Read and validate ``robot.toml`` (or a folder that holds one)."""
    path = Path(path)
    if path.is_dir():
        path = path / SPEC_FILENAME
    return parse_spec(read_toml(path, RobotSpecError), path.resolve())


def robots_dirs() -> list[Path]:
    """Folders searched for robots: ``$CLAPMPC_ROBOTS_PATH`` (``:``-separated), then ``robots/``."""
    dirs = [Path(p) for p in os.environ.get(ROBOTS_PATH_ENV, "").split(os.pathsep) if p]
    dirs.append(Path(__file__).resolve().parents[2] / "robots")
    return [d for d in dirs if d.is_dir()]


def _iter_specs() -> Iterator[tuple[str, Path]]:
    seen: set[str] = set()
    for d in robots_dirs():
        for spec in sorted(d.glob(f"*/{SPEC_FILENAME}")):
            name = spec.parent.name
            if name not in seen and not name.startswith("."):  # an import's staging folder
                seen.add(name)
                yield name, spec


def available_robots() -> list[str]:
    """Names of the robots found in :func:`robots_dirs`."""
    return [name for name, _ in _iter_specs()]


def robot_spec_files() -> dict[str, Path]:
    """Each robot's name and its ``robot.toml`` (the first found, as :func:`find_spec` takes it)."""
    return dict(_iter_specs())


def find_spec(name: str) -> RobotSpec:
    """Load a robot spec by name, or from a path to a spec file or folder."""
    candidate = Path(name)
    if candidate.suffix == ".toml" or os.sep in name or (candidate.is_dir() and (candidate / SPEC_FILENAME).is_file()):
        return load_spec(candidate)  # a path: "file not found" if nothing is there
    for robot, spec in _iter_specs():
        if robot == name:
            return load_spec(spec)
    raise UnknownNameError("robot", name, available_robots())
