"""Losses of the coarse heads (each 0 at its optimum, so a falling loss reads as progress)."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from clapmpc.schema.batch import IGNORE_INDEX


def heatmap_kl(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean over maps of KL(target ‖ softmax(logits)) over pixels; logits and target (…, S, S).

    Same gradient as the cross-entropy against the target distribution, but 0 at the optimum.
    """
    logp = F.log_softmax(logits.flatten(-2), dim=-1)
    t = target.flatten(-2)
    return (torch.xlogy(t, t) - t * logp).sum(-1).mean()


def normalized_entropy(probs: torch.Tensor) -> torch.Tensor:
    """Entropy of (…, S, S) distributions divided by log(S·S): 0 for a one-hot map, 1 for uniform."""
    p = probs.flatten(-2)
    return -(torch.xlogy(p, p)).sum(-1) / math.log(p.shape[-1])


def info_nce(a: torch.Tensor, b: torch.Tensor, texts: list[str], temperature: float) -> torch.Tensor:
    """Symmetric InfoNCE between rows of a and b (N, E), unit-normalized inside.

    Pairs whose texts are identical are all positives (soft targets), so repeated instructions in a
    batch are not pushed apart. Returned as a KL divergence (0 at the optimum).
    """
    a = F.normalize(a, dim=-1)
    b = F.normalize(b, dim=-1)
    logits = a @ b.t() / temperature
    ids = {t: i for i, t in enumerate(dict.fromkeys(texts))}
    label = torch.tensor([ids[t] for t in texts], device=a.device)
    same = (label[:, None] == label[None, :]).to(a.dtype)
    target = same / same.sum(-1, keepdim=True)
    floor = torch.xlogy(target, target).sum(-1)
    rows = (floor - (target * F.log_softmax(logits, dim=-1)).sum(-1)).mean()
    cols = (floor - (target * F.log_softmax(logits.t(), dim=-1)).sum(-1)).mean()
    return 0.5 * (rows + cols)


def masked_cross_entropy(logits: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Cross-entropy over entries whose target is not :data:`IGNORE_INDEX`; logits (M, K), target (M,).

    Returns:
        (loss, accuracy), both 0-d; 0 and NaN when every target is ignored.
    """
    keep = target != IGNORE_INDEX
    if not bool(keep.any()):
        return logits.sum() * 0.0 + 0.0, torch.tensor(float("nan"))  # + 0.0: no -0.0
    loss = F.cross_entropy(logits[keep], target[keep])
    acc = (logits[keep].argmax(-1) == target[keep]).float().mean()
    return loss, acc


def masked_mean(values: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """Mean of values where keep is True; 0 (with a gradient path) when nothing is kept."""
    if not bool(keep.any()):
        return values.sum() * 0.0 + 0.0
    return values[keep].mean()
