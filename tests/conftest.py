"""Shared fixtures: built robots are cached per session (building takes ~50 ms each)."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

from clapmpc.robot.model import RobotModel
from clapmpc.robot.urdf import share_dirs

BUILTIN_ROBOTS = ("panda", "ur5")


@pytest.fixture(scope="session", params=BUILTIN_ROBOTS)
def robot(request: pytest.FixtureRequest) -> RobotModel:
    return RobotModel.from_name(request.param)


@pytest.fixture(scope="session")
def panda() -> RobotModel:
    return RobotModel.from_name("panda")


@pytest.fixture(scope="session")
def ur5() -> RobotModel:
    return RobotModel.from_name("ur5")


@pytest.fixture(scope="session")
def erd_robots() -> Path:
    """The robots folder of the example-robot-data package."""
    for share in share_dirs():
        path = share / "example-robot-data" / "robots"
        if path.is_dir():
            return path
    raise RuntimeError("example-robot-data is not installed")
