"""``clapmpc train coarse``: train one coarse model on demonstration files, resumably.

Each model trains into the same ``--out`` folder; together they form the learned planner's
checkpoint (``planner``, ``keypoint``, ``mask``, ``tokens``: ``<name>.json`` + ``<name>.safetensors``).
While training, ``<out>/train/<name>/`` holds the resumable state (weights, the optimizer's
moments and the step in one safetensors file with its digest, no pickle: see
:mod:`clapmpc.coarse.train_state`), ``metrics.jsonl`` and TensorBoard scalars. Batches are drawn
from a generator seeded by (seed, step), so a resumed run takes the very batches the
uninterrupted one would have.

Every registered model trains through the one loop, :func:`train_model`: the model class builds
itself and its data (``training_data``) and names its defaults (``train_defaults``), see
:mod:`clapmpc.coarse.contract`. The learned refiners (``residual``, ``diffusion``) are registered
models too; ``clapmpc train refiner`` (:mod:`clapmpc.policy.refiner_training`) adds the coarse
stage's targets to their folder and calls :func:`train_coarse`.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
from torch import nn

from clapmpc.coarse.checkpoint import save_model
from clapmpc.coarse.config import check_nonnegative, check_positive_int, check_probability
from clapmpc.coarse.contract import TrainDefaults, TrainingData
from clapmpc.coarse.registry import MODELS, model_class
from clapmpc.coarse.text import TEXT_KINDS
from clapmpc.coarse.train_state import load_state, save_state
from clapmpc.errors import ConfigError, DatasetError, UnknownNameError

ProgressFn = Callable[[str, int, int, dict[str, float]], None]
"""``progress(phase, done, total, metrics)``: ``"prepare"`` while data are prepared, ``"train"`` every step."""


@dataclass(frozen=True)
class TrainSettings:
    """Optimization settings; ``None`` (or 0) picks the model's default (its ``train_defaults``).

    Raises:
        ConfigError: a value out of range (the message names the field).
    """

    steps: int | None = None
    batch_size: int | None = None
    lr: float | None = None
    weight_decay: float = 1e-4
    warmup: int = 50
    seed: int = 0
    val_fraction: float = 0.1
    eval_every: int = 250
    save_every: int = 250
    image_size: int = 96
    threads: int = 1  # two threads are many times slower than one on this 2-core machine when it is busy
    text_encoder: str = "pretrained"  # the models' text encoder: "pretrained" (frozen MiniLM) or "trainable"

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name in ("steps", "batch_size", "warmup"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or isinstance(value, bool) or value < 0):
                raise ConfigError(f"{owner}.{name}: expected an integer ≥ 0, got {value!r}")
        if self.lr is not None:
            check_nonnegative(owner, lr=self.lr)
        check_nonnegative(owner, weight_decay=self.weight_decay)
        check_probability(owner, open_high=True, val_fraction=self.val_fraction)
        check_positive_int(owner, eval_every=self.eval_every, save_every=self.save_every, threads=self.threads)
        check_positive_int(owner, image_size=self.image_size)
        if self.text_encoder not in TEXT_KINDS:
            raise UnknownNameError("text encoder", self.text_encoder, TEXT_KINDS)
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise ConfigError(f"{owner}.seed: expected an integer, got {self.seed!r}")

    def resolved(self, model: str | type[nn.Module]) -> TrainSettings:
        """These settings with the unset ones taken from ``model``'s defaults (a registered name or a class)."""
        d = _defaults(model_class(model) if isinstance(model, str) else model)
        steps = self.steps if self.steps is not None else d.steps
        return replace(self, steps=steps, batch_size=self.batch_size or d.batch_size, lr=self.lr or d.lr)


def _defaults(cls: type[nn.Module]) -> TrainDefaults:
    defaults = getattr(cls, "train_defaults", None)
    if not isinstance(defaults, TrainDefaults):
        raise ConfigError(f"{cls.__name__}: no train_defaults (a TrainDefaults); it cannot be trained")
    return defaults


