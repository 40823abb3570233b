"""`clapmpc train`: train and score the learned coarse planner's models, and train the learned refiners."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.table import Table

from clapmpc.cli.app import console, finite, positive_finite, train_app, write_json

if TYPE_CHECKING:
    from clapmpc.coarse.train import ProgressFn


@train_app.command("coarse")
def train_coarse_cmd(
    data: Annotated[str, typer.Option("--data", help="demonstration file(s) or folder(s), comma-separated")],
    model: Annotated[str, typer.Option("--model", help="planner, keypoint, mask or tokens")],
    out: Annotated[Path, typer.Option("--out", help="checkpoint folder (shared by the models); resumes")],
    steps: Annotated[int | None, typer.Option("--steps", min=1, max=10_000_000, help="default: the model's")] = None,
    batch_size: Annotated[int | None, typer.Option("--batch-size", min=1, max=65_536)] = None,
    lr: Annotated[float | None, typer.Option("--lr", callback=positive_finite, help="learning rate (> 0)")] = None,
    seed: Annotated[int, typer.Option("--seed", min=0, max=2**31 - 1)] = 0,
    text_encoder: Annotated[
        str, typer.Option("--text-encoder", help="pretrained (frozen all-MiniLM-L6-v2) or trainable (hashed n-grams)")
    ] = "pretrained",
) -> None:
    """Train one coarse model on L1 demonstrations (progress, TensorBoard, validation, resume)."""
    from clapmpc.coarse.train import TrainSettings, train_coarse

    settings = TrainSettings(steps=steps, batch_size=batch_size, lr=lr, seed=seed, text_encoder=text_encoder)
    with _progress_bar(model) as show:
        result = train_coarse(data, model, out, settings, show)
    shown = {k: round(v, 4) for k, v in result["metrics"].items() if k.startswith("val/")}
    console.print(f"{model}: {result['step']} steps; {shown}; checkpoint in {out}")


@train_app.command("refiner")
def train_refiner_cmd(
    kind: Annotated[str, typer.Option("--kind", help="residual or diffusion")],
    data: Annotated[str, typer.Option("--data", help="format-3 demonstration file(s) or folder(s), comma-separated")],
    out: Annotated[Path, typer.Option("--out", help="refiner checkpoint folder (both refiners may share it); resumes")],
    coarse: Annotated[
        Path | None, typer.Option("--coarse", help="learned planner folder whose targets the refiner learns to correct")
    ] = None,
    steps: Annotated[int | None, typer.Option("--steps", min=1, max=10_000_000, help="default: the model's")] = None,
    batch_size: Annotated[int | None, typer.Option("--batch-size", min=1, max=65_536)] = None,
    lr: Annotated[float | None, typer.Option("--lr", callback=positive_finite, help="learning rate (> 0)")] = None,
    seed: Annotated[int, typer.Option("--seed", min=0, max=2**31 - 1)] = 0,
    augment: Annotated[int, typer.Option("--augment", min=0, max=1000, help="bootstrapped targets per key frame")] = 3,
    curriculum: Annotated[
        bool, typer.Option("--curriculum", help="diffusion: mix in predicted targets as training goes on")
    ] = False,
    curriculum_max: Annotated[float, typer.Option("--curriculum-max", min=0.0, max=1.0, callback=finite)] = 0.5,
) -> None:
    """Train a learned refiner on dense demonstrations (coarse targets first; progress, TensorBoard, resume)."""
    from clapmpc.coarse.refiner_data import RefinerOptions
    from clapmpc.coarse.train import TrainSettings
    from clapmpc.policy.refiner_training import train_refiner

    settings = TrainSettings(steps=steps, batch_size=batch_size, lr=lr, seed=seed)
    options = RefinerOptions(augment=augment, curriculum=curriculum, curriculum_max=curriculum_max)
    with _progress_bar(kind) as show:
        result = train_refiner(data, kind, coarse, out, settings, show, options)
    shown = {k: round(v, 4) for k, v in result["metrics"].items() if k.startswith("val/")}
    console.print(f"{kind}: {result['step']} steps; {shown}; checkpoint in {out}")


@contextmanager
def _progress_bar(name: str) -> Iterator[ProgressFn]:
    """A rich progress bar per phase (``coarse``, ``prepare``, ``train``) with the loss and validation loss."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    columns = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
               TimeRemainingColumn(), TextColumn("{task.fields[info]}"))  # fmt: skip
    with Progress(*columns, console=console) as bar:
        jobs: dict[str, Any] = {}

        def show(phase: str, done: int, total: int, metrics: dict[str, float]) -> None:
            if phase not in jobs:
                jobs[phase] = bar.add_task(f"{name}: {phase}", total=total, info="")
            keys = [k for k in ("loss", "val/loss") if k in metrics]
            bar.update(jobs[phase], completed=done, info=" ".join(f"{k} {metrics[k]:.3f}" for k in keys))

        yield show


@train_app.command("score")
def train_score_cmd(
    checkpoint: Annotated[Path, typer.Option("--checkpoint", help="learned planner folder")],
    data: Annotated[str, typer.Option("--data", help="demonstration file(s) or folder(s), any levels")],
    json_path: Annotated[Path | None, typer.Option("--json", help="also write the metrics as JSON")] = None,
) -> None:
    """Offline metrics per level: step/plan accuracy, keypoint error [cm], mask IoU, token accuracy."""
    from clapmpc.coarse.metrics import score_checkpoint
    from clapmpc.coarse.train import demo_files

    metrics = score_checkpoint(checkpoint, demo_files(data), checkpoint / "cache")
    columns = ["step_acc", "plan_acc", "ordered_plan_acc", "keypoint_cm_mean", "keypoint_cm_median", "mask_iou",
               "token_acc"]  # fmt: skip
    shown = [c for c in columns if any(c in m for m in metrics.values())]
    table = Table("level", *shown, title=f"coarse metrics of {checkpoint}")
    for level, m in sorted(metrics.items()):
        table.add_row(level, *(f"{m[c]:.3f}" if c in m else "-" for c in shown))
    console.print(table)
    if json_path is not None:
        write_json(json_path, metrics)
