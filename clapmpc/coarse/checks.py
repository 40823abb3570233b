"""Checks of the batches a coarse model is given: a typed error naming the model, the key and the expected shape."""

from __future__ import annotations

from typing import Any

import torch

from clapmpc.coarse.config import CHANNELS, VIEWS
from clapmpc.errors import ConfigError, DatasetError


def require_keys(batch: dict[str, Any], keys: tuple[str, ...], model: str) -> None:
    """Raise :class:`DatasetError` naming the keys ``model`` needs that ``batch`` lacks."""
    missing = [k for k in keys if k not in batch]
    if missing:
        raise DatasetError(f"batch for model {model!r} lacks keys {missing}; it has {sorted(batch)}")


def check_classes(model: str, key: str, target: torch.Tensor, classes: int) -> None:
    """Raise :class:`DatasetError` unless every class id lies in [0, classes) or is IGNORE_INDEX (-1)."""
    bad = (target != -1) & ((target < 0) | (target >= classes))
    if bool(bad.any()):
        raise DatasetError(
            f"batch for model {model!r}: {key} holds {target[bad][0].item()}; expected ids in [0, {classes}) "
            "or -1 (ignored); do the labels and the model config use the same number of classes?"
        )


def check_views(model: str, views: torch.Tensor, valid: torch.Tensor, size: int) -> None:
    """Raise :class:`ConfigError` unless views is (B, 3, 7, S, S) and valid (B, 3, S, S) with S = ``size``."""
    b = views.shape[0] if views.dim() else 0
    if views.shape != (b, VIEWS, CHANNELS, size, size) or valid.shape != (b, VIEWS, size, size):
        raise ConfigError(
            f"{model}: expected views (B, 3, 7, {size}, {size}) and valid (B, 3, {size}, {size}) "
            f"(the config's image_size is {size}), got {tuple(views.shape)} and {tuple(valid.shape)}"
        )
