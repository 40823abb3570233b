"""Sinusoidal 3D position features of world XYZ, normalized in the workspace box (network inputs)."""

from __future__ import annotations

import math

import torch
from torch import Tensor

from clapmpc.errors import PerceptionError
from clapmpc.geometry.workspace import Workspace


def normalize_channels(xyz: Tensor, workspace: Workspace, dim: int) -> Tensor:
    """Box coordinates in [0, 1] of XYZ stored along dimension ``dim`` (first dim is the batch)."""
    moved = xyz.movedim(dim, -1)
    return workspace.normalize(moved).movedim(-1, dim)


def position_embedding(
    xyz: Tensor, workspace: Workspace, num_freqs: int = 6, dim: int = -3, include_input: bool = True
) -> Tensor:
    """Sinusoidal 3D position features of world XYZ channels (e.g. ``views.xyz``).

    The coordinates are first mapped to p ∈ [−1, 1]³ in the box; the features, along ``dim``, are
    ``[p (3, if include_input), sin(2^0 π p) (3), cos(2^0 π p) (3), …, sin(2^{F−1} π p), cos(2^{F−1} π p)]``,
    so ``3 · (include_input + 2·num_freqs)`` channels.

    Args:
        xyz: world coordinates [m] with the 3 coordinates along ``dim`` (default: channels of images
            (..., 3, H, W)); with a batch of boxes the first dim is the batch.
        workspace: the box that normalizes them.
        num_freqs: F, the number of octaves.
        dim: the coordinate dimension.
        include_input: prepend p itself.
    """
    if num_freqs < 0:
        raise PerceptionError(f"num_freqs: expected ≥ 0, got {num_freqs}")
    if xyz.shape[dim] != 3:
        raise PerceptionError(f"xyz: dimension {dim} must hold the 3 coordinates, shape is {tuple(xyz.shape)}")
    p = 2 * normalize_channels(xyz, workspace, dim) - 1
    parts = [p] if include_input else []
    for k in range(num_freqs):
        w = (2.0**k) * math.pi
        parts += [torch.sin(w * p), torch.cos(w * p)]
    if not parts:
        raise PerceptionError("position_embedding: no features (num_freqs = 0 and include_input False)")
    return torch.cat(parts, dim=dim)
