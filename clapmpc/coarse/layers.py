"""Building blocks shared by the coarse heads.

- :class:`ModelConfig`: ``to_dict``/``from_dict`` for the heads' frozen config dataclasses.
- :class:`FiLM`: feature-wise affine modulation from the sentence vector (LGGD).
- :class:`BiCrossAttention`: visual tokens attend to word tokens and words to visual tokens (LGGD's
  DCVLF bottleneck, CLAP's word → pixel selection).
- :class:`XYZEmbedding`: 3D position embedding of the canonical views' world coordinates (CLAP).
- :class:`ViewEncoder` / :class:`ViewDecoder`: a small patch-merging conv encoder to tokens (side S/8)
  with a skip at S/4, and a language-modulated upsampling decoder back to S.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Self

import torch
import torch.nn.functional as F
from torch import nn

from clapmpc.coarse.batch import IGNORE_INDEX
from clapmpc.coarse.text import TextConfig
from clapmpc.errors import ConfigError, DatasetError

PATCH = 8
"""Side [px] of one visual token of :class:`ViewEncoder` (three stride-2 stages)."""


class ModelConfig:
    """Mixin of the heads' frozen config dataclasses: JSON-safe ``to_dict`` and a checked ``from_dict``.

    Fields named ``text`` hold a :class:`TextConfig`; tuples round-trip through lists.
    """

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the fields (JSON-safe; ``text`` as a nested dict)."""
        return asdict(self)  # type: ignore[call-overload, no-any-return]

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Self:
        """Build from :meth:`to_dict` output.

        Raises:
            ConfigError: not a dict, unknown keys, or an invalid value.
        """
        name = cls.__name__
        if not isinstance(d, dict):
            raise ConfigError(f"{name}: expected a dict, got {type(d).__name__}")
        known = {f.name: f for f in fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(d) - set(known))
        if unknown:
            raise ConfigError(f"{name}: unknown keys {unknown}; expected some of {sorted(known)}")
        values = dict(d)
        if isinstance(values.get("text"), dict):
            values["text"] = TextConfig.from_dict(values["text"])
        for key, value in values.items():
            if isinstance(value, list):
                values[key] = tuple(value)
        try:
            return cls(**values)
        except TypeError as e:
            raise ConfigError(f"{name}: {e}") from None


def check_positive_int(owner: str, **values: Any) -> None:
    """Raise :class:`ConfigError` unless every value is an int ≥ 1."""
    for field, value in values.items():
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ConfigError(f"{owner}.{field}: expected a positive integer, got {value!r}")


def check_nonnegative(owner: str, **values: Any) -> None:
    """Raise :class:`ConfigError` unless every value is a finite real ≥ 0."""
    for field, value in values.items():
        if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value) or value < 0:
            raise ConfigError(f"{owner}.{field}: expected a finite number ≥ 0, got {value!r}")


def check_view_config(owner: str, image_size: int, dim: int, heads: int, channels: tuple[int, ...]) -> None:
    """The checks every head with a :class:`ViewEncoder` shares."""
    check_positive_int(owner, image_size=image_size, dim=dim, heads=heads)
    if image_size % PATCH:
        raise ConfigError(f"{owner}.image_size: {image_size} is not a multiple of the patch size {PATCH}")
    if dim % heads:
        raise ConfigError(f"{owner}.dim: {dim} is not divisible by heads={heads}")
    if not isinstance(channels, tuple) or len(channels) != 2:
        raise ConfigError(f"{owner}.channels: expected two stem widths (S/2, S/4), got {channels!r}")
    check_positive_int(owner, **{f"channels[{i}]": c for i, c in enumerate(channels)})
    for i, c in enumerate(channels):
        if c % 4:
            raise ConfigError(f"{owner}.channels[{i}]: {c} is not a multiple of 4 (group norm groups)")
    if dim % 4:
        raise ConfigError(f"{owner}.dim: {dim} is not a multiple of 4 (group norm groups)")


def require_keys(batch: dict[str, Any], keys: tuple[str, ...], model: str) -> None:
    """Raise :class:`DatasetError` naming the keys ``model`` needs that ``batch`` lacks."""
    missing = [k for k in keys if k not in batch]
    if missing:
        raise DatasetError(f"batch for model {model!r} lacks keys {missing}; it has {sorted(batch)}")


