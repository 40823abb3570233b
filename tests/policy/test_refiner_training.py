"""Training the refiners: coarse targets of a planner, the one loop, checkpoints the run-time wrappers load."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from clapmpc.coarse.checkpoint import load_model
from clapmpc.coarse.refiner_data import RefinerOptions
from clapmpc.coarse.train import TrainSettings
from clapmpc.errors import CheckpointError, UnknownNameError
from clapmpc.observation import Observation
from clapmpc.policy import refiner_training
from clapmpc.policy.learned_refiners import DiffusionRefiner, ResidualRefiner
from clapmpc.policy.refiner_training import coarse_targets, train_refiner
from clapmpc.robot.model import RobotModel
from tests.coarse.dense_demos import write_dense_demos

TINY = TrainSettings(steps=4, batch_size=8, eval_every=2, save_every=2, threads=1, val_fraction=0.25)
POINT = np.array([0.51, 0.01, 0.02])  # where the fake planner puts every grasp [m]
PLACE = np.array([0.45, 0.16, 0.06])  # … and every place


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dense_demos(tmp_path_factory.mktemp("refiner_training") / "dense.h5", demos=4)


class FakePlanner:
    """The parts of a learned planner the coarse targets read: its keypoint, templates and robot."""

    calls = 0

    def __init__(self, robot: RobotModel):
        self.robot = robot
        self.templates = {
            "grasp": {"primitive": "grasp", "rotation": None, "keep_rotation": False},
            "place it": {"primitive": "place", "rotation": None, "keep_rotation": True},
        }

    @classmethod
    def load(cls, directory: str | Path, robot: RobotModel) -> FakePlanner:
        return cls(robot)

    def _keypoint(self, obs: Observation, step: str) -> tuple[np.ndarray, float, float]:
        assert obs.cameras and step
        FakePlanner.calls += 1
        return (POINT if step.startswith("grasp") else PLACE).copy(), 0.4, 1.0

    def _inside(self, point: np.ndarray, above_floor: float | None) -> np.ndarray:
        raise AssertionError("no place in these demonstrations is 'in' anything")


def test_coarse_targets_are_predicted_expanded_and_kept_until_stale(
    demos: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(refiner_training, "LearnedPlanner", FakePlanner)
    coarse = tmp_path / "coarse"
    coarse.mkdir()
    FakePlanner.calls = 0
    targets = coarse_targets([demos], coarse, tmp_path / "out")
    assert FakePlanner.calls == 8  # 4 demonstrations × (grasp, place); the failed one is left out
    mine = targets[str(demos.resolve())]
    grasp, place = mine["demo_0"]["0"], mine["demo_0"]["1"]
    assert grasp["yaw_used"] and not place["yaw_used"] and grasp["point"] == pytest.approx(POINT.tolist())
    key = np.asarray(grasp["key_pose"])
    assert np.allclose(key[:3, 3], POINT) and np.isclose(np.arctan2(key[1, 0], key[0, 0]) % np.pi, 0.4)
    doc = json.loads((tmp_path / "out" / "coarse_targets.json").read_text())
    assert doc["identity"]["checkpoint"] == str(coarse.resolve()) and doc["targets"] == targets
    coarse_targets([demos], coarse, tmp_path / "out")
    assert FakePlanner.calls == 8  # the same checkpoint and files: read back
    os.utime(demos, ns=(demos.stat().st_atime_ns, demos.stat().st_mtime_ns + 10**9))
    coarse_targets([demos], coarse, tmp_path / "out")
    assert FakePlanner.calls == 16  # the file changed: predicted again
    with pytest.raises(CheckpointError, match="no such coarse checkpoint folder"):
        coarse_targets([demos], tmp_path / "missing", tmp_path / "out")


def test_the_residual_trains_on_coarse_targets_and_loads_as_a_refiner(
    demos: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, panda: RobotModel
) -> None:
    monkeypatch.setattr(refiner_training, "LearnedPlanner", FakePlanner)
    (tmp_path / "coarse").mkdir()
    phases: list[str] = []
    result = train_refiner(demos, "residual", tmp_path / "coarse", tmp_path / "out", TINY,
                           lambda phase, done, total, metrics: phases.append(phase))  # fmt: skip
    assert result["finished"] and result["step"] == 4
    assert {"coarse", "prepare", "train"} <= set(phases)
    metrics = result["metrics"]
    assert {"val/loss", "val/key_err_coarse_cm", "val/key_err_refined_cm"} <= set(metrics)
    assert 0.5 < metrics["val/key_err_coarse_cm"] < 5.0  # the fake planner is off by a centimetre or two
    _, extra = load_model(tmp_path / "out", "residual")
    assert extra["options"]["use_coarse"] and extra["rows"] > 0
    refiner = ResidualRefiner.load(tmp_path / "out", panda)
    assert refiner.name == "residual"
    with pytest.raises(CheckpointError, match="other options"):
        train_refiner(demos, "residual", tmp_path / "coarse", tmp_path / "out", TINY, options=RefinerOptions(augment=1))


def test_the_diffusion_trains_with_the_curriculum_without_a_coarse_stage(
    demos: Path, tmp_path: Path, panda: RobotModel
) -> None:
    torch.manual_seed(0)
    options = RefinerOptions(augment=1, curriculum=True, curriculum_max=0.5)
    result = train_refiner(demos, "diffusion", None, tmp_path, TINY, options=options)
    assert result["finished"] and {"val/noise_mse", "val/chunk_err_cm"} <= set(result["metrics"])
    model, extra = load_model(tmp_path, "diffusion")
    assert model.config.curriculum and model.config.curriculum_steps == 4 and int(model.steps_seen) == 4
    assert not extra["options"]["use_coarse"] and not (tmp_path / "coarse_targets.json").exists()
    assert DiffusionRefiner.load(tmp_path, panda).name == "diffusion"
    with pytest.raises(UnknownNameError, match="available: diffusion, residual"):
        train_refiner(demos, "heatmap", None, tmp_path, TINY)