@dataclass
class TrainRun:
    """What :func:`train_model` did.

    Attributes:
        step: the step reached (``settings.steps`` when finished).
        finished: all steps are done (else it was stopped and can resume).
        metrics: those of the last step (with the validation ones where it validated).
        seconds: wall time of this call's steps [s].
    """

    step: int
    finished: bool
    metrics: dict[str, float] = field(default_factory=dict)
    seconds: float = 0.0


def demo_files(data: str | Path | Sequence[str | Path]) -> list[Path]:
    """Demonstration files: one file, a folder of ``*.h5``, or a comma-separated list of either.

    Raises:
        DatasetError: an item does not exist, or no file was found.
    """
    items = data.split(",") if isinstance(data, str) else [data] if isinstance(data, Path) else list(data)
    files: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            files += sorted(p.glob("*.h5"))
        elif p.is_file():
            files.append(p)
        else:
            raise DatasetError(f"{p}: no such demonstration file or folder")
    if not files:
        raise DatasetError(f"{data}: no demonstration files (*.h5) found")
    return files


def _lr(step: int, s: TrainSettings) -> float:
    assert s.lr is not None and s.steps is not None
    if step < s.warmup:
        return s.lr * (step + 1) / s.warmup
    t = (step - s.warmup) / max(1, s.steps - s.warmup)
    return s.lr * 0.5 * (1.0 + math.cos(math.pi * min(t, 1.0)))


@torch.no_grad()
def _validate(data: TrainingData, batch_size: int) -> dict[str, float]:
    data.model.eval()
    sums: dict[str, float] = {}
    count = 0
    for k in range(0, len(data.val), batch_size):
        idx = data.val[k : k + batch_size]
        loss, metrics = data.model(data.batch(idx))
        for name, value in {"loss": float(loss), **metrics}.items():
            sums[name] = sums.get(name, 0.0) + value * len(idx)
        count += len(idx)
    data.model.train()
    return {f"val/{k}": v / count for k, v in sums.items()} if count else {}


def train_model(
    data: TrainingData,
    settings: TrainSettings,
    folder: Path | None = None,
    progress: ProgressFn | None = None,
    stop_after: int | None = None,
    record: dict[str, Any] | None = None,
) -> TrainRun:
    """The one training loop: AdamW, a linear warmup then a cosine decay, seeded batches, validation.

    Step ``k`` trains on the batch drawn by a generator seeded with (seed, k), under torch's seed
    (seed, k) for dropout and augmentations, so the run does not depend on where it was resumed.

    Args:
        data: the model, built outside, and its data; the model is left in eval mode once finished.
        settings: the optimization settings; unset ones are the model's defaults.
        folder: where the resumable state, ``metrics.jsonl`` and TensorBoard scalars go (and a
            state there is resumed); None: nothing is written.
        progress: called every step with ``("train", done, steps, metrics)``.
        stop_after: end after that many steps of this call (the state is kept to resume from).
        record: what identifies the run beside the settings (the data files); a state saved with
            another record or other settings is not resumed.

    Raises:
        CheckpointError: the folder's state is unreadable or from other settings.
        ConfigError: the loss is not finite (the learning rate is too high).
    """
    net = data.model
    s = settings.resolved(type(net))
    assert s.steps is not None and s.batch_size is not None
    if not data.train:
        raise DatasetError(f"{type(net).__name__}: no training samples")
    opt = torch.optim.AdamW(net.parameters(), lr=s.lr or 1e-3, weight_decay=s.weight_decay)
    state = asdict(s) | (record or {})
    start = load_state(folder, net, opt, state) if folder is not None else 0
    writer = _tensorboard(folder / "tb") if folder is not None else None
    log = _open_log(folder)
    net.train()
    t0 = time.perf_counter()
    metrics: dict[str, float] = {}
    step = start
    try:
        for step in range(start, s.steps):
            if stop_after is not None and step - start >= stop_after:
                break
            metrics = _step(data, opt, s, step)
            if (step + 1) % s.eval_every == 0 or step + 1 == s.steps:
                metrics |= _validate(data, s.batch_size)
            _log(writer, log, step + 1, metrics)
            if folder is not None and (step + 1) % s.save_every == 0:
                save_state(folder, net, opt, step + 1, {"settings": state})
            if progress:
                progress("train", step + 1, s.steps, metrics)
        else:
            step = s.steps
    finally:
        if log is not None:
            log.close()
        if writer is not None:
            writer.close()
    if folder is not None:
        save_state(folder, net, opt, step, {"settings": state})
    finished = step >= s.steps
    if finished:
        net.eval()
    return TrainRun(step, finished, metrics, round(time.perf_counter() - t0, 1))


