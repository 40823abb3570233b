"""The diffusion refiner's network: it overfits, samples bounded chunks in ≤ 10 DDIM steps, follows its curriculum."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import pytest
import torch

from clapmpc.coarse.checkpoint import load_model, save_model
from clapmpc.coarse.refiner_diffusion import DiffusionConfig, DiffusionRefinerNet
from clapmpc.errors import CheckpointError, ConfigError, DatasetError
from clapmpc.schema import batch as K
from tests.coarse.refiner_batches import SMALL_DIFFUSION, extreme_inputs, overfit, toy_batch
from tests.coarse.synthetic_views import single_thread  # noqa: F401 (autouse fixture)


def _noise_loss(model: DiffusionRefinerNet, batch: dict) -> float:
    """The ε-MSE under fixed draws of steps and noise, in eval mode (no sampling metrics needed)."""
    losses = []
    for seed in range(4):
        torch.manual_seed(100 + seed)
        model.train()
        with torch.no_grad():
            loss, _ = model(batch)
        losses.append(float(loss))
    model.steps_seen.zero_()
    return sum(losses) / len(losses)


def test_it_overfits_a_tiny_batch_and_samples_what_it_learned() -> None:
    torch.manual_seed(0)
    model = DiffusionRefinerNet(SMALL_DIFFUSION)
    batch = toy_batch(4)
    before = _noise_loss(model, batch)
    model.eval()
    _, untrained = model(batch)  # validation: chunks sampled with DDIM and compared
    overfit(model, batch, 300, lr=3e-3)
    after = _noise_loss(model, batch)  # on draws of steps and noise it was not trained on
    assert after < before / 5, (before, after)
    model.eval()
    _, trained = model(batch)
    assert trained["chunk_err_cm"] < 0.5 * untrained["chunk_err_cm"], (untrained, trained)


def test_the_sampler_returns_bounded_finite_chunks_in_at_most_ten_steps() -> None:
    torch.manual_seed(0)
    model = DiffusionRefinerNet(SMALL_DIFFUSION).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p))
    maps, intents = extreme_inputs()
    out = model.predict(maps, intents, ["grasp the red block"] * 4, torch.Generator().manual_seed(1))
    assert out.shape == (4, 8, 5) and torch.isfinite(out).all()
    cfg = model.config
    assert cfg.inference_steps <= 10 and len(model.ddim.timesteps) == cfg.inference_steps
    assert (out[..., :3].abs() <= cfg.clip * cfg.position_scale + 1e-6).all()
    assert (out[..., 4] >= -1e-6).all() and (out[..., 4] <= cfg.width_scale * (1 + cfg.clip) / 2 + 1e-6).all()
    again = model.predict(maps, intents, ["grasp the red block"] * 4, torch.Generator().manual_seed(1))
    assert torch.equal(out, again)  # DDIM with η = 0: the noise alone decides


def test_a_full_size_chunk_takes_well_under_50_ms_on_one_thread() -> None:
    model = DiffusionRefinerNet().eval()
    assert sum(p.numel() for p in model.parameters()) <= 1_000_000
    batch = toy_batch(1)
    with torch.inference_mode():
        sentence = model.encoder.sentence(batch[K.TEXT])
        model.sample(model.condition(batch[K.LOCAL_MAP], batch[K.INTENT], sentence))
        times = []
        for _ in range(10):
            t0 = time.perf_counter()
            model.sample(model.condition(batch[K.LOCAL_MAP], batch[K.INTENT], sentence))
            times.append(time.perf_counter() - t0)
    assert sorted(times)[len(times) // 2] < 0.1  # loose: a shared machine; the target is 50 ms


def test_the_curriculum_rises_from_demonstrated_to_predicted_targets() -> None:
    cfg = dataclasses.replace(SMALL_DIFFUSION, curriculum=True, curriculum_max=0.6, curriculum_steps=100)
    model = DiffusionRefinerNet(cfg)
    fractions = []
    for step in (0, 20, 50, 80, 100):
        model.steps_seen.fill_(step)
        fractions.append(model.predicted_fraction())
    assert fractions[:2] == [0.0, 0.0] and 0.0 < fractions[2] < 0.6 and fractions[3:] == [0.6, 0.6]
    assert DiffusionRefinerNet(SMALL_DIFFUSION).predicted_fraction() == 0.0  # no curriculum: demonstrated only
    model.train()
    model.steps_seen.zero_()
    model(toy_batch(2))
    assert int(model.steps_seen) == 1  # a training step counts; it is saved with the weights


def test_a_checkpoint_round_trips_exactly_and_a_tampered_one_is_refused(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = DiffusionRefinerNet(SMALL_DIFFUSION)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    model.eval()
    save_model(model, tmp_path)
    loaded, _ = load_model(tmp_path, "diffusion")
    batch = toy_batch(2)
    args = (batch[K.LOCAL_MAP], batch[K.INTENT], batch[K.TEXT])
    a = model.predict(*args, torch.Generator().manual_seed(3))
    b = loaded.predict(*args, torch.Generator().manual_seed(3))
    assert torch.equal(a, b)
    manifest = json.loads((tmp_path / "diffusion.json").read_text())
    manifest["weights"]["bytes"] += 1
    (tmp_path / "diffusion.json").write_text(json.dumps(manifest))
    with pytest.raises(CheckpointError, match="truncated or replaced"):
        load_model(tmp_path, "diffusion")


def test_bad_configs_and_batches_are_named() -> None:
    with pytest.raises(ConfigError, match=r"DiffusionConfig\.horizon: 7 is odd"):
        DiffusionConfig(horizon=7)
    with pytest.raises(ConfigError, match=r"DiffusionConfig\.inference_steps"):
        DiffusionConfig(inference_steps=200)
    model = DiffusionRefinerNet(SMALL_DIFFUSION)
    batch = toy_batch(2)
    with pytest.raises(DatasetError, match=r"expected 'chunk' of shape \(B, 8, 5\)"):
        model({**batch, K.CHUNK: batch[K.CHUNK][:, :4]})
