"""Training the coarse models: resumable and deterministic, and end to end into a learned episode."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from clapmpc.coarse.checkpoint import load_model
from clapmpc.coarse.contract import TrainingData
from clapmpc.coarse.mask_grasp import MaskGraspModel
from clapmpc.coarse.templates import template_key
from clapmpc.coarse.train import TrainSettings, demo_files, train_coarse, train_model
from clapmpc.errors import CheckpointError, ClapmpcError, ConfigError, DatasetError, UnknownNameError
from clapmpc.eval.collect import collect
from tests.coarse import test_mask_grasp
from tests.coarse.synthetic_views import scenes

TINY = TrainSettings(steps=4, batch_size=4, eval_every=2, save_every=2, image_size=32, threads=1, val_fraction=0.4)


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("demos")
    collect("press_button", "panda", "L1", 3, folder / "press_button.h5")
    collect("put_on", "panda", "L1", 2, folder / "put_on.h5")
    return folder


def _weights(folder: Path) -> dict[str, torch.Tensor]:
    return {k: v for k, v in load_file(str(folder / "state.safetensors")).items() if k.startswith("model/")}


def test_resumed_training_takes_the_same_steps(demos: Path, tmp_path: Path) -> None:
    whole = train_coarse(demos, "keypoint", tmp_path / "whole", TINY)
    assert whole["finished"] and whole["step"] == 4
    part = train_coarse(demos, "keypoint", tmp_path / "split", TINY, stop_after=2)  # interrupted after 2 steps
    assert not part["finished"] and part["step"] == 2
    assert not (tmp_path / "split" / "keypoint.json").exists()
    rest = train_coarse(demos, "keypoint", tmp_path / "split", TINY)
    assert rest["finished"]
    a, b = _weights(tmp_path / "whole" / "train" / "keypoint"), _weights(tmp_path / "split" / "train" / "keypoint")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    lines = (tmp_path / "split" / "train" / "keypoint" / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 4 and '"val/loss"' in lines[1]
    _, extra = load_model(tmp_path / "whole", "keypoint")
    assert "press" in extra["templates"] and extra["templates"]["press"]["primitive"] == "press"
    assert extra["templates"]["grasp"]["top_down"] and extra["templates"]["place it"]["keep_rotation"]


def test_resume_with_other_settings_is_refused(demos: Path, tmp_path: Path) -> None:
    train_coarse(demos, "keypoint", tmp_path, TINY, stop_after=2)
    with pytest.raises(CheckpointError, match="other settings"):
        train_coarse(demos, "keypoint", tmp_path, TrainSettings(steps=4, batch_size=8, image_size=32))


def test_bad_inputs(tmp_path: Path) -> None:
    with pytest.raises(UnknownNameError, match="planner"):
        train_coarse(tmp_path, "magic", tmp_path / "out", TINY)
    with pytest.raises(DatasetError, match=r"no demonstration files"):
        demo_files(tmp_path)
    with pytest.raises(DatasetError, match=r"missing\.h5: no such demonstration file"):
        demo_files(tmp_path / "missing.h5")
    (tmp_path / "broken.h5").write_bytes(b"not hdf5 at all")
    with pytest.raises(ClapmpcError, match=r"broken\.h5"):
        train_coarse(tmp_path / "broken.h5", "planner", tmp_path / "out", TINY)


def test_bad_settings_name_the_field() -> None:
    with pytest.raises(ConfigError, match=r"TrainSettings\.eval_every: expected a positive integer"):
        TrainSettings(eval_every=0)
    with pytest.raises(ConfigError, match=r"TrainSettings\.val_fraction: expected a probability in \[0, 1\)"):
        TrainSettings(val_fraction=1.0)
    with pytest.raises(ConfigError, match=r"TrainSettings\.steps"):
        TrainSettings(steps=-1)


def _synthetic(seed: int = 0) -> TrainingData:
    """A tiny mask model on 8 synthetic samples (6 to train on, 2 to validate)."""
    torch.manual_seed(seed)
    model = MaskGraspModel(test_mask_grasp.SMALL)
    data = scenes(4, size=32, seed=2)

    def batch(indices: list[int]) -> dict:
        return {k: [v[i] for i in indices] if isinstance(v, list) else v[indices] for k, v in data.items()}

    return TrainingData(model, list(range(6)), [6, 7], batch, {})


def test_the_one_loop_is_deterministic_and_resumes(tmp_path: Path) -> None:
    settings = TrainSettings(steps=4, batch_size=3, warmup=2, eval_every=2, save_every=2, threads=1)
    whole = _synthetic()
    run = train_model(whole, settings)
    assert run.finished and run.step == 4 and "val/loss" in run.metrics and not whole.model.training
    assert not any(tmp_path.iterdir())  # no folder: nothing written
    part = _synthetic()
    assert not train_model(part, settings, tmp_path, stop_after=3).finished
    rest = _synthetic(seed=1)  # other initial weights: the resumed state replaces them
    assert train_model(rest, settings, tmp_path).step == 4
    a, b = whole.model.state_dict(), rest.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert len((tmp_path / "metrics.jsonl").read_text().splitlines()) == 4
    with pytest.raises(CheckpointError, match="other settings"):
        train_model(_synthetic(), TrainSettings(steps=4, batch_size=2, threads=1), tmp_path)


def test_template_keys() -> None:
    assert template_key("grasp the red block") == "grasp"
    assert template_key("place it on the blue block") == "place it"
    assert template_key("pull the drawer handle") == "pull"
    assert template_key("lift it") == "lift it"


def test_collect_train_and_run_a_learned_episode(demos: Path, tmp_path: Path) -> None:
    from clapmpc.eval.episode import run_episode
    from clapmpc.eval.planners import planner_factory
    from clapmpc.robot.model import RobotModel
    from clapmpc.sim.task_spec import find_family

    for model in ("planner", "keypoint", "keypoint_zoom", "mask", "tokens"):  # a planner sure enough to act
        assert train_coarse(demos, model, tmp_path, replace(TINY, steps=60) if model == "planner" else TINY)["finished"]
    robot = RobotModel.from_name("panda")
    rec = run_episode(find_family("press_button"), robot, 0, 0, planner_factory("learned", str(tmp_path), robot))
    assert rec.planner == "learned" and rec.coarse_calls >= 1 and rec.ticks > 0
    assert rec.success or rec.failure  # four training steps: it may well fail, but it must say how

    token_planner = planner_factory("tokens", str(tmp_path), robot)
    tokens = run_episode(find_family("press_button"), robot, 0, 0, token_planner)
    assert tokens.planner == "tokens" and tokens.coarse_calls >= 2  # token mode re-plans every K·H ticks
    assert all(s["primitive"] == "reach" for s in tokens.steps)


def test_a_drawer_pull_is_one_decision_taught_by_the_pull(tmp_path: Path) -> None:
    """The oracle moves to a posture before a pull, under the pull's step text: one decision, the pull's label."""
    import numpy as np

    from clapmpc.coarse.dataset import PreparedKeyframes
    from clapmpc.coarse.templates import template_table
    from clapmpc.data.reader import KeyframeDataset
    from clapmpc.robot.model import RobotModel

    path = tmp_path / "open_drawer.h5"
    collect("open_drawer", "panda", "L1", 2, path)
    ds = KeyframeDataset(path)
    data = PreparedKeyframes.build([path], None, 32, None)
    assert len(ds) == 4 and ds.action_of == [1, 1, 3, 3]  # posture, pull; posture, pull
    assert len(data) == 2 and data.texts["primitive"] == ["pull", "pull"]
    home = RobotModel.from_name("panda").tcp_pose(ds[0]["q"].numpy(), float(ds[0]["gripper"]))
    assert np.allclose(data.tensors["T_now"][0].double().numpy(), home, atol=1e-5)  # seen from the step's start
    assert torch.allclose(data.tensors["T_world_tcp"][0], ds[1]["T_world_tcp"].float())  # done as the pull
    pull = template_table(data)["pull"]
    assert pull["primitive"] == "pull" and pull["direction"][0] < -0.9 and pull["distance"] > 0.1
    R = np.asarray(pull["rotation"])  # sideways: a demonstrated rotation, its tool axis into the cabinet (+x)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and R[0, 2] > 0.9
    assert pull["rotations"][0] == pull["rotation"] and all(np.asarray(r)[0, 2] > 0.8 for r in pull["rotations"])
    assert template_table(data)["pull"]["rotations"] == pull["rotations"]  # deterministic
    assert pull["offset_spread"] > 0.01  # not a move relative to the TCP


def _damage(path: Path, how: str) -> None:
    data = bytearray(path.read_bytes())
    if how == "truncate":
        data = data[: len(data) // 2]
    else:
        data[len(data) - 5] ^= 0x10  # inside the last tensor's bytes: still a readable safetensors file
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("how", ["truncate", "flip"])
def test_a_damaged_training_state_is_a_one_line_error(tmp_path: Path, how: str) -> None:
    settings = TrainSettings(steps=4, batch_size=3, warmup=2, eval_every=2, save_every=2, threads=1)
    assert not train_model(_synthetic(), settings, tmp_path, stop_after=2).finished
    _damage(tmp_path / "state.safetensors", how)
    with pytest.raises(CheckpointError, match=r"state\.safetensors: damaged training state .*delete .* to start over"):
        train_model(_synthetic(), settings, tmp_path)


def test_a_damaged_cache_is_prepared_again_with_a_warning(demos: Path, tmp_path: Path) -> None:
    from clapmpc.coarse.dataset import PreparedKeyframes
    from clapmpc.coarse.integrity import CacheWarning

    files = [demos / "press_button.h5"]
    first = PreparedKeyframes.build(files, tmp_path, 32, None)
    (meta,) = tmp_path.glob("*.json")
    (tensors,) = tmp_path.glob("*.safetensors")
    for damaged in (meta, tensors):
        _damage(damaged, "flip")
        with pytest.warns(CacheWarning, match=r"damaged cache .*preparing it again"):
            again = PreparedKeyframes.build(files, tmp_path, 32, None)
        assert again.texts == first.texts and again.tensors.keys() == first.tensors.keys()
        for key, value in first.tensors.items():  # the very same tensors (NaN where no label applies)
            torch.testing.assert_close(again.tensors[key], value, rtol=0, atol=0, equal_nan=True)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", CacheWarning)  # a whole cache is read back without a warning
        PreparedKeyframes.build(files, tmp_path, 32, None)


def test_damaged_coarse_targets_are_predicted_again_with_a_warning(
    demos: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import clapmpc.policy.refiner_training as rt
    from clapmpc.coarse.integrity import CacheWarning

    calls: list[int] = []

    def predict(files: object, *args: object) -> dict:
        calls.append(1)
        return {"f": {"demo_0": {}}}

    monkeypatch.setattr(rt, "predict_coarse_targets", predict)
    (tmp_path / "coarse").mkdir()
    files = [demos / "press_button.h5"]
    assert rt.coarse_targets(files, tmp_path / "coarse", tmp_path) == {"f": {"demo_0": {}}}
    assert rt.coarse_targets(files, tmp_path / "coarse", tmp_path) and len(calls) == 1  # kept
    path = tmp_path / "coarse_targets.json"
    path.write_text(path.read_text().replace("demo_0", "demo_9"))
    with pytest.warns(CacheWarning, match=r"coarse_targets\.json: damaged cache"):
        assert rt.coarse_targets(files, tmp_path / "coarse", tmp_path) == {"f": {"demo_0": {}}}
    assert len(calls) == 2
