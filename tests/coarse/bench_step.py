"""Forward + backward time of one training step of each view head at its default config.

    .venv/bin/python -m tests.coarse.bench_step [--threads 2] [--batch 16] [--steps 12] [--json out.json]

Random inputs of the right shapes (the time does not depend on the values). Wall time per step
(min and median over the timed steps) and, with one thread, process CPU time (less sensitive to
other load on a shared machine). No optimizer step is included.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from typing import Any

import torch

from clapmpc.coarse.registry import model_class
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


def bench(name: str, batch: int, steps: int, warmup: int = 3) -> dict[str, float]:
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--steps", type=int, default=12)
    parser.add_argument("--models", default=",".join(VIEW_MODELS))
    parser.add_argument("--json", default="")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = {name: bench(name, args.batch, args.steps) for name in args.models.split(",")}
    print(f"threads={args.threads} batch={args.batch} steps={args.steps} (forward + backward, default configs)")
    print(f"{'model':10s} {'params [M]':>10s} {'wall min':>9s} {'wall med':>9s} {'cpu med':>9s}  [ms/step]")
    for name, r in rows.items():
        times = f"{r['wall_min_ms']:9.1f} {r['wall_median_ms']:9.1f} {r['cpu_median_ms']:9.1f}"
        print(f"{name:10s} {r['params_M']:10.2f} {times}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"threads": args.threads, "batch": args.batch, "models": rows}, f, indent=2)


if __name__ == "__main__":
    main()
