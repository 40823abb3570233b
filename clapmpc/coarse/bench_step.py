"""Benchmark: forward + backward time of one training step of each view head at its default config.

    from clapmpc.coarse.bench_step import run_bench
    run_bench(threads=2, batch=16, steps=12, json_path=Path("bench_step.json"))

Random inputs of the right shapes (the time does not depend on the values). Wall time per step
(min and median over the timed steps) and, with one thread, process CPU time (less sensitive to
other load on a shared machine). No optimizer step is included.
"""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from clapmpc.coarse.registry import model_class
from clapmpc.errors import ConfigError
from clapmpc.schema import batch as K

VIEW_MODELS = ("keypoint", "mask", "tokens")


def random_batch(config: Any, batch: int, seed: int = 0) -> dict[str, Any]:
    """Inputs and targets of every view head for a config's image size (and tokens shape, if any)."""
    g = torch.Generator().manual_seed(seed)
    s = config.image_size
    heat = torch.rand(batch, 3, s, s, generator=g)
    colours = ("red", "green", "blue", "yellow")
    out: dict[str, Any] = {
        K.VIEWS: torch.rand(batch, 3, 7, s, s, generator=g),
        K.VALID: torch.rand(batch, 3, s, s, generator=g) > 0.1,
        K.TEXT: [f"pick up the {colours[i % 4]} block next to the bowl" for i in range(batch)],
        K.HEATMAPS: heat / heat.sum((-1, -2), keepdim=True),
        K.TARGET_PIXELS: torch.randint(0, s, (batch, 3, 2), generator=g).float(),
        K.YAW_BIN: torch.randint(0, 12, (batch,), generator=g),
        K.WIDTH: torch.rand(batch, generator=g) * 0.08,
        K.GRIPPER_CLOSED: torch.randint(0, 2, (batch,), generator=g).float(),
        K.MASK: (torch.rand(batch, s, s, generator=g) > 0.95).float(),
        K.GRASP: torch.rand(batch, 4, s, s, generator=g),
        K.GRASP_WEIGHT: (torch.rand(batch, s, s, generator=g) > 0.95).float(),
    }
    if hasattr(config, "horizon"):
        out[K.PROPRIO] = torch.randn(batch, config.proprio_dim, generator=g)
        out[K.TOKENS] = torch.randint(0, config.bins, (batch, config.horizon, config.action_dims), generator=g)
    return out


def time_step(name: str, batch: int, steps: int, warmup: int = 3) -> dict[str, float]:
    """ms per forward + backward of model ``name`` at its default config."""
    torch.manual_seed(0)
    model = model_class(name)()
    model.train()
    data = random_batch(model.config, batch)
    wall: list[float] = []
    cpu: list[float] = []
    for i in range(warmup + steps):
        model.zero_grad(set_to_none=True)
        t0, c0 = time.perf_counter(), time.process_time()
        loss, _ = model(data)
        loss.backward()
        if i >= warmup:
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    params = sum(p.numel() for p in model.parameters())
    return {
        "params_M": params / 1e6,
        "wall_min_ms": min(wall) * 1e3,
        "wall_median_ms": statistics.median(wall) * 1e3,
        "cpu_median_ms": statistics.median(cpu) * 1e3,
    }


def run_bench(
    models: Sequence[str] = VIEW_MODELS,
    batch: int = 16,
    steps: int = 12,
    threads: int = 2,
    warmup: int = 3,
    json_path: Path | None = None,
) -> dict[str, Any]:
    """Time each model's training step; print a table; write JSON to ``json_path`` if given.

    Returns:
        ``{"threads", "batch", "steps", "models": {name: {"params_M", "wall_min_ms",
        "wall_median_ms", "cpu_median_ms"}}}``.

    Raises:
        ConfigError: ``batch``, ``steps`` or ``threads`` below 1, or ``warmup`` below 0.
        UnknownNameError: a model name is not registered.
    """
    from rich.console import Console
    from rich.table import Table

    for name, value, low in (("batch", batch, 1), ("steps", steps, 1), ("threads", threads, 1), ("warmup", warmup, 0)):
        if value < low:
            raise ConfigError(f"{name}: expected ≥ {low}, got {value}")
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        rows = {name: time_step(name, batch, steps, warmup) for name in models}
    finally:
        torch.set_num_threads(before)
    result = {"threads": threads, "batch": batch, "steps": steps, "models": rows}
    table = Table(title=f"bench coarse step [ms]: forward + backward, batch {batch}, {threads} threads")
    for col in ("model", "params [M]", "wall min", "wall median", "CPU median"):
        table.add_column(col, justify="left" if col == "model" else "right")
    for name, r in rows.items():
        times = (f"{r[k]:.1f}" for k in ("wall_min_ms", "wall_median_ms", "cpu_median_ms"))
        table.add_row(name, f"{r['params_M']:.2f}", *times)
    Console().print(table)
    if json_path is not None:
        path = Path(json_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=2) + "\n")
    return result
