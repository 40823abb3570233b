"""Tiny synthetic canonical views for the coarse-model tests: two coloured blocks, the text names one.

Each scene holds two blocks of different colours at random 3D positions in the normalized box
[-1, 1]³; the three views (top, front, left) are orthographic projections (top: rows x, cols y;
front: rows z↓, cols y; left: rows z↓, cols x↓), as in ``clapmpc.geometry.views``. Every scene
appears twice in a batch, once with each block named, so a model can only fit the targets by
reading the text.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import pytest
import torch

from clapmpc.coarse.text import TextConfig
from clapmpc.schema import batch as K

COLOURS = {"red": (0.9, 0.1, 0.1), "green": (0.1, 0.8, 0.1), "blue": (0.1, 0.2, 0.9), "yellow": (0.9, 0.9, 0.1)}
HALF = 3  # block half side [px]
SIZE = 32  # view side of the tests [px]
TINY = {
    "image_size": SIZE,
    "dim": 32,
    "stem": 16,
    "heads": 2,
    "text": TextConfig(dim=32, layers=1, heads=2, buckets=512),
}
"""Config fields of a tiny view head (each test module adds its head's own)."""


def _pixel(p: torch.Tensor, size: int) -> torch.Tensor:
    """(3, 2) (row, col) of a normalized point p (3,) in the top, front and left views."""
    to_px = lambda a: (a + 1) / 2 * size - 0.5  # noqa: E731
    x, y, z = p.tolist()
    return torch.tensor(
        [[to_px(x), to_px(y)], [to_px(-z), to_px(y)], [to_px(-z), to_px(-x)]],
        dtype=torch.float32,
    )


def scenes(n_scenes: int, size: int = 32, seed: int = 0) -> dict[str, object]:
    """A batch of 2·n_scenes samples (each scene with each of its two blocks named).

    Keys: every input and target key of the keypoint, mask and token models, plus ``"names"``
    (the named colour), ``"yaw"`` (the target grasp yaw [rad]) and ``"centres"`` (B, 3, 2).
    """
    gen = torch.Generator().manual_seed(seed)
    names = list(COLOURS)
    views, texts, pixels, colours, yaws = [], [], [], [], []
    for _ in range(n_scenes):
        pair = torch.randperm(len(names), generator=gen)[:2].tolist()
        while True:
            pos = torch.rand(2, 3, generator=gen) * 1.4 - 0.7
            px = torch.stack([_pixel(p, size) for p in pos])  # (2 blocks, 3 views, 2)
            if ((px[0] - px[1]).abs().amax(-1) > 2 * HALF + 2).all():
                break
        img = torch.zeros(3, 7, size, size)
        img[:, :3] = 0.45
        img[:, 3] = 1.0
        rows = torch.arange(size, dtype=torch.float32)
        grid_r, grid_c = torch.meshgrid(rows, rows, indexing="ij")
        img[:, 4] = grid_r / size * 2 - 1
        img[:, 5] = grid_c / size * 2 - 1
        for block, colour in enumerate(pair):
            for v in range(3):
                r, c = px[block, v].round().long().tolist()
                sl = (v, slice(None), slice(max(r - HALF, 0), r + HALF + 1), slice(max(c - HALF, 0), c + HALF + 1))
                img[sl[0], :3, sl[2], sl[3]] = torch.tensor(COLOURS[names[colour]])[:, None, None]
                img[sl[0], 3, sl[2], sl[3]] = 0.5
                img[sl[0], 4:, sl[2], sl[3]] = pos[block][:, None, None]
        for block in range(2):
            colour = pair[block]
            views.append(img)
            texts.append(f"pick up the {names[colour]} block")
            pixels.append(px[block].round())
            colours.append(colour)
            yaws.append((colour + 0.5) * math.pi / 4)
    b = len(views)
    centres = torch.stack(pixels)  # (B, 3, 2)
    grid = torch.stack(torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij"), -1).float()
    d2 = ((grid[None, None] - centres[:, :, None, None, :]) ** 2).sum(-1)
    heat = torch.exp(-d2 / (2 * 1.5**2))
    heat = heat / heat.sum((-1, -2), keepdim=True)
    top = centres[:, 0]
    mask = ((grid[None] - top[:, None, None, :]).abs().amax(-1) <= HALF).float()
    yaw = torch.tensor(yaws)
    quality = torch.exp(-((grid[None] - top[:, None, None, :]) ** 2).sum(-1) / (2 * 2.0**2)) * mask
    grasp = torch.stack(
        [
            quality,
            torch.cos(2 * yaw)[:, None, None].expand(b, size, size),
            torch.sin(2 * yaw)[:, None, None].expand(b, size, size),
            (0.25 + 0.1 * torch.tensor(colours, dtype=torch.float32))[:, None, None].expand(b, size, size),
        ],
        dim=1,
    )
    col = torch.tensor(colours)
    centre_xyz = torch.stack(
        [img_b[0, 4:, int(c[0, 0]), int(c[0, 1])] for img_b, c in zip(views, centres, strict=True)]
    )
    tokens = ((centre_xyz[:, None, :] * torch.tensor([0.5, 1.0])[None, :, None] + 1) / 2 * 8).long().clamp(0, 7)
    return {
        K.VIEWS: torch.stack(views),
        K.VALID: torch.ones(b, 3, size, size, dtype=torch.bool),
        K.TEXT: texts,
        K.HEATMAPS: heat,
        K.TARGET_PIXELS: centres,
        K.YAW_BIN: (col * 3).long(),
        K.WIDTH: 0.02 + 0.01 * col.float(),
        K.GRIPPER_CLOSED: (col % 2).float(),
        K.MASK: mask,
        K.GRASP: grasp,
        K.GRASP_WEIGHT: mask,
        K.PROPRIO: torch.linspace(-1, 1, 4)[None].expand(b, 4).clone(),
        K.TOKENS: tokens,  # (B, H=2, A=3) in [0, 8)
        "names": [names[c] for c in colours],
        "yaw": yaw,
        "centres": centres,
    }


def train(model: torch.nn.Module, batch: dict[str, object], steps: int, lr: float = 3e-3) -> list[float]:
    """Adam on one fixed batch; returns the loss of every step."""
    torch.manual_seed(0)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    losses = []
    model.train()
    for _ in range(steps):
        loss, _ = model(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    return losses


M = TypeVar("M", bound=torch.nn.Module)


def trained_model(cls: Callable[[Any], M], config: Any, batch: dict[str, object], steps: int) -> tuple[M, list[float]]:
    """A model built from torch seed 0, trained by :func:`train` on ``batch``, in eval mode; and its losses."""
    torch.manual_seed(0)
    model = cls(config)
    losses = train(model, batch, steps)
    model.eval()
    return model, losses


def module_fixtures(cls: Callable[[Any], M], config: Any, seed: int, steps: int) -> tuple[Any, Any]:
    """A test module's ``data`` fixture (4 scenes of 32 px from ``seed``) and its ``trained`` fixture (a model of
    ``cls`` with ``config`` trained ``steps`` steps on them); assign them as ``data, trained = module_fixtures(…)``."""

    @pytest.fixture(scope="module")
    def data() -> dict[str, object]:
        return scenes(4, size=32, seed=seed)

    @pytest.fixture(scope="module")
    def trained(data: dict[str, object]) -> tuple[M, list[float]]:
        return trained_model(cls, config, data, steps=steps)

    return data, trained


@pytest.fixture(scope="module", autouse=True)
def single_thread() -> Iterator[None]:
    """Torch on one thread for a test module: these tiny models run faster so on a shared 2-core machine.

    Import it into a test module to apply it there.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)
