"""What every registered coarse model offers the one training loop (:func:`clapmpc.coarse.train.train_model`).

Besides the model contract of :mod:`clapmpc.coarse.registry`, a trainable model class has

* ``train_defaults: ClassVar[TrainDefaults]``: the steps, learning rate and batch size it trains
  with when the settings leave them unset;
* ``training_data(files, out, settings, progress) -> TrainingData`` (a classmethod): the model built
  for the demonstration files, the train and validation indices, how to make a batch of indices,
  and the ``extra`` its checkpoint keeps.

This module is light (no data reading, no training) so the model modules can import it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from torch import nn

Progress = Callable[[int, int], None]
"""``progress(done, total)`` while data are prepared."""


@dataclass(frozen=True)
class TrainDefaults:
    """A model's training settings where :class:`~clapmpc.coarse.train.TrainSettings` leaves them ``None``.

    Attributes:
        steps: optimizer steps.
        lr: peak learning rate (cosine schedule after a linear warmup).
        batch_size: samples per step.
    """

    steps: int = 1500
    lr: float = 1e-3
    batch_size: int = 16


@dataclass
class TrainingData:
    """A model ready to train and the data it trains on.

    Attributes:
        model: the freshly built model.
        train: indices of the training samples.
        val: indices of the validation samples (never from a training demonstration).
        batch: indices → a batch for ``model(batch)``.
        extra: JSON-safe data saved beside the config in the checkpoint (the step-template table,
            the token codec …).
    """

    model: nn.Module
    train: list[int]
    val: list[int]
    batch: Callable[[Sequence[int]], dict[str, Any]]
    extra: dict[str, Any]
