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

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from clapmpc.errors import RobotSpecError, UnknownNameError
from clapmpc.specfile import read_toml, validate

SPEC_FILENAME = "robot.toml"
ROBOTS_PATH_ENV = "CLAPMPC_ROBOTS_PATH"

Vec3 = tuple[float, float, float]
Positive = Annotated[float, Field(gt=0.0)]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class UrdfSource(_Frozen):
    """Where the URDF lives: a file beside the spec, or a resource inside an installed package."""

    file: str | None = None
    package: str | None = None
    path: str | None = None
    srdf: str | None = None  # same convention as the URDF: relative to the spec, or in the package

    @model_validator(mode="after")
    def _one_source(self) -> UrdfSource:
        if (self.file is None) == (self.package is None):
            raise ValueError("give exactly one of 'file' (relative to the spec) or 'package' + 'path'")
        if self.package is not None and self.path is None:
            raise ValueError("'package' needs 'path', the resource inside that package")
        return self


class Attachment(_Frozen):
    """A second URDF (a gripper, a tool) fixed to a link of the first one."""

    file: str
    parent: str
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)


class ArmSpec(_Frozen):
    """The arm's joints in order, its home configuration and its motion limits.

    Velocity limits default to the URDF's; acceleration and jerk limits to multiples of them.
    Units: rad (or m for prismatic joints), per second, per second², per second³.
    """

    joints: tuple[str, ...] = Field(min_length=1)
    home: tuple[float, ...]
    velocity_limits: tuple[Positive, ...] | None = None
    acceleration_limits: tuple[Positive, ...] | None = None
    jerk_limits: tuple[Positive, ...] | None = None

    @field_validator("joints")
    @classmethod
    def _unique(cls, joints: tuple[str, ...]) -> tuple[str, ...]:
        dup = sorted({j for j in joints if joints.count(j) > 1})
        if dup:
            raise ValueError(f"joints listed twice: {dup}")
        return joints

    @model_validator(mode="after")
    def _lengths(self) -> ArmSpec:
        n = len(self.joints)
        for name in ("home", "velocity_limits", "acceleration_limits", "jerk_limits"):
            value = getattr(self, name)
            if value is not None and len(value) != n:
                raise ValueError(f"'{name}' has {len(value)} values but 'joints' has {n}")
        return self


class TcpSpec(_Frozen):
    """The tool centre point: a URDF frame plus an optional fixed offset in that frame.

    The limits bound the fine stage's Cartesian references [m/s, m/s², m/s³; rad/s, …].
    """

    frame: str
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)
    linear_velocity: Positive = 0.5
    linear_acceleration: Positive = 2.0
    linear_jerk: Positive = 20.0
    angular_velocity: Positive = 1.5
    angular_acceleration: Positive = 6.0
    angular_jerk: Positive = 60.0


class GripperSpec(_Frozen):
    """A gripper driven by one joint (the first); the others follow it as mimic joints.

    ``width = width_per_joint * q_driver + width_offset`` [m]. Multipliers of the followers
    default to the URDF's ``<mimic>`` tags, else 1.
    """

    joints: tuple[str, ...] = Field(min_length=1)
    multipliers: tuple[float, ...] | None = None
    width_per_joint: float = 1.0
    width_offset: float = 0.0
    open_width: float
    closed_width: float
    force: Positive = 70.0  # [N]

    @model_validator(mode="after")
    def _check(self) -> GripperSpec:
        if self.multipliers is not None and len(self.multipliers) != len(self.joints):
            raise ValueError(f"'multipliers' has {len(self.multipliers)} values, 'joints' has {len(self.joints)}")
        if self.width_per_joint == 0.0:
            raise ValueError("'width_per_joint' must be non-zero")
        if self.open_width == self.closed_width:
            raise ValueError("'open_width' and 'closed_width' must differ")
        return self

    def joint_value(self, width: float) -> float:
        """Driver joint position for a gripper width [m]."""
        return (width - self.width_offset) / self.width_per_joint

    def width(self, q_driver: float) -> float:
        """Gripper width [m] for a driver joint position."""
        return self.width_per_joint * q_driver + self.width_offset


class CameraMount(_Frozen):
    """A camera fixed to a link; it looks along its −z axis with +y up (MuJoCo's convention)."""

    parent: str
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)
    fovy: float = Field(default=60.0, gt=0.0, lt=180.0)  # [deg]


class BasePose(_Frozen):
    """Pose of the robot's root link in the world [m, rad]."""

    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)


class CollisionSpec(_Frozen):
    """Link pairs never checked for self-collision (adjacent, or never/always in contact)."""

    disabled_pairs: tuple[tuple[str, str], ...] = ()


class RobotSpec(_Frozen):
    """A robot: its URDF and everything the rest of clapmpc needs to know about it."""

    name: str = Field(pattern=r"^[A-Za-z0-9_\-]+$")
    description: str = ""
    urdf: UrdfSource
    attach: tuple[Attachment, ...] = ()
    arm: ArmSpec
    tcp: TcpSpec
    gripper: GripperSpec | None = None
    wrist_camera: CameraMount | None = None
    base: BasePose = BasePose()
    collision: CollisionSpec = CollisionSpec()
    spec_path: Path | None = Field(default=None, exclude=True)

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
            if name not in seen:
                seen.add(name)
                yield name, spec


def available_robots() -> list[str]:
    """Names of the robots found in :func:`robots_dirs`."""
    return [name for name, _ in _iter_specs()]


def find_spec(name: str) -> RobotSpec:
    """Load a robot spec by name, or from a path to a spec file or folder."""
    candidate = Path(name)
    if candidate.suffix == ".toml" or os.sep in name or (candidate.is_dir() and (candidate / SPEC_FILENAME).is_file()):
        return load_spec(candidate)  # a path: "file not found" if nothing is there
    for robot, spec in _iter_specs():
        if robot == name:
            return load_spec(spec)
    raise UnknownNameError("robot", name, available_robots())
