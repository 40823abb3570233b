"""Tiny refiner networks and synthetic batches in which the label can only be read off the local map.

Each sample's map holds one block at a random offset from the target (the map's centre); the
residual label is that offset (and a yaw and width that depend on the block's colour), the
diffusion chunk a straight move onto it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from clapmpc.coarse.refiner_diffusion import DiffusionConfig
from clapmpc.coarse.refiner_inputs import INTENT_DIM, MAP_SIZE, intent_features, local_map
from clapmpc.coarse.refiner_residual import ResidualConfig
from clapmpc.coarse.text import TextConfig
from clapmpc.schema import batch as K
from tests.coarse.dense_demos import pose

TEXT = TextConfig(dim=16, layers=1, heads=2, buckets=128, max_tokens=8)
SMALL_RESIDUAL = ResidualConfig(conv=(8, 8, 16, 16), hidden=32, text=TEXT)
SMALL_DIFFUSION = DiffusionConfig(conv=(8, 8, 16, 16), hidden=32, unet=(16, 32), time_dim=16, text=TEXT)


def toy_batch(n: int, seed: int = 0, horizon: int = 8) -> dict[str, Any]:
    """``n`` samples: map, intent vector, text, residual label and chunk (see the module docstring)."""
    rng = np.random.default_rng(seed)
    target = pose(np.array([0.5, 0.0, 0.02]), 0.0)
    maps, intents, labels, chunks, texts = [], [], [], [], []
    g = np.arange(-0.01, 0.0101, 0.004)
    for k in range(n):
        offset = np.array([*rng.uniform(-0.03, 0.03, 2), 0.0])
        red = bool(k % 2)
        x, y = np.meshgrid(g, g, indexing="ij")
        block = np.stack([x.ravel(), y.ravel(), np.full(x.size, 0.02)], 1) + target[:3, 3] + offset
        colors = np.tile(np.array([220, 30, 30] if red else [30, 40, 220], np.uint8), (len(block), 1))
        maps.append(local_map(block, colors, target[:3, 3]))
        tcp = pose(target[:3, 3] + [0.0, 0.0, 0.1], 0.0)
        intents.append(intent_features(tcp, target, 0.08, "grasp", "pre-grasp"))
        labels.append([*offset[:2], 0.0, 0.1 if red else -0.1, 0.005 if red else np.nan])
        steps = np.arange(1, horizon + 1)[:, None] / horizon
        chunks.append(np.concatenate([steps * (offset + np.array([0.0, 0.0, -0.1])), np.zeros((horizon, 1)),
                                      np.full((horizon, 1), 0.08)], axis=1))  # fmt: skip
        texts.append("grasp the red block" if red else "grasp the blue block")
    return {
        K.LOCAL_MAP: torch.from_numpy(np.stack(maps)),
        K.INTENT: torch.from_numpy(np.stack(intents)),
        K.TEXT: texts,
        K.RESIDUAL: torch.tensor(np.array(labels), dtype=torch.float32),
        K.CHUNK: torch.tensor(np.array(chunks), dtype=torch.float32),
    }


def extreme_inputs(n: int = 4) -> tuple[torch.Tensor, torch.Tensor]:
    """Maps and intent vectors far outside anything a feature function returns."""
    g = torch.Generator().manual_seed(0)
    maps = torch.randn((n, 5, MAP_SIZE, MAP_SIZE), generator=g) * 1e6
    intents = torch.randn((n, INTENT_DIM), generator=g) * 1e6
    return maps, intents


def overfit(model: torch.nn.Module, batch: dict[str, Any], steps: int, lr: float = 3e-3) -> list[float]:
    """Losses of ``steps`` Adam steps on one batch (torch seeded by the step: the diffusion draws differ)."""
    opt = torch.optim.Adam(model.parameters(), lr=lr, foreach=True)
    losses = []
    model.train()
    for step in range(steps):
        torch.manual_seed(step)
        loss, _ = model(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    return losses