class FiLM(nn.Module):
    """``x · (1 + γ(c)) + β(c)``, with γ and β linear in a condition vector c (starts as identity).

    Works on channel-first maps (N, C, H, W) and on token sequences (N, L, C).
    """

    def __init__(self, cond_dim: int, channels: int):
        super().__init__()
        self.proj = nn.Linear(cond_dim, 2 * channels)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """Modulate x (N, C, H, W) or (N, L, C) by cond (N, cond_dim)."""
        gamma, beta = self.proj(cond).chunk(2, dim=-1)
        if x.dim() == 4:
            return x * (1 + gamma[:, :, None, None]) + beta[:, :, None, None]
        return x * (1 + gamma[:, None, :]) + beta[:, None, :]


def _ffn(dim: int, mult: int = 2) -> nn.Sequential:
    return nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, mult * dim), nn.GELU(), nn.Linear(mult * dim, dim))


class BiCrossAttention(nn.Module):
    """One bidirectional cross-attention block: pixels ← words and words ← pixels, then feed-forward.

    Pre-norm residual updates; both directions read the inputs of the block, so neither side sees
    the other's update of this block.
    """

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.norm_visual = nn.LayerNorm(dim)
        self.norm_words = nn.LayerNorm(dim)
        self.visual_from_words = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.words_from_visual = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.ffn_visual = _ffn(dim)
        self.ffn_words = _ffn(dim)

    def forward(
        self, visual: torch.Tensor, words: torch.Tensor, word_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Update visual (N, L, D) and words (N, T, D); word_mask (N, T) is True for real words."""
        v = self.norm_visual(visual)
        w = self.norm_words(words)
        pad = ~word_mask
        pad[:, 0] = False  # a text without words still has one key (its zero padding slot)
        dv, _ = self.visual_from_words(v, w, w, key_padding_mask=pad, need_weights=False)
        dw, _ = self.words_from_visual(w, v, v, need_weights=False)
        visual = visual + dv
        words = words + dw
        visual = visual + self.ffn_visual(visual)
        words = words + self.ffn_words(words)
        return visual, words * word_mask.unsqueeze(-1).to(words.dtype)


def pool_words(words: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Masked mean of word features (N, T, D) over real words (mask (N, T) True) → (N, D)."""
    m = mask.unsqueeze(-1).to(words.dtype)
    return (words * m).sum(1) / m.sum(1).clamp(min=1.0)


class SelfAttention(nn.Module):
    """Pre-norm transformer encoder layers over a token sequence (N, L, D), no dropout."""

    def __init__(self, dim: int, heads: int, layers: int):
        super().__init__()
        self.layers = nn.ModuleList(
            nn.TransformerEncoderLayer(dim, heads, 2 * dim, dropout=0.0, batch_first=True, norm_first=True)
            for _ in range(layers)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Tokens (N, L, D) → (N, L, D)."""
        for layer in self.layers:
            x = layer(x)
        return x


class XYZEmbedding(nn.Module):
    """Sinusoidal features of normalized world xyz (frequencies 2^k·π), then a 1×1 conv to ``dim``."""

    def __init__(self, dim: int, frequencies: int = 4):
        super().__init__()
        self.freqs: torch.Tensor
        self.register_buffer("freqs", math.pi * 2.0 ** torch.arange(frequencies, dtype=torch.float32), persistent=False)
        self.proj = nn.Conv2d(3 * 2 * frequencies + 1, dim, 1)

    def forward(self, xyz: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """xyz (N, 3, h, w) in [-1, 1] and valid fraction (N, 1, h, w) → embedding (N, dim, h, w)."""
        angles = xyz.unsqueeze(2) * self.freqs[None, None, :, None, None]  # (N, 3, F, h, w)
        n, _, _, h, w = angles.shape
        feats = torch.cat([angles.sin(), angles.cos()], dim=2).reshape(n, -1, h, w) * valid
        return self.proj(torch.cat([feats, valid], dim=1))


def _conv(cin: int, cout: int, kernel: int = 3) -> nn.Sequential:
    """3×3 conv (stride 1), or a ``kernel``×``kernel`` patch merge with stride ``kernel``; group norm; GELU."""
    conv = nn.Conv2d(cin, cout, 3, 1, 1) if kernel == 3 else nn.Conv2d(cin, cout, kernel, kernel)
    return nn.Sequential(conv, nn.GroupNorm(4, cout), nn.GELU())


@dataclass
class ViewFeatures:
    """What :class:`ViewEncoder` returns.

    Attributes:
        tokens: (N, D, S/8, S/8) patch features with the xyz embedding added.
        skip: (N, c2, S/4, S/4) stem features.
    """

    tokens: torch.Tensor
    skip: torch.Tensor


class ViewEncoder(nn.Module):
    """A canonical view (N, 7, S, S) + valid (N, S, S) → patch tokens at S/8 and a skip at S/4.

    The input is rgb mapped to [-1, 1], depth, xyz, all zeroed where invalid, plus the valid mask.
    Downsampling merges 2×2 patches (cheap on a CPU); one 3×3 conv at S/4 adds spatial context.
    """

    def __init__(self, dim: int, channels: tuple[int, int]):
        super().__init__()
        c1, c2 = channels
        self.stem = nn.Sequential(_conv(8, c1, 2), _conv(c1, c2, 2), _conv(c2, c2))
        self.merge = _conv(c2, dim, 2)
        self.xyz = XYZEmbedding(dim)

    def forward(self, view: torch.Tensor, valid: torch.Tensor) -> ViewFeatures:
        """Encode N views (N, 7, S, S) with their valid masks (N, S, S)."""
        v = valid.unsqueeze(1).to(view.dtype)
        x = torch.cat([view[:, :3] * 2 - 1, view[:, 3:]], dim=1) * v
        skip = self.stem(torch.cat([x, v], dim=1))
        vf = F.avg_pool2d(v, PATCH)
        xyz = F.avg_pool2d(view[:, 4:7] * v, PATCH) / vf.clamp(min=1e-3)
        return ViewFeatures(tokens=self.merge(skip) + self.xyz(xyz, vf), skip=skip)


def subpixel(cin: int, cout: int, factor: int) -> nn.Sequential:
    """×``factor`` sub-pixel upsampling: 1×1 conv to factor²·cout channels, pixel shuffle."""
    return nn.Sequential(nn.Conv2d(cin, factor * factor * cout, 1), nn.PixelShuffle(factor))


class ViewDecoder(nn.Module):
    """Tokens (N, D, S/8) + encoder skip + sentence → features at S/4 and ``out`` maps at S.

    Upsamples ×2 (sub-pixel), adds the FiLM-modulated skip (language-guided upsampling), applies a
    3×3 conv, then a ×4 sub-pixel projection gives the full-resolution output maps.
    """

    def __init__(self, dim: int, channels: tuple[int, int], cond_dim: int, out: int):
        super().__init__()
        c2 = channels[1]
        self.up = subpixel(dim, c2, 2)
        self.film = FiLM(cond_dim, c2)
        self.conv = _conv(c2, c2)
        self.head = subpixel(c2, out, 4)

    def forward(
        self, tokens: torch.Tensor, feats: ViewFeatures, cond: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns (features (N, c2, S/4, S/4), output maps (N, out, S, S))."""
        f4 = self.conv(self.up(tokens) + self.film(feats.skip, cond))
        return f4, self.head(f4)


def sample_at(maps: torch.Tensor, pixels: torch.Tensor, size: int) -> torch.Tensor:
    """Bilinear features of maps (N, C, h, w) at pixels (N, 2) = (row, col) [px] of an S = ``size`` image.

    Pixel (r, c) is the centre of image pixel r, c; the maps may be at a lower resolution.

    Returns:
        (N, C) features.
    """
    xy = (pixels.flip(-1) + 0.5) / size * 2 - 1  # (col, row) → grid x, y in [-1, 1]
    grid = xy.to(maps.dtype)[:, None, None, :]
    return F.grid_sample(maps, grid, mode="bilinear", padding_mode="border", align_corners=False)[:, :, 0, 0]


def argmax_pixels(maps: torch.Tensor) -> torch.Tensor:
    """(…, S, S) maps → (…, 2) float (row, col) of each map's maximum."""
    side = maps.shape[-1]
    flat = maps.flatten(-2).argmax(-1)
    return torch.stack([flat // side, flat % side], dim=-1).to(torch.float32)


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
        return logits.sum() * 0.0, torch.tensor(float("nan"))
    loss = F.cross_entropy(logits[keep], target[keep])
    acc = (logits[keep].argmax(-1) == target[keep]).float().mean()
    return loss, acc


def masked_mean(values: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """Mean of values where keep is True; 0 (with a gradient path) when nothing is kept."""
    if not bool(keep.any()):
        return values.sum() * 0.0
    return values[keep].mean()
