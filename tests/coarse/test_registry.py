"""The model registry and the contract every registered coarse model follows."""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from typing import Any

import pytest
import torch
from torch import nn

from clapmpc.coarse.contract import TrainDefaults
from clapmpc.coarse.registry import MODELS, config_class, model_class
from clapmpc.coarse.train import TrainSettings
from clapmpc.errors import ClapmpcError, UnknownNameError
from tests.coarse import refiner_batches, test_keypoint, test_macro_tokens, test_mask_grasp
from tests.coarse.synthetic_views import (
    TINY,
    scenes,
    single_thread,  # noqa: F401 (autouse fixture)
)


def _planner() -> tuple[nn.Module, dict[str, Any]]:
    from clapmpc.coarse.step_examples import StepExample
    from clapmpc.coarse.step_planner import StepPlanner, StepPlannerConfig
    from clapmpc.coarse.step_templates import DONE

    cfg = StepPlannerConfig(templates=(DONE, "grasp the {}"), text=TINY["text"])
    model = StepPlanner(cfg)
    examples = [StepExample("pick up the red block", (), "grasp the red block"), StepExample("stop", (), None)]
    return model, model.make_batch(examples)


def _refiner(cls_name: str) -> Callable[[], tuple[nn.Module, dict[str, Any]]]:
    def build() -> tuple[nn.Module, dict[str, Any]]:
        config = refiner_batches.SMALL_RESIDUAL if cls_name == "residual" else refiner_batches.SMALL_DIFFUSION
        return model_class(cls_name)(config), refiner_batches.toy_batch(2)

    return build


def _view_model(cls_name: str, module: Any) -> Callable[[], tuple[nn.Module, dict[str, Any]]]:
    def build() -> tuple[nn.Module, dict[str, Any]]:
        return model_class(cls_name)(module.SMALL), scenes(1, size=32, seed=5)

    return build


# a small model and a batch for every registered name; a new registration must add one here
EXAMPLES: dict[str, Callable[[], tuple[nn.Module, dict[str, Any]]]] = {
    "planner": _planner,
    "keypoint": _view_model("keypoint", test_keypoint),
    "keypoint_zoom": _view_model("keypoint_zoom", test_keypoint),
    "mask": _view_model("mask", test_mask_grasp),
    "tokens": _view_model("tokens", test_macro_tokens),
    "residual": _refiner("residual"),
    "diffusion": _refiner("diffusion"),
}


def test_every_registered_model_has_an_example() -> None:
    assert set(EXAMPLES) == set(MODELS)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_contract(name: str) -> None:
    torch.manual_seed(0)
    cls = model_class(name)
    assert cls.name == name
    model, batch = EXAMPLES[name]()
    assert isinstance(model, cls)
    assert callable(getattr(model, "predict", None))
    loss, metrics = model(batch)
    assert isinstance(loss, torch.Tensor) and loss.dim() == 0 and math.isfinite(loss.item())
    assert isinstance(metrics, dict) and metrics
    assert all(isinstance(k, str) and isinstance(v, float) for k, v in metrics.items())
    loss.backward()
    cfg_cls = config_class(cls)
    assert isinstance(model.config, cfg_cls)
    d = model.config.to_dict()
    assert cfg_cls.from_dict(d) == model.config
    assert cfg_cls.from_dict(d).to_dict() == d


@pytest.mark.parametrize("name", sorted(MODELS))
def test_training_contract(name: str) -> None:
    """Every registered model trains through the one loop: a data hook and sane defaults."""
    cls = model_class(name)
    hook = getattr(cls, "training_data", None)
    assert callable(hook) and list(inspect.signature(hook).parameters) == ["files", "out", "settings", "progress"]
    d = cls.train_defaults  # type: ignore[attr-defined]
    assert isinstance(d, TrainDefaults)
    assert isinstance(d.steps, int) and 100 <= d.steps <= 100_000
    assert isinstance(d.batch_size, int) and 1 <= d.batch_size <= 1024
    assert 1e-5 <= d.lr <= 1e-2
    s = TrainSettings().resolved(name)
    assert (s.steps, s.batch_size, s.lr) == (d.steps, d.batch_size, d.lr)
    mine = TrainSettings(steps=3, batch_size=2, lr=0.5).resolved(name)
    assert (mine.steps, mine.batch_size, mine.lr) == (3, 2, 0.5)


def test_unknown_name_lists_the_valid_ones() -> None:
    names = "diffusion, keypoint, keypoint_zoom, mask, planner, residual, tokens"
    with pytest.raises(UnknownNameError, match=f"available: {names}"):
        model_class("heatmap")


def test_lazy_targets_are_checked() -> None:
    with pytest.raises(ClapmpcError, match="cannot import"):
        model_class("x", {"x": "clapmpc.coarse.no_such_module:X"})
    with pytest.raises(ClapmpcError, match="has no attribute"):
        model_class("x", {"x": "clapmpc.coarse.keypoint:NoSuchClass"})
    with pytest.raises(ClapmpcError, match=r"expected 'package\.module:Attr'"):
        model_class("x", {"x": "clapmpc.coarse.keypoint.KeypointModel"})
    with pytest.raises(ClapmpcError, match=r"not a torch\.nn\.Module"):
        model_class("x", {"x": "clapmpc.coarse.keypoint:KeypointConfig"})
    with pytest.raises(ClapmpcError, match="has name 'keypoint'"):
        model_class("x", {"x": "clapmpc.coarse.keypoint:KeypointModel"})


def test_registry_imports_lazily() -> None:
    import subprocess
    import sys

    code = (
        "import sys, clapmpc.coarse.registry; print(any(m.startswith('clapmpc.coarse.keypoint') for m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
