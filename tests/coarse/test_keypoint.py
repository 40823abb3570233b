"""KeypointModel: shapes, overfitting a text-dependent synthetic task, alignment, heads, config."""

from __future__ import annotations

import math

import pytest
import torch

from clapmpc.coarse.keypoint import KeypointConfig, KeypointModel
from clapmpc.coarse.losses import info_nce
from clapmpc.errors import ConfigError, DatasetError, UnknownNameError
from clapmpc.schema import batch as K
from tests.coarse.synthetic_views import (
    TINY,
    module_fixtures,
    single_thread,  # noqa: F401 (autouse fixture)
)

SMALL = KeypointConfig(**TINY, yaw_bins=12, embed_dim=32)


data, trained = module_fixtures(KeypointModel, SMALL, seed=1, steps=150)


def test_forward_shapes_and_metrics(data: dict) -> None:
    torch.manual_seed(0)
    model = KeypointModel(SMALL)
    loss, metrics = model(data)
    assert loss.dim() == 0 and torch.isfinite(loss)
    assert all(isinstance(v, float) for v in metrics.values())
    assert {"heatmap_kl", "align_nce", "yaw_ce", "width_loss", "gripper_bce"} <= set(metrics)
    loss.backward()
    assert all(p.grad is not None for p in model.parameters() if p.requires_grad)
    pred = model.eval().predict(data[K.VIEWS], data[K.VALID], data[K.TEXT])
    b = len(data[K.TEXT])
    assert pred.heatmaps.shape == (b, 3, 32, 32)
    torch.testing.assert_close(pred.heatmaps.sum((-1, -2)), torch.ones(b, 3))
    assert pred.pixels.shape == (b, 3, 2)
    assert pred.yaw.shape == pred.width.shape == pred.gripper_closed.shape == pred.confidence.shape == (b,)
    assert ((pred.yaw >= 0) & (pred.yaw < math.pi)).all()
    assert ((pred.width >= 0) & (pred.width <= SMALL.max_width)).all()
    assert ((pred.confidence >= 0) & (pred.confidence <= 1)).all()


def test_overfits_a_text_dependent_task(trained: tuple[KeypointModel, list[float]], data: dict) -> None:
    model, losses = trained
    assert losses[-1] < losses[0] / 10, (losses[0], losses[-1])
    pred = model.predict(data[K.VIEWS], data[K.VALID], data[K.TEXT])
    # Each image appears with both blocks named: the keypoint follows the text in every view.
    err = (pred.pixels - data["centres"]).norm(dim=-1)
    assert err.max() <= 1.5, err
    centre = (pred.yaw / (math.pi / SMALL.yaw_bins) - 0.5).round().long()
    assert torch.equal(centre, data[K.YAW_BIN])
    torch.testing.assert_close(pred.width, data[K.WIDTH], atol=3e-3, rtol=0)
    assert torch.equal((pred.gripper_closed > 0.5).float(), data[K.GRIPPER_CLOSED])
    assert pred.confidence.min() > 0.3  # peaked maps, not the uniform map of an untrained model


def test_alignment_lower_for_matching_pairs(trained: tuple[KeypointModel, list[float]], data: dict) -> None:
    model, _ = trained
    with torch.no_grad():
        visual, text = model.alignment_embeddings(data[K.VIEWS], data[K.VALID], data[K.TEXT], data[K.TARGET_PIXELS])
    texts = data[K.TEXT]
    matching = info_nce(visual, text, texts, SMALL.temperature)
    perm = torch.roll(torch.arange(len(texts)), 1)  # pairs each view feature with the other block's text
    shuffled = info_nce(visual, text[perm], [texts[i] for i in perm], SMALL.temperature)
    assert matching < 0.5 * shuffled, (float(matching), float(shuffled))


def test_ignored_targets_do_not_count(data: dict) -> None:
    torch.manual_seed(0)
    model = KeypointModel(SMALL)
    batch = dict(data)
    batch[K.WIDTH] = torch.full_like(data[K.WIDTH], float("nan"))
    batch[K.GRIPPER_CLOSED] = torch.full_like(data[K.GRIPPER_CLOSED], float("nan"))
    batch[K.YAW_BIN] = torch.full_like(data[K.YAW_BIN], K.IGNORE_INDEX)
    del batch[K.TARGET_PIXELS]  # falls back to the heatmap argmax
    loss, metrics = model(batch)
    assert torch.isfinite(loss)
    assert metrics["width_loss"] == metrics["gripper_bce"] == metrics["yaw_ce"] == 0.0


def test_info_nce_treats_repeated_texts_as_positives() -> None:
    a = torch.eye(4)[[0, 0, 1, 2]]
    loss = info_nce(a, a, ["x", "x", "y", "z"], temperature=0.01)
    assert float(loss) < 1e-4  # identical texts with identical features are not pushed apart


def test_missing_keys_and_bad_shapes_are_named(data: dict) -> None:
    model = KeypointModel(SMALL)
    batch = {k: v for k, v in data.items() if k != K.HEATMAPS}
    with pytest.raises(DatasetError, match="heatmaps"):
        model(batch)
    batch = dict(data)
    batch[K.YAW_BIN] = data[K.YAW_BIN] + SMALL.yaw_bins
    with pytest.raises(DatasetError, match="yaw_bin holds"):
        model(batch)
    with pytest.raises(ConfigError, match="expected views"):
        model.predict(data[K.VIEWS][:, :2], data[K.VALID][:, :2], data[K.TEXT])


def test_config_validation_and_round_trip() -> None:
    assert KeypointConfig.from_dict(SMALL.to_dict()) == SMALL
    with pytest.raises(ConfigError, match="multiple of the patch size"):
        KeypointConfig(image_size=30)
    with pytest.raises(ConfigError, match="temperature"):
        KeypointConfig(temperature=0.0)
    with pytest.raises(ConfigError, match="unknown keys"):
        KeypointConfig.from_dict({"dims": 3})
    with pytest.raises(UnknownNameError, match="trainable"):
        KeypointConfig.from_dict({"text": {"kind": "bert"}})
