"""Building blocks shared by the coarse heads.

- :class:`FiLM`: feature-wise affine modulation from the sentence vector (LGGD).
- :class:`BiCrossAttention`: visual tokens attend to word tokens and words to visual tokens (LGGD's
  DCVLF bottleneck, CLAP's word → pixel selection).
- :class:`XYZEmbedding`: 3D position embedding of the canonical views' world coordinates (CLAP).
- :class:`ViewEncoder` / :class:`ViewDecoder`: a small patch-merging conv encoder to tokens (side S/8)
  with a skip at S/4, and a language-modulated upsampling decoder back to S.
- :class:`GlobalContext`: multi-view self-attention at a pooled resolution (RVT-style view fusion).
- :func:`sample_at`, :func:`argmax_pixels`: features at pixels, pixels of maxima.

The configs live in :mod:`clapmpc.coarse.config`, the grounding trunk in :mod:`clapmpc.coarse.grounding`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from clapmpc.coarse.config import PATCH
from clapmpc.geometry.position_embedding import position_embedding
from clapmpc.geometry.workspace import Workspace

UNIT_BOX = Workspace((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))
"""The box of the views' normalized xyz channels."""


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
    """One bidirectional cross-attention block: pixels ← words and words ← pixels (LGGD's DCVLF).

    Pre-norm residual updates; both directions read the block's inputs. Each side is normalized and
    projected to queries, keys and values once. The words get a feed-forward layer; the visual side
    has none (a convolutional decoder follows, and it is the expensive side on a CPU).
    """

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.norm_visual = nn.LayerNorm(dim)
        self.norm_words = nn.LayerNorm(dim)
        self.qkv_visual = nn.Linear(dim, 3 * dim)
        self.qkv_words = nn.Linear(dim, 3 * dim)
        self.out_visual = nn.Linear(dim, dim)
        self.out_words = nn.Linear(dim, dim)
        self.ffn_words = _ffn(dim)

    def _split(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """(N, L, 3·D) → q, k, v, each (N, heads, L, D/heads)."""
        n, length, d3 = x.shape
        parts = x.view(n, length, 3, self.heads, d3 // (3 * self.heads)).unbind(2)
        return tuple(p.transpose(1, 2) for p in parts)

    def forward(
        self, visual: torch.Tensor, words: torch.Tensor, word_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Update visual (N, L, D) and words (N, T, D); word_mask (N, T) is True for real words."""
        qv, kv, vv = self._split(self.qkv_visual(self.norm_visual(visual)))
        qw, kw, vw = self._split(self.qkv_words(self.norm_words(words)))
        keys = word_mask.clone()
        keys[:, 0] = True  # a text without words still has one key (its zero padding slot)
        dv = F.scaled_dot_product_attention(qv, kw, vw, attn_mask=keys[:, None, None, :])
        dw = F.scaled_dot_product_attention(qw, kv, vv)
        n, t = words.shape[:2]
        visual = visual + self.out_visual(dv.transpose(1, 2).reshape(n, visual.shape[1], -1))
        words = words + self.out_words(dw.transpose(1, 2).reshape(n, t, -1))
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
    """3D position embedding (CLAP): sinusoidal features of normalized xyz, then a 1×1 conv to ``dim``.

    The features are :func:`~clapmpc.geometry.position_embedding.position_embedding` over the unit box.
    """

    def __init__(self, dim: int, frequencies: int = 4):
        super().__init__()
        self.frequencies = frequencies
        self.proj = nn.Conv2d(3 * (1 + 2 * frequencies) + 1, dim, 1)

    def forward(self, xyz: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """xyz (N, 3, h, w) in [-1, 1] and valid fraction (N, 1, h, w) → embedding (N, dim, h, w)."""
        feats = position_embedding(xyz, UNIT_BOX, self.frequencies, dim=1) * valid
        return self.proj(torch.cat([feats, valid], dim=1))


def _norm_act(conv: nn.Conv2d, channels: int) -> nn.Sequential:
    return nn.Sequential(conv, nn.GroupNorm(4, channels), nn.ReLU())


class ConvBlock(nn.Module):
    """Residual depthwise-separable block: depthwise 3×3, group norm, pointwise 1×1, ReLU (cheap on a CPU)."""

    def __init__(self, channels: int):
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(channels, channels, 3, 1, 1, groups=channels),
            nn.GroupNorm(4, channels),
            nn.Conv2d(channels, channels, 1),
            nn.ReLU(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, C, H, W) → (N, C, H, W)."""
        return x + self.body(x)


@dataclass
class ViewFeatures:
    """What :class:`ViewEncoder` returns.

    Attributes:
        tokens: (N, D, S/8, S/8) patch features with the xyz embedding added.
        skip: (N, stem, S/4, S/4) stem features.
    """

    tokens: torch.Tensor
    skip: torch.Tensor


class ViewEncoder(nn.Module):
    """A canonical view (N, 7, S, S) + valid (N, S, S) → patch tokens at S/8 and a skip at S/4.

    A 4×4 patch stem over the 7 channels and the valid mask, then a 2×2 patch merge; the xyz
    embedding of each token's mean valid world point is added to the tokens.
    """

    def __init__(self, dim: int, stem: int, extra: int = 0):
        super().__init__()
        self.stem = _norm_act(nn.Conv2d(8 + extra, stem, 4, 4), stem)
        self.merge = _norm_act(nn.Conv2d(stem, dim, 2, 2), dim)
        self.xyz = XYZEmbedding(dim)

    def forward(self, view: torch.Tensor, valid: torch.Tensor, extra: torch.Tensor | None = None) -> ViewFeatures:
        """Encode N views (N, 7, S, S) with their valid masks (N, S, S) and ``extra`` channels (N, E, S, S)."""
        v = valid.unsqueeze(1).to(view.dtype)
        skip = self.stem(torch.cat([view, v] if extra is None else [view, v, extra], dim=1))
        vf = F.avg_pool2d(v, PATCH)
        xyz = F.avg_pool2d(view[:, 4:7] * v, PATCH) / vf.clamp(min=1e-3)
        return ViewFeatures(tokens=self.merge(skip) + self.xyz(xyz, vf), skip=skip)


class SubPixel(nn.Module):
    """×r upsampling: each input cell predicts its r×r output pixels with one linear map (channels-last matmul).

    Equal to a transposed r×r convolution with stride r, but several times faster on a CPU.
    """

    def __init__(self, cin: int, cout: int, factor: int):
        super().__init__()
        self.factor = factor
        self.cout = cout
        self.proj = nn.Linear(cin, cout * factor * factor)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, cin, H, W) → (N, cout, r·H, r·W)."""
        n, _, h, w = x.shape
        r = self.factor
        y = self.proj(x.permute(0, 2, 3, 1)).view(n, h, w, self.cout, r, r)
        return y.permute(0, 3, 1, 4, 2, 5).reshape(n, self.cout, h * r, w * r)


class ViewDecoder(nn.Module):
    """Tokens (N, D, S/8) + encoder skip + condition → features at S/4 and ``out`` maps at S.

    Upsamples ×2 (transposed 2×2 conv), adds the FiLM-modulated skip (language-guided upsampling), applies a
    depthwise-separable block, then :class:`SubPixel` ×4 (each S/4 cell predicts its 4×4 pixels)
    gives the full-resolution maps.
    """

    def __init__(self, dim: int, stem: int, cond_dim: int, out: int):
        super().__init__()
        self.up = nn.ConvTranspose2d(dim, stem, 2, 2)
        self.film = FiLM(cond_dim, stem)
        self.block = ConvBlock(stem)
        self.head = SubPixel(stem, out, 4)

    def forward(
        self, tokens: torch.Tensor, feats: ViewFeatures, cond: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns (features (N, stem, S/4, S/4), output maps (N, out, S, S))."""
        f4 = self.block(self.up(tokens) + self.film(feats.skip, cond))
        return f4, self.head(f4)


class GlobalContext(nn.Module):
    """Self-attention across all views at a pooled resolution, added back to every token.

    Tokens (B, V, D, h, w) are average-pooled by ``pool``, run through ``layers`` transformer
    layers as one sequence of V·(h/pool)·(w/pool) tokens, and the change is upsampled (nearest) and
    added: global multi-view context at a 1/pool² share of the cost of full attention.
    """

    def __init__(self, dim: int, heads: int, layers: int, pool: int):
        super().__init__()
        self.pool = pool
        self.attention = SelfAttention(dim, heads, layers)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        """(B, V, D, h, w) → (B, V, D, h, w)."""
        if not len(self.attention.layers):
            return tokens
        b, v, d, h, w = tokens.shape
        x = tokens.reshape(b * v, d, h, w)
        pooled = F.avg_pool2d(x, self.pool, ceil_mode=True) if self.pool > 1 else x
        ph, pw = pooled.shape[-2:]
        seq = pooled.reshape(b, v, d, ph * pw).transpose(2, 3).reshape(b, v * ph * pw, d)
        delta = (self.attention(seq) - seq).reshape(b * v, ph, pw, d).permute(0, 3, 1, 2)
        if self.pool > 1:
            delta = F.interpolate(delta, size=(h, w), mode="nearest")
        return tokens + delta.reshape(b, v, d, h, w)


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
