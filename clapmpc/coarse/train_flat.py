"""``clapmpc train flat``: train the flat baseline policy (:mod:`clapmpc.coarse.flat_policy`), resumably.

The model trains through the one loop (:func:`~clapmpc.coarse.train.train_model`: seeded batches,
warmup and cosine decay, validation, ``<out>/train/flat/`` holding the resumable state, metrics
and TensorBoard scalars) and is saved as ``<out>/flat.json`` + ``<out>/flat.safetensors``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from clapmpc.coarse.checkpoint import save_model
from clapmpc.coarse.flat_policy import FlatPolicyNet
from clapmpc.coarse.train import ProgressFn, TrainSettings, demo_files, train_model


def train_flat(
    data: str | Path | Sequence[str | Path],
    out: Path,
    settings: TrainSettings | None = None,
    progress: ProgressFn | None = None,
    stop_after: int | None = None,
) -> dict[str, Any]:
    """Train (or resume training) the flat policy on dense demonstrations and save it into ``out``.

    Raises:
        DatasetError: no demonstration files, or no dense samples in them.
        CheckpointError: ``out`` holds a training state of other settings, or an unreadable one.
    """
    s = (settings or TrainSettings()).resolved(FlatPolicyNet)
    torch.set_num_threads(s.threads)
    torch.manual_seed(s.seed)
    files = demo_files(data)
    prep = (lambda d, n: progress("prepare", d, n, {})) if progress else None
    task = FlatPolicyNet.training_data(files, out, s, prep)
    record = {"files": [str(f) for f in files]}
    run = train_model(task, s, out / "train" / FlatPolicyNet.name, progress, stop_after, record)
    result: dict[str, Any] = {"model": FlatPolicyNet.name, "step": run.step, "finished": run.finished,
                              "metrics": run.metrics}  # fmt: skip
    if run.finished:
        save_model(task.model, out, dict(task.extra, trained_steps=s.steps, train_seconds=run.seconds,
                                         data=record["files"]))  # fmt: skip
        result["seconds"] = run.seconds
    return result
