"""A real task scene shared by the geometry tests (building and rendering take about a second)."""

from __future__ import annotations

from typing import Any

import pytest
import torch


@pytest.fixture(scope="package")
def scene_env() -> Any:
    from clapmpc.robot.model import RobotModel
    from clapmpc.sim.env import TaskEnv
    from clapmpc.sim.task_spec import find_family

    return TaskEnv(find_family("put_on"), RobotModel.from_name("panda"), 0, 0)


@pytest.fixture(scope="package")
def scene_cameras(scene_env: Any) -> dict[str, Any]:
    return scene_env.observe(cameras=True).cameras


@pytest.fixture(autouse=True)
def one_thread() -> Any:
    """One intra-op thread: on a shared 2-core machine two threads can make small ops 50× slower."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