def _step(data: TrainingData, opt: torch.optim.Optimizer, s: TrainSettings, step: int) -> dict[str, float]:
    """One optimizer step on step ``step``'s batch; its metrics (loss, the model's, lr)."""
    assert s.batch_size is not None
    net = data.model
    for group in opt.param_groups:
        group["lr"] = _lr(step, s)
    gen = torch.Generator().manual_seed(s.seed * 1_000_003 + step)
    pick = torch.randint(len(data.train), (min(s.batch_size, len(data.train)),), generator=gen)
    torch.manual_seed(s.seed * 7_919 + step)  # dropout and augmentation draws
    loss, metrics = net(data.batch([data.train[i] for i in pick.tolist()]))
    if not torch.isfinite(loss):
        raise ConfigError(
            f"{getattr(net, 'name', type(net).__name__)}: the loss became {float(loss)} at step {step}; lower --lr"
        )
    opt.zero_grad(set_to_none=True)
    loss.backward()
    nn.utils.clip_grad_norm_(net.parameters(), 1.0)
    opt.step()
    return {"loss": float(loss.detach()), **metrics, "lr": opt.param_groups[0]["lr"]}


def train_coarse(
    data: str | Path | Sequence[str | Path],
    model: str,
    out: Path,
    settings: TrainSettings | None = None,
    progress: ProgressFn | None = None,
    stop_after: int | None = None,
) -> dict[str, Any]:
    """Train (or resume training) ``model`` on the demonstrations and save it into ``out``.

    ``progress(phase, done, total, metrics)`` is called while preparing data and every step.
    ``stop_after`` ends the run after that many steps of this call (to test resuming).

    Raises:
        UnknownNameError: ``model`` is not registered.
        DatasetError: no demonstration files, or nothing in them to train ``model`` on.
        CheckpointError: ``out`` holds a training state of other settings, or an unreadable one.
    """
    if model not in MODELS:
        raise UnknownNameError("model", model, list(MODELS))
    cls = model_class(model)
    s = (settings or TrainSettings()).resolved(cls)
    torch.set_num_threads(s.threads)
    torch.manual_seed(s.seed)
    files = demo_files(data)
    prep = (lambda d, n: progress("prepare", d, n, {})) if progress else None
    hook = getattr(cls, "training_data", None)
    if hook is None:
        raise ConfigError(f"{cls.__name__}: no training_data hook; it cannot be trained")
    task: TrainingData = hook(files, out, s, prep)
    record = {"files": [str(f) for f in files]}
    run = train_model(task, s, out / "train" / model, progress, stop_after, record)
    if not run.finished:  # stopped early: the state is kept to resume from
        return {"model": model, "step": run.step, "finished": False, "metrics": run.metrics}
    extra = dict(task.extra, trained_steps=s.steps, train_seconds=run.seconds)
    extra["data"] = record["files"]
    save_model(task.model, out, extra)
    return {"model": model, "step": run.step, "finished": True, "metrics": run.metrics, "seconds": run.seconds}


def _open_log(folder: Path | None) -> Any:
    if folder is None:
        return None
    folder.mkdir(parents=True, exist_ok=True)
    return (folder / "metrics.jsonl").open("a")


def _tensorboard(folder: Path) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # TensorBoard not installed: metrics.jsonl still has every scalar
        return None
    return SummaryWriter(str(folder))


def _log(writer: Any, log: Any, step: int, metrics: dict[str, float]) -> None:
    if writer is not None:
        for k, v in metrics.items():
            writer.add_scalar(k, v, step)
    if log is not None:
        log.write(json.dumps({"step": step, **metrics}) + "\n")
