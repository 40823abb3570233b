"""Every package of the pinned stack imports, at the versions that work together."""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest

MODULES = [
    "placo",
    "pinocchio",
    "coal",
    "mink",
    "mujoco",
    "qpsolvers",
    "daqp",
    "osqp",
    "proxsuite",
    "quadprog",
    "ruckig",
    "torch",
    "numpy",
    "pydantic",
    "typer",
    "rich",
    "tqdm",
    "h5py",
    "imageio",
    "imageio_ffmpeg",
    "matplotlib",
    "safetensors",
    "gymnasium",
    "diffusers",
    "pytest",
    "hypothesis",
]


@pytest.mark.parametrize("name", MODULES)
def test_imports(name: str) -> None:
    importlib.import_module(name)


def test_versions_that_placo_needs() -> None:
    import coal
    import mujoco
    import pinocchio

    assert pinocchio.__version__ == "3.8.0"
    assert coal.__version__.startswith("3.0.")
    assert mujoco.__version__.startswith("4.0.")


def test_qp_solvers_available() -> None:
    import qpsolvers

    assert {"daqp", "osqp", "proxqp", "quadprog"} <= set(qpsolvers.available_solvers)


def test_ffmpeg_binary_ships() -> None:
    import imageio_ffmpeg

    assert Path(imageio_ffmpeg.get_ffmpeg_exe()).is_file()


def test_example_robot_data_ships_urdfs(erd_robots: Path) -> None:
    assert (erd_robots / "panda_description" / "urdf" / "panda.urdf").is_file()
    assert (erd_robots / "ur_description" / "urdf" / "ur5_robot.urdf").is_file()
