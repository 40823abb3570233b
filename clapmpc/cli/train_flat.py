"""`clapmpc train flat`: the flat baseline policy on the coarse stage's demonstrations."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from clapmpc.cli.app import console, positive_finite, train_app


@train_app.command("flat")
def train_flat_cmd(
    data: Annotated[str, typer.Option("--data", help="format-3 demonstration file(s) or folder(s), comma-separated")],
    out: Annotated[Path, typer.Option("--out", help="checkpoint folder (flat.json + flat.safetensors); resumes")],
    steps: Annotated[int | None, typer.Option("--steps", min=1, max=10_000_000, help="default: 2000")] = None,
    batch_size: Annotated[int | None, typer.Option("--batch-size", min=1, max=65_536)] = None,
    lr: Annotated[float | None, typer.Option("--lr", callback=positive_finite, help="learning rate (> 0)")] = None,
    seed: Annotated[int, typer.Option("--seed", min=0, max=2**31 - 1)] = 0,
    image_size: Annotated[int, typer.Option("--image-size", min=16, max=512, help="view side [px], × 8")] = 96,
    text_encoder: Annotated[
        str, typer.Option("--text-encoder", help="pretrained (frozen all-MiniLM-L6-v2) or trainable (hashed n-grams)")
    ] = "pretrained",
) -> None:
    """Train the flat policy (views + instruction + proprio → TCP chunk) on dense demonstrations."""
    from clapmpc.cli.train import _progress_bar
    from clapmpc.coarse.train import TrainSettings
    from clapmpc.coarse.train_flat import train_flat

    settings = TrainSettings(steps=steps, batch_size=batch_size, lr=lr, seed=seed, image_size=image_size,
                             text_encoder=text_encoder)  # fmt: skip
    with _progress_bar("flat") as show:
        result = train_flat(data, out, settings, show)
    shown = {k: round(v, 4) for k, v in result["metrics"].items() if k.startswith("val/")}
    console.print(f"flat: {result['step']} steps; {shown}; checkpoint in {out}")
