"""The residual refiner's network: it learns from the map, its output is bounded, its checkpoints round-trip."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from clapmpc.coarse.checkpoint import load_model, save_model
from clapmpc.coarse.refiner_residual import ResidualConfig, ResidualRefinerNet
from clapmpc.errors import CheckpointError, ConfigError, DatasetError
from clapmpc.schema import batch as K
from tests.coarse.refiner_batches import SMALL_RESIDUAL, extreme_inputs, overfit, toy_batch
from tests.coarse.synthetic_views import single_thread  # noqa: F401 (autouse fixture)


def test_it_overfits_a_tiny_batch() -> None:
    torch.manual_seed(0)
    model = ResidualRefinerNet(SMALL_RESIDUAL)
    batch = toy_batch(8)
    losses = overfit(model, batch, 200)
    assert losses[-1] < losses[0] / 10, (losses[0], losses[-1])
    _, metrics = model(batch)
    assert metrics["key_err_refined_cm"] < 0.3 * metrics["key_err_coarse_cm"]


def test_the_output_is_bounded_whatever_the_input() -> None:
    torch.manual_seed(0)
    model = ResidualRefinerNet(SMALL_RESIDUAL)
    with torch.no_grad():  # weights far from their start, so the net saturates
        for p in model.parameters():
            p.add_(torch.randn_like(p))
    model.eval()
    maps, intents = extreme_inputs()
    out = model.predict(maps, intents, ["grasp the red block", "", "x" * 500, "place it"])
    bounds = torch.tensor(SMALL_RESIDUAL.bounds)
    assert out.shape == (4, 5) and torch.isfinite(out).all() and (out.abs() <= bounds + 1e-7).all()
    assert math.isclose(SMALL_RESIDUAL.bounds[3], math.radians(10.0)) and SMALL_RESIDUAL.bounds[0] == 0.03


def test_a_checkpoint_round_trips_exactly_and_a_tampered_one_is_refused(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = ResidualRefinerNet(SMALL_RESIDUAL)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    model.eval()
    batch = toy_batch(3)
    save_model(model, tmp_path, {"options": {"augment": 3}})
    loaded, extra = load_model(tmp_path, "residual")
    assert isinstance(loaded, ResidualRefinerNet) and extra == {"options": {"augment": 3}}
    a = model.predict(batch[K.LOCAL_MAP], batch[K.INTENT], batch[K.TEXT])
    b = loaded.predict(batch[K.LOCAL_MAP], batch[K.INTENT], batch[K.TEXT])
    assert torch.equal(a, b)
    weights = tmp_path / "residual.safetensors"
    data = bytearray(weights.read_bytes())
    data[-3] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="SHA-256"):
        load_model(tmp_path, "residual")
    save_model(model, tmp_path)
    manifest = json.loads((tmp_path / "residual.json").read_text())
    manifest["config"]["hidden"] = 64
    (tmp_path / "residual.json").write_text(json.dumps(manifest))
    with pytest.raises(CheckpointError, match="does not match"):
        load_model(tmp_path, "residual")


def test_bad_configs_and_batches_are_named() -> None:
    with pytest.raises(ConfigError, match=r"ResidualConfig\.max_shift"):
        ResidualConfig(max_shift=0.0)
    with pytest.raises(ConfigError, match=r"ResidualConfig\.conv"):
        ResidualConfig(conv=(6,))
    model = ResidualRefinerNet(SMALL_RESIDUAL)
    batch = toy_batch(2)
    with pytest.raises(DatasetError, match="lacks key 'residual'"):
        model({k: v for k, v in batch.items() if k != K.RESIDUAL})
    with pytest.raises(DatasetError, match=r"expected local_map \(B, 5, 32, 32\)"):
        model({**batch, K.LOCAL_MAP: batch[K.LOCAL_MAP][:, :3]})
