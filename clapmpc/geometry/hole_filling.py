"""Hole filling of rendered views: one pass that fills an empty pixel from its nearest valid neighbour."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from clapmpc.geometry.projection import DEPTH

_NEIGHBOURS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


def fill_holes(images: Tensor, valid: Tensor, seg: Tensor, min_neighbors: int) -> tuple[Tensor, Tensor, Tensor]:
    """One pass: an empty pixel with ≥ ``min_neighbors`` valid 8-neighbours takes the nearest one's values.

    Works in place on ``images`` and ``seg`` (fresh tensors of :func:`~clapmpc.geometry.views.render_views`).
    """
    B, V, C, S, _ = images.shape
    n = B * V
    ok = valid.reshape(n, 1, S, S)
    padded = F.pad(ok.to(torch.uint8), (1, 1, 1, 1))[:, 0]
    across = padded[:, :, :-2] + padded[:, :, 1:-1] + padded[:, :, 2:]  # 3×3 box sum, separably
    count = (across[:, :-2] + across[:, 1:-1] + across[:, 2:])[:, None]
    holes = (~ok & (count >= min_neighbors)).reshape(-1).nonzero().squeeze(1)
    if holes.numel() == 0:
        return images, valid, seg
    image = torch.div(holes, S * S, rounding_mode="floor")
    pixel = holes - image * (S * S)
    r, c = torch.div(pixel, S, rounding_mode="floor"), pixel % S
    dy = torch.tensor([d[0] for d in _NEIGHBOURS], device=images.device)
    dx = torch.tensor([d[1] for d in _NEIGHBOURS], device=images.device)
    rr, cc = r[:, None] + dy, c[:, None] + dx  # (K, 8)
    inb = (rr >= 0) & (rr < S) & (cc >= 0) & (cc < S)
    neighbour = rr.clamp(0, S - 1) * S + cc.clamp(0, S - 1)
    flat = images.view(n, C, S * S)
    depth = flat[:, DEPTH][image[:, None], neighbour]
    usable = inb & ok.view(n, S * S)[image[:, None], neighbour]
    best = torch.where(usable, depth, math.inf).argmin(dim=1)  # nearest; the first of equals
    source = neighbour.gather(1, best[:, None])[:, 0]
    flat[image, :, pixel] = flat[image, :, source]
    seg_flat = seg.view(n, S * S)
    seg_flat[image, pixel] = seg_flat[image, source]
    filled = valid.clone()
    filled.view(n, S * S)[image, pixel] = True
    return images, filled, seg
