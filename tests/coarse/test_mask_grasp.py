"""MaskGraspModel: shapes, deep supervision, overfitting the text-named object, best grasp, config."""

from __future__ import annotations

import math

import pytest
import torch

from clapmpc.coarse.mask_grasp import MaskGraspConfig, MaskGraspModel
from clapmpc.errors import ConfigError, DatasetError
from clapmpc.schema import batch as K
from tests.coarse.synthetic_views import (
    TINY,
    module_fixtures,
    single_thread,  # noqa: F401 (autouse fixture)
)

SMALL = MaskGraspConfig(**TINY)


data, trained = module_fixtures(MaskGraspModel, SMALL, seed=2, steps=200)


def test_forward_shapes_and_refinement_starts_at_coarse(data: dict) -> None:
    torch.manual_seed(0)
    model = MaskGraspModel(SMALL)
    coarse, refined = model._run(data[K.VIEWS], data[K.VALID], data[K.TEXT])
    b = len(data[K.TEXT])
    assert coarse.shape == refined.shape == (b, 5, 32, 32)
    torch.testing.assert_close(coarse, refined)  # the residual head starts at zero
    loss, metrics = model(data)
    assert loss.dim() == 0 and torch.isfinite(loss)
    assert {"coarse_mask_bce", "coarse_grasp_l1", "mask_bce", "grasp_l1", "mask_iou"} <= set(metrics)
    assert all(isinstance(v, float) for v in metrics.values())
    loss.backward()
    assert all(p.grad is not None for p in model.parameters() if p.requires_grad)
    pred = model.eval().predict(data[K.VIEWS], data[K.VALID], data[K.TEXT])
    assert pred.mask.shape == (b, 32, 32) and pred.grasp.shape == (b, 4, 32, 32)
    assert pred.pixel.shape == (b, 2)
    assert ((pred.mask >= 0) & (pred.mask <= 1)).all()
    assert (pred.grasp[:, 1:3].abs() <= 1).all()
    assert ((pred.yaw >= 0) & (pred.yaw < math.pi)).all()


def test_grasp_loss_only_where_weighted(data: dict) -> None:
    torch.manual_seed(0)
    model = MaskGraspModel(SMALL).eval()  # no text-encoder dropout: both passes see the same net
    batch = dict(data)
    noisy = data[K.GRASP].clone()
    noisy[(data[K.GRASP_WEIGHT] == 0)[:, None].expand_as(noisy)] = 5.0  # unreachable values off the object
    batch[K.GRASP] = noisy
    _, m1 = model(data)
    _, m2 = model(batch)
    assert m1["grasp_l1"] == pytest.approx(m2["grasp_l1"])


def test_overfits_the_named_object(trained: tuple[MaskGraspModel, list[float]], data: dict) -> None:
    model, losses = trained
    assert losses[-1] < losses[0] / 10, (losses[0], losses[-1])
    pred = model.predict(data[K.VIEWS], data[K.VALID], data[K.TEXT])
    truth = data[K.MASK] > 0.5
    guess = pred.mask > 0.5
    iou = (guess & truth).flatten(1).sum(-1) / (guess | truth).flatten(1).sum(-1)
    assert iou.min() > 0.8, iou  # the same image with the other block named gives the other mask
    r, c = pred.pixel[:, 0].long(), pred.pixel[:, 1].long()
    assert truth[torch.arange(len(r)), r, c].all()  # the best grasp lies on the named object
    assert (pred.pixel - data["centres"][:, 0]).norm(dim=-1).max() <= 2.0
    dyaw = torch.remainder(pred.yaw - data["yaw"] + math.pi / 2, math.pi) - math.pi / 2
    assert dyaw.abs().max() < 0.15, dyaw
    torch.testing.assert_close(pred.width / SMALL.max_width, data[K.GRASP][:, 3, 0, 0], atol=0.05, rtol=0)


def test_predict_falls_back_when_nothing_passes_the_threshold(data: dict) -> None:
    torch.manual_seed(0)
    model = MaskGraspModel(SMALL).eval()
    with torch.no_grad():
        model.refine_out.proj.bias.view(5, 16)[0] = -20.0  # every mask probability ≈ 0
    pred = model.predict(data[K.VIEWS], data[K.VALID], data[K.TEXT])
    assert (pred.mask < 0.5).all()
    assert torch.isfinite(pred.yaw).all() and torch.isfinite(pred.width).all()


def test_missing_keys_and_config_errors(data: dict) -> None:
    model = MaskGraspModel(SMALL)
    with pytest.raises(DatasetError, match="grasp_weight"):
        model({k: v for k, v in data.items() if k != K.GRASP_WEIGHT})
    assert MaskGraspConfig.from_dict(SMALL.to_dict()) == SMALL
    cfg = MaskGraspConfig(mask_pos_weight=3.0)
    assert MaskGraspConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match="mask_threshold"):
        MaskGraspConfig(mask_threshold=1.0)
    with pytest.raises(ConfigError, match="stem: 6 is not a multiple of 4"):
        MaskGraspConfig(stem=6)
    with pytest.raises(ConfigError, match="divisible by heads"):
        MaskGraspConfig(dim=30, heads=4)
